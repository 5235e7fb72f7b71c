import pytest

from dronesem.config import ConfigError, defaults, load_config


def test_defaults_load_and_hold_the_paper_values():
    c = load_config()
    assert c["shield"]["offsets_mm"] == {"front": 250, "back": 250, "right": 250, "left": 250,
                                         "up": 100, "down": 200}
    assert c["camera"]["jpeg_quality"] == 80
    assert c["detector"]["conf"] == 0.25 and c["detector"]["iou"] == 0.45
    assert c["api"]["host"] == "127.0.0.1"


def test_set_overrides_with_types():
    c = load_config(overrides=["camera.fps=15", "api.port=5050", "bus.hosts={detections: 10.0.0.5}",
                               "vlm.enabled=false"])
    assert c["camera"]["fps"] == 15.0 and isinstance(c["camera"]["fps"], float)
    assert c["api"]["port"] == 5050
    assert c["bus"]["hosts"] == {"detections": "10.0.0.5"}
    assert c["vlm"]["enabled"] is False


def test_config_file_overrides_only_what_it_names(tmp_path):
    f = tmp_path / "my.yaml"
    f.write_text("camera:\n  fps: 10\nshield:\n  offsets_mm: {front: 300}\n")
    c = load_config(f)
    assert c["camera"]["fps"] == 10.0
    assert c["camera"]["width"] == defaults()["camera"]["width"]
    assert c["shield"]["offsets_mm"]["front"] == 300 and c["shield"]["offsets_mm"]["up"] == 100


@pytest.mark.parametrize("override, key", [
    ("camera.fsp=10", "camera.fsp"),
    ("cmaera.fps=10", "cmaera"),
    ("shield.offsets_mm.sideways=3", "shield.offsets_mm.sideways"),
])
def test_unknown_key_names_the_key(override, key):
    with pytest.raises(ConfigError, match=f"unknown config key '{key}'"):
        load_config(overrides=[override])


@pytest.mark.parametrize("key", ["depth.camera_pitch_deg", "mission.camera_pitch_deg"])
def test_a_moved_key_says_where_it_went(key, tmp_path):
    f = tmp_path / "old.yaml"
    section, name = key.split(".")
    f.write_text(f"{section}:\n  {name}: 12.0\n")
    with pytest.raises(ConfigError, match=f"config key '{key}' is now 'camera.pitch_deg'"):
        load_config(f)


def test_one_camera_tilt_for_depth_the_pad_check_and_the_approach():
    from dronesem.perception.calibration import camera_pitch_deg

    assert camera_pitch_deg(load_config(overrides=["mode=hardware", "camera.pitch_deg=12.5"])) == 12.5
    assert camera_pitch_deg(load_config(overrides=["mode=sim", "camera.pitch_deg=12.5",
                                                   "sim.camera_pitch_deg=7.0"])) == 7.0


@pytest.mark.parametrize("override, key, what", [
    ("camera.fps=fast", "camera.fps", "a number"),
    ("api.port=5000.5", "api.port", "an integer"),
    ("vlm.enabled=3", "vlm.enabled", "true or false"),
    ("camera=3", "camera", "a mapping"),
    ("sensors.port=3", "sensors.port", "a string"),
])
def test_wrong_type_names_the_key_and_what_was_expected(override, key, what):
    with pytest.raises(ConfigError, match=f"'{key}' must be {what}"):
        load_config(overrides=[override])


def test_bad_set_syntax_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="dotted.key=value"):
        load_config(overrides=["camera.fps"])
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
