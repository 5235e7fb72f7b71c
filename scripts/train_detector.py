#!/usr/bin/env python3
"""Train YOLO11n from scratch (ultralytics' yolo11n.yaml, no pretrained weights) on
frames rendered from generated houses (scripts/make_dataset.py), and install it.

    nice -n 19 python scripts/train_detector.py --data runs/data/sim --epochs 30
    nice -n 19 python scripts/train_detector.py --resume        # after an interruption
    # a second phase from a run's weights: a short fine-tune without mosaic, lower rate
    nice -n 19 python scripts/train_detector.py --weights runs/train/yolo11n-sim/weights/last.pt \
        --name yolo11n-sim-ft --epochs 2 --mosaic 0 --close-mosaic 0 --warmup-epochs 0 \
        --optimizer AdamW --lr0 0.0002 --lrf 0.5
    python scripts/train_detector.py --install runs/train/yolo11n-sim   # copy a finished run

The dataset is read back first (dronesem.sim.dataset.check_split): a corrupt
image or label is reported by its name and left out of the lists ultralytics
trains on. Training: imgsz 320, batch 16, a fixed seed (``--seed``, 0) with
ultralytics' deterministic mode, CPU unless ``--device``; checkpoints every
epoch in runs/train/<name>/weights (``--resume`` continues from last.pt).
At the end the best weights go to models/yolo11n-sim.pt and ultralytics'
report (results.csv, curves, args.yaml) to models/yolo11n-sim-report/ with
train_summary.json (command, seed, time taken, final metrics).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / "runs" / "ultralytics"))
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")

from dronesem.sim import dataset, worldgen  # noqa: E402

REPORT_FILES = ("results.csv", "results.png", "args.yaml", "BoxPR_curve.png", "BoxF1_curve.png",
                "BoxP_curve.png", "BoxR_curve.png", "confusion_matrix.png", "confusion_matrix_normalized.png",
                "labels.jpg", "PR_curve.png", "F1_curve.png", "P_curve.png", "R_curve.png")


def lists(data: Path, run: Path) -> Path:
    """Check the dataset and write the image lists and data yaml ultralytics reads."""
    import yaml

    run.mkdir(parents=True, exist_ok=True)
    out = {"path": str(data.resolve()), "names": {i: n for i, n in enumerate(worldgen.CLASSES)}}
    for split in ("train", "val"):
        good, bad = dataset.check_split(data, split)
        print(f"{data} {split}: {len(good)} frames, {len(bad)} corrupt files skipped", flush=True)
        if not good:
            raise SystemExit(f"{data}: no readable frames in split {split!r}")
        lst = run / f"{split}.txt"
        lst.write_text("".join(f"{it.image.resolve()}\n" for it in good))
        out[split] = str(lst.resolve())
    y = run / "data.yaml"
    y.write_text(yaml.safe_dump(out, sort_keys=False))
    return y


def install(run: Path, model_out: Path, report_out: Path, summary: dict | None = None) -> None:
    best = run / "weights" / "best.pt"
    if not best.is_file():
        raise SystemExit(f"{best}: no best.pt; is {run} a finished ultralytics run?")
    model_out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best, model_out)
    report_out.mkdir(parents=True, exist_ok=True)
    for f in REPORT_FILES:
        if (run / f).is_file():
            shutil.copyfile(run / f, report_out / f)
    if summary is None and (run / "train_summary.json").is_file():
        summary = json.loads((run / "train_summary.json").read_text())
    if summary is not None:
        (report_out / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"installed {model_out} ({model_out.stat().st_size / 1e6:.1f} MB) and {report_out}/")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT / "runs" / "data" / "sim")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                    help="torch threads for CPU training (ultralytics would use all cores but one)")
    ap.add_argument("--patience", type=int, default=100)
    ap.add_argument("--weights", type=Path, help="start from these weights (a run's last.pt: a second "
                    "phase, e.g. a short fine-tune without mosaic) instead of yolo11n.yaml's random ones")
    ap.add_argument("--optimizer", default="auto", help="ultralytics' optimizer (auto: AdamW for short runs)")
    ap.add_argument("--lr0", type=float, help="initial learning rate (default: ultralytics' choice)")
    ap.add_argument("--lrf", type=float, default=0.01, help="final learning rate, a fraction of lr0")
    ap.add_argument("--mosaic", type=float, default=1.0)
    ap.add_argument("--close-mosaic", type=int, default=10, help="the last N epochs without mosaic")
    ap.add_argument("--warmup-epochs", type=float, default=3.0)
    ap.add_argument("--project", type=Path, default=ROOT / "runs" / "train")
    ap.add_argument("--name", default="yolo11n-sim")
    ap.add_argument("--resume", action="store_true", help="continue the run's last.pt")
    ap.add_argument("--install", type=Path, metavar="RUN", help="only copy RUN's best.pt and report into models/")
    ap.add_argument("--model-out", type=Path, default=ROOT / "models" / "yolo11n-sim.pt")
    ap.add_argument("--report-out", type=Path, default=ROOT / "models" / "yolo11n-sim-report")
    args = ap.parse_args(argv)
    if args.install:
        install(args.install, args.model_out, args.report_out)
        return 0

    from ultralytics import YOLO
    from ultralytics.utils import torch_utils

    # ultralytics sets torch's threads to its NUM_THREADS (cores - 1: one thread on 2 cores).
    torch_utils.NUM_THREADS = max(1, args.threads)
    run = (args.project / args.name).resolve()
    t0 = time.time()
    if args.resume:
        last = run / "weights" / "last.pt"
        if not last.is_file():
            raise SystemExit(f"{last}: nothing to resume")
        model = YOLO(str(last))
        model.train(resume=True)
    else:
        data_yaml = lists(args.data, run)
        # The architecture only (random weights), or a first phase's weights.
        model = YOLO(str(args.weights) if args.weights else "yolo11n.yaml")
        extra = {"lr0": args.lr0, "optimizer": args.optimizer if args.optimizer != "auto" else None}
        model.train(
            data=str(data_yaml), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, seed=args.seed,
            deterministic=True, workers=args.workers, device=args.device, project=str(args.project.resolve()),
            name=args.name, exist_ok=True, pretrained=bool(args.weights), amp=False, plots=True,
            patience=args.patience, verbose=True, lrf=args.lrf, mosaic=args.mosaic,
            close_mosaic=args.close_mosaic, warmup_epochs=args.warmup_epochs,
            **{k: v for k, v in extra.items() if v is not None},
        )
    took = time.time() - t0
    # Time over all sessions of a resumed run: ultralytics keeps it in results.csv.
    metrics = {}
    csv = run / "results.csv"
    if csv.is_file():
        import csv as csvmod

        rows = list(csvmod.DictReader(csv.open()))
        if rows:
            last = {k.strip(): v for k, v in rows[-1].items()}
            metrics = {k: float(v) for k, v in last.items() if k.startswith("metrics/") or k in ("epoch", "time")}
    summary = {
        "command": "python " + " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "seed": args.seed, "epochs": args.epochs, "imgsz": args.imgsz, "batch": args.batch,
        "this_session_s": round(took, 1), "final": metrics, "classes": worldgen.CLASSES,
    }
    (run / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    install(run, args.model_out, args.report_out, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
