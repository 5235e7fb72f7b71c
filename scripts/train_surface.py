#!/usr/bin/env python3
"""Train the surface network (perception/surface_net.py) on the simulator's surface
maps, and install it as models/surface-unet-sim.pt.

    python scripts/make_dataset.py --out runs/data/seg --worlds 400 --frames 10 --val-worlds 30 \\
        --world-seed 30000 --seed 30
    nice python scripts/train_surface.py --data runs/data/seg --steps 3000

The network says which pixels are floor and which are wall, for depth by
geometry (perception/surface_geometry.py, ``depth.geometry``). Cross-entropy over
the SURFACES classes at 160 x 120; AdamW with cosine decay after a warm-up;
horizontal flips, the colour channels shuffled and brightness jittered (the
simulator's houses are flat colour: which colour the floor is must not matter);
a fixed seed. Every ``--eval-every`` steps the generated val split (never the
paper's house) is scored and the best checkpoint (floor and wall IoU, their
mean) kept. At the end the best is installed with its log (log.csv), curves
(surface-unet-sim.png) and summary (surface-unet-sim.json: command, seed, time
taken, val scores). A frame whose image or surface map is corrupt is reported
by its name and skipped.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402

from dronesem.perception import surface_net  # noqa: E402
from dronesem.sim import dataset  # noqa: E402

OUT_MODEL = ROOT / "models" / "surface-unet-sim.pt"


def load_split(roots: list[Path], split: str, size, log=print) -> tuple[np.ndarray, np.ndarray]:
    """Every readable (input, label) pair of a split of the datasets, at ``size``."""
    import cv2

    xs, ys = [], []
    for root in roots:
        items, _ = dataset.check_split(root, split, log=log)
        for it in items:
            img = cv2.imread(str(it.image), cv2.IMREAD_COLOR)
            surf = dataset.read_surface(it.surface, img.shape[:2]) if it.surface is not None else None
            if surf is None:
                log(f"skipped {it.surface or it.image}: no readable surface map")
                continue
            xs.append(cv2.resize(img, size, interpolation=cv2.INTER_AREA))
            ys.append(cv2.resize(surf, size, interpolation=cv2.INTER_NEAREST))
    if not xs:
        raise SystemExit(f"no frames with surface maps in {split} of {', '.join(map(str, roots))}: "
                         "render them with scripts/make_dataset.py")
    return np.stack(xs), np.stack(ys)


def batch_inputs(imgs: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Augmented (rng) or plain network inputs of BGR images already at the network's size."""
    out = []
    for img in imgs:
        if rng is not None:
            img = img[:, :, rng.permutation(3)]
            img = np.clip(img.astype(np.float32) * rng.uniform(0.7, 1.3), 0, 255).astype(np.uint8)
        out.append(surface_net.to_input(img, (img.shape[1], img.shape[0])))
    return np.stack(out)


def scores(net, xs: np.ndarray, ys: np.ndarray, batch: int = 64) -> dict:
    import torch

    net.eval()
    inter, union = np.zeros(len(dataset.SURFACES)), np.zeros(len(dataset.SURFACES))
    correct = 0
    with torch.inference_mode():
        for k in range(0, len(xs), batch):
            pred = net(torch.from_numpy(batch_inputs(xs[k:k + batch], None))).argmax(1).numpy()
            y = ys[k:k + batch]
            correct += int((pred == y).sum())
            for c in range(len(dataset.SURFACES)):
                inter[c] += np.sum((pred == c) & (y == c))
                union[c] += np.sum((pred == c) | (y == c))
    net.train()
    iou = {dataset.SURFACES[c]: round(float(inter[c] / union[c]), 4) for c in range(len(union)) if union[c]}
    fw = (iou.get("floor", 0.0) + iou.get("wall", 0.0)) / 2
    return {"pixel_acc": round(correct / ys.size, 4), "iou": iou, "floor_wall_iou": round(fw, 4)}


