#!/usr/bin/env python3
"""Scenes for the LLM: (J_k, teacher label) pairs, one JSON line each
(docs/architecture.md §12; the teacher's rule: dronesem/evaluation/teacher.py).

Training data comes from generated floor plans (``dronesem.sim.worldgen``),
never from the paper's house; the validation file from other generated plans
than the training file, so its loss measures houses the model has not seen::

    python scripts/make_llm_dataset.py train --out runs/llm_data --worlds 64 --scenes 60 --seed 1

The held-out evaluation set is the paper's house (``configs/world.yaml``), its
worked example first with the paper's own label::

    python scripts/make_llm_dataset.py heldout --out configs/eval/llm_heldout.jsonl --scenes 300 --seed 7

With ``--teacher rule`` the rule policy flies and labels the scenes, and J_k
carries its exploration state as ``llm.memory: rule`` builds it (the data for
an adapter used with that setting)::

    python scripts/make_llm_dataset.py train --teacher rule --steps 60 --out runs/llm_rule --worlds 70 --scenes 60
    python scripts/make_llm_dataset.py heldout --teacher rule --steps 60 --out configs/eval/llm_heldout_rule.jsonl

The same arguments give the same files.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from dronesem.config import load_config, resolve_path  # noqa: E402
from dronesem.evaluation.scenes import TEACHERS, SceneMaker, paper_example, write_jsonl  # noqa: E402
from dronesem.sim.world import load_floor_plan, parse_floor_plan  # noqa: E402

PAPER_HOUSE = "configs/world.yaml"


def generated(config: dict, seeds: list[int], per_world: int, log, **rollout) -> list[dict]:
    from dronesem.sim import worldgen

    out = []
    for seed in seeds:
        plan = parse_floor_plan(worldgen.generate(seed), f"worldgen:{seed}")
        maker = SceneMaker(config, plan, seed=seed, world_name=f"worldgen:{seed}")
        try:
            out += list(maker.rollouts(per_world, **rollout))
        finally:
            maker.close()
        log(f"world {seed}: {len(out)} scenes so far")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("split", choices=("train", "heldout"))
    ap.add_argument("--out", required=True, help="train: a folder (train.jsonl, val.jsonl); heldout: a .jsonl file")
    ap.add_argument("--worlds", type=int, default=64, help="train: generated floor plans (a tenth, at least 1, "
                                                          "for validation)")
    ap.add_argument("--scenes", type=int, default=60, help="scenes per generated plan (train) or in all (heldout)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--teacher", choices=TEACHERS, default="planner",
                    help="planner (the floor plan's route) or rule (the rule policy, J_k with its mode line)")
    ap.add_argument("--steps", type=int, default=20, help="decisions per flight at most")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.worlds < 2 or args.scenes < 1 or args.steps < 1:
        ap.error("--worlds must be at least 2, --scenes and --steps at least 1")
    rollout = {"teacher": args.teacher, "steps": args.steps}
    config = load_config(overrides=args.set)
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    if args.split == "heldout":
        plan = load_floor_plan(PAPER_HOUSE)
        maker = SceneMaker(config, plan, seed=args.seed, world_name=PAPER_HOUSE)
        try:
            first = [paper_example(config)] if args.teacher == "planner" else []
            records = first + list(maker.rollouts(args.scenes, **rollout))
        finally:
            maker.close()
        n = write_jsonl(records, args.out)
        print(f"{n} held-out scenes ({'the paper example and ' if first else ''}{n - len(first)} from "
              f"{PAPER_HOUSE}, {args.teacher} teacher) -> {args.out} "
              f"in {time.monotonic() - t0:.0f} s")
        return 0
    # Seeds of generated plans: far from 0 so that none is a plan someone draws by hand.
    seeds = [1000 * args.seed + i for i in range(args.worlds)]
    n_val = max(1, args.worlds // 10)
    out = resolve_path(args.out)
    train = generated(config, seeds[:-n_val], args.scenes, log, **rollout)
    val = generated(config, seeds[-n_val:], args.scenes, log, **rollout)
    nt = write_jsonl(train, out / "train.jsonl")
    nv = write_jsonl(val, out / "val.jsonl")
    print(f"{nt} training scenes from {len(seeds) - n_val} generated plans, {nv} validation scenes from "
          f"{n_val} others -> {out} in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
