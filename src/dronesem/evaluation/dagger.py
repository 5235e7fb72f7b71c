"""DAgger for the LLM: the student flies, the rule policy labels the states it
visits (docs/architecture.md §12).

The rule-led scenes (``make_llm_dataset.py --teacher rule``) hold the states
the rule policy visits. A student that answers differently soon flies where
the teacher never was (into a corner of the porch, circling), and plain
imitation has no labels there. So here the fine-tuned LLM flies whole
missions in the synchronous simulator (``sim.sync.SyncTrial``, the real
pipeline: renders, depth, detections, the shield, the pad approach) through
generated floor plans, and every decision of the orchestrator's rule policy
is recorded with the J_k it was made from:

- with ``llm.memory: rule`` the orchestrator runs the rule policy beside every
  LLM submission, so its exploration state follows the flight, the student's
  turns included (``Orchestrator._decide``); that decision, which does not fly,
  is the label of the student's state;
- a fallback (the LLM late or its answer invalid) is a rule decision too and
  is recorded the same way.

With ``llm.memory: frontier`` the frontier policy is the teacher instead: the
orchestrator runs it beside every LLM submission (its map follows the
flight) and puts the way it leads into J_k; its decision is the label. The
teacher's own flights (``policy="frontier"``) are recorded the same way: the
first round's data, before there is a student.

The lines have the format of :mod:`.scenes` (``input``, ``label``, ``why``,
``objects``, ``world``, ``pose``, ``room``), so ``finetune_llm.py`` trains on
them with the rule-led scenes (``scripts/dagger_llm.py`` writes both into one
data folder).
"""

from __future__ import annotations

import copy
import tempfile
import time
from pathlib import Path

from ..decide.structured_input import MEMORY, WAY
from .scenes import rule_label, scene_line
from .teacher import Label, decimals_of

MEMORIES = ("rule", "frontier")  # the llm.memory of a DAgger flight: its teacher labels


class DecisionTap:
    """Records the teacher's decisions of a running :class:`SyncTrial`'s
    orchestrator as scene lines (``records``): the rule policy's, or with
    ``llm.memory: frontier`` the frontier policy's."""

    def __init__(self, trial, world_name: str):
        self.trial = trial
        self.world_name = world_name
        self.decimals = decimals_of(trial.config)
        self.frontier = trial.config["llm"].get("memory") == "frontier"
        self.records: list[dict] = []
        self.attached_to = None

    def attach(self) -> None:
        """Hook the trial's current orchestrator (again after a restart)."""
        orch = self.trial.orch
        if orch is not None and orch is not self.attached_to:
            if self.frontier:
                orch.on_frontier_decision = self._record_frontier
            else:
                orch.on_rule_decision = self._record
            self.attached_to = orch

    def _record(self, j, objects, d) -> None:
        if not j.data.get(MEMORY):
            raise ValueError("J_k carries no rule state: DAgger data needs llm.memory: rule and policy llm")
        self._add(j, objects, rule_label(d, self.decimals, j.data[MEMORY]))

    def _record_frontier(self, j, objects, d) -> None:
        self._add(j, objects, rule_label(d, self.decimals, j.data[WAY], "frontier"))

    def _add(self, j, objects, label: Label) -> None:
        v = self.trial.sim.vehicle
        x, y = float(v.state.pos[0]), float(v.state.pos[1])
        self.records.append(scene_line(j, label, objects, self.world_name, self.trial.sim.plan, x, y, v.altitude,
                                       float(v.state.yaw)))


def student_config(base: dict, world_path: str, seed: int, memory: str = "rule", policy: str = "llm") -> dict:
    """The trial config of one DAgger flight: the LLM flies with the teacher's
    state in J_k (``memory``: ``rule`` or ``frontier``), from the world's start
    (jittered by the seed); ``policy="frontier"``: the frontier policy itself
    flies (the teacher's flights, ``memory`` frontier)."""
    if memory not in MEMORIES:
        raise ValueError(f"memory must be one of {', '.join(MEMORIES)}, got {memory!r}")
    if policy not in ("llm", "frontier") or (policy == "frontier" and memory != "frontier"):
        raise ValueError(f"policy {policy!r} with memory {memory!r}: the LLM flies with either memory, "
                         "the frontier policy only with memory frontier")
    c = copy.deepcopy(base)
    c["sim"]["world"] = str(world_path)
    c["sim"]["seed"] = int(seed)
    c["orchestrator"]["policy"] = policy
    c["llm"]["memory"] = memory
    return c


def fly(config: dict, max_s: float, world_name: str, backend=None) -> tuple[list[dict], dict]:
    """One student flight; returns its scene lines and a short summary."""
    from ..sim.sync import SyncTrial

    t0 = time.monotonic()
    trial = SyncTrial(config, backend=backend)
    try:
        tap = DecisionTap(trial, world_name)
        tap.attach()
        s = trial.sim
        while s.t + 1e-9 < max_s and not trial.finished():
            trial.step()
            tap.attach()
        rep = trial.report()
    finally:
        trial.close()
    counts = rep.get("commands_by_source", {})
    rooms: list = []
    for r in tap.records:  # the rooms in the order flown through
        if r["room"] is not None and (not rooms or rooms[-1] != r["room"]):
            rooms.append(r["room"])
    return tap.records, {"world": world_name, "scenes": len(tap.records), "landed": bool(rep.get("landed_on_pad")),
                         "rooms": rooms, "collisions": rep.get("collisions"),
                         "llm_commands": int(counts.get("llm", 0)),
                         "frontier_commands": int(counts.get("frontier", 0)), "simulated_s": round(s.t, 1),
                         "wall_s": round(time.monotonic() - t0, 1)}


def fly_world(base: dict, world_path: str, seed: int, max_s: float, backend=None, memory: str = "rule",
              policy: str = "llm") -> tuple[list[dict], dict]:
    """A flight through a floor plan file (the paper's house for a held-out set),
    from its start jittered by ``seed``."""
    return fly(student_config(base, world_path, seed, memory, policy), max_s, world_path, backend)


def fly_generated(base: dict, world_seed: int, max_s: float, backend=None, memory: str = "rule",
                  policy: str = "llm") -> tuple[list[dict], dict]:
    """A flight through the generated floor plan ``world_seed``, the student's or
    (``policy="frontier"``) the teacher's (``backend``: the LLM backend; default
    the config's, loaded by the trial)."""
    from ..sim import worldgen

    with tempfile.TemporaryDirectory(prefix="dronesem-dagger-") as tmp:
        path = worldgen.write(world_seed, Path(tmp) / f"world-{world_seed}.yaml")
        return fly(student_config(base, str(path), world_seed, memory, policy), max_s, f"worldgen:{world_seed}",
                   backend)
