"""DAgger data for the LLM: the fine-tuned model flies generated houses in the
synchronous simulator and the rule policy labels every state it visits
(``dronesem.evaluation.dagger``; docs/architecture.md §12). The paper's house
is never flown here: it stays held out.

    python scripts/dagger_llm.py --out runs/llm_dagger --base runs/llm_rule --worlds 12 --world-seed 40000 \\
        --max-s 180 --jobs 2 --repeat 2 --set detector.ground_truth=true --set depth.ground_truth=true

writes ``dagger.jsonl`` (the student's states, one scene line each),
``flights.json`` (one summary per flight) and, with ``--base``, a data folder
for ``finetune_llm.py``: ``train.jsonl`` (the base's training scenes, then the
DAgger scenes) and ``val.jsonl`` (the base's, unchanged, so validation losses
compare across stages). Then:

    python scripts/finetune_llm.py --data runs/llm_dagger --init runs/finetune-rule3/best ...
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from dronesem.config import load_config, resolve_path  # noqa: E402
from dronesem.evaluation.dagger import fly_generated  # noqa: E402
from dronesem.evaluation.scenes import read_jsonl, write_jsonl  # noqa: E402


def _one(config: dict, seed: int, max_s: float):
    return fly_generated(config, seed, max_s)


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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = ap.parse_args(argv)
    if args.worlds < 1 or args.jobs < 1 or args.repeat < 1 or args.max_s <= 0:
        ap.error("--worlds, --jobs and --repeat must be at least 1, --max-s above 0")
    config = load_config(overrides=args.set)
    out = resolve_path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = resolve_path(args.base) if args.base else None
    if base is not None and not (base / "train.jsonl").is_file():
        ap.error(f"--base {args.base}: no train.jsonl there (make_llm_dataset.py train --teacher rule --out ...)")
    seeds = [args.world_seed + i for i in range(args.worlds)]
    t0 = time.monotonic()
    records: dict[int, list[dict]] = {}
    flights: dict[int, dict] = {}
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_one, config, s, args.max_s): s for s in seeds}
        for f in as_completed(futures):
            s = futures[f]
            try:
                records[s], flights[s] = f.result()
            except Exception as e:  # noqa: BLE001 - one broken flight costs its scenes, not the run
                flights[s] = {"world": f"worldgen:{s}", "error": f"{type(e).__name__}: {e}"}
                print(f"world {s}: failed: {flights[s]['error']}", file=sys.stderr, flush=True)
                continue
            print(f"world {s}: {json.dumps(flights[s])}", file=sys.stderr, flush=True)
    scenes = [r for s in seeds for r in records.get(s, [])]
    n = write_jsonl(scenes, out / "dagger.jsonl")
    (out / "flights.json").write_text(json.dumps([flights[s] for s in seeds], indent=1) + "\n")
    msg = f"{n} DAgger scenes from {len(records)} of {len(seeds)} flights -> {out / 'dagger.jsonl'}"
    if base is not None:
        def bad(where):
            return lambda line, why: print(f"{where}:{line}: {why}; skipped", file=sys.stderr)

        train = read_jsonl(base / "train.jsonl", bad(base / "train.jsonl")) + scenes * args.repeat
        nt = write_jsonl(train, out / "train.jsonl")
        shutil.copyfile(base / "val.jsonl", out / "val.jsonl")
        msg += f"; {nt} training scenes (the base's and these x{args.repeat}) in {out / 'train.jsonl'}, val from {base}"
    print(f"{msg} in {time.monotonic() - t0:.0f} s")
    return 0 if records else 1


if __name__ == "__main__":
    sys.exit(main())
