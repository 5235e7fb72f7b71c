#!/usr/bin/env python3
"""Train a small Depth Anything V2 (transformers DepthAnythingForDepthEstimation,
from scratch) on the simulator's depth (scripts/make_dataset.py), and install it.

    nice -n 19 python scripts/train_depth.py --data runs/data/sim --steps 3000
    nice -n 19 python scripts/train_depth.py --resume          # after an interruption
    python scripts/train_depth.py --install runs/train/depth-sim   # copy a finished run

The model: a DINOv2 backbone 192 wide with 6 layers (3 heads), the DPT neck
[32, 64, 128, 256] with fusion 64 and head 32: 4.7 M parameters, preprocessing
that of depth-anything/Depth-Anything-V2-Small-hf (the image processor is
saved beside it, so the depth process loads it as any Depth Anything folder).
Two heads (``--head``):

- ``metric`` (default): Depth-Anything-V2-Metric's head, a sigmoid times
  ``--max-depth`` (20 m, the indoor models'), giving metres; its last bias
  starts at the logit of 2 m. The loss is the scale-invariant log loss (SiLog,
  λ 0.5) that Depth Anything V2's metric fine-tuning uses, on the valid pixels
  (0.1..20 m). The camera of the simulator and of the drone is one camera at a
  known height range, so metres are learnable; the depth process uses them as
  they are or rescales them to the front ToF (perception/depth_metric.py).
- ``relative``: Depth-Anything-V2-Small's ReLU head (its last bias starts at 1
  so that the ReLU starts open) with Depth Anything's (MiDaS') scale- and
  shift-invariant loss on disparity: per image, prediction and 1 / true depth
  are each shifted by their median and scaled by their mean absolute deviation
  over the valid pixels, and the mean absolute difference of the two is the
  loss. Measured here: from scratch it stayed at the loss of a constant map
  (models/README.md), so it is not the default.

Training: AdamW, cosine decay after a linear warm-up, batches of ``--batch``
frames at a short side drawn per step from ``--sizes`` (the processor's own
resize, so the run-time input size is among them), horizontal flips and
colour jitter, a fixed seed (``--seed``, 0). Every ``--eval-every`` steps
the loss on the generated val split (never the paper's house) picks the best
checkpoint; checkpoints are written to runs/train/<name>/ (``--resume``
continues). At the end the best is saved with save_pretrained to
models/depth-anything-v2-sim/ with its training log (log.csv), the loss curve
(loss.png) and train_summary.json (command, seed, time taken).

The dataset is read back first (dronesem.sim.dataset.check_split): a corrupt
image or depth map is reported by its name and skipped.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from dronesem.sim import dataset  # noqa: E402

MIN_M, MAX_M = 0.1, 20.0


def build_model(seed: int = 0, head: str = "relative", max_depth: int = 20):
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    torch.manual_seed(seed)
    backbone = Dinov2Config(
        hidden_size=192, num_hidden_layers=6, num_attention_heads=3, intermediate_size=768, patch_size=14,
        image_size=518, out_features=["stage2", "stage3", "stage5", "stage6"], reshape_hidden_states=False,
        apply_layernorm=True,
    )
    cfg = DepthAnythingConfig(
        backbone_config=backbone, reassemble_hidden_size=192, neck_hidden_sizes=[32, 64, 128, 256],
        fusion_hidden_size=64, head_hidden_size=32, patch_size=14, depth_estimation_type=head,
        max_depth=int(max_depth),
    )
    model = DepthAnythingForDepthEstimation(cfg)
    if head == "relative":
        # The head ends in a ReLU. From random weights about a third of the map came
        # out exactly 0 there, where no gradient flows: the first run
        # (runs/train/depth-sim) still had it after 350 steps and its beam disparity
        # was 0, so no ToF fit. The last conv's bias starts at 1 instead, which keeps
        # the ReLU open; the loss is shift-invariant, so the offset costs nothing.
        # (A metric head's start is set on data: calibrate_init.)
        torch.nn.init.constant_(model.head.conv3.bias, 1.0)
    return model, _processor()


def calibrate_init(model, pixel_values, start_m: float = 2.0, logit_std: float = 0.5) -> dict:
    """A data-dependent start for the metric head (LSUV's idea, Mishkin & Matas 2015).

    transformers initialises the DPT neck and head with N(0, 0.02): through their
    ten-odd convolutions the signal shrinks to a map flat to 2e-5 m, the loss of a
    constant map, where the first runs stayed (models/README.md). So the neck's and
    head's convolutions start as He-normal (the fan-in, ReLU), and the last one is
    rescaled on one batch so that its logits spread by ``logit_std`` around the
    logit of ``start_m``: the map starts at ~2 m with structure, the sigmoid open."""
    import torch

    for mod in list(model.neck.modules()) + list(model.head.modules()):
        if isinstance(mod, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
            torch.nn.init.kaiming_normal_(mod.weight, nonlinearity="relu")
            if mod.bias is not None:
                torch.nn.init.zeros_(mod.bias)
    def logits():
        got = {}
        hook = model.head.conv3.register_forward_hook(lambda m, i, o: got.__setitem__("x", o.detach()))
        try:
            model(pixel_values=pixel_values)
        finally:
            hook.remove()
        return got["x"]

    with torch.no_grad():
        std = float(logits().std()) or 1.0
        model.head.conv3.weight.mul_(logit_std / std)
        model.head.conv3.bias.zero_()
        p = start_m / model.config.max_depth
        model.head.conv3.bias.fill_(math.log(p / (1 - p)) - float(logits().mean()))
    return {"logit_std_before": std}


def _processor():
    from transformers import DPTImageProcessor

    # The preprocessing of depth-anything/Depth-Anything-V2-Small-hf.
    return DPTImageProcessor(
        do_resize=True, size={"height": 518, "width": 518}, keep_aspect_ratio=True, ensure_multiple_of=14,
        resample=3, do_rescale=True, rescale_factor=1 / 255, do_normalize=True,
        image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225], do_pad=False,
    )


def ssi_normalise(x, mask):
    """Per image: (x - median) / mean |x - median| over the mask (MiDaS / Depth Anything)."""
    import torch

    out = torch.zeros_like(x)
    for i in range(x.shape[0]):
        v = x[i][mask[i]]
        if v.numel() < 10:
            continue
        med = v.median()
        s = (v - med).abs().mean().clamp_min(1e-6)
        out[i] = (x[i] - med) / s
    return out


def ssi_loss(pred, disp, mask):
    """The scale- and shift-invariant loss: mean |norm(pred) - norm(disp)| over valid pixels."""
    p = ssi_normalise(pred, mask)
    t = ssi_normalise(disp, mask)
    diff = (p - t).abs() * mask
    return diff.sum() / mask.sum().clamp_min(1)


def silog_loss(pred_m, disp, mask, lam: float = 0.5, abs_weight: float = 0.0):
    """The scale-invariant log loss on metres: sqrt(mean g^2 - lam (mean g)^2), g the
    log ratio of predicted to true depth over the valid pixels (disp = 1 / depth),
    plus ``abs_weight`` times mean |g|: SiLog forgives half of a frame's common scale
    error, which the metres the depth process uses as they are do not."""
    import torch

    g = (torch.log(pred_m.clamp_min(1e-3)) + torch.log(disp.clamp_min(1e-6)))[mask]
    if g.numel() == 0:
        return pred_m.sum() * 0.0
    loss = torch.sqrt((g * g).mean() - lam * g.mean() ** 2 + 1e-8)
    if abs_weight:
        loss = loss + abs_weight * g.abs().mean()
    return loss


def loss_for(head: str, abs_weight: float = 0.0):
    if head == "metric":
        return lambda pred, disp, mask: silog_loss(pred, disp, mask, abs_weight=abs_weight)
    return ssi_loss


class Frames:
    """The checked frames of a split of one or more datasets: image (RGB uint8) and depth (m) pairs."""

    def __init__(self, roots: Path | list[Path], split: str):
        roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
        self.items, self.bad = [], []
        for root in roots:
            items, bad = dataset.check_split(root, split, need_depth=True)
            self.items += items
            self.bad += bad
        if not self.items:
            raise SystemExit(f"{', '.join(map(str, roots))}: no readable frames with depth in split {split!r}")

    def __len__(self) -> int:
        return len(self.items)

    def load(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        it = self.items[k]
        bgr = cv2.imread(str(it.image), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dataset.read_depth_mm(it.depth)


def batch(frames: Frames, idx, proc, short: int, rng: np.random.Generator | None):
    """Pixel values through the image processor at ``short`` px, and the disparity
    target and valid mask at the prediction's size."""
    import cv2
    import torch

    imgs, depths = [], []
    for k in idx:
        rgb, d = frames.load(int(k))
        if rng is not None:
            if rng.random() < 0.5:
                rgb, d = rgb[:, ::-1], d[:, ::-1]
            f = rgb.astype(np.float32)
            f = (f - f.mean()) * rng.uniform(0.75, 1.25) + f.mean() * rng.uniform(0.75, 1.25)
            gray = f.mean(axis=2, keepdims=True)
            f = gray + (f - gray) * rng.uniform(0.7, 1.3)
            rgb = np.clip(f, 0, 255).astype(np.uint8)
        imgs.append(np.ascontiguousarray(rgb))
        depths.append(np.ascontiguousarray(d))
    px = proc(images=imgs, return_tensors="pt", size={"height": short, "width": short})["pixel_values"]
    h, w = px.shape[-2:]
    disp, mask = [], []
    for d in depths:
        d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        m = (d > MIN_M) & (d < MAX_M)
        disp.append(np.where(m, 1.0 / np.maximum(d, MIN_M), 0.0).astype(np.float32))
        mask.append(m)
    return px, torch.from_numpy(np.stack(disp)), torch.from_numpy(np.stack(mask))


def evaluate(model, frames: Frames, proc, short: int, n: int, bs: int) -> tuple[float, float | None]:
    """The loss on ``n`` val frames spread over the split (every dataset's houses), and
    for a metric head the mean absolute error (cm) at the pixels 0.5-4 m away (the
    issue's range). The val loss is always plain SiLog, so runs with other losses compare."""
    import torch

    head = model.config.depth_estimation_type
    lossf = loss_for(head)
    model.eval()
    losses, err, npx = [], 0.0, 0
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    with torch.inference_mode():
        for i in range(0, len(idx), bs):
            px, disp, mask = batch(frames, idx[i:i + bs], proc, short, None)
            pred = model(pixel_values=px).predicted_depth
            losses.append(float(lossf(pred, disp, mask)) * len(px))
            if head == "metric":
                true_m = 1.0 / disp.clamp_min(1e-6)
                sel = mask & (true_m >= 0.5) & (true_m <= 4.0)
                err += float((pred - true_m).abs()[sel].sum())
                npx += int(sel.sum())
    model.train()
    return sum(losses) / len(idx), (100.0 * err / npx if npx else None)


def load_init(path: Path, head: str):
    """A saved Depth Anything folder (save_pretrained) to start from, with this script's processor."""
    from transformers import DepthAnythingForDepthEstimation

    if not (path / "config.json").is_file():
        raise SystemExit(f"{path}: not a Depth Anything folder (no config.json); --init takes a "
                         f"save_pretrained folder such as models/depth-anything-v2-sim")
    model = DepthAnythingForDepthEstimation.from_pretrained(str(path))
    if model.config.depth_estimation_type != head:
        raise SystemExit(f"{path} has a {model.config.depth_estimation_type} head, not --head {head}")
    return model, _processor()


def plot_log(log: Path, out: Path, abs_weight: float = 0.0) -> None:
    """The training loss (mean over each 25 steps) and the val loss over the steps. The
    train curve is what was minimised, on augmented frames: with ``abs_weight`` it
    includes that scale term, which the val loss (plain SiLog) does not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(log.open()))
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    what = f"SiLog + {abs_weight:g} mean |log ratio|" if abs_weight else "the loss"
    ax.plot([int(r["step"]) for r in rows], [float(r["loss"]) for r in rows],
            label=f"train: {what}, augmented (mean of 25 steps)")
    val = [r for r in rows if r["val_loss"]]
    ax.plot([int(r["step"]) for r in val], [float(r["val_loss"]) for r in val], "o-",
            label="val: the loss without the scale term (generated houses)")
    metric = "val_mae_cm" in rows[0]
    ax.set(xlabel="step", ylabel="SiLog loss (metric head)" if metric else "scale- and shift-invariant loss",
           title="Depth Anything V2 (4.7 M) on the simulator")
    if metric:
        mae = [r for r in rows if r.get("val_mae_cm")]
        ax2 = ax.twinx()
        ax2.plot([int(r["step"]) for r in mae], [float(r["val_mae_cm"]) for r in mae], "s--", color="C3",
                 label="val MAE 0.5-4 m (cm)")
        ax2.set_ylabel("val MAE (cm)")
        ax2.legend(loc="center right")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def install(run: Path, out: Path, summary: dict | None = None) -> None:
    """Copy the run's best checkpoint (save_pretrained folder) with log.csv,
    train_summary.json and the loss curve (loss.png) into ``out``."""
    best = run / "best"
    if not (best / "config.json").is_file():
        raise SystemExit(f"{best}: no saved model; is {run} a finished run of this script?")
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(best, out)
    for f in ("log.csv", "train_summary.json"):
        if (run / f).is_file():
            shutil.copyfile(run / f, out / f)
    known = summary if summary is not None else (
        json.loads((run / "train_summary.json").read_text()) if (run / "train_summary.json").is_file() else {})
    if (run / "log.csv").is_file():
        plot_log(run / "log.csv", out / "loss.png", float(known.get("abs_weight") or 0.0))
    if summary is None and not (run / "train_summary.json").is_file() and (run / "checkpoint.pt").is_file():
        # A run stopped before its end: what its checkpoint and log say.
        import torch

        state = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)
        summary = {"command": f"python scripts/train_depth.py --name {run.name} (stopped at step {state['step']})",
                   "steps_done": state["step"], "took_s": round(float(state["took_s"]), 1),
                   "best_val_loss": round(float(state["best"]), 5)}
    if summary is not None or (out / "train_summary.json").is_file():
        summary = dict(summary) if summary is not None else json.loads((out / "train_summary.json").read_text())
        if (run / "log.csv").is_file():
            val = [r for r in csv.DictReader((run / "log.csv").open()) if r["val_loss"]]
            if val:
                summary["best_step"] = int(min(val, key=lambda r: float(r["val_loss"]))["step"])
        (out / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    size = sum(p.stat().st_size for p in out.iterdir()) / 1e6
    print(f"installed {os.path.relpath(out.resolve(), ROOT)}/ ({size:.1f} MB)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, nargs="+", default=[ROOT / "runs" / "data" / "sim"],
                    help="one or more datasets (scripts/make_dataset.py); their splits are joined")
    ap.add_argument("--init", type=Path, metavar="FOLDER",
                    help="start from a saved model (e.g. models/depth-anything-v2-sim) with a fresh optimiser")
    ap.add_argument("--ema", type=float, default=0.0, metavar="DECAY",
                    help="evaluate and keep an exponential moving average of the weights (e.g. 0.998; 0: off)")
    ap.add_argument("--abs-weight", type=float, default=0.0,
                    help="metric head: add this times mean |log ratio| to SiLog (the frame's common scale)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--sizes", default="182,266", help="short sides (px) drawn per step")
    ap.add_argument("--head", choices=("metric", "relative"), default="metric")
    ap.add_argument("--max-depth", type=int, default=20, help="metric head: metres at the sigmoid's top")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--warmup", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1: two spin-wait on a loaded 2-core machine, 9-30 s a step against 2-4)")
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--eval-frames", type=int, default=96)
    ap.add_argument("--project", type=Path, default=ROOT / "runs" / "train")
    ap.add_argument("--name", default="depth-sim")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--install", type=Path, metavar="RUN", help="only copy RUN's best model into models/")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "depth-anything-v2-sim")
    args = ap.parse_args(argv)
    if args.install:
        install(args.install, args.out)
        return 0

    import torch

    torch.set_num_threads(args.threads)
    run = (args.project / args.name).resolve()
    run.mkdir(parents=True, exist_ok=True)
    sizes = [int(s) for s in args.sizes.split(",")]
    train, val = Frames(args.data, "train"), Frames(args.data, "val")
    print(f"{' '.join(map(str, args.data))}: {len(train)} train, {len(val)} val frames "
          f"({len(train.bad) + len(val.bad)} corrupt files skipped)", flush=True)
    if args.init:
        model, proc = load_init(args.init, args.head)
        print(f"started from {args.init}", flush=True)
    else:
        model, proc = build_model(args.seed, args.head, args.max_depth)
    lossf = loss_for(args.head, args.abs_weight)
    if args.head == "metric" and not args.resume and not args.init:
        px, _, _ = batch(train, np.arange(min(16, len(train))), proc, sizes[0], None)
        print(f"metric head calibrated on 16 frames: {calibrate_init(model, px)}", flush=True)
    nparams = sum(p.numel() for p in model.parameters())
    print(f"Depth Anything V2, {nparams / 1e6:.2f} M parameters", flush=True)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=0.01)
    # With Adam the frame's common scale, which SiLog weighs lightly, wanders from step to step:
    # the val MAE of the first runs jumped by 20 cm between evaluations. The average of the
    # weights over the last ~1 / (1 - decay) steps does not (torch's AveragedModel).
    ema = (torch.optim.swa_utils.AveragedModel(
        model, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(args.ema)) if args.ema else None)

    def lr_at(step: int) -> float:
        if step < args.warmup:
            return args.lr * (step + 1) / args.warmup
        p = (step - args.warmup) / max(1, args.steps - args.warmup)
        return args.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))

    step, best, took_before = 0, math.inf, 0.0
    ckpt = run / "checkpoint.pt"
    if args.resume:
        if not ckpt.is_file():
            raise SystemExit(f"{ckpt}: nothing to resume")
        state = torch.load(ckpt, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        if ema is not None and state.get("ema") is not None:
            ema.load_state_dict(state["ema"])
        step, best, took_before = state["step"], state["best"], state["took_s"]
        rng = np.random.default_rng(args.seed)
        rng.bit_generator.state = state["rng"]
        print(f"resumed at step {step}", flush=True)
    else:
        rng = np.random.default_rng(args.seed)
        (run / "log.csv").write_text("step,lr,loss,val_loss,val_mae_cm,short_side,s_per_step,elapsed_s\n")
    model.train()
    t0 = time.time()
    order = rng.permutation(len(train))
    pos = (step * args.batch) % len(train)
    running, n_run = 0.0, 0
    while step < args.steps:
        if pos + args.batch > len(order):
            order, pos = rng.permutation(len(train)), 0
        idx = order[pos:pos + args.batch]
        pos += args.batch
        short = int(rng.choice(sizes))
        ts = time.time()
        px, disp, mask = batch(train, idx, proc, short, rng)
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        pred = model(pixel_values=px).predicted_depth
        loss = lossf(pred, disp, mask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        step += 1
        running += float(loss.detach())
        n_run += 1
        dt = time.time() - ts
        val_loss, val_mae = "", ""
        if step % args.eval_every == 0 or step == args.steps:
            kept = model if ema is None else ema.module  # what is evaluated and installed
            v, mae = evaluate(kept, val, proc, sizes[-1], args.eval_frames, args.batch)
            val_loss, val_mae = f"{v:.5f}", ("" if mae is None else f"{mae:.2f}")
            if v < best:
                best = v
                kept.save_pretrained(str(run / "best"))
                proc.save_pretrained(str(run / "best"))
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "best": best,
                        "ema": None if ema is None else ema.state_dict(),
                        "took_s": took_before + time.time() - t0, "rng": rng.bit_generator.state}, ckpt)
        if step % 25 == 0 or val_loss:
            elapsed = took_before + time.time() - t0
            with open(run / "log.csv", "a") as f:
                f.write(f"{step},{lr_at(step - 1):.6g},{running / max(n_run, 1):.5f},{val_loss},{val_mae},{short},"
                        f"{dt:.2f},{elapsed:.0f}\n")
            print(f"step {step}/{args.steps} loss {running / max(n_run, 1):.4f} val {val_loss or '-'} "
                  f"{'MAE ' + val_mae + ' cm ' if val_mae else ''}"
                  f"{dt:.2f} s/step {elapsed / 3600:.2f} h", flush=True)
            running, n_run = 0.0, 0
    took = took_before + time.time() - t0
    summary = {
        "command": "python " + " ".join([os.path.relpath(Path(sys.argv[0]).resolve(), ROOT)] + sys.argv[1:]),
        "seed": args.seed, "head": args.head, "init": str(args.init) if args.init else None,
        "abs_weight": args.abs_weight, "ema": args.ema, "data": [os.path.relpath(Path(d).resolve(), ROOT) for d in args.data],
        "steps": args.steps, "batch": args.batch, "sizes": sizes, "lr": args.lr,
        "params_m": round(nparams / 1e6, 3), "took_s": round(took, 1), "best_val_loss": round(best, 5),
        "train_frames": len(train), "val_frames": len(val),
    }
    (run / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    install(run, args.out, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
