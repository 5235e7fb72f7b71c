"""DAgger data: the student flies a generated house in the synchronous
simulator and the rule policy labels the states it visits."""

from __future__ import annotations

import json
import math

import pytest

from dronesem.config import load_config
from dronesem.decide.llm.base import LlmBackend, LlmReply
from dronesem.evaluation import dagger
from dronesem.evaluation.scenes import check_record, read_jsonl, write_jsonl

pytestmark = pytest.mark.timeout(900)

SPIN = '{"output":{"vx":0.0,"vy":0.0,"vz":0.0,"yaw":0.4}}'  # the student only turns right


class SpinningStudent(LlmBackend):
    name = "spinning"

    def __init__(self):
        self.inputs = []

    def load(self):
        pass

    def decide(self, dynamic):
        self.inputs.append(dynamic)
        return LlmReply(text=SPIN, ms=1.0, prompt_tokens=10, evaluated_tokens=5, output_tokens=3)

    def describe(self):
        return {"backend": self.name, "standin": False}


@pytest.fixture(scope="module")
def flight():
    base = load_config(None, ["mission.sync_s=5", "detector.ground_truth=true", "depth.ground_truth=true",
                              "llm.memory=none"])  # the student's config is made to carry the state
    student = SpinningStudent()
    records, summary = dagger.fly_generated(base, 40000, 35.0, backend=student)
    return records, summary, student


def test_the_student_flies_and_the_rule_policy_labels_its_states(flight):
    records, summary, student = flight
    assert summary["world"] == "worldgen:40000" and summary["scenes"] == len(records) and summary["rooms"]
    assert summary["llm_commands"] >= 10  # the student was in charge
    assert len(records) >= summary["llm_commands"]  # a label beside every submission
    for r in records:
        check_record(r)
        j = json.loads(r["input"])
        assert r["why"] == f"rule {j['memory']}" and r["world"] == "worldgen:40000"
    # The student only turned: the drone stayed near its start while its heading
    # went round; the labels are the teacher's, which fly forward somewhere.
    xs = [r["pose"][:2] for r in records]
    assert max(math.dist(xs[0], p) for p in xs) < 1.0
    yaws = {round(r["pose"][3] / 30) for r in records}
    assert len(yaws) >= 4
    assert any(r["label"]["vx"] > 0 for r in records)
    assert all(r["label"] != {"vx": 0.0, "vy": 0.0, "vz": 0.0, "yaw": 0.4} for r in records)
    # The J_k the student read carried the rule policy's state.
    assert any("mode: " in t for t in student.inputs)


@pytest.fixture(scope="module")
def teacher_flight():
    base = load_config(None, ["mission.sync_s=5", "detector.ground_truth=true", "depth.ground_truth=true"])
    return dagger.fly_world(base, "configs/world.yaml", 0, 30.0, memory="frontier", policy="frontier")


def test_the_frontier_policy_flies_and_labels_its_states_with_the_way(teacher_flight):
    """The first round with the frontier teacher: it flies itself (here the paper's
    house, as for a held-out set), and each of its decisions is a scene whose J_k
    carries the way its map leads (no rule state)."""
    records, summary = teacher_flight
    assert summary["world"] == "configs/world.yaml" and {r["world"] for r in records} == {"configs/world.yaml"}
    assert summary["frontier_commands"] >= 10 and summary["llm_commands"] == 0
    assert len(records) >= summary["frontier_commands"] - 1  # every decision that flew, tapped
    for r in records:
        check_record(r)
        j = json.loads(r["input"])
        assert r["why"] == f"frontier {j['way']}" and "memory" not in j
    assert any(r["label"]["vx"] > 0 for r in records) and any(r["label"]["yaw"] != 0 for r in records)
    xs = [r["pose"][:2] for r in records]
    assert max(math.dist(xs[0], p) for p in xs) > 0.5  # it explored
    assert sum(json.loads(r["input"])["way"] == "none" for r in records) == 0  # a way behind each label


def test_only_the_frontier_policy_flies_as_its_own_teacher():
    with pytest.raises(ValueError, match="the frontier policy only with memory frontier"):
        dagger.student_config(load_config(None), "w.yaml", 1, memory="rule", policy="frontier")
    with pytest.raises(ValueError, match="memory must be one of rule, frontier"):
        dagger.student_config(load_config(None), "w.yaml", 1, memory="none")


