"""Typed sections of the configuration (docs/architecture.md §11).

``config.load_config`` checks a configuration against ``configs/default.yaml``
(keys and types); the sections here add what a type cannot say (the allowed
values of a choice, a range) and give the code attributes of the right type
instead of a dict::

    s = MavlinkSettings.from_config(config)
    s.control        # "guided" | "guided_nogps" | "rc_override"
    s.ack_timeout_s  # float

Every section is built from the validated config dict, once per object that
uses it (cheap: a few dozen fields), and is frozen. A wrong value fails with
one ConfigError line naming the key and the allowed values; the loader builds
every section, so a wrong value stops ``dronesem`` at start, not half-way up.
The defaults live only in ``configs/default.yaml``: a section has no defaults
of its own, and a key missing from the dict is an error, never a fallback.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar, Literal, get_args, get_origin, get_type_hints

from .config import ConfigError

# --- allowed values ---------------------------------------------------------------------------
Control = Literal["guided", "guided_nogps", "rc_override"]
MavlinkVersion = Literal[1, 2]
AltSource = Literal["auto", "local", "relative", "rangefinder", "hud"]
BodyFrame = Literal["body_offset_ned", "body_ned"]
YawMode = Literal["relative", "rate"]
LandOn = Literal["pad", "never"]
PadDetect = Literal["either", "class", "marker"]
TakeoffHow = Literal["auto", "command", "climb"]
Policy = Literal["llm", "rule", "frontier"]
Fallback = Literal["rule", "none"]


# --- ranges, as field metadata ----------------------------------------------------------------
def above(lo: float) -> Any:
    return field(metadata={"above": lo})


def at_least(lo: float) -> Any:
    return field(metadata={"at_least": lo})


def within(lo: float, hi: float) -> Any:
    return field(metadata={"at_least": lo, "at_most": hi})


def _fmt(x: float) -> str:
    return f"{x:g}"


def _value(key: str, hint: Any, value: Any) -> Any:
    """``value`` checked against the annotation ``hint``, in the type the code uses."""
    origin = get_origin(hint)
    if origin is Literal:
        allowed = get_args(hint)
        if isinstance(value, bool) or value not in allowed:
            raise ConfigError(f"config key {key!r} must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return allowed[allowed.index(value)]
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key!r} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"config key {key!r} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r} must be a string, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key!r} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise ConfigError(f"config key {key!r} must be a list of {len(args)}, got {value!r}")
        return tuple(_value(f"{key}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value)))
    if origin is Mapping:
        kt, vt = get_args(hint)
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {key!r} must be a mapping, got {value!r}")
        return MappingProxyType({_value(key, kt, k): _value(f"{key}.{k}", vt, v) for k, v in value.items()})
    raise TypeError(f"{key}: no check for the annotation {hint!r}")  # a bug in a section class


def _range(key: str, meta: Any, value: Any) -> None:
    if isinstance(value, Mapping):  # a range on a mapping applies to each of its values
        for k, v in value.items():
            _range(f"{key}.{k}", meta, v)
        return
    if "above" in meta and not value > meta["above"]:
        raise ConfigError(f"config key {key!r} must be above {_fmt(meta['above'])}, got {value!r}")
    lo, hi = meta.get("at_least"), meta.get("at_most")
    if lo is not None and hi is not None and not lo <= value <= hi:
        raise ConfigError(f"config key {key!r} must be within {_fmt(lo)} .. {_fmt(hi)}, got {value!r}")
    if lo is not None and not value >= lo:
        raise ConfigError(f"config key {key!r} must be at least {_fmt(lo)}, got {value!r}")


class Section:
    """A config section as a frozen dataclass: ``from_config`` validates and builds it."""

    SECTION: ClassVar[str] = ""

    @classmethod
    def from_config(cls, config: dict) -> Any:
        sec = config.get(cls.SECTION) if isinstance(config, dict) else None
        if not isinstance(sec, dict):
            raise ConfigError(f"config section {cls.SECTION!r} is missing or not a mapping")
        hints = get_type_hints(cls)
        values = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            key = f"{cls.SECTION}.{f.name}"
            if f.name not in sec:
                raise ConfigError(f"config key {key!r} is missing (configs/default.yaml has it)")
            v = _value(key, hints[f.name], sec[f.name])
            if f.metadata:
                _range(key, f.metadata, v)
            values[f.name] = v
        out = cls(**values)
        out._check()
        return out

    def _check(self) -> None:
        """Checks across fields, or beyond a range (override)."""

    def key(self, name: str) -> str:
        return f"{self.SECTION}.{name}"


@dataclass(frozen=True)
class MavlinkSettings(Section):
    """``mavlink``: the link to the flight controller (vehicle/vehicle.py, vehicle/transport.py)."""

    SECTION: ClassVar[str] = "mavlink"

    url: str
    baud: int = above(0)
    control: Control
    version: MavlinkVersion
    source_system: int = within(1, 255)
    ack_timeout_s: float = above(0)
    retries: int = at_least(0)
    progress_timeout_s: float = above(0)
    source_component: int = within(0, 255)
    target_system: int = within(0, 255)
    target_component: int = within(0, 255)
    heartbeat_hz: float = above(0)
    link_timeout_s: float = above(0)
    alt_source: AltSource
    stream_hz: int = within(0, 1000)
    frame: BodyFrame
    yaw_mode: YawMode
    yaw_rate_period_s: float = above(0)
    force_arm: bool
    nogps_tilt_deg_per_mps: float = at_least(0)
    nogps_max_tilt_deg: float = within(0, 90)
    nogps_climb_mps: float = above(0)
    rc_gain_xy: float = at_least(0)
    rc_gain_z: float = at_least(0)
    rc_gain_yaw: float = at_least(0)
    rc_limit_pwm: float = within(0, 500)
    rc_map: tuple[int, int, int, int]

    def _check(self) -> None:
        if any(not 1 <= c <= 8 for c in self.rc_map) or len(set(self.rc_map)) != 4:
            raise ConfigError(f"config key {self.key('rc_map')!r} must be 4 different channels of 1 .. 8 "
                              f"(roll, pitch, throttle, yaw), got {list(self.rc_map)!r}")


@dataclass(frozen=True)
class MissionSettings(Section):
    """``mission``: the paper's flight sequence (vehicle/mission.py)."""

    SECTION: ClassVar[str] = "mission"

    enabled: bool
    takeoff_m: float = within(0.1, 100.0)
    sync_s: float = at_least(0)
    land_on: LandOn
    max_flight_s: float = at_least(0)
    pad_detect: PadDetect
    pad_class: str
    pad_marker_min_px: float = at_least(0)
    pad_size_m: float = at_least(0)
    pad_min_score: float = within(0, 1)
    pad_max_distance_m: float = at_least(0)
    pad_confirm: int = at_least(1)
    approach_speed: float = above(0)
    land_within_m: float = at_least(0)
    approach_face_deg: float = within(0, 90)
    approach_turn_rad: float = above(0)
    approach_clear_m: float = at_least(0)
    approach_room_mm: float = at_least(0)
    approach_stall_s: float = at_least(0)
    approach_lag_s: float = at_least(0)
    connect_timeout_s: float = at_least(0)
    preflight_timeout_s: float = at_least(0)
    takeoff: TakeoffHow
    takeoff_tolerance: float = within(0.1, 1.0)
    takeoff_timeout_s: float = above(0)
    climb_mps: float = above(0)
    hover_hz: float = above(0)
    land_timeout_s: float = above(0)


