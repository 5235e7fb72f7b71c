"""One name per concept: one class called Vehicle, one wrap_pi, one ArduCopter
mode table, one decoder per message blob, and validated command sources and
control actions."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from dronesem import blobs, bus, conventions, messages
from dronesem.topics import TOPICS

SRC = Path(__file__).resolve().parents[1] / "src" / "dronesem"


def definitions(kind: type, name: str) -> list[str]:
    out = []
    for p in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, kind) and node.name == name:
                out.append(str(p.relative_to(SRC)))
    return out


def mode_tables() -> list[str]:
    """Modules that spell out ArduCopter's mode numbers in a dict literal."""
    out = []
    for p in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Dict) and any(
                    isinstance(k, ast.Constant) and k.value == "GUIDED_NOGPS" for k in node.keys):
                out.append(str(p.relative_to(SRC)))
    return out


def test_one_class_named_vehicle():
    assert definitions(ast.ClassDef, "Vehicle") == ["vehicle/vehicle.py"]
    assert definitions(ast.ClassDef, "Airframe") == ["sim/vehicle.py"]


def test_simulation_flies_an_airframe(bus_config, tmp_path):
    pytest.importorskip("pybullet")
    from dronesem.sim.node import Simulation
    from dronesem.sim.vehicle import Airframe

    bus_config["sim"]["serial_link"] = str(tmp_path / "serial")
    s = Simulation(bus_config, camera=False, receiver=False, udp=False)
    try:
        assert type(s.vehicle) is Airframe
    finally:
        s.close()


def test_one_wrap_pi():
    assert definitions(ast.FunctionDef, "wrap_pi") == ["conventions.py"]
    assert definitions(ast.FunctionDef, "wrap_half_pi") == ["conventions.py"]
    from dronesem.perception import kalman
    from dronesem.sim import vehicle as sim_vehicle

    assert kalman.wrap_pi is conventions.wrap_pi is sim_vehicle.wrap_pi
    assert conventions.wrap_pi(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    np.testing.assert_allclose(conventions.wrap_pi(np.array([0.0, 3 * math.pi / 2])), [0.0, -math.pi / 2])
    assert conventions.wrap_half_pi(math.pi - 0.1) == pytest.approx(-0.1)


def test_mode_table_is_ardupilots():
    from pymavlink import mavutil

    for name, num in conventions.COPTER_MODES.items():
        assert mavutil.mode_mapping_acm[num] == name
    assert conventions.MODE_NAMES[4] == "GUIDED" and conventions.COPTER_MODES["GUIDED_NOGPS"] == 20


def test_the_other_mode_tables_agree():
    from dronesem.sim import flight_controller
    from dronesem.vehicle import vehicle

    assert vehicle.COPTER_MODES == conventions.COPTER_MODES
    assert flight_controller.MODES == conventions.COPTER_MODES


def test_one_mode_table():
    assert mode_tables() == ["conventions.py"]


def test_blob_decoders_live_beside_the_messages():
    for name in ("decode_jpeg", "depth_map"):
        assert definitions(ast.FunctionDef, name) == ["blobs.py"]


def test_depth_map_and_sim_blobs():
    d = messages.Depth(frame_id=1, width=3, height=2, dtype="uint16", scale=0.001, kind="metric",
                       data=np.arange(6, dtype=np.uint16).tobytes())
    np.testing.assert_allclose(blobs.depth_map(d), np.arange(6).reshape(2, 3) * 0.001, rtol=1e-6)
    assert blobs.depth_map(d).dtype == np.float32
    with pytest.raises(ValueError, match="5 values for 2x3"):
        blobs.depth_map(msgspec.structs.replace(d, data=d.data[:-2]))
    with pytest.raises(ValueError, match="dtype"):
        blobs.depth_map(msgspec.structs.replace(d, dtype="nonsense"))
    s = messages.SimFrame(frame_id=2, width=2, height=1, intrinsics=[1, 1, 1, 1],
                          rgb=bytes(range(6)), depth=np.array([1.5, 2.0], np.float32).tobytes(),
                          seg=np.array([-1, 7], np.int32).tobytes())
    assert blobs.sim_rgb(s).shape == (1, 2, 3)
    assert blobs.sim_depth(s).tolist() == [[1.5, 2.0]]
    assert blobs.sim_seg(s).tolist() == [[-1, 7]]


def test_decode_jpeg():
    import cv2

    img = np.zeros((4, 6, 3), np.uint8)
    img[:, :, 2] = 255  # red in BGR
    ok, jpg = cv2.imencode(".jpg", img)
    out = blobs.decode_jpeg(messages.Frame(frame_id=1, width=6, height=4, jpeg=jpg.tobytes()))
    assert out.shape == (4, 6, 3) and out[..., 2].mean() > 200
    for bad in (b"", b"not a jpeg"):
        with pytest.raises(ValueError, match="frame 9"):
            blobs.decode_jpeg(messages.Frame(frame_id=9, width=6, height=4, jpeg=bad))


def test_command_source_is_validated():
    assert set(messages.COMMAND_SOURCES) == {"llm", "reflex", "fallback", "hover", "land", "rule", "mission", "shield", "frontier"}
    for s in messages.COMMAND_SOURCES:
        messages.Command(vx=0, vy=0, vz=0, yaw=0, source=s)
    with pytest.raises(ValueError, match="Command.source 'autopilot'"):
        messages.Command(vx=0, vy=0, vz=0, yaw=0, source="autopilot")
    t = TOPICS["commands"]
    good = msgspec.msgpack.encode({"vx": 0, "vy": 0, "vz": 0, "yaw": 0, "source": "llm"})
    assert bus.decode(t, [good]).source == "llm"
    bad = msgspec.msgpack.encode({"vx": 0, "vy": 0, "vz": 0, "yaw": 0, "source": "autopilot"})
    with pytest.raises(bus.MalformedMessage):
        bus.decode(t, [bad])


def test_control_action_is_validated():
    assert set(messages.CONTROL_ACTIONS) == {"hover", "land", "resume", "restart"}
    with pytest.raises(ValueError, match="Control.action 'takeoff'"):
        messages.Control(action="takeoff")
    bad = msgspec.msgpack.encode({"action": "takeoff"})
    with pytest.raises(bus.MalformedMessage):
        bus.decode(TOPICS["control"], [bad])
    assert bus.decode(TOPICS["control"], [msgspec.msgpack.encode({"action": "land"})]).action == "land"
