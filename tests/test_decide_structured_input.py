"""J_k from messages as they come off the bus (encoded and decoded through the
topic table, as a recording holds them) has the paper's structure."""

import json
import math

import numpy as np

from dronesem import bus
from dronesem.decide import structured_input as si
from dronesem.messages import Depth, DetectedObject, Detections, Scene, Sensors, Tof
from dronesem.topics import topic

PAPER_TOF = dict(left=1243, right=1911, front=3592, back=1531, up=1833, down=1627)


def recorded(name, msg):
    """What a subscriber (or a replayed recording) decodes for this message."""
    return bus.decode(topic(name), bus.encode(topic(name), msg))


def paper_messages():
    sensors = recorded("sensors", Sensors(tof_mm=Tof(**PAPER_TOF), accel_mps2=[-0.11, 0.08, -0.04],
                                          gyro_rps=[-0.0213, -0.19, -0.0899], src_stamp=100.0))
    det = recorded("detections", Detections(frame_id=7, src_stamp=99.5, objects=[
        DetectedObject(bbox=[10, 10, 50, 60], score=0.9, class_id=3, class_name="sofa",
                       center_m=[-1.2, 0.0, 3.4], dims_m=[0.503, 0.462, 0.501],
                       yaw_rad=math.radians(104.85), distance_m=3.613),
        DetectedObject(bbox=[60, 20, 120, 90], score=0.8, class_id=4, class_name="table",
                       center_m=[0.1, 0.3, 1.98], dims_m=[1.343, 0.692, 1.761],
                       yaw_rad=math.radians(101.99), distance_m=1.98712345678),
    ]))
    scene = recorded("scene", Scene(description="In this room, there are two picture frames on the wall\n and a clock.",
                                    src_stamp=99.0))
    return sensors, det, scene


def test_paper_structure_and_field_names(bus_config):
    bus_config["llm"]["input"] = "paper"  # the paper's JSON form (llm.input)
    sensors, det, scene = paper_messages()
    j = si.build(sensors, det, scene, None, bus_config)
    d = json.loads(j.text)
    assert d == j.data
    assert set(d) == {"detections", "response"}
    first = d["detections"][0]
    assert set(first) >= {"Name of the detected object", "How much further is the object",
                          "dimensions", "orientation"}
    # nearest first, metres with 2 decimals, orientation in degrees
    assert first["Name of the detected object"] == "table"
    assert first["How much further is the object"] == 2.0
    assert first["dimensions"] == [1.3, 0.7, 1.8]
    assert first["orientation"] == 102
    assert first["direction"] == "ahead"
    assert d["detections"][1]["direction"] == "ahead left"
    r = d["response"]
    assert r["Context where the detected objects are"] == (
        "In this room, there are two picture frames on the wall and a clock.")
    # clearances in mm after the shield offsets
    assert r["sensor_data"] == {"Left Clearance": 993, "Right Clearance": 1661, "Front Clearance": 3342,
                                "Back Clearance": 1281, "Up Clearance": 1733, "Bottom Clearance": 1427}
    # steadiest first and the clearances last, so the model's prompt cache keeps the most
    assert list(r["sensor_data"]) == ["Up Clearance", "Bottom Clearance", "Left Clearance",
                                      "Right Clearance", "Front Clearance", "Back Clearance"]
    assert list(r) == ["Context where the detected objects are", "IMU", "sensor_data"]
    assert j.text.endswith('"Back Clearance":1281}}}')
    assert r["IMU"] == {"accel_mps2": [-0.1, 0.1, -0.0], "gyro_rps": [-0.02, -0.19, -0.09]}
    assert j.oldest_src_stamp == 99.0


def test_text_is_compact(bus_config):
    bus_config["llm"]["input"] = "paper"  # the paper's JSON form (llm.input)
    j = si.build(*paper_messages(), None, bus_config)
    assert "\n" not in j.text and ": " not in j.text and ", " not in j.text.replace("room, there", "")
    # no number with more than two decimals
    import re
    assert not re.search(r"\d\.\d{3,}", j.text)
    assert len(j.text) < 660


def test_missing_inputs_keep_the_structure(bus_config):
    bus_config["llm"]["input"] = "paper"  # the paper's JSON form (llm.input)
    j = si.build(None, None, None, None, bus_config)
    d = json.loads(j.text)
    assert d["detections"] == []
    assert d["response"]["Context where the detected objects are"] == ""
    assert set(d["response"]["sensor_data"].values()) == {None}
    assert j.src_stamps == []


def test_invalid_tof_reading_is_null(bus_config):
    s = Sensors(tof_mm=Tof(**{**PAPER_TOF, "back": None}), accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0])
    d = si.build(s, None, None, None, bus_config).data
    assert d["response"]["sensor_data"]["Back Clearance"] is None


def test_detections_are_capped_and_context_cut(bus_config):
    objs = [DetectedObject(bbox=[0, 0, 1, 1], score=0.5, class_id=1, class_name=f"box{i}",
                           center_m=[0, 0, 1.0 + i]) for i in range(10)]
    sc = Scene(description="x" * 1000)
    d = si.build(None, Detections(frame_id=1, objects=objs), sc, None, bus_config).data
    assert len(d["detections"]) == bus_config["orchestrator"]["max_detections"]
    assert [o["Name of the detected object"] for o in d["detections"]][:2] == ["box0", "box1"]
    assert len(d["response"]["Context where the detected objects are"]) == bus_config["orchestrator"]["context_max_chars"]