def plot(log_csv: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(log_csv.open()))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    tr = [(int(r["step"]), float(r["loss"])) for r in rows if r["loss"]]
    ax[0].plot(*zip(*tr), lw=0.8)
    ax[0].set(xlabel="step", ylabel="train cross-entropy", yscale="log", title="training")
    ev = [(int(r["step"]), float(r["val_floor_iou"]), float(r["val_wall_iou"])) for r in rows if r["val_floor_iou"]]
    if ev:
        s, f, w = zip(*ev)
        ax[1].plot(s, f, "o-", label="floor IoU")
        ax[1].plot(s, w, "o-", label="wall IoU")
        ax[1].legend()
    ax[1].set(xlabel="step", ylabel="val IoU", title="generated val houses")
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def main(argv=None) -> int:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", default=["runs/data/seg"], help="dataset folders (make_dataset.py)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--run", default="runs/train/surface", help="checkpoints and log")
    ap.add_argument("--out", default=str(OUT_MODEL), help="where the best network is installed")
    ap.add_argument("--widths", default=",".join(map(str, surface_net.DEFAULT_WIDTHS)),
                    help="channels of the U-Net's levels, one per level (comma-separated)")
    ap.add_argument("--init", default=None, help="a surface network (.pt) to start from, of the same widths: "
                                                 "a second phase; its summary is kept as the parent")
    a = ap.parse_args(argv)

    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    roots = [Path(d) if Path(d).is_absolute() else ROOT / d for d in a.data]
    size = surface_net.DEFAULT_SIZE
    xtr, ytr = load_split(roots, "train", size)
    xva, yva = load_split(roots, "val", size)
    print(f"{len(xtr)} train and {len(xva)} val frames at {size[0]}x{size[1]}", flush=True)
    share = np.bincount(ytr.ravel(), minlength=len(dataset.SURFACES)) / ytr.size
    print("train pixels: " + ", ".join(f"{n} {s:.3f}" for n, s in zip(dataset.SURFACES, share)), flush=True)

    widths = tuple(int(v) for v in a.widths.split(","))
    net = surface_net.build(widths)
    parent = None
    if a.init:
        try:
            init = surface_net.SurfaceNet(a.init)
        except surface_net.SurfaceLoadError as e:
            raise SystemExit(f"--init: {e}")
        if init.widths != widths:
            raise SystemExit(f"--init {a.init}: a network of widths {init.widths}, not {widths}: "
                             f"pass --widths {','.join(map(str, init.widths))}")
        net.load_state_dict(init.net.state_dict())
        parent = init.summary
        print(f"starting from {a.init}", flush=True)
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / a.warmup) * 0.5 * (
        1 + math.cos(math.pi * min(1.0, s / a.steps))))
    run = Path(a.run) if Path(a.run).is_absolute() else ROOT / a.run
    run.mkdir(parents=True, exist_ok=True)
    log_csv = run / "log.csv"
    with log_csv.open("w", newline="") as f:
        csv.writer(f).writerow(["step", "loss", "lr", "val_pixel_acc", "val_floor_iou", "val_wall_iou", "elapsed_s"])
    best, best_scores, t0 = -1.0, None, time.time()
    running = []
    for step in range(1, a.steps + 1):
        idx = rng.integers(0, len(xtr), a.batch)
        imgs, labels = xtr[idx], ytr[idx]
        flip = rng.random(a.batch) < 0.5
        imgs = np.where(flip[:, None, None, None], imgs[:, :, ::-1], imgs)
        labels = np.where(flip[:, None, None], labels[:, :, ::-1], labels)
        x = torch.from_numpy(batch_inputs(imgs, rng))
        y = torch.from_numpy(np.ascontiguousarray(labels).astype(np.int64))
        loss = torch.nn.functional.cross_entropy(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        row = None
        if step % a.eval_every == 0 or step == a.steps:
            sc = scores(net, xva, yva)
            row = sc
            if sc["floor_wall_iou"] > best:
                best, best_scores = sc["floor_wall_iou"], {"step": step, **sc}
                surface_net.save(net, run / "best.pt", widths=widths)
            print(f"step {step} loss {np.mean(running[-50:]):.4f} val {sc} {time.time() - t0:.0f} s", flush=True)
        if step % 10 == 0 or row is not None:
            with log_csv.open("a", newline="") as f:
                csv.writer(f).writerow([step, round(float(np.mean(running[-10:])), 5), f"{sched.get_last_lr()[0]:.6g}",
                                        row["pixel_acc"] if row else "",
                                        row["iou"].get("floor", "") if row else "",
                                        row["iou"].get("wall", "") if row else "", round(time.time() - t0, 1)])
    elapsed = time.time() - t0
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ck = torch.load(str(run / "best.pt"), map_location="cpu", weights_only=True)
    net.load_state_dict(ck["state_dict"])
    summary = {"command": "python scripts/train_surface.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "seed": a.seed, "steps": a.steps, "batch": a.batch, "lr": a.lr, "parameters": params,
               "train_frames": len(xtr), "val_frames": len(xva), "data": [str(d) for d in a.data],
               "size": list(size), "widths": list(widths), "time_s": round(elapsed, 1), "best": best_scores,
               "labels": list(dataset.SURFACES), "init": a.init, "parent": parent}
    surface_net.save(net, out, widths=widths, extra={"summary": json.dumps(summary)})
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    (out.parent / (out.stem + "-log.csv")).write_text(log_csv.read_text())
    plot(log_csv, out.with_suffix(".png"))
    print(f"installed {out} (best step {best_scores['step']}, floor/wall IoU {best:.4f}) after {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
