"""The flight report, from logs with known content, and the sim process writing it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dronesem.sim import report as rep
from dronesem.sim.world import Pad

OFFSETS = {"front": 250, "back": 250, "right": 250, "left": 250, "up": 100, "down": 200}


def synthetic_log() -> rep.FlightLog:
    log = rep.FlightLog()
    for i in range(1000):  # 10 s at 100 Hz
        t = i * 0.01
        phase = "takeoff" if t < 1 else ("flying" if t < 9 else "landing")
        front = 1000
        if 2.0 <= t < 2.5 or 4.0 <= t < 4.2:  # two entries into the front shield, 70 samples inside
            front = 200
        right = 8190 if t > 5 else 3000  # out of range counts as 4000
        down = 150 if phase != "flying" else 1000  # the floor during take-off/landing: no breach
        x = 1.0 + 0.1 * t
        room = 1 if x < 1.5 else 2
        log.add(t, i + 1, x, 2.0, 1.0, 0.0, room, phase, 4, True, True, [front, 2000, right, 1500, 1500, down])
    return log


def test_breaches_count_entries_not_samples():
    log = synthetic_log()
    r = rep.build_report(log, offsets_mm=OFFSETS, collisions=[], pad=None, final_phase="landing")
    assert r["shield_breaches_by_side"] == {"front": 2, "back": 0, "right": 0, "left": 0, "up": 0, "down": 0}
    assert r["shield_breaches"] == 2
    assert r["rooms_visited"] == [1, 2]
    assert r["duration_s"] == pytest.approx(9.99)
    assert r["path_length_m"] == pytest.approx(0.999, abs=0.01)
    # mean over flying samples (1 s <= t < 9 s), out of range as 4000
    a = log.arrays()
    fly = a["phase"] == "flying"
    tof = np.where(a["tof"] > 4000, 4000, a["tof"])[fly]
    assert r["mean_clearance_mm"] == pytest.approx(tof.mean(), abs=0.1)
    assert not r["landed"] and not r["landed_on_pad"]


def test_contact_counts_as_a_breach():
    """A reading below the ToF's 30 mm minimum range is contact: a breach (even on a
    side with no offset), and 0 mm in the mean clearance, never a missing value."""
    log = rep.FlightLog()
    for i in range(300):
        t = i * 0.01
        left = 12 if 1.0 <= t < 1.5 else (0 if 2.0 <= t < 2.2 else 1500)
        up = 5 if 2.5 <= t < 2.6 else 1500
        log.add(t, i + 1, 1.0, 2.0, 1.0, 0.0, 1, "flying", 4, True, True, [1000, 2000, 3000, left, up, 1000])
    offsets = {**OFFSETS, "up": 0}
    r = rep.build_report(log, offsets_mm=offsets, collisions=[], final_phase="flying")
    assert r["shield_breaches_by_side"] == {"front": 0, "back": 0, "right": 0, "left": 2, "up": 1, "down": 0}
    left = [12 if 1.0 <= i * 0.01 < 1.5 else (0 if 2.0 <= i * 0.01 < 2.2 else 1500) for i in range(300)]
    expected_left = sum(0 if v < 30 else v for v in left) / 300
    assert r["mean_clearance_by_side_mm"]["left"] == pytest.approx(expected_left, abs=0.1)


def test_landed_on_pad():
    pad = Pad(6, 10.0, 5.6, 1.0, 0.0)
    log = synthetic_log()
    r = rep.build_report(log, offsets_mm=OFFSETS, collisions=[], pad=pad, final_phase="ground", final_xy=(10.2, 5.4))
    assert r["landed"] and r["landed_on_pad"]
    r = rep.build_report(log, offsets_mm=OFFSETS, collisions=[], pad=pad, final_phase="ground", final_xy=(11.0, 5.6))
    assert r["landed"] and not r["landed_on_pad"]


def test_log_round_trip_and_plots(tmp_path):
    from dronesem.config import load_config
    from dronesem.sim.world import load_floor_plan

    log = synthetic_log()
    plan = load_floor_plan(load_config()["sim"]["world"])
    r = rep.build_report(log, offsets_mm=OFFSETS, collisions=[{"t": 3.0, "name": "wall", "uid": 5,
                                                                "position": [1.3, 2.0, 1.0]}])
    files = rep.save(r, log, plan, OFFSETS, tmp_path)
    again = rep.build_report(rep.FlightLog.load(tmp_path / rep.LOG_NAME), offsets_mm=OFFSETS,
                             collisions=r["collision_list"])
    assert again["shield_breaches_by_side"] == r["shield_breaches_by_side"]
    assert again["mean_clearance_mm"] == r["mean_clearance_mm"]
    for k in ("tof_plot", "path_plot"):
        assert open(files[k], "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / rep.REPORT_NAME).read_text())
    assert saved["collisions"] == 1 and saved["files"]["log"] == rep.LOG_NAME
    out = subprocess.run([sys.executable, "-m", "dronesem.cli", "eval", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 0 and "shield breaches 2" in out.stdout
    out = subprocess.run([sys.executable, "-m", "dronesem.cli", "eval", str(tmp_path / "nothing")],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "no flight report" in out.stderr
