"""DAgger data for the LLM: the fine-tuned model flies generated houses in the
synchronous simulator and the rule policy labels every state it visits
(``dronesem.evaluation.dagger``; docs/architecture.md §12). The paper's house
is never flown here: it stays held out.

    python scripts/dagger_llm.py --out runs/llm_dagger --base runs/llm_rule --worlds 10 --world-seed 40000 \\
        --max-s 180 --jobs 2 --repeat 2 --val-worlds 1 --set detector.ground_truth=true --set depth.ground_truth=true

writes ``dagger.jsonl`` (the student's states, one scene line each),
``flights.json`` (one summary per flight) and, with ``--base``, a data folder
for ``finetune_llm.py``: ``train.jsonl`` (the base's training scenes, then the
DAgger scenes ``--repeat`` times) and ``val.jsonl`` (the base's, then the
scenes of the last ``--val-worlds`` flights). ``--merge-only`` merges an
earlier run's ``dagger.jsonl`` again (other ``--repeat``, ``--val-worlds``)
without flying. Then:

    python scripts/finetune_llm.py --data runs/llm_dagger --init runs/finetune-rule3/best ...

``--memory frontier``: the frontier policy labels instead, and J_k carries
the way it leads (``llm.memory: frontier``); ``--teacher-flies`` lets the
frontier policy fly itself (the first round's data, with no student yet).
Without ``--base``, ``--val-worlds`` still puts the last flights into
``val.jsonl`` and the rest into ``train.jsonl``:

    python scripts/dagger_llm.py --out runs/llm_frontier --memory frontier --teacher-flies --worlds 16 \
        --world-seed 50000 --max-s 200 --jobs 2 --val-worlds 2 --set detector.ground_truth=true \
        --set depth.ground_truth=true
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from dronesem.config import load_config, resolve_path  # noqa: E402
from dronesem.evaluation.dagger import fly_generated, fly_world  # noqa: E402
from dronesem.evaluation.scenes import read_jsonl, write_jsonl  # noqa: E402


def _one(config: dict, seed: int, max_s: float, memory: str = "rule", policy: str = "llm", world: str = ""):
    if world:
        return fly_world(config, world, seed, max_s, memory=memory, policy=policy)
    return fly_generated(config, seed, max_s, memory=memory, policy=policy)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="a folder: dagger.jsonl, flights.json (and train/val with --base)")
    ap.add_argument("--base", help="a data folder (train.jsonl, val.jsonl) the DAgger scenes are added to")
    ap.add_argument("--worlds", type=int, default=12, help="generated floor plans, one flight each")
    ap.add_argument("--world-seed", type=int, default=40000, help="the first plan's seed (then +1 each)")
    ap.add_argument("--max-s", type=float, default=120.0, help="simulated seconds per flight at most")
    ap.add_argument("--jobs", type=int, default=1, help="flights run in parallel")
    ap.add_argument("--repeat", type=int, default=1,
                    help="with --base: the DAgger scenes this many times in train.jsonl (their weight against "
                         "the base's many)")
    ap.add_argument("--val-worlds", type=int, default=0,
                    help="with --base: the last N worlds' scenes go to val.jsonl (after the base's), not train")
    ap.add_argument("--memory", choices=("rule", "frontier"), default="rule",
                    help="the teacher and J_k's state: the rule policy's mode, or the frontier map's way")
    ap.add_argument("--teacher-flies", action="store_true",
                    help="with --memory frontier: the frontier policy flies, not the LLM")
    ap.add_argument("--world", default="", metavar="FILE",
                    help="fly this floor plan --worlds times (the seeds jitter its start), not generated ones")
    ap.add_argument("--merge-only", action="store_true",
                    help="fly nothing: merge OUT/dagger.jsonl of an earlier run with --base")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = ap.parse_args(argv)
    if args.worlds < 1 or args.jobs < 1 or args.repeat < 1 or args.max_s <= 0 or args.val_worlds < 0:
        ap.error("--worlds, --jobs and --repeat must be at least 1, --val-worlds 0 or more, --max-s above 0")
    if args.teacher_flies and args.memory != "frontier":
        ap.error("--teacher-flies needs --memory frontier (the rule policy's own flights: make_llm_dataset.py "
                 "--teacher rule)")
    config = load_config(overrides=args.set)
    out = resolve_path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = resolve_path(args.base) if args.base else None
    if base is not None and not (base / "train.jsonl").is_file():
        ap.error(f"--base {args.base}: no train.jsonl there (make_llm_dataset.py train --teacher rule --out ...)")
    seeds = [args.world_seed + i for i in range(args.worlds)]
    t0 = time.monotonic()
    if args.merge_only:
        if not (out / "dagger.jsonl").is_file():
            ap.error(f"--merge-only: no {out / 'dagger.jsonl'} (run without --merge-only first)")
        scenes = read_jsonl(out / "dagger.jsonl", _bad(out / "dagger.jsonl"))
        msg = f"{len(scenes)} DAgger scenes read from {out / 'dagger.jsonl'}"
    else:
        world = ""
        if args.world:
            if not resolve_path(args.world).is_file():
                ap.error(f"--world {args.world}: no such floor plan file")
            world = args.world  # as given: the scenes name it, and the config resolves it
        scenes, flown = fly_all(config, seeds, args.max_s, args.jobs, out, args.memory,
                                "frontier" if args.teacher_flies else "llm", world)
        msg = f"{len(scenes)} DAgger scenes from {flown} of {len(seeds)} flights -> {out / 'dagger.jsonl'}"
        if not flown:
            print(msg, file=sys.stderr)
            return 1
    if base is not None or args.val_worlds:
        msg += "; " + merge(base, scenes, out, args.repeat, args.val_worlds)
    print(f"{msg} in {time.monotonic() - t0:.0f} s")
    return 0


def _bad(where):
    return lambda line, why: print(f"{where}:{line}: {why}; skipped", file=sys.stderr)


def fly_all(config: dict, seeds: list[int], max_s: float, jobs: int, out: Path, memory: str = "rule",
            policy: str = "llm", world: str = "") -> tuple[list[dict], int]:
    """One flight per seed; writes ``dagger.jsonl`` (in seed order) and
    ``flights.json``; returns the scenes and how many flights gave them."""
    records: dict[int, list[dict]] = {}
    flights: dict[int, dict] = {}
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_one, config, s, max_s, memory, policy, world): s for s in seeds}
        for f in as_completed(futures):
            s = futures[f]
            try:
                records[s], flights[s] = f.result()
            except Exception as e:  # noqa: BLE001 - one broken flight costs its scenes, not the run
                flights[s] = {"world": world or f"worldgen:{s}", "error": f"{type(e).__name__}: {e}"}
                print(f"world {s}: failed: {flights[s]['error']}", file=sys.stderr, flush=True)
                continue
            print(f"world {s}: {json.dumps(flights[s])}", file=sys.stderr, flush=True)
    scenes = [r for s in seeds for r in records.get(s, [])]
    write_jsonl(scenes, out / "dagger.jsonl")
    (out / "flights.json").write_text(json.dumps([flights[s] for s in seeds], indent=1) + "\n")
    return scenes, len(records)


def merge(base: Path | None, scenes: list[dict], out: Path, repeat: int, val_worlds: int) -> str:
    """``train.jsonl``: the base's training scenes (none without a base), then the
    DAgger scenes of all but the last ``val_worlds`` worlds, ``repeat`` times;
    ``val.jsonl``: the base's, then those last worlds' scenes (once)."""
    worlds = list(dict.fromkeys(r["world"] for r in scenes))
    held = set(worlds[len(worlds) - val_worlds:]) if val_worlds else set()
    dag_train = [r for r in scenes if r["world"] not in held]
    dag_val = [r for r in scenes if r["world"] in held]
    base_train = [] if base is None else read_jsonl(base / "train.jsonl", _bad(base / "train.jsonl"))
    nt = write_jsonl(base_train + dag_train * repeat, out / "train.jsonl")
    val = read_jsonl(base / "val.jsonl", _bad(base / "val.jsonl")) \
        if base is not None and (base / "val.jsonl").is_file() else []
    nv = write_jsonl(val + dag_val, out / "val.jsonl")
    return (f"{nt} training scenes (the base's, then {len(dag_train)} of these x{repeat}) and {nv} validation "
            f"scenes (the base's, then {len(dag_val)} of {len(held)} held-out world(s)) in {out}")


if __name__ == "__main__":
    sys.exit(main())