def test_metric_depth_summary(bus_config):
    a = np.full((30, 60), 3.0, np.float32)
    a[:, :20] = 0.8  # a wall close on the left
    dep = recorded("depth", Depth(frame_id=1, width=60, height=30, dtype="float32", scale=1.0,
                                  kind="metric", data=a.tobytes(), src_stamp=98.0))
    j = si.build(None, None, None, dep, bus_config)
    assert j.data["response"]["depth_ahead_m"] == [0.8, 3.0, 3.0]
    assert j.oldest_src_stamp == 98.0
    rel = Depth(frame_id=1, width=60, height=30, dtype="float32", scale=1.0, kind="relative", data=a.tobytes())
    assert "depth_ahead_m" not in si.build(None, None, None, rel, bus_config).data["response"]


def test_compact_form_is_the_same_scene_in_few_tokens(bus_config):
    """llm.input: compact, the default: the scene first, the clearances last, in
    decimetres after the shield offsets, the IMU left out."""
    bus_config["llm"]["input"] = "compact"
    j = si.build(*paper_messages(), None, bus_config)
    assert j.text.splitlines() == [
        "scene: In this room, there are two picture frames on the wall and a clock.",
        "seen: table 20 ahead, sofa 36 ahead left",  # nearest first, metres -> decimetres
        "clear: 17 14 10 17 33 13",  # up, down, left, right, front, back: 1733 mm -> 17 dm ...
        "mid: 2",  # (1733 - 1427) / 2 = 153 mm: the middle of the free height is 2 dm above
    ]
    paper = si.dumps(j.data)
    assert si.render_text(paper, "compact") == j.text  # the scene files' JSON renders the same
    assert si.render_text(paper, "paper") == paper
    assert len(j.text) < len(paper) / 3


def test_the_frontier_way_goes_in_after_depth_and_reads_back(bus_config):
    """llm.memory: frontier: the way the frontier map leads is J_k's ``way`` key,
    added once the frontier policy has read J_k's clearances; the compact form
    shows it just before the clearances, and the scene files' JSON renders the same."""
    bus_config["llm"]["input"] = "compact"
    j = si.with_way(si.build(*paper_messages(), None, bus_config), "turn right 40 12", bus_config)
    assert j.data["way"] == "turn right 40 12"
    assert j.text.splitlines()[-3:] == ["way: turn right 40 12", "clear: 17 14 10 17 33 13", "mid: 2"]
    assert si.render_text(si.dumps(j.data), "compact") == j.text
    bus_config["llm"]["input"] = "paper"
    assert '"way":"turn right 40 12"' in si.with_way(si.build(None, None, None, None, bus_config), "turn right 40 12",
                                                 bus_config).text


def test_compact_form_of_missing_inputs(bus_config):
    bus_config["llm"]["input"] = "compact"
    j = si.build(None, None, None, None, bus_config)
    assert j.text.splitlines() == ["scene: none", "seen: none", "clear: - - - - - -", "mid: -"]


def test_compact_mid_is_half_the_room_above_minus_below():
    """The one number the height rule needs: positive when there is more room
    above (climb), negative below, 0 when centred, '-' without both readings."""
    def mid(up, down):
        paper = {"response": {"sensor_data": {"Up Clearance": up, "Bottom Clearance": down}}}
        return si.compact(paper).splitlines()[-1]

    assert mid(1500, 500) == "mid: 5" and mid(400, 1200) == "mid: -4" and mid(900, 880) == "mid: 0"
    assert mid(None, 800) == "mid: -"


def test_unknown_input_form_is_refused(bus_config):
    import pytest

    bus_config["llm"]["input"] = "yaml"
    with pytest.raises(ValueError, match="llm.input must be one of compact, paper"):
        si.build(None, None, None, None, bus_config)


def test_every_held_out_scene_renders_in_the_compact_form():
    """The scene files keep the paper's JSON; the compact form is rendered from
    it for the model (dronesem eval llm, fine-tuning), for every scene."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / "eval" / "llm_heldout.jsonl"
    n = 0
    for line in path.read_text().splitlines():
        paper = json.loads(line)["input"]
        lines = si.render_text(paper, "compact").splitlines()
        assert [ln.split(":", 1)[0] for ln in lines] in (["scene", "seen", "clear", "mid"],
                                                          ["scene", "seen", "depth", "clear", "mid"]), lines
        clear = lines[-2].split(": ", 1)[1].split()
        assert len(clear) == 6 and all(v == "-" or v.isdigit() for v in clear), lines[-2]
        n += 1
    assert n == 301


def test_memory_is_the_mode_line_after_the_scene(bus_config):
    """llm.memory: rule: the rule policy's exploration state rides in J_k, in the
    compact form as the line after the scene (it changes less often than the
    readings after it), and in the paper's JSON as its ``memory`` key."""
    bus_config["llm"]["input"] = "compact"
    j = si.build(*paper_messages(), None, bus_config, memory="follow right")
    assert j.text.splitlines()[:3] == [
        "scene: In this room, there are two picture frames on the wall and a clock.",
        "mode: follow right",
        "seen: table 20 ahead, sofa 36 ahead left",
    ]
    assert j.data["memory"] == "follow right"
    assert si.render_text(si.dumps(j.data), "compact") == j.text  # the scene files keep it
    plain = si.build(*paper_messages(), None, bus_config)
    assert "memory" not in plain.data and not any(line.startswith("mode:") for line in plain.text.splitlines())
