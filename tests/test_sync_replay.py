"""Process replay: the orchestrator's commands in a synchronous trial, diffed
against the reference log (openpilot's process_replay / compare_logs). The
trial is deterministic, so any difference is a change of behaviour: when it is
intended, regenerate the log with tests/data/make_sync_reference.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))

import make_sync_reference  # noqa: E402


def compare_logs(ref: list[dict], new: list[dict], tol: float = 1e-3) -> list[str]:
    diffs = []
    for i, (a, b) in enumerate(zip(ref, new)):
        if a["t"] != b["t"] or a["source"] != b["source"] or any(
                abs(x - y) > tol for x, y in zip(a["v"], b["v"])):
            diffs.append(f"command {i}: reference {a} != now {b}")
        if len(diffs) >= 5:
            break
    if len(ref) != len(new):
        diffs.append(f"{len(ref)} commands in the reference, {len(new)} now")
    return diffs


def test_commands_match_the_reference_log():
    ref = json.loads((DATA / "sync_reference_commands.json").read_text())
    assert ref["overrides"] == make_sync_reference.OVERRIDES
    new = make_sync_reference.fly()
    diffs = compare_logs(ref["commands"], new)
    assert not diffs, "behaviour changed (regenerate with tests/data/make_sync_reference.py if intended):\n" + \
        "\n".join(diffs)
    sources = {c["source"] for c in new}
    assert {"rule", "hover"} <= sources  # the log covers decisions and holds


def test_compare_logs_finds_a_changed_command():
    ref = [{"t": 1.0, "source": "rule", "v": [0.3, 0.0, 0.0, 0.1]}]
    assert compare_logs(ref, [{"t": 1.0, "source": "rule", "v": [0.3, 0.0, 0.0, 0.1]}]) == []
    assert compare_logs(ref, [{"t": 1.0, "source": "rule", "v": [0.2, 0.0, 0.0, 0.1]}])
    assert compare_logs(ref, [{"t": 1.0, "source": "fallback", "v": [0.3, 0.0, 0.0, 0.1]}])
    assert compare_logs(ref, [])