@dataclass(frozen=True)
class OrchestratorSettings(Section):
    """``orchestrator``: decisions, failsafes and the LLM input (decide/orchestrator.py).

    The ``rule_*`` keys and the input sizes are read by the rule policy and the
    structured input from the config dict; they are checked here all the same."""

    SECTION: ClassVar[str] = "orchestrator"

    policy: Policy
    decision_hz: float = above(0)
    llm_timeout_s: float = above(0)
    llm_wait_s: float = at_least(0)
    fallback: Fallback
    stale_sensors_s: float = above(0)
    no_decision_hover_s: float = above(0)
    reflex_send_hz: float = above(0)
    max_detections: int = at_least(0)
    context_max_chars: int = at_least(0)
    detections_max_age_s: float = at_least(0)
    scene_max_age_s: float = at_least(0)
    scene_refresh_s: float = at_least(0)
    depth_max_age_s: float = at_least(0)
    rule_stop_mm: int = at_least(0)
    rule_slow_mm: int = at_least(0)
    rule_turn_rad: float = at_least(0)
    rule_corridor_deg: float = within(0, 180)
    rule_fly_over_mm: int = at_least(0)
    rule_wall_mm: int = at_least(0)
    rule_block_mm: int = at_least(0)
    rule_door_speed: float = at_least(0)
    rule_pass_mm: int = at_least(0)
    rule_turn_in_steps: int = at_least(0)
    rule_enter_mm: int = at_least(0)
    rule_align_gain: float = at_least(0)
    rule_see_through_mm: int = at_least(0)
    frontier_clearance_mm: int = at_least(0)
    frontier_give_up_s: float = at_least(0)
    centre_deadband_mm: float = at_least(0)


@dataclass(frozen=True)
class ShieldSettings(Section):
    """``shield``: the protective shield (decide/shield.py, decide/orchestrator.py)."""

    SECTION: ClassVar[str] = "shield"

    offsets_mm: Mapping[str, int] = at_least(0)  # per side; read-only
    reflex_mm: float = at_least(0)
    reflex_speed: float = at_least(0)
    slow_mm: float = at_least(0)
    corridor_width_mm: float = at_least(0)
    corridor_height_mm: float = at_least(0)
    profile_step_deg: float = at_least(0)
    profile_width_mm: float = at_least(0)
    scan_step_deg: float = at_least(0)
    frame_mm: float = at_least(0)
    memory_s: float = at_least(0)
    memory_slow_mm: float = at_least(0)
    room_to_turn_mps: float = within(0, 0.5)
    memory_tof: bool = True


@dataclass(frozen=True)
class SupervisorSettings(Section):
    """``supervisor``: restarts and start-up (supervisor.py) and the CPUs the
    processes run on (runner.py)."""

    SECTION: ClassVar[str] = "supervisor"

    backoff_initial_s: float = above(0)
    backoff_max_s: float = above(0)
    stable_s: float = above(0)
    grace_s: float = above(0)
    startup_s: float = above(0)
    llm_cores: int = at_least(0)


@dataclass(frozen=True)
class LimitsSettings(Section):
    """``limits``: the bounds every command is clamped to (decide/output.py)."""

    SECTION: ClassVar[str] = "limits"

    vxy: float = at_least(0)
    vz: float = at_least(0)
    yaw: float = at_least(0)


SECTIONS: tuple[type[Section], ...] = (MavlinkSettings, MissionSettings, OrchestratorSettings,
                                       ShieldSettings, LimitsSettings, SupervisorSettings)


@dataclass(frozen=True)
class Settings:
    mavlink: MavlinkSettings
    mission: MissionSettings
    orchestrator: OrchestratorSettings
    shield: ShieldSettings
    limits: LimitsSettings
    supervisor: SupervisorSettings


def load(config: dict) -> Settings:
    """Every typed section of ``config``; the first wrong value raises ConfigError."""
    return Settings(**{cls.SECTION: cls.from_config(config) for cls in SECTIONS})
