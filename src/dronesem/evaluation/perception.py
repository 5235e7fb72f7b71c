"""`dronesem eval perception`: the paper's perception figures, measured in the
simulator on renders of the paper's house, which no training ever sees
(docs/architecture.md §11).

- **detector**: mAP50 and mAP50-95 (and AP50 per class, the landing pad's
  included) of the detector on the held-out renders, labels from the
  simulator's segmentation mask (``sim.dataset``). The detector's class names
  are matched to the labels' by their canonical names (the priors' synonyms),
  so any YOLO ``.pt`` can be measured, COCO's too. Matching and AP are
  ultralytics' (IoU 0.5:0.95, ``ap_per_class``).
- **depth**: the depth network through the depth process's own conversion
  (``depth_metric.Converter``, as ``depth.conversion`` says: by default a
  metric network's own metres, a relative one's disparity with scale and shift
  fitted to the front ToF, on each held-out flight in order) against the simulator's
  depth, at the pixels 0.5-4 m away: MAE, RMSE, δ<1.25, Pearson r (per pixel,
  and over 30 bins of 0.1-3 m as the paper computed it); and against the ToF
  (the map's nearest depth in the beam against the ToF reading), with the
  ToF's own error against the truth. "Aligned per frame" says what the
  network could give with a perfect per-frame scale and shift. J_k's depth
  line (the medians of the middle band's thirds, ``thirds_ahead_m``): its
  error, and how far its change from one frame to the next is off the true
  change (what makes the LLM's input move when nothing did). What the shield
  reads from the map, against the same read from the true map: the corridor
  ahead (``corridor.nearest_in``, ``Depth.ahead_mm``) where the truth is within
  2 m, and the level scan (``corridor.scan_in``, the near memory's points)
  where the truth is within the memory's reach (1.5 m): the |error|, and the
  share the map puts ``OVER_FAR_M`` or more too far (or misses): the surfaces
  the drone would fly into.
- **sizes**: each detection (at the run-time ``detector.conf``) matched to a
  labelled object is sized as the detector process sizes it (the region depth
  of the metric map, then the paper's priors and rules), against the object's
  true size: the mean relative error of h and of the footprint's sides, per
  class (the paper: +15 %).
- **latency**: the per-stage latency (capture to publication) of a live run
  (``--live S`` listens to a running ``dronesem up``) or of a recording
  (``--record LOG``, made with ``dronesem record``).

``--json`` prints one JSON object as the last line.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..decide.structured_input import thirds_ahead_m

PAPER = {"map50": 0.6, "depth_mae_cm": 7.2, "depth_r": 0.994, "tof_mae_cm": 1.4, "size_error_pct": 15.0,
         "e2e_ms": 955.0}
DEFAULT_DATA = "runs/data/paper"
DEPTH_RANGE = (0.5, 4.0)
IOUV = np.linspace(0.5, 0.95, 10)
FRAME_DT_S = 0.25  # the held-out flights are rendered at the depth process's 4 Hz
AHEAD_WITHIN_M = 2.0  # the corridor ahead is scored where the true one is this near
OVER_FAR_M = 0.15  # a read this much farther than the truth (or none) is a surface missed


def register(subparsers) -> None:
    from ..cli import add_config_args

    p = subparsers.add_parser(
        "perception", help="detector mAP, depth error, 3D size error and latency on the held-out house",
        description="Detector mAP50 / mAP50-95, depth MAE / RMSE / delta<1.25 / Pearson r against the "
                    "simulator's depth and the ToF, 3D box size error per class, on renders of the paper's "
                    "house (held out of all training), and the per-stage latency of a live run.")
    add_config_args(p)
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"held-out renders (scripts/make_dataset.py --heldout); rendered there if missing "
                        f"(default {DEFAULT_DATA})")
    p.add_argument("--detector", help="a YOLO .pt (default: the config's detector.model, resolved for mode sim)")
    p.add_argument("--depth", help="a Depth Anything folder (default: the config's depth.model, mode sim)")
    p.add_argument("--frames", type=int, default=0, help="only the first N frames (0: all)")
    p.add_argument("--no-detector", action="store_true", help="skip the detector and the sizes")
    p.add_argument("--no-depth", action="store_true", help="skip the depth network (sizes use the true depth)")
    p.add_argument("--surface", choices=("net", "truth"), default="net",
                   help="where depth.geometry's floor and wall labels come from: the surface network "
                        "(depth.surface_model, as the depth process) or the renderer's (the method's bound)")
    p.add_argument("--live", type=float, default=0.0, metavar="S",
                   help="listen S seconds to a running system for the latency table")
    p.add_argument("--record", metavar="LOG", help="read the latency table from a `dronesem record` log")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=cmd_perception)


# --- detector ------------------------------------------------------------------------------------
def _xyxy(boxes: np.ndarray, w: int, h: int) -> np.ndarray:
    cx, cy, bw, bh = boxes[:, 1] * w, boxes[:, 2] * h, boxes[:, 3] * w, boxes[:, 4] * h
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) IoU of xyxy boxes."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(2)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter + 1e-9)


def match(pred_cls: np.ndarray, gt_cls: np.ndarray, iou: np.ndarray) -> np.ndarray:
    """(n_pred, 10) correct at IoU 0.5:0.95, predictions in descending confidence,
    ``iou`` (n_gt, n_pred): ultralytics' greedy matching (DetectionValidator.match_predictions)."""
    correct = np.zeros((len(pred_cls), len(IOUV)), dtype=bool)
    if len(pred_cls) == 0 or len(gt_cls) == 0:
        return correct
    iou = iou * (gt_cls[:, None] == pred_cls[None, :])
    matched = np.zeros((iou.shape[0], len(IOUV)), dtype=bool)
    for j in np.flatnonzero((iou >= IOUV.min()).any(0)):
        available = np.where(matched, 0, iou[:, j, None])
        k = available.argmax(0)
        correct[j] = available[k, range(len(IOUV))] >= IOUV
        matched[k, range(len(IOUV))] |= correct[j]
    return correct