def test_dagger_script_adds_the_flights_to_a_base_data_folder(tmp_path, monkeypatch, capsys, flight):
    import importlib.util

    records = flight[0][:5]
    spec = importlib.util.spec_from_file_location("dagger_llm", "scripts/dagger_llm.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    base = tmp_path / "base"
    write_jsonl(records[:3], base / "train.jsonl")
    (base / "train.jsonl").write_text((base / "train.jsonl").read_text() + "{not json\n")
    write_jsonl(records[3:], base / "val.jsonl")

    def one(config, seed, max_s, memory="rule", policy="llm", world=""):  # a flight of five scenes per world
        return [dict(r, world=f"worldgen:{seed}") for r in records], {"world": f"worldgen:{seed}"}

    monkeypatch.setattr(mod, "_one", one)
    monkeypatch.setattr(mod, "ProcessPoolExecutor", _InlinePool)
    out = tmp_path / "out"
    assert mod.main(["--out", str(out), "--base", str(base), "--worlds", "3", "--repeat", "2",
                     "--val-worlds", "1"]) == 0
    err = capsys.readouterr().err
    assert "train.jsonl:4:" in err and "skipped" in err
    assert [r["world"] for r in read_jsonl(out / "dagger.jsonl")] == ["worldgen:40000"] * 5 + \
        ["worldgen:40001"] * 5 + ["worldgen:40002"] * 5
    train, val = read_jsonl(out / "train.jsonl"), read_jsonl(out / "val.jsonl")
    assert len(train) == 3 + 2 * 10 and not any(r["world"] == "worldgen:40002" for r in train)
    assert len(val) == 2 + 5 and [r["world"] for r in val[2:]] == ["worldgen:40002"] * 5
    assert [f["world"] for f in json.loads((out / "flights.json").read_text())] == [
        "worldgen:40000", "worldgen:40001", "worldgen:40002"]
    # Merged again without flying, all worlds into training once.
    monkeypatch.setattr(mod, "_one", None)
    assert mod.main(["--out", str(out), "--base", str(base), "--merge-only"]) == 0
    assert len(read_jsonl(out / "train.jsonl")) == 3 + 15 and len(read_jsonl(out / "val.jsonl")) == 2
    with pytest.raises(SystemExit):  # a base folder without train.jsonl: refused before any flight
        mod.main(["--out", str(out), "--base", str(tmp_path / "none")])
    assert "no train.jsonl there" in capsys.readouterr().err
    # The teacher's own flights, no base: the last world is the validation set.
    flown = []
    monkeypatch.setattr(mod, "_one", lambda c, seed, m, memory, policy, world: flown.append(
        (memory, policy, world)) or one(c, seed, m))
    alone = tmp_path / "alone"
    assert mod.main(["--out", str(alone), "--worlds", "3", "--val-worlds", "1", "--memory", "frontier",
                     "--teacher-flies"]) == 0
    assert flown == [("frontier", "frontier", "")] * 3
    assert len(read_jsonl(alone / "train.jsonl")) == 10 and len(read_jsonl(alone / "val.jsonl")) == 5
    with pytest.raises(SystemExit):
        mod.main(["--out", str(alone), "--teacher-flies"])
    assert "--teacher-flies needs --memory frontier" in capsys.readouterr().err
    # A floor plan of one's own (the paper's house: a held-out set), flown as given.
    flown.clear()
    assert mod.main(["--out", str(tmp_path / "held"), "--worlds", "2", "--memory", "frontier", "--teacher-flies",
                     "--world", "configs/world.yaml"]) == 0
    assert flown == [("frontier", "frontier", "configs/world.yaml")] * 2
    with pytest.raises(SystemExit):
        mod.main(["--out", str(tmp_path / "held"), "--world", "configs/nowhere.yaml"])
    assert "no such floor plan file" in capsys.readouterr().err


class _InlinePool:
    """ProcessPoolExecutor's interface, run in this process."""

    def __init__(self, max_workers=None, mp_context=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args):
        from concurrent.futures import Future

        f = Future()
        f.set_result(fn(*args))
        return f
