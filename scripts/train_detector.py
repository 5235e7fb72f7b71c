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
train_summary.json (command, seed, time taken, final metrics) and, for a run
started from another run's weights, every phase back to the first (its
command, seed, epochs, time; its results.csv as results-<run>.csv; phases.png
plots them all). Paths of this machine in the weights and the report are
written relative to the repository.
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


def lists(data: Path | list[Path], run: Path) -> Path:
    """Check the datasets and write the image lists (every dataset's frames of a
    split in one list) and the data yaml ultralytics reads."""
    import yaml

    roots = [data] if isinstance(data, Path) else list(data)
    run.mkdir(parents=True, exist_ok=True)
    out = {"path": str(roots[0].resolve()), "names": {i: n for i, n in enumerate(worldgen.CLASSES)}}
    for split in ("train", "val"):
        images = []
        for root in roots:
            good, bad = dataset.check_split(root, split)
            print(f"{root} {split}: {len(good)} frames, {len(bad)} corrupt files skipped", flush=True)
            if not good:
                raise SystemExit(f"{root}: no readable frames in split {split!r}")
            images += [f"{it.image.resolve()}\n" for it in good]
        lst = run / f"{split}.txt"
        lst.write_text("".join(images))
        out[split] = str(lst.resolve())
    y = run / "data.yaml"
    y.write_text(yaml.safe_dump(out, sort_keys=False))
    return y


