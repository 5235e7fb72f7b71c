"""Typed config sections (dronesem.settings): built and validated at load, one
ConfigError line naming the key and the allowed values, no fallbacks left in
the vehicle layer."""

from __future__ import annotations

import ast
import copy
import dataclasses
from pathlib import Path
from typing import get_args

import pytest

from dronesem import settings
from dronesem.config import ConfigError, defaults, load_config
from dronesem.settings import MavlinkSettings, MissionSettings

VEHICLE_DIR = Path(settings.__file__).parent / "vehicle"


@pytest.mark.parametrize("override,key,allowed", [
    ("mavlink.control=foo", "mavlink.control", ["guided", "guided_nogps", "rc_override"]),
    ("mission.pad_detect=bar", "mission.pad_detect", ["either", "class", "marker"]),
    ("mavlink.frame=local_ned", "mavlink.frame", ["body_offset_ned", "body_ned"]),
    ("mavlink.yaw_mode=absolute", "mavlink.yaw_mode", ["relative", "rate"]),
    ("mavlink.alt_source=baro", "mavlink.alt_source", ["auto", "local", "relative", "rangefinder", "hud"]),
    ("mavlink.version=3", "mavlink.version", ["1", "2"]),
    ("mission.takeoff=jump", "mission.takeoff", ["auto", "command", "climb"]),
    ("mission.land_on=sometimes", "mission.land_on", ["pad", "never"]),
])
def test_a_wrong_choice_fails_at_load_in_one_line(override, key, allowed):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"config key {key!r} must be one of {', '.join(allowed)}, got "), msg
    assert repr(override.split("=", 1)[1]) in msg or override.split("=", 1)[1] in msg


def test_a_wrong_choice_in_a_config_file_fails_at_load(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("mavlink:\n  control: foo\n")
    with pytest.raises(ConfigError, match=r"^config key 'mavlink.control' must be one of guided, guided_nogps, "
                                          r"rc_override, got 'foo'$"):
        load_config(f)


@pytest.mark.parametrize("override,message", [
    ("mission.takeoff_m=0", "config key 'mission.takeoff_m' must be within 0.1 .. 100, got 0.0"),
    ("mission.pad_confirm=0", "config key 'mission.pad_confirm' must be at least 1, got 0"),
    ("mission.pad_min_score=1.5", "config key 'mission.pad_min_score' must be within 0 .. 1, got 1.5"),
    ("mavlink.heartbeat_hz=0", "config key 'mavlink.heartbeat_hz' must be above 0, got 0.0"),
    ("mavlink.retries=-1", "config key 'mavlink.retries' must be at least 0, got -1"),
    ("supervisor.llm_cores=-1", "config key 'supervisor.llm_cores' must be at least 0, got -1"),
    ("mavlink.source_system=0", "config key 'mavlink.source_system' must be within 1 .. 255, got 0"),
    ("mavlink.rc_map=[1,2,3]", "config key 'mavlink.rc_map' must be a list of 4, got [1, 2, 3]"),
    ("mavlink.rc_map=[1,2,3,3]", "config key 'mavlink.rc_map' must be 4 different channels of 1 .. 8 "
                                 "(roll, pitch, throttle, yaw), got [1, 2, 3, 3]"),
    ("mavlink.version=true", "config key 'mavlink.version' must be an integer, got True"),
])
def test_a_value_out_of_range_fails_at_load(override, message):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    assert str(e.value) == message


def test_sections_are_typed_and_frozen():
    cfg = load_config(overrides=["mission.takeoff_m=2", "mavlink.rc_map=[2,1,3,4]", "mavlink.version=1"])
    s = settings.load(cfg)
    assert s.mission.takeoff_m == 2.0 and type(s.mission.takeoff_m) is float  # an int where a float goes
    assert s.mavlink.rc_map == (2, 1, 3, 4) and s.mavlink.version == 1
    assert s.mavlink.control == "guided" and s.mission.pad_detect == "either"
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mavlink.control = "rc_override"  # type: ignore[misc]


@pytest.mark.parametrize("cls", settings.SECTIONS)
def test_every_key_of_default_yaml_has_a_typed_field(cls):
    """The defaults stay in configs/default.yaml only: a section's fields are
    exactly its keys there (a new key needs its type and allowed values here)."""
    assert [f.name for f in dataclasses.fields(cls)] == list(defaults()[cls.SECTION])


def test_a_missing_key_is_named_not_filled_in():
    cfg = load_config()
    del cfg["mission"]["hover_hz"]
    with pytest.raises(ConfigError, match=r"^config key 'mission.hover_hz' is missing"):
        MissionSettings.from_config(cfg)
    with pytest.raises(ConfigError, match="config section 'mavlink'"):
        MavlinkSettings.from_config({"mission": {}})


def test_the_vehicle_layer_refuses_a_dict_changed_after_load():
    from dronesem.vehicle import Mission, Vehicle

    cfg = load_config()
    bad = copy.deepcopy(cfg)
    bad["mavlink"]["control"] = "foo"
    with pytest.raises(ConfigError, match=r"^config key 'mavlink.control' must be one of "):
        Vehicle(bad)
    bad = copy.deepcopy(cfg)
    bad["mission"]["pad_detect"] = "bar"
    with pytest.raises(ConfigError, match=r"^config key 'mission.pad_detect' must be one of either, class, marker"):
        Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), bad)


