#!/usr/bin/env python3
"""Render detector and depth training data from generated floor plans, and the
held-out evaluation set from the paper's house (dronesem.sim.dataset).

    # training data: 600 generated houses x 10 frames, 30 more houses for validation
    python scripts/make_dataset.py --out runs/data/sim --worlds 600 --frames 10 --val-worlds 30
    # the held-out set: 20 flights of 15 frames through the paper's house (evaluation only)
    python scripts/make_dataset.py --out runs/data/paper --heldout --sequences 20 --length 15
    # read a dataset back: every corrupt image, label or depth map by its name
    python scripts/make_dataset.py --check runs/data/sim

Generated houses use world seeds from --world-seed (train) and --world-seed +
100000 (val), so train and val never share a house; the paper's house
(configs/world.yaml) is only ever rendered with --heldout. The layout is
ultralytics' (images/<split>, labels/<split>, data.yaml) plus depth/<split>
(16-bit PNG, mm), surface/<split> (8-bit PNG: floor, ceiling, wall, object or
pad per pixel) and meta/<split>.jsonl (pose, intrinsics, ToF readings).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402

from dronesem.sim import dataset, worldgen  # noqa: E402
from dronesem.sim.world import load_floor_plan  # noqa: E402

VAL_OFFSET = 100000
PAPER_WORLD = "configs/world.yaml"


def render_generated(out: Path, split: str, seeds: range, frames: int, seed: int, pitch: float,
                     pad_share: float = 0.2, pad_max_m: float = 3.5, pad_cover: float = 0.0) -> int:
    wdir = out / "worlds"
    n = 0
    for s in seeds:
        path = worldgen.write(s, wdir / f"world_{s:06d}.yaml", pad_cover=pad_cover)
        plan = load_floor_plan(path)
        rng = np.random.default_rng([seed, s])
        poses = dataset.sample_poses(plan, rng, frames, pitch, pad_share=pad_share, pad_max_m=pad_max_m)
        n += dataset.render_plan(plan, out, split, f"w{s:06d}", poses, seed=s)
    return n


def render_heldout(out: Path, sequences: int, length: int, seed: int, pitch: float) -> int:
    plan = load_floor_plan(PAPER_WORLD)
    n = 0
    for k in range(sequences):
        rng = np.random.default_rng([seed, k, 7])
        poses = dataset.walk_poses(plan, rng, length, pitch_deg=pitch)
        n += dataset.render_plan(plan, out, "val", f"paper_s{k:03d}", poses, seed=seed * 1000 + k, sequence=k)
    return n


def check(root: Path) -> int:
    splits = sorted(p.name for p in (root / "images").iterdir() if p.is_dir())
    total_bad = 0
    for s in splits:
        good, bad = dataset.check_split(root, s)
        total_bad += len(bad)
        print(f"{root} {s}: {len(good)} frames readable, {len(bad)} skipped")
    return 1 if total_bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="dataset folder (replaced)")
    ap.add_argument("--worlds", type=int, default=20, help="generated houses for train")
    ap.add_argument("--val-worlds", type=int, default=4, help="generated houses for val")
    ap.add_argument("--frames", type=int, default=10, help="frames per house")
    ap.add_argument("--world-seed", type=int, default=1000, help="seed of the first generated house")
    ap.add_argument("--seed", type=int, default=0, help="seed of the poses")
    ap.add_argument("--pitch", type=float, default=10.0, help="camera mounting pitch, degrees down (sim default)")
    ap.add_argument("--pad-share", type=float, default=0.2,
                    help="share of the poses that face the landing pad (the rest keep their proportions)")
    ap.add_argument("--pad-max-m", type=float, default=3.5, help="farthest distance of a pad-facing pose")
    ap.add_argument("--pad-cover", type=float, default=0.0,
                    help="share of the houses with furniture standing over an edge of the pad (worldgen pad_cover)")
    ap.add_argument("--heldout", action="store_true", help="render the paper's house (evaluation only)")
    ap.add_argument("--sequences", type=int, default=20, help="--heldout: flights through the house")
    ap.add_argument("--length", type=int, default=15, help="--heldout: frames per flight")
    ap.add_argument("--check", type=Path, metavar="ROOT", help="read ROOT back; report corrupt files")
    args = ap.parse_args(argv)
    if args.check:
        return check(args.check)
    if args.out is None:
        ap.error("--out is required")
    if not 0.0 <= args.pad_share < 1.0:
        ap.error(f"--pad-share {args.pad_share}: must be at least 0 and below 1")
    if args.pad_max_m <= 0.6:
        ap.error(f"--pad-max-m {args.pad_max_m}: must be above 0.6 (the nearest pad-facing pose)")
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    t0 = time.time()
    if args.heldout:
        n = render_heldout(args.out, args.sequences, args.length, args.seed, args.pitch)
        dataset.write_data_yaml(args.out, ["val"])
        print(f"{args.out}: {n} held-out frames of the paper's house in {time.time() - t0:.0f} s")
        return 0
    if not 0.0 <= args.pad_cover <= 1.0:
        ap.error(f"--pad-cover {args.pad_cover}: must be a share from 0 to 1")
    pad = {"pad_share": args.pad_share, "pad_max_m": args.pad_max_m, "pad_cover": args.pad_cover}
    n = render_generated(args.out, "train", range(args.world_seed, args.world_seed + args.worlds), args.frames,
                         args.seed, args.pitch, **pad)
    v0 = args.world_seed + VAL_OFFSET
    nv = render_generated(args.out, "val", range(v0, v0 + args.val_worlds), args.frames, args.seed, args.pitch, **pad)
    dataset.write_data_yaml(args.out, ["train", "val"])
    print(f"{args.out}: {n} train and {nv} val frames from {args.worlds} + {args.val_worlds} generated houses "
          f"in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