def rel(v):
    """Paths of this machine in the run's files, as paths relative to the repository."""
    if isinstance(v, str) and v.startswith(str(ROOT)):
        return os.path.relpath(v, ROOT)
    if isinstance(v, dict):
        return {k: rel(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(rel(x) for x in v)
    return v


def session_time_s(rows: list[dict]) -> float:
    """Training time of a run from ultralytics' results.csv: its ``time`` column is
    cumulative within a session and starts again at each --resume."""
    total, last = 0.0, 0.0
    for r in rows:
        t = float(r.get("time") or 0)
        if t < last:
            total += last
        last = t
    return total + last


def results_rows(run: Path) -> list[dict]:
    f = run / "results.csv"
    return csv_rows(f.read_text()) if f.is_file() else []


def phases(run: Path) -> list[dict]:
    """The run and the runs whose weights it started from, first phase first: per phase
    its command (train_summary.json; a run that was interrupted has none), seed, start,
    epochs, time and the last epoch's metrics on the generated val split."""
    import yaml

    out, seen = [], set()
    while run is not None and run.resolve() not in seen and (run / "args.yaml").is_file():
        seen.add(run.resolve())
        args = yaml.safe_load((run / "args.yaml").read_text())
        rows = results_rows(run)
        summ = json.loads((run / "train_summary.json").read_text()) if (run / "train_summary.json").is_file() else {}
        last = rows[-1] if rows else {}
        start = "yolo11n.yaml (random weights)" if not args.get("pretrained") else rel(str(args.get("model")))
        cmd = summ.get("command")
        if cmd and cmd.startswith("python train_detector.py"):  # as the first version of this script wrote it
            cmd = cmd.replace("python train_detector.py", "python scripts/train_detector.py", 1)
        if not cmd:  # a run stopped before its end writes no summary: its name and length, from args.yaml
            cmd = (f"python scripts/train_detector.py --name {run.name} --epochs {args.get('epochs')} "
                   f"(stopped after {len(rows)} epochs; the hyperparameters below are ultralytics' record)")
        out.append({
            "run": rel(str(run.resolve())), "command": cmd, "start": start,
            "seed": args.get("seed"), "epochs_done": len(rows), "epochs_planned": args.get("epochs"),
            "took_s": round(session_time_s(rows), 1),
            "hyperparameters": {k: args.get(k) for k in ("imgsz", "batch", "optimizer", "lr0", "lrf", "mosaic",
                                                          "close_mosaic", "warmup_epochs", "deterministic")},
            "final_val": {k: float(v) for k, v in last.items() if k.startswith("metrics/")},
        })
        nxt = None
        if args.get("pretrained") and args.get("model"):
            w = Path(str(args["model"]))
            w = w if w.is_absolute() else ROOT / w
            if w.parent.name == "weights":
                nxt = w.parent.parent
        run = nxt
    return out[::-1]


def installed_phases(ph: list[dict], model_out: Path,
                     report_out: Path) -> tuple[list[dict], dict[str, str]]:
    """A run started from the installed weights continues the phases of the installed
    report: those phases (its train_summary.json) and their results.csv texts by run
    name, read before the report is replaced; nothing for a run started elsewhere."""
    summary_file = report_out / "train_summary.json"
    if not ph or ph[0]["start"] != rel(str(model_out.resolve())) or not summary_file.is_file():
        return [], {}
    recorded = json.loads(summary_file.read_text()).get("phases") or []
    # A run installed before (while it went on) is one of the new phases, not an earlier one.
    now = {Path(p["run"]).name for p in ph}
    earlier, texts = [], {}
    for i, p in enumerate(recorded):
        name = Path(p["run"]).name
        if name in now:
            continue
        earlier.append(p)
        f = report_out / f"results-{name}.csv"
        if not f.is_file() and i == len(recorded) - 1:  # the last phase's is results.csv
            f = report_out / "results.csv"
        if f.is_file():
            texts[name] = f.read_text()
    return earlier, texts


def csv_rows(text: str) -> list[dict]:
    """ultralytics' results.csv text as rows, its padded column names and values stripped."""
    import csv
    import io

    return [{k.strip(): v.strip() for k, v in r.items()} for r in csv.DictReader(io.StringIO(text))]


def plot_phases(series: list[tuple[str, list[dict]]], out: Path) -> None:
    """mAP50 / mAP50-95 on the generated val split and the training losses over the
    epochs of every phase (name, results.csv rows), one after the other."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    e0 = 0
    for name, rows in series:
        if not rows:
            continue
        ep = [e0 + i + 1 for i in range(len(rows))]
        a.plot(ep, [float(r["metrics/mAP50(B)"]) for r in rows], "o-", label=f"mAP50 ({name})")
        a.plot(ep, [float(r["metrics/mAP50-95(B)"]) for r in rows], "s--", label=f"mAP50-95 ({name})")
        for k in ("train/box_loss", "train/cls_loss", "train/dfl_loss"):
            b.plot(ep, [float(r[k]) for r in rows], label=f"{k.split('/')[1]} ({name})")
        if e0:
            for ax in (a, b):
                ax.axvline(e0 + 0.5, color="grey", lw=0.8)
        e0 = ep[-1]
    a.set(xlabel="epoch", ylabel="generated val split", title="YOLO11n: validation mAP")
    b.set(xlabel="epoch", ylabel="loss", title="training losses")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def install(run: Path, model_out: Path, report_out: Path, summary: dict | None = None) -> None:
    """Copy the run's best.pt (its paths made relative to the repository) and ultralytics'
    report, with every phase's results.csv, a plot over all phases and train_summary.json."""
    import torch
    import yaml

    run = run.resolve()
    best = run / "weights" / "best.pt"
    if not best.is_file():
        raise SystemExit(f"{best}: no best.pt; is {run} a finished ultralytics run?")
    ckpt = torch.load(best, map_location="cpu", weights_only=False)
    if ckpt.get("optimizer") is not None:
        # A run stopped before its end: its best epoch as ultralytics ships a finished one
        # (the EMA weights in half precision, no optimizer state).
        import tempfile

        from ultralytics.utils.torch_utils import strip_optimizer

        with tempfile.TemporaryDirectory() as tmp:
            stripped = Path(tmp) / "best.pt"
            strip_optimizer(str(best), str(stripped))
            ckpt = torch.load(stripped, map_location="cpu", weights_only=False)
        print(f"{rel(str(best))}: a run stopped before its end (epoch {len(results_rows(run))} of its "
              f"results); its best epoch without the optimizer state")
    for k in ("train_args", "git"):
        if k in ckpt:
            ckpt[k] = rel(ckpt[k])
    for k in ("model", "ema"):  # the model keeps the training arguments too
        m = ckpt.get(k)
        if getattr(m, "args", None) is not None:
            m.args = rel(dict(m.args))
        if isinstance(getattr(m, "pt_path", None), str):
            m.pt_path = rel(m.pt_path)
    ph = phases(run)
    earlier, earlier_rows = installed_phases(ph, model_out, report_out)
    model_out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, model_out)
    if report_out.exists():
        shutil.rmtree(report_out)
    report_out.mkdir(parents=True)
    for f in REPORT_FILES:
        if (run / f).is_file():
            shutil.copyfile(run / f, report_out / f)
    if (run / "args.yaml").is_file():
        args = rel(yaml.safe_load((run / "args.yaml").read_text()))
        (report_out / "args.yaml").write_text(yaml.safe_dump(args, sort_keys=False))
    if summary is None and (run / "train_summary.json").is_file():
        summary = json.loads((run / "train_summary.json").read_text())
    summary = rel(dict(summary or {}))
    runs = [ROOT / p["run"] for p in ph]
    for r in runs[:-1]:  # the earlier phases' per-epoch results beside the last one's results.csv
        if (r / "results.csv").is_file():
            shutil.copyfile(r / "results.csv", report_out / f"results-{r.name}.csv")
    for name, text in earlier_rows.items():
        (report_out / f"results-{name}.csv").write_text(text)
    series = [(name, csv_rows(text)) for name, text in earlier_rows.items()]
    series += [(r.name, results_rows(r)) for r in runs]
    plot_phases(series, report_out / "phases.png")
    ph = earlier + ph
    summary["phases"] = ph
    summary["took_s_all_phases"] = round(sum(p["took_s"] for p in ph), 1)
    (report_out / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"installed {rel(str(model_out.resolve()))} ({model_out.stat().st_size / 1e6:.1f} MB) and "
          f"{rel(str(report_out.resolve()))}/ ({len(ph)} phase{'s' if len(ph) != 1 else ''})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, nargs="+", default=[ROOT / "runs" / "data" / "sim"],
                    help="dataset folders (make_dataset.py); several are trained on together")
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
        "command": "python " + " ".join(rel(str(Path(a).resolve())) if Path(a).is_absolute() else a
                                         for a in sys.argv),
        "seed": args.seed, "epochs": args.epochs, "imgsz": args.imgsz, "batch": args.batch,
        "this_session_s": round(took, 1), "final": metrics, "classes": worldgen.CLASSES,
    }
    (run / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    install(run, args.model_out, args.report_out, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