def test_the_vehicle_layer_uses_the_allowed_values_of_the_sections():
    from dronesem.vehicle.vehicle import ALT_SOURCES, CONTROL_MODE, CONTROLS, FRAMES

    assert set(CONTROL_MODE) == set(CONTROLS) == set(get_args(settings.Control))
    assert set(FRAMES) == set(get_args(settings.BodyFrame))
    assert ("auto", *ALT_SOURCES) == get_args(settings.AltSource)


# --- no config fallbacks in vehicle/ -----------------------------------------------------------------
# .get() is left only on lookup tables, on the fields of a received MAVLink
# message (a bridge's decoded telemetry may lack some) and for the process's
# clock (clock.get()): never on configuration.
GET_ALLOWED_ON = {"RESULT_NAMES", "MODE_NAMES", "f", "values", "clock"}


def _get_calls(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get":
            out.append((node.lineno, ast.unparse(node.func.value)))
    return out


@pytest.mark.parametrize("name", ["vehicle.py", "mission.py", "transport.py"])
def test_no_get_fallbacks_or_config_lookups_remain_in_vehicle(name):
    path = VEHICLE_DIR / name
    text = path.read_text()
    bad = [(line, recv) for line, recv in _get_calls(path) if recv not in GET_ALLOWED_ON]
    assert not bad, f"{name}: .get() on {bad}: read typed settings (dronesem.settings) instead"
    for section in ("mavlink", "mission"):
        assert f'["{section}"]' not in text and f"['{section}']" not in text, \
            f"{name} reads config[{section!r}] directly: use {section.capitalize()}Settings"
    assert "cfg" not in text, f"{name} keeps a config dict (cfg / mcfg)"


def test_the_grep_finds_a_fallback(tmp_path):
    """The check above would catch the old code."""
    p = tmp_path / "old.py"
    p.write_text('timeout = float(self.cfg.get("land_timeout_s", 30.0))\nx = f.get("type")\n')
    assert [r for _, r in _get_calls(p) if r not in GET_ALLOWED_ON] == ["self.cfg"]


# --- the decision sections: orchestrator, shield, limits ----------------------------------------------
DECIDE_DIR = Path(settings.__file__).parent / "decide"


@pytest.mark.parametrize("override,message", [
    ("orchestrator.policy=foo", "config key 'orchestrator.policy' must be one of llm, rule, frontier, got 'foo'"),
    ("orchestrator.fallback=maybe", "config key 'orchestrator.fallback' must be one of rule, none, got 'maybe'"),
    ("limits.vxy=-0.5", "config key 'limits.vxy' must be at least 0, got -0.5"),
    ("limits.vz=-1", "config key 'limits.vz' must be at least 0, got -1.0"),
    ("orchestrator.decision_hz=0", "config key 'orchestrator.decision_hz' must be above 0, got 0.0"),
    ("orchestrator.llm_timeout_s=-1", "config key 'orchestrator.llm_timeout_s' must be above 0, got -1.0"),
    ("orchestrator.max_detections=-1", "config key 'orchestrator.max_detections' must be at least 0, got -1"),
    ("shield.reflex_speed=-0.3", "config key 'shield.reflex_speed' must be at least 0, got -0.3"),
    ("shield.offsets_mm.front=-5", "config key 'shield.offsets_mm.front' must be at least 0, got -5"),
])
def test_a_wrong_decision_value_fails_at_load_in_one_line(override, message):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    assert "\n" not in str(e.value)
    assert str(e.value) == message


@pytest.mark.parametrize("cls", [settings.OrchestratorSettings, settings.ShieldSettings, settings.LimitsSettings])
def test_the_decision_sections_hold_default_yaml_exactly(cls):
    d = defaults()[cls.SECTION]
    s = cls.from_config(load_config())
    assert [f.name for f in dataclasses.fields(cls)] == list(d)
    assert {f.name: getattr(s, f.name) for f in dataclasses.fields(cls)} == d


def test_the_decision_sections_are_typed_and_read_only():
    s = settings.load(load_config(overrides=["orchestrator.policy=rule", "limits.vz=1"]))
    assert s.orchestrator.policy == "rule" and s.orchestrator.fallback == "rule"
    assert s.limits.vz == 1.0 and type(s.limits.vz) is float
    assert type(s.shield.reflex_mm) is float and type(s.orchestrator.centre_deadband_mm) is float
    assert dict(s.shield.offsets_mm) == defaults()["shield"]["offsets_mm"]
    with pytest.raises(TypeError):
        s.shield.offsets_mm["front"] = 0  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.limits.vxy = 9.0  # type: ignore[misc]


def test_the_orchestrator_refuses_a_dict_changed_after_load():
    from dronesem.decide.orchestrator import Orchestrator

    bad = load_config()
    bad["orchestrator"]["fallback"] = "maybe"
    with pytest.raises(ConfigError, match=r"^config key 'orchestrator.fallback' must be one of rule, none"):
        Orchestrator(bad, connect_vehicle=False)


def _section_casts_and_lookups(path: Path) -> list[tuple[int, str]]:
    """float(self.oc[...]) style casts, and any self.oc / self.scfg / self.limits subscript."""
    typed = {"self.oc", "self.scfg", "self.limits"}
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Subscript) and ast.unparse(node.value) in typed:
            out.append((node.lineno, ast.unparse(node)))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("float", "int")
              and node.args and any(ast.unparse(node.args[0]).startswith(t) for t in typed)):
            out.append((node.lineno, ast.unparse(node)))
    return out


def test_no_casts_or_string_lookups_of_the_decision_sections_in_the_orchestrator():
    path = DECIDE_DIR / "orchestrator.py"
    assert not _section_casts_and_lookups(path), \
        f"orchestrator.py: {_section_casts_and_lookups(path)}: read the typed sections' attributes"
    text = path.read_text()
    for section in ("orchestrator", "shield"):
        assert f'["{section}"]' not in text, f"orchestrator.py reads config[{section!r}]: use the typed section"


def test_the_scan_finds_the_old_casts(tmp_path):
    p = tmp_path / "old.py"
    p.write_text('a = float(self.oc["decision_hz"])\nb = self.scfg["offsets_mm"]\nc = self.oc.decision_hz\n')
    assert sorted({line for line, _ in _section_casts_and_lookups(p)}) == [1, 2]
