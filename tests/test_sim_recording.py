"""The committed recording of a simulated flight (tests/data/sim_flight.dslog,
made by tests/data/make_sim_flight.py): what other processes' tests can replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dronesem.recording import messages

LOG = Path(__file__).parent / "data" / "sim_flight.dslog"


def by_topic():
    out: dict[str, list] = {}
    for t, topic, msg in messages(LOG):
        out.setdefault(topic, []).append((t, msg))
    return out


def test_recorded_flight_has_every_stream():
    m = by_topic()
    sensors = [x for _, x in m["sensors"]]
    seqs = np.array([s.sender_seq for s in sensors])
    assert len(sensors) > 1000 and (np.diff(seqs) == 1).mean() > 0.99  # 100 Hz, nothing lost
    assert all(s.tof_mm.up is not None for s in sensors)
    hb = [x.fields for _, x in m["telemetry"] if x.msg_type == "HEARTBEAT"]
    assert any(f["custom_mode"] == 4 and f["base_mode"] & 128 for f in hb)  # armed in GUIDED
    assert {x.msg_type for _, x in m["telemetry"]} >= {"ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD"}
    frames = [x for _, x in m["frames"]]
    assert frames and all(f.jpeg[:2] == b"\xff\xd8" and (f.width, f.height) == (160, 120) for f in frames)
    assert frames[0].intrinsics is not None
    names = {o.class_name for _, d in m["detections"] for o in d.objects}
    assert names and names <= {"sofa", "table", "chair", "potted plant", "bed", "person", "refrigerator",
                                "landing_pad"}
    assert {c.source for _, c in m["commands"]} & {"rule", "reflex", "hover"}
    assert m["mavlink_tx"]