class Detector:
    """A YOLO .pt whose class ids are mapped to the labels' by canonical name."""

    def __init__(self, path: str | Path, names: list[str], priors, imgsz: int = 320, threads: int = 0):
        import os

        os.environ.setdefault("YOLO_OFFLINE", "1")
        os.environ.setdefault("YOLO_AUTOINSTALL", "0")
        from ultralytics import YOLO

        from .. import models
        from ..perception.depth_node import set_threads

        set_threads(threads)

        try:
            self.model = YOLO(str(path))
        except Exception as e:  # ultralytics raises many kinds for a bad file
            raise models.ModelLoadError("detector", f"detector model {path} cannot be loaded as YOLO weights: "
                                        f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from e
        self.imgsz = imgsz
        want = {priors.canonical(n): i for i, n in enumerate(names)}
        self.to_label = {int(k): want.get(priors.canonical(v)) for k, v in self.model.names.items()}
        self.names = dict(self.model.names)

    def __call__(self, paths: list[str], conf: float, iou: float = 0.7):
        out = []
        for r in self.model.predict(paths, imgsz=self.imgsz, conf=conf, iou=iou, max_det=100, verbose=False,
                                    device="cpu"):
            b = r.boxes
            xyxy = b.xyxy.cpu().numpy() if b is not None else np.zeros((0, 4))
            sc = b.conf.cpu().numpy() if b is not None else np.zeros(0)
            cls = b.cls.cpu().numpy().astype(int) if b is not None else np.zeros(0, int)
            lab = np.array([self.to_label.get(int(c)) if self.to_label.get(int(c)) is not None else -1 for c in cls],
                           dtype=int)
            keep = lab >= 0
            out.append((xyxy[keep], sc[keep], lab[keep], [self.names[int(c)] for c in cls[keep]]))
        return out


def eval_detector(det: Detector, items, names: list[str], conf: float = 0.001, batch: int = 16) -> dict:
    import cv2
    from ultralytics.utils.metrics import ap_per_class

    tps, confs, pcls, tcls = [], [], [], []
    for i in range(0, len(items), batch):
        chunk = items[i:i + batch]
        preds = det([str(it.image) for it in chunk], conf)
        for it, (xyxy, sc, lab, _) in zip(chunk, preds):
            h, w = cv2.imread(str(it.image)).shape[:2]
            gt = _xyxy(it.boxes, w, h)
            gc = it.boxes[:, 0].astype(int)
            order = np.argsort(-sc)
            xyxy, sc, lab = xyxy[order], sc[order], lab[order]
            tps.append(match(lab, gc, box_iou(gt, xyxy)))
            confs.append(sc)
            pcls.append(lab)
            tcls.append(gc)
    tp = np.concatenate(tps) if tps else np.zeros((0, 10), bool)
    res = ap_per_class(tp, np.concatenate(confs), np.concatenate(pcls), np.concatenate(tcls),
                       names={i: n for i, n in enumerate(names)})
    p, r, ap, classes = res[2], res[3], res[5], res[6]
    counts = np.bincount(np.concatenate(tcls), minlength=len(names)) if tcls else np.zeros(len(names), int)
    per_class = {names[c]: {"ap50": round(float(ap[k, 0]), 4), "ap50_95": round(float(ap[k].mean()), 4),
                            "p": round(float(p[k]), 4), "r": round(float(r[k]), 4), "n": int(counts[c])}
                 for k, c in enumerate(classes)}
    return {"images": len(items), "instances": int(counts.sum()),
            "map50": round(float(ap[:, 0].mean()), 4) if len(classes) else 0.0,
            "map50_95": round(float(ap.mean()), 4) if len(classes) else 0.0, "per_class": per_class}


# --- depth -------------------------------------------------------------------------------------------
class _Acc:
    """Running sums for MAE, RMSE, delta<1.25 and Pearson r of (prediction, truth)."""

    def __init__(self):
        self.n = 0
        self.abs = self.sq = self.delta = 0.0
        self.sx = self.sy = self.sxx = self.syy = self.sxy = 0.0
        self.bins: dict[int, list[float]] = {}

    def add(self, pred: np.ndarray, true: np.ndarray) -> None:
        pred, true = np.asarray(pred, np.float64).ravel(), np.asarray(true, np.float64).ravel()
        if pred.size == 0:
            return
        e = pred - true
        self.n += pred.size
        self.abs += float(np.abs(e).sum())
        self.sq += float((e * e).sum())
        self.delta += float((np.maximum(pred / true, true / np.maximum(pred, 1e-9)) < 1.25).sum())
        self.sx += float(pred.sum())
        self.sy += float(true.sum())
        self.sxx += float((pred * pred).sum())
        self.syy += float((true * true).sum())
        self.sxy += float((pred * true).sum())
        # The paper's r: 30 bins of the true depth from 0.1 to 3 m, the mean prediction per bin.
        k = np.floor((true - 0.1) / (2.9 / 30)).astype(int)
        ok = (k >= 0) & (k < 30)
        for b in np.unique(k[ok]):
            s = self.bins.setdefault(int(b), [0.0, 0.0, 0])
            sel = k == b
            s[0] += float(pred[sel].sum())
            s[1] += float(true[sel].sum())
            s[2] += int(sel.sum())

    def result(self) -> dict:
        if self.n == 0:
            return {"n": 0}
        n = self.n
        cov = self.sxy / n - (self.sx / n) * (self.sy / n)
        vx, vy = self.sxx / n - (self.sx / n) ** 2, self.syy / n - (self.sy / n) ** 2
        r = cov / math.sqrt(vx * vy) if vx > 0 and vy > 0 else float("nan")
        out = {"n": n, "mae_cm": round(100 * self.abs / n, 2), "rmse_cm": round(100 * math.sqrt(self.sq / n), 2),
               "delta_1_25": round(self.delta / n, 4), "pearson_r": round(r, 4)}
        if len(self.bins) >= 3:
            bp = np.array([v[0] / v[2] for v in self.bins.values()])
            bt = np.array([v[1] / v[2] for v in self.bins.values()])
            out["pearson_r_30_bins"] = round(float(np.corrcoef(bp, bt)[0, 1]), 4)
        return out


class _Parts:
    """The error split by a label per pixel: each label's share of the pixels, |error|,
    mean error, and its part of the whole MAE (the parts add up to it)."""

    def __init__(self):
        self.sums: dict[str, list[float]] = {}
        self.order: list[str] = []

    def add(self, labels: np.ndarray, names, err: np.ndarray) -> None:
        """``labels``: each pixel's index into ``names`` (all below ``len(names)``)."""
        self.order = self.order or list(names)
        counts = np.bincount(labels, minlength=len(names))
        abs_sums = np.bincount(labels, weights=np.abs(err), minlength=len(names))
        sums = np.bincount(labels, weights=err, minlength=len(names))
        for k in np.flatnonzero(counts):
            s = self.sums.setdefault(names[k], [0, 0.0, 0.0])
            s[0] += int(counts[k])
            s[1] += float(abs_sums[k])
            s[2] += float(sums[k])

    def result(self) -> dict:
        total = sum(v[0] for v in self.sums.values())
        return {name: {"share": round(n / total, 4), "mae_cm": round(100 * a / n, 2), "bias_cm": round(100 * e / n, 2),
                       "part_cm": round(100 * a / total, 2)}
                for name, (n, a, e) in sorted(self.sums.items(), key=lambda kv: self.order.index(kv[0]))} if total else {}


# The true distance bands of the depth error by range.
RANGE_EDGES_M = (0.5, 1.0, 2.0, 3.0, 4.0)
RANGE_NAMES = tuple(f"{a:g}-{b:g} m" for a, b in zip(RANGE_EDGES_M, RANGE_EDGES_M[1:]))


def _aligned(raw: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The raw disparity with the least-squares scale and shift to 1 / truth of this frame."""
    from ..perception import depth_metric

    d, y = raw[valid].astype(np.float64), 1.0 / gt[valid].astype(np.float64)
    A = np.stack([d, np.ones_like(d)], 1)
    (s, t), *_ = np.linalg.lstsq(A, y, rcond=None)
    return depth_metric.disparity_to_metres(raw, s, t)


class _Reads:
    """Errors of one thing the shield reads from the map (pred - truth, m; None: not seen)."""

    def __init__(self):
        self.err: list[float] = []
        self.missed = 0

    def add(self, pred: float | None, true: float) -> None:
        if pred is None:
            self.missed += 1
        else:
            self.err.append(pred - true)

    def result(self) -> dict:
        n = len(self.err) + self.missed
        if n == 0:
            return {"n": 0}
        e = np.array(self.err)
        over = int((e >= OVER_FAR_M).sum()) + self.missed
        return {"n": n, "mae_cm": round(100 * float(np.abs(e).mean()), 2) if e.size else None,
                "bias_cm": round(100 * float(e.mean()), 2) if e.size else None,
                "over_far_share": round(over / n, 4), "missed": self.missed}


def shield_reads(metres: np.ndarray, gt: np.ndarray, K: np.ndarray, pitch_deg: float, cfg: dict,
                 ahead: _Reads, scan: _Reads) -> None:
    """The corridor ahead and the level scan of the map and of the true map, as the
    depth process computes them (perception/corridor.py), added to ``ahead`` / ``scan``."""
    from ..decide.near_memory import REACH_M
    from ..perception import corridor

    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    width_mm, height_mm = corridor.corridor_mm(cfg)
    pts = corridor.level_points(metres, fx, fy, cx, cy, pitch_deg)
    true_pts = corridor.level_points(gt.astype(np.float32), fx, fy, cx, cy, pitch_deg)
    if width_mm > 0:
        t = corridor.nearest_in(true_pts, width_mm / 1000.0, height_mm / 1000.0)
        if t is not None and t[0] <= AHEAD_WITHIN_M:
            p = corridor.nearest_in(pts, width_mm / 1000.0, height_mm / 1000.0)
            ahead.add(None if p is None else p[0], t[0])
    step = float(cfg["shield"]["scan_step_deg"])
    if step > 0:
        half = corridor.half_view_deg(metres.shape[1], fx, cx)
        h = height_mm / 1000.0
        for p, t in zip(corridor.scan_in(pts, half, h, step), corridor.scan_in(true_pts, half, h, step)):
            if t is not None and t <= REACH_M:
                scan.add(p, t)


def eval_depth(model, items, meta, cfg: dict, keep_maps: bool = False, surface=None,
               geometry: str = "none") -> tuple[dict, dict[str, np.ndarray]]:
    """The depth network through the depth process's conversion, flight by flight;
    then, with ``geometry`` on, its floor and walls put by geometry from the labels of
    ``surface`` (a SurfaceNet, or "truth": the renderer's)."""
    import cv2

    from ..perception import depth_metric, ground, surface_geometry
    from ..perception.calibration import camera_pitch_deg
    from ..sim import dataset

    dcfg = cfg["depth"]
    acc, acc_aligned, acc_tof, acc_tof_truth = _Acc(), _Acc(), _Acc(), _Acc()
    fallbacks, frames, ms = 0, 0, []
    ahead_err, ahead_jitter = [], []  # J_k's depth line: |error|, and |change - true change| per frame
    corridor_ahead, near_scan = _Reads(), _Reads()  # what the shield reads from the map
    by_surface, by_range = _Parts(), _Parts()
    no_surface = 0  # frames without a readable surface map (rendered before they were kept)
    maps: dict[str, np.ndarray] = {}
    metric = bool(getattr(model, "metric", False))
    conv = depth_metric.Converter(dcfg, metric=metric)
    cuts: list[float] = []  # the share of each map cut to the floor (depth.floor_clamp)
    placed: dict[str, list[float]] = {}  # the share of each map put by geometry, floor and wall
    for seq in dataset.iter_sequences(items, meta):
        prev = None
        conv.fit.reset()  # each held-out flight starts without a fit, as the depth process does
        floor = ground.FloorWindow.from_config(cfg)  # ... and without down readings
        for k, it in enumerate(seq):
            m = meta.get(it.name, {})
            bgr = cv2.imread(str(it.image), cv2.IMREAD_COLOR)
            gt = dataset.read_depth_mm(it.depth)
            t0 = time.perf_counter()
            raw = model(bgr)
            ms.append((time.perf_counter() - t0) * 1000)
            h, w = raw.shape
            fx, fy, cx, cy = m.get("K", [w / 2, w / 2, w / 2, h / 2])
            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            pitch = float(m.get("pitch_deg", camera_pitch_deg(cfg)))
            box = depth_metric.tof_beam_box(K, w, h, float(dcfg["tof_fov_deg"]), pitch, float(dcfg["tof_vfov_deg"]))
            off_f, off_u = float(m.get("offset_fwd_m", dcfg["tof_offset_fwd_m"])), float(
                m.get("offset_up_m", dcfg["tof_offset_up_m"]))
            tof = m.get("tof_front_m")
            z_tof = depth_metric.tof_camera_z(tof, off_f, off_u, pitch) if tof else None
            disp = conv.disparity(raw)
            md = conv.convert(raw, box, z_tof, k * FRAME_DT_S, disp=disp)
            fallbacks += bool(md.note)
            metres = md.metres
            if m.get("tof_down_m"):
                floor.add(k * FRAME_DT_S, int(round(float(m["tof_down_m"]) * 1000)))
            height = floor.height_m(k * FRAME_DT_S)  # the camera over the floor, for the clamp and the geometry
            if dcfg["floor_clamp"]:
                metres, cut = ground.clamp_at_height(metres, fy, cy, height, pitch)
                if cut is not None:
                    cuts.append(cut)
            if geometry != "none" and height is not None:
                if surface == "truth":
                    labels = dataset.read_surface(it.surface, gt.shape) if it.surface is not None else None
                else:
                    labels = surface(bgr, metres.shape, float(dcfg["surface_min_prob"]))
                if labels is not None:
                    metres, shares = surface_geometry.apply(metres, labels, K, w, h, height, pitch, geometry)
                    if shares:
                        for key_, v_ in shares.items():
                            placed.setdefault(key_, []).append(v_)
            if keep_maps:
                maps[it.name] = metres
            valid = (gt >= DEPTH_RANGE[0]) & (gt <= DEPTH_RANGE[1])
            frames += 1
            now = (thirds_ahead_m(metres), thirds_ahead_m(gt.astype(np.float32)))
            for p_, g_ in zip(*now):
                if p_ is not None and g_ is not None:
                    ahead_err.append(abs(p_ - g_))
            if prev is not None:
                for p1, g1, p0, g0 in zip(*now, *prev):
                    if None not in (p1, g1, p0, g0):
                        ahead_jitter.append(abs((p1 - p0) - (g1 - g0)))
            prev = now
            shield_reads(metres, gt, K, pitch, cfg, corridor_ahead, near_scan)
            if valid.sum() < 10:
                continue
            got, true = metres[valid], gt[valid]
            acc.add(got, true)
            err = got - true
            by_range.add(np.digitize(true, RANGE_EDGES_M[1:-1]), RANGE_NAMES, err)
            surf = dataset.read_surface(it.surface, gt.shape) if it.surface is not None else None
            if surf is None:
                no_surface += 1
            else:
                by_surface.add(surf[valid], dataset.SURFACES, err)
            acc_aligned.add(_aligned(disp, gt, valid)[valid], true)
            if z_tof is not None:
                near = depth_metric.beam_disparity(-metres, box, float(dcfg["tof_percentile"]))
                if near is not None:
                    acc_tof.add(np.array([-near]), np.array([z_tof]))
            true_tof = m.get("tof_front_true_m")
            if tof and true_tof:
                acc_tof_truth.add(np.array([tof]), np.array([true_tof]))
    return {
        "frames": frames, "range_m": list(DEPTH_RANGE), "conversion": conv.conversion,
        "head": "metric" if metric else "relative", "tof_fit_fallback_frames": fallbacks,
        "floor_clamp": bool(dcfg["floor_clamp"]),
        "floor_cut_share": round(float(np.mean(cuts)), 4) if cuts else None,
        "geometry": {"mode": geometry, "surface": None if geometry == "none" else
                     ("truth" if surface == "truth" else getattr(surface, "path", "net")),
                     **{f"{k_}_share": round(float(np.mean(v_)), 4) for k_, v_ in placed.items()}},
        "ms_per_frame": round(float(np.median(ms)), 1) if ms else None,
        "vs_truth": acc.result(), "vs_truth_aligned_per_frame": acc_aligned.result(),
        "vs_tof": acc_tof.result(), "tof_vs_truth": acc_tof_truth.result(),
        "ahead_line": {"mae_cm": round(100 * float(np.mean(ahead_err)), 2) if ahead_err else None,
                       "jitter_cm": round(100 * float(np.mean(ahead_jitter)), 2) if ahead_jitter else None,
                       "n": len(ahead_err)},
        "corridor_ahead": corridor_ahead.result(), "near_scan": near_scan.result(),
        "by_range": by_range.result(), "by_surface": by_surface.result(), "frames_without_surface": no_surface,
    }, maps


# --- sizes -------------------------------------------------------------------------------------------
def eval_sizes(det: Detector | None, items, meta, names, priors, conf: float,
               depth_maps: dict[str, np.ndarray] | None, config: dict | None = None) -> dict:
    """Per class: the relative error of h and of the footprint's sides of each matched detection,
    sized as the detector process sizes it (region median of the metric map, or its floor
    contact as ``detector.ground_contact`` says, then the priors and rules); and the distance
    each is placed at against the median true depth of the object's visible pixels."""

    from ..config import defaults
    from ..perception import depth_metric, ground
    from ..perception.calibration import camera_pitch_deg
    from ..perception.geometry import estimate_box
    from ..sim import dataset, worldgen

    cfg = config or defaults()
    # As the detector process decides it: the simulator's true map is the depth stand-in.
    use_floor = ground.applies(cfg["detector"]["ground_contact"], network_depth=depth_maps is not None)
    min_ratio = float(cfg["detector"]["ground_min_ratio"])
    cam_over_tof = float(cfg["camera"]["height_over_down_tof_m"])
    down_rad = math.radians(camera_pitch_deg({**cfg, "mode": "sim"}))
    errs: dict[str, list[list[float]]] = {}
    dists: dict[str, list[tuple[float, float, float, bool]]] = {}  # (true, region, placed, by floor)
    for i in range(0, len(items), 16):
        chunk = items[i:i + 16]
        preds = det([str(it.image) for it in chunk], conf) if det is not None else [None] * len(chunk)
        for it, pred in zip(chunk, preds):
            m = meta.get(it.name, {})
            objs = m.get("objects")
            if not objs or len(objs) != len(it.boxes):
                continue
            depth = depth_maps.get(it.name) if depth_maps else None
            if depth is None:
                depth = dataset.read_depth_mm(it.depth)
            h, w = depth.shape
            gt = _xyxy(it.boxes, w, h)
            gc = it.boxes[:, 0].astype(int)
            if pred is None:  # the true boxes: the sizing rules alone
                xyxy, lab, cls_names = gt, gc, [names[c] for c in gc]
                pairs = [(k, k) for k in range(len(gt))]
            else:
                xyxy, sc, lab, cls_names = pred
                iou = box_iou(gt, xyxy) * (gc[:, None] == lab[None, :])
                pairs = []
                used: set[int] = set()
                for j in np.argsort(-sc):
                    if iou.shape[0] == 0:
                        break
                    g = int(iou[:, j].argmax())
                    if iou[g, j] >= 0.5 and g not in used:
                        used.add(g)
                        pairs.append((g, int(j)))
            fx, fy, cx, cy = m.get("K", [w / 2, w / 2, w / 2, h / 2])
            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            down = m.get("tof_down_m")
            view = ground.FloorView(down + cam_over_tof, down_rad) if use_floor and down else None
            for g, j in pairs:
                true = objs[g]
                zr = depth_metric.region_value(depth, xyxy[j], "median")
                (z,), (src,) = ground.fuse_boxes([xyxy[j]], [cls_names[j]], [zr], fy, cy, h, view, min_ratio)
                if not (math.isfinite(z) and z > 0):
                    continue
                if true.get("z_m"):
                    dists.setdefault(names[gc[g]], []).append((true["z_m"], zr, z, src == "floor"))
                if worldgen.class_index(true["class"]) == worldgen.class_index(worldgen.PAD_CLASS):
                    continue  # a flat panel: no height to compare
                est = estimate_box(xyxy[j], cls_names[j], z, K, priors).dims
                th, tw, tl = true["dims"]
                e_h = (est[0] - th) / th
                ef = sorted(est[1:3])
                tf = sorted([tw, tl])
                e_s = (ef[0] - tf[0]) / tf[0]
                e_l = (ef[1] - tf[1]) / tf[1]
                errs.setdefault(names[gc[g]], []).append([e_h, e_s, e_l])
    out = {}
    allv = []
    for c, v in sorted(errs.items()):
        a = np.array(v)
        allv.append(a)
        out[c] = {"n": len(a), "h_pct": round(100 * float(a[:, 0].mean()), 1),
                  "short_side_pct": round(100 * float(a[:, 1].mean()), 1),
                  "long_side_pct": round(100 * float(a[:, 2].mean()), 1),
                  "mean_pct": round(100 * float(a.mean()), 1), "mean_abs_pct": round(100 * float(np.abs(a).mean()), 1),
                  "rule": priors.rule(c)}
    a = np.concatenate(allv) if allv else np.zeros((0, 3))
    total = {"n": len(a), "mean_pct": round(100 * float(a.mean()), 1) if len(a) else None,
             "mean_abs_pct": round(100 * float(np.abs(a).mean()), 1) if len(a) else None}
    return {"per_class": out, "all": total, "distance": _distance_table(dists, use_floor)}


def _distance_table(dists: dict[str, list[tuple[float, float, float, bool]]], use_floor: bool) -> dict:
    """Per class and over all: the mean |error| and the mean error (m, + = too far) of the
    region depth and of the distance each box was placed at, and the share placed by the floor."""
    def row(v):
        a = np.array([x[:3] for x in v], dtype=np.float64)
        ok = np.isfinite(a[:, 1])
        er, ep = a[ok, 1] - a[ok, 0], a[:, 2] - a[:, 0]
        return {"n": len(a), "true_median_m": round(float(np.median(a[:, 0])), 2),
                "region_mae_m": round(float(np.abs(er).mean()), 3) if ok.any() else None,
                "region_bias_m": round(float(er.mean()), 3) if ok.any() else None,
                "placed_mae_m": round(float(np.abs(ep).mean()), 3), "placed_bias_m": round(float(ep.mean()), 3),
                "floor_share": round(float(np.mean([x[3] for x in v])), 2)}
    allv = [x for v in dists.values() for x in v]
    return {"floor_contact": use_floor, "per_class": {c: row(v) for c, v in sorted(dists.items())},
            "all": row(allv) if allv else None}


# --- latency -----------------------------------------------------------------------------------------
STAGES = [("frames", "camera: capture to frame"), ("depth", "depth: capture to depth map"),
          ("detections", "detector: capture to detections"), ("scene.vlm", "VLM: one description"),
          ("scene", "scene: capture to scene"), ("commands.llm", "LLM: one decision"),
          ("commands.e2e", "end to end: capture to command")]


def latency_live(config: dict, seconds: float) -> dict:
    from ..api.state import BusState

    state = BusState(config, window_s=max(seconds, 1.0) + 5, max_samples=100000).start()
    try:
        time.sleep(seconds)
        summary = state.latency_summary()
    finally:
        state.stop()
    return {"source": f"live, {seconds:g} s", "stages": summary}


def latency_record(path: str) -> dict:
    from ..api.state import LatencyTracker
    from ..recording import messages

    tr = LatencyTracker(max_samples=10**6, window_s=1e12)
    last = 0.0
    for t, topic, msg in messages(path):
        tr.add_message(topic, msg, now=t)
        last = max(last, t)
    return {"source": f"recording {path}", "stages": tr.summary(now=last)}


# --- the command -----------------------------------------------------------------------------------
def _ensure_data(root: Path, log) -> None:
    if (root / "images" / "val").is_dir():
        return
    from ..sim import dataset
    from ..sim.world import load_floor_plan

    log(f"{root}: no held-out renders; rendering 40 flights of 15 frames through the paper's house")
    plan = load_floor_plan("configs/world.yaml")
    for k in range(40):
        poses = dataset.walk_poses(plan, np.random.default_rng([0, k, 7]), 15)
        dataset.render_plan(plan, root, "val", f"paper_s{k:03d}", poses, seed=k, sequence=k)
    dataset.write_data_yaml(root, ["val"])


def _geometry(config: dict, surface_source: str, log) -> tuple[str, object]:
    """depth.geometry as the depth process resolves it, and the labels' source."""
    from .. import models
    from ..perception.surface_geometry import mode_for
    from ..perception.surface_net import SurfaceNet

    geometry = mode_for(str(config["depth"]["geometry"]), sim=True)
    if geometry == "none" or surface_source == "truth":
        return geometry, "truth"
    st = models.status(config, "depth_surface")
    if st.in_use != "model":
        log(f"depth.geometry {geometry}, but no surface network ({st.note or st.path}): the depth network's map")
        return "none", None
    log(f"surface network {st.path}")
    return geometry, SurfaceNet(st.path, int(config["depth"]["threads"]))


def evaluate(config: dict, data: str | Path, detector: str | None = None, depth: str | None = None,
             frames: int = 0, do_detector: bool = True, do_depth: bool = True, live_s: float = 0.0,
             record: str | None = None, log=print, surface_source: str = "net") -> dict:
    from .. import models
    from ..config import resolve_path
    from ..perception.priors import Priors
    from ..sim import dataset, worldgen

    root = resolve_path(str(data))
    _ensure_data(root, log)
    items, bad = dataset.check_split(root, "val", need_depth=True, log=log)
    if frames:
        items = items[:frames]
    meta = dataset.read_meta(root, "val")
    names = worldgen.CLASSES
    priors = Priors.load(config["calibration"]["priors"])
    out: dict[str, Any] = {"data": str(root), "frames": len(items), "skipped": len(bad), "paper": PAPER}

    det = None
    if do_detector:
        path = detector or str(resolve_path(models.configured_path(config, "detector", mode="sim")))
        det = Detector(path, names, priors, int(config["detector"]["imgsz"]), int(config["detector"]["threads"]))
        log(f"detector {path} on {len(items)} frames")
        out["detector"] = {"model": str(path), **eval_detector(det, items, names)}
    maps = None
    if do_depth:
        path = depth or str(resolve_path(models.configured_path(config, "depth", mode="sim")))
        from ..perception.depth_node import DepthAnything

        log(f"depth {path} on {len(items)} frames")
        model = DepthAnything(path, int(config["depth"]["input_size"]), "cpu", int(config["depth"]["threads"]))
        geometry, surface = _geometry(config, surface_source, log)
        res, maps = eval_depth(model, items, meta, config, keep_maps=True, surface=surface, geometry=geometry)
        out["depth"] = {"model": str(path), "input_size": int(config["depth"]["input_size"]), **res}
    out["sizes"] = {"depth": f"network, {out['depth']['conversion']}" if maps else "simulator truth",
                    "boxes": "detector" if det is not None else "true boxes",
                    **eval_sizes(det, items, meta, names, priors, float(config["detector"]["conf"]), maps,
                                 config)}
    if record:
        out["latency"] = latency_record(record)
    elif live_s > 0:
        out["latency"] = latency_live(config, live_s)
    else:
        out["latency"] = {"source": None, "stages": {},
                          "note": "no live run: pass --live S while `dronesem up` runs, or --record LOG"}
    return out


def format_table(r: dict) -> str:
    lines = [f"held-out renders of the paper's house: {r['data']} ({r['frames']} frames, {r['skipped']} skipped)"]
    d = r.get("detector")
    if d:
        lines += ["", f"detector {d['model']}",
                  f"  mAP50 {d['map50']:.3f}   mAP50-95 {d['map50_95']:.3f}   (paper mAP50 {PAPER['map50']})",
                  f"  {'class':<14} {'n':>5} {'AP50':>6} {'AP50-95':>8} {'P':>6} {'R':>6}"]
        for c, v in d["per_class"].items():
            lines.append(f"  {c:<14} {v['n']:>5} {v['ap50']:>6.3f} {v['ap50_95']:>8.3f} {v['p']:>6.3f} {v['r']:>6.3f}")
    dp = r.get("depth")
    if dp:
        lines += ["", f"depth {dp['model']} ({dp.get('head', 'relative')} head, conversion "
                      f"{dp.get('conversion', 'tof-fit')}, input {dp['input_size']} px, {dp['ms_per_frame']} ms/frame, "
                      f"{dp['frames']} frames, pixels {dp['range_m'][0]}-{dp['range_m'][1]} m, "
                      f"{dp['tof_fit_fallback_frames']} frames without a ToF fit)",
                  f"  {'against':<34} {'MAE cm':>7} {'RMSE cm':>8} {'d<1.25':>7} {'r':>7} {'r 30 bins':>9}"]
        g = dp.get("geometry") or {}
        if g.get("mode", "none") != "none":
            lines.insert(-1, f"  geometry {g['mode']} (labels: {g['surface']}): floor {g.get('floor_share', 0):.1%} "
                             f"and wall {g.get('wall_share', 0):.1%} of the pixels put by it, "
                             f"{g.get('extended_share', 0):.1%} on their wall's line")
        for key, label in (("vs_truth", "simulator depth (as run)"),
                           ("vs_truth_aligned_per_frame", "simulator depth (aligned per frame)"),
                           ("vs_tof", "front ToF (map at the beam)"), ("tof_vs_truth", "ToF itself vs truth")):
            v = dp[key]
            if v.get("n"):
                lines.append(f"  {label:<34} {v['mae_cm']:>7.2f} {v['rmse_cm']:>8.2f} {v['delta_1_25']:>7.3f} "
                             f"{v['pearson_r']:>7.4f} {v.get('pearson_r_30_bins', float('nan')):>9.4f}")
        al = dp.get("ahead_line") or {}
        if al.get("n"):
            lines.append(f"  J_k's depth line (medians of the middle band's thirds): |error| {al['mae_cm']:.1f} cm, "
                         f"frame-to-frame change off the true change by {al['jitter_cm']:.1f} cm")
        for key, label in ((
                "corridor_ahead", f"corridor ahead (truth within {AHEAD_WITHIN_M:g} m)"),
                ("near_scan", "level scan (truth within the near memory's reach)")):
            v = dp.get(key) or {}
            if v.get("n"):
                mae = "-" if v["mae_cm"] is None else f"{v['mae_cm']:.1f}"
                bias = "-" if v["bias_cm"] is None else f"{v['bias_cm']:+.1f}"
                lines.append(f"  {label}: |error| {mae} cm, mean {bias} cm, {100 * v['over_far_share']:.1f} % "
                             f"{100 * OVER_FAR_M:.0f} cm or more too far or missed (n {v['n']})")
        for key, label in (("by_range", "true distance"), ("by_surface", "surface")):
            parts = dp.get(key) or {}
            if parts:
                lines.append(f"  by {label} (share of pixels, |error|, mean error, part of the MAE):")
                lines += [f"    {name:<10} {100 * v['share']:5.1f} %  {v['mae_cm']:6.1f} cm  {v['bias_cm']:+6.1f} cm  "
                          f"{v['part_cm']:5.1f} cm" for name, v in parts.items()]
        if dp.get("frames_without_surface"):
            lines.append(f"  {dp['frames_without_surface']} frames have no surface map (rendered before they were "
                         "kept): delete the folder to render it again")
        lines.append(f"  (paper: MAE {PAPER['depth_mae_cm']} cm, ToF {PAPER['tof_mae_cm']} cm, r {PAPER['depth_r']})")
    s = r.get("sizes")
    if s and s["per_class"]:
        lines += ["", f"3D box sizes ({s['boxes']}, depth: {s['depth']}; mean relative error, + = too large)",
                  f"  {'class':<14} {'rule':<7} {'n':>5} {'h %':>7} {'short %':>8} {'long %':>7} {'mean %':>7} "
                  f"{'|mean| %':>8}"]
        for c, v in s["per_class"].items():
            lines.append(f"  {c:<14} {v['rule']:<7} {v['n']:>5} {v['h_pct']:>7.1f} {v['short_side_pct']:>8.1f} "
                         f"{v['long_side_pct']:>7.1f} {v['mean_pct']:>7.1f} {v['mean_abs_pct']:>8.1f}")
        a = s["all"]
        lines.append(f"  {'all':<14} {'':<7} {a['n']:>5} {'':>7} {'':>8} {'':>7} {a['mean_pct']:>7.1f} "
                     f"{a['mean_abs_pct']:>8.1f}   (paper +{PAPER['size_error_pct']:.0f} %)")
    dist = (s or {}).get("distance") or {}
    if dist.get("all"):
        how = "region depth, or the floor contact" if dist["floor_contact"] else "region depth"
        lines += ["", f"object distances (placed by: {how}; against the median true depth of the object's "
                      "visible pixels; m, + = too far)",
                  f"  {'class':<14} {'n':>5} {'true':>6} {'region |e|':>10} {'region e':>9} {'placed |e|':>10} "
                  f"{'placed e':>9} {'by floor':>8}"]
        for c, v in [*dist["per_class"].items(), ("all", dist["all"])]:
            rm = "" if v["region_mae_m"] is None else f"{v['region_mae_m']:.2f}"
            rb = "" if v["region_bias_m"] is None else f"{v['region_bias_m']:+.2f}"
            lines.append(f"  {c:<14} {v['n']:>5} {v['true_median_m']:>6.2f} {rm:>10} {rb:>9} "
                         f"{v['placed_mae_m']:>10.2f} {v['placed_bias_m']:>+9.2f} {v['floor_share']:>8.2f}")
    lat = r.get("latency", {})
    lines += ["", f"latency per stage ({lat.get('source') or lat.get('note')})"]
    st = lat.get("stages", {})
    if st:
        lines.append(f"  {'stage':<34} {'median ms':>10} {'p95 ms':>8} {'n':>6}")
        for key, label in STAGES:
            if key in st:
                v = st[key]
                lines.append(f"  {label:<34} {v['median_ms']:>10.1f} {v['p95_ms']:>8.1f} {v['n']:>6}")
        lines.append(f"  (paper: {PAPER['e2e_ms']:.0f} ms end to end)")
    return "\n".join(lines)


def cmd_perception(args) -> int:
    from ..config import load_config

    config = load_config(args.config, args.overrides)
    config = dict(config, mode="sim")
    log = (lambda m: print(m, file=sys.stderr)) if args.json else print
    try:
        r = evaluate(config, args.data, args.detector, args.depth, args.frames, not args.no_detector,
                     not args.no_depth, args.live, args.record, log=log, surface_source=args.surface)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"dronesem eval perception: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r))
    else:
        print(format_table(r))
    return 0
