"""The painted panels of the window. Each keeps the newest data it was given
and paints it; ``set_stale(age_s)`` greys it with "stale 3.2 s" (None: fresh)."""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Iterable

import numpy as np
from PyQt6.QtCore import QPointF, QRectF, Qt
from PyQt6.QtGui import QBrush, QColor, QFont, QImage, QPainter, QPen, QPolygonF
from PyQt6.QtWidgets import QSizePolicy, QWidget

from ..messages import TOF_SIDES

try:  # the perception helper's corner order; the same order restated if absent
    from ..perception.geometry import EDGES, box_corners
except ImportError:  # pragma: no cover
    EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
             (0, 4), (1, 5), (2, 6), (3, 7))
    box_corners = None

BG = QColor(24, 26, 30)
FG = QColor(225, 228, 232)
DIM = QColor(130, 134, 140)
GRID = QColor(60, 64, 70)
BREACH = QColor(230, 50, 50)
WARN = QColor(240, 170, 40)
OK = QColor(70, 170, 230)
ENVELOPE = QColor(240, 170, 40, 70)


def track_colour(track_id: int | None, class_id: int = 0) -> QColor:
    """A stable, distinct colour per track (per class when untracked)."""
    key = track_id if track_id is not None else class_id + 1000
    return QColor.fromHsv((key * 67) % 360, 200, 255)


def to_qimage(rgb: np.ndarray) -> QImage:
    rgb = np.ascontiguousarray(rgb)
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def fit_rect(w: float, h: float, area: QRectF) -> QRectF:
    """The largest w:h rectangle centred in ``area``."""
    if w <= 0 or h <= 0:
        return area
    s = min(area.width() / w, area.height() / h)
    return QRectF(area.x() + (area.width() - w * s) / 2, area.y() + (area.height() - h * s) / 2,
                  w * s, h * s)


class Panel(QWidget):
    """Base: dark background, a title, the stale overlay."""

    title = ""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.stale_s: float | None = None
        self.waiting = "waiting for data"
        self.has_data = False
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)

    def set_stale(self, age_s: float | None) -> None:
        if age_s != self.stale_s:
            self.stale_s = age_s
            self.update()

    @property
    def stale_text(self) -> str:
        return "" if self.stale_s is None else f"stale {self.stale_s:.1f} s"

    def paintEvent(self, _ev) -> None:
        p = QPainter(self)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        p.fillRect(self.rect(), BG)
        area = QRectF(self.rect()).adjusted(4, 4, -4, -4)
        if self.has_data:
            self.paint(p, area)
        else:
            p.setPen(DIM)
            p.drawText(area, Qt.AlignmentFlag.AlignCenter, self.waiting)
        if self.stale_s is not None and self.has_data:
            p.fillRect(self.rect(), QColor(40, 40, 40, 150))
            f = QFont(p.font())
            f.setBold(True)
            f.setPointSizeF(f.pointSizeF() * 1.3)
            p.setFont(f)
            p.setPen(WARN)
            p.drawText(area, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignTop, self.stale_text)
        p.end()

    def paint(self, p: QPainter, area: QRectF) -> None:
        raise NotImplementedError


class CameraView(Panel):
    """The frame with 2D boxes, 3D boxes (projected corners) and track IDs."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.image: QImage | None = None
        self.frame_id = -1
        self.size_px = (320, 240)
        self.detections = None
        self.waiting = "waiting for frames"
        self.setMinimumSize(320, 240)

    def set_frame(self, rgb: np.ndarray, frame_id: int = -1) -> None:
        if rgb is None or rgb.ndim != 3:
            return
        self.image = to_qimage(rgb)
        self.size_px = (rgb.shape[1], rgb.shape[0])
        self.frame_id = frame_id
        self.has_data = True
        self.update()

    def set_detections(self, det) -> None:
        self.detections = det
        self.update()

    def paint(self, p: QPainter, area: QRectF) -> None:
        w, h = self.size_px
        r = fit_rect(w, h, area)
        img = self.image
        if self.stale_s is not None:
            img = img.convertToFormat(QImage.Format.Format_Grayscale8)
        p.drawImage(r, img)
        det = self.detections
        if det is None:
            return
        dw, dh = (det.width or w), (det.height or h)
        sx, sy = r.width() / dw, r.height() / dh

        def pt(x, y):
            return QPointF(r.x() + x * sx, r.y() + y * sy)

        f = QFont(p.font())
        f.setPointSizeF(max(7.0, f.pointSizeF() * 0.85))
        p.setFont(f)
        for o in det.objects:
            c = track_colour(o.track_id, o.class_id)
            if len(o.corners_px) == 8:
                p.setPen(QPen(c, 1.5))
                for a, b in EDGES:
                    (xa, ya), (xb, yb) = o.corners_px[a][:2], o.corners_px[b][:2]
                    if all(math.isfinite(v) for v in (xa, ya, xb, yb)):
                        p.drawLine(pt(xa, ya), pt(xb, yb))
            x1, y1, x2, y2 = o.bbox
            p.setPen(QPen(c, 1.2, Qt.PenStyle.DashLine))
            p.setBrush(Qt.BrushStyle.NoBrush)
            p.drawRect(QRectF(pt(x1, y1), pt(x2, y2)))
            tid = f"#{o.track_id} " if o.track_id is not None else ""
            dist = f" {o.center_m[2]:.1f}m" if o.center_m and o.center_m[2] > 0 else ""
            label = f"{tid}{o.class_name} {o.score:.2f}{dist}"
            fm = p.fontMetrics()
            tw, th = fm.horizontalAdvance(label) + 6, fm.height()
            top = pt(x1, y1)
            box = QRectF(top.x(), max(r.y(), top.y() - th), tw, th)
            p.fillRect(box, QColor(c.red(), c.green(), c.blue(), 200))
            p.setPen(QColor(0, 0, 0))
            p.drawText(box, Qt.AlignmentFlag.AlignCenter, label)
        p.setPen(FG)
        caption = f"frame {self.frame_id}  {len(det.objects)} objects" + (
            "  (stand-in detections)" if det.standin else "")
        p.drawText(r.adjusted(4, 2, -4, -2), Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignBottom,
                   caption)


class DepthView(Panel):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.image: QImage | None = None
        self.caption = ""
        self.waiting = "waiting for depth"
        self.setMinimumSize(200, 150)

    def set_depth(self, rgb: np.ndarray, caption: str = "") -> None:
        self.image = to_qimage(rgb)
        self.caption = caption
        self.has_data = True
        self.update()

    def paint(self, p: QPainter, area: QRectF) -> None:
        r = fit_rect(self.image.width(), self.image.height(), area)
        img = self.image
        if self.stale_s is not None:
            img = img.convertToFormat(QImage.Format.Format_Grayscale8)
        p.drawImage(r, img)
        p.setPen(FG)
        p.fillRect(QRectF(r.x(), r.bottom() - 16, r.width(), 16), QColor(0, 0, 0, 140))
        p.drawText(r.adjusted(4, 0, -4, -1), Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignBottom,
                   self.caption)


class BirdsEyeView(Panel):
    """Top view of the 3D boxes in the camera frame: x right, z forward."""

    def __init__(self, range_m: float = 5.0, fov_deg: float = 60.0, parent=None):
        super().__init__(parent)
        self.range_m = range_m
        self.fov_deg = fov_deg
        self.objects: list = []
        self.has_data = True  # the grid is worth showing before the first box
        self.received = False
        self.setMinimumSize(200, 180)

    def set_objects(self, objects: Iterable, fov_deg: float | None = None) -> None:
        self.objects = list(objects)
        self.received = True
        if fov_deg:
            self.fov_deg = fov_deg
        self.update()

    @staticmethod
    def footprint(o) -> list[tuple[float, float]]:
        """(x, z) of the box's four bottom corners, from center_m, dims_m, yaw_rad."""
        h, w, l = o.dims_m
        cx, _cy, cz = o.center_m
        if box_corners is not None:
            pts = box_corners(o.center_m, o.dims_m, o.yaw_rad)[:4]
            return [(float(x), float(z)) for x, _y, z in pts]
        c, s = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
        out = []
        for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            lx, lz = a * l / 2, b * w / 2
            out.append((cx + c * lx + s * lz, cz - s * lx + c * lz))
        return out

    def paint(self, p: QPainter, area: QRectF) -> None:
        rng = self.range_m
        scale = min(area.width() / (rng * 1.2), (area.height() - 10) / rng)
        ox, oy = area.center().x(), area.bottom() - 6

        def pt(x, z):
            return QPointF(ox + x * scale, oy - z * scale)

        p.setPen(QPen(GRID, 1))
        for m in range(1, int(rng) + 1):
            p.drawArc(QRectF(ox - m * scale, oy - m * scale, 2 * m * scale, 2 * m * scale), 0, 180 * 16)
            p.setPen(DIM)
            p.drawText(pt(0.05, m - 0.02), f"{m} m")
            p.setPen(QPen(GRID, 1))
        half = math.radians(self.fov_deg / 2)
        for sgn in (-1, 1):
            p.drawLine(pt(0, 0), pt(sgn * rng * math.sin(half), rng * math.cos(half)))
        p.setBrush(QBrush(FG))
        p.setPen(Qt.PenStyle.NoPen)
        p.drawPolygon(QPolygonF([pt(0, 0.25), pt(-0.12, -0.05), pt(0.12, -0.05)]))
        for o in self.objects:
            if not o.dims_m or o.center_m[2] <= 0:
                continue
            c = track_colour(o.track_id, o.class_id)
            poly = QPolygonF([pt(x, z) for x, z in self.footprint(o)])
            p.setPen(QPen(c, 1.5))
            p.setBrush(QColor(c.red(), c.green(), c.blue(), 60))
            p.drawPolygon(poly)
            p.setPen(FG)
            tid = f"#{o.track_id} " if o.track_id is not None else ""
            p.drawText(pt(o.center_m[0], o.center_m[2]) + QPointF(4, -4), f"{tid}{o.class_name}")
        p.setPen(DIM)
        p.drawText(area, Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop,
                   "bird's-eye (x right, z forward)" + ("" if self.received else ": no detections yet"))


class TofBars(Panel):
    """Six ToF readings as bars, the shield envelope (the offsets) shaded,
    and a side whose adjusted clearance is at or below the reflex limit in red."""

    def __init__(self, offsets_mm: dict, reflex_mm: int = 30, max_mm: int = 4000, parent=None):
        super().__init__(parent)
        self.offsets = {s: int(offsets_mm.get(s, 0)) for s in TOF_SIDES}
        self.reflex_mm = reflex_mm
        self.max_mm = max_mm
        self.tof: dict[str, int | None] = {}
        self.waiting = "waiting for sensors"
        self.setMinimumSize(260, 170)

    def set_tof(self, tof) -> None:
        self.tof = {s: getattr(tof, s) for s in TOF_SIDES}
        self.has_data = True
        self.update()

    def adjusted(self, side: str) -> int | None:
        v = self.tof.get(side)
        return None if v is None else v - self.offsets[side]

    def breached(self) -> list[str]:
        return [s for s in TOF_SIDES if (a := self.adjusted(s)) is not None and a <= self.reflex_mm]

    def paint(self, p: QPainter, area: QRectF) -> None:
        rows = len(TOF_SIDES)
        rh = area.height() / rows
        label_w, value_w = 46, 136
        bar_x = area.x() + label_w
        bar_w = max(10.0, area.width() - label_w - value_w)
        per_mm = bar_w / self.max_mm
        for i, side in enumerate(TOF_SIDES):
            y = area.y() + i * rh
            bar = QRectF(bar_x, y + rh * 0.2, bar_w, rh * 0.6)
            raw, adj = self.tof.get(side), self.adjusted(side)
            breach = adj is not None and adj <= self.reflex_mm
            p.setPen(BREACH if breach else FG)
            p.drawText(QRectF(area.x(), y, label_w, rh), Qt.AlignmentFlag.AlignVCenter, side)
            p.fillRect(bar, QColor(40, 44, 50))
            if raw is not None:
                colour = BREACH if breach else (WARN if adj < 300 else OK)
                if self.stale_s is not None:
                    colour = DIM
                p.fillRect(QRectF(bar.x(), bar.y(), min(raw, self.max_mm) * per_mm, bar.height()), colour)
            env = QRectF(bar.x(), bar.y() - 2, self.offsets[side] * per_mm, bar.height() + 4)
            p.fillRect(env, ENVELOPE)
            p.setPen(QPen(WARN, 1, Qt.PenStyle.DashLine))
            p.drawLine(QPointF(env.right(), env.top()), QPointF(env.right(), env.bottom()))
            if breach:
                p.setPen(QPen(BREACH, 2))
                p.setBrush(Qt.BrushStyle.NoBrush)
                p.drawRect(bar.adjusted(-1, -1, 1, 1))
                f = QFont(p.font())
                f.setBold(True)
                p.save()
                p.setFont(f)
                p.setPen(BREACH)
                p.drawText(bar, Qt.AlignmentFlag.AlignCenter, f"SHIELD BREACH ({adj} mm <= {self.reflex_mm})")
                p.restore()
            text = "no reading" if raw is None else f"{raw} mm ({adj:+d})"
            p.setPen(BREACH if breach else (DIM if raw is None else FG))
            p.drawText(QRectF(bar.right() + 6, y, value_w - 6, rh), Qt.AlignmentFlag.AlignVCenter, text)


def decimate(ts, vs, t0: float, span: float, columns: int):
    """At most two points per pixel column (each column's min and max, in
    time order), so a 100 Hz series paints as fast as a slow one and a
    one-sample spike (a shield breach) still shows. Arrays in, arrays out."""
    ts, vs = np.asarray(ts, dtype=np.float64), np.asarray(vs, dtype=np.float64)
    if len(ts) <= 2 * max(columns, 1):
        return ts, vs
    order = np.argsort(ts, kind="stable")  # replayed data may arrive out of order
    ts, vs = ts[order], vs[order]
    col = np.clip(((ts - t0) / span * columns).astype(np.int64), -1, columns)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    lo = np.minimum.reduceat(vs, starts)
    hi = np.maximum.reduceat(vs, starts)
    out_t = np.repeat(ts[starts], 2)
    out_v = np.empty(2 * len(starts))
    # Rising buckets go min then max, falling ones max then min, to keep the shape.
    rising = vs[starts] <= (lo + hi) / 2
    out_v[0::2] = np.where(rising, lo, hi)
    out_v[1::2] = np.where(rising, hi, lo)
    return out_t, out_v


class TimePlot(Panel):
    """A few series over the last ``span_s`` seconds, drawn with QPainter."""

    def __init__(self, title: str, unit: str, span_s: float = 30.0, y_min: float = 0.0,
                 threshold: float | None = None, parent=None):
        super().__init__(parent)
        self.title = title
        self.unit = unit
        self.span_s = span_s
        self.y_min = y_min
        self.threshold = threshold
        # name -> (colour, times, values)
        self.series: dict[str, tuple[QColor, deque, deque]] = {}
        self.waiting = f"{title}: waiting for data"
        self.now: float | None = None
        self.setMinimumSize(260, 140)

    def add(self, name: str, t: float, v: float | None, colour: QColor | None = None) -> None:
        if v is None or not math.isfinite(v):
            return
        if name not in self.series:
            colour = colour or QColor.fromHsv((len(self.series) * 57) % 360, 180, 250)
            self.series[name] = (colour, deque(maxlen=4000), deque(maxlen=4000))
        _c, ts, vs = self.series[name]
        ts.append(float(t))
        vs.append(float(v))
        while ts and ts[0] < t - self.span_s * 1.5:
            ts.popleft()
            vs.popleft()
        self.has_data = True

    def latest(self, name: str) -> float | None:
        s = self.series.get(name)
        return s[2][-1] if s and s[2] else None

    def paint(self, p: QPainter, area: QRectF) -> None:
        now = self.now if self.now is not None else time.time()
        t0 = now - self.span_s
        plot = area.adjusted(44, 18, -4, -14)
        px, py, pw, ph = plot.x(), plot.y(), plot.width(), plot.height()
        visible = []
        for colour, ts, vs in self.series.values():
            t = np.fromiter(ts, np.float64, len(ts))
            v = np.fromiter(vs, np.float64, len(vs))
            keep = t >= t0 - self.span_s * 0.05
            visible.append((colour, *decimate(t[keep], v[keep], t0, self.span_s, int(pw))))
        vals = [v for _c, _t, v in visible if len(v)]
        hi = max(float(v.max()) for v in vals) if vals else 1.0
        lo_data = min(float(v.min()) for v in vals) if vals else self.y_min
        if self.threshold is not None:
            hi = max(hi, self.threshold)
        hi = max(hi * 1.1, self.y_min + 1e-6)
        lo = min(self.y_min, lo_data)
        if hi <= lo:
            hi = lo + 1.0

        p.setPen(QPen(GRID, 1))
        p.drawRect(plot)
        p.setPen(DIM)
        for frac in (0.0, 0.5, 1.0):
            v = lo + (hi - lo) * frac
            y = plot.bottom() - frac * ph
            p.drawText(QRectF(area.x(), y - 8, 40, 16), Qt.AlignmentFlag.AlignRight, f"{v:.0f}")
        p.drawText(QRectF(px, plot.bottom(), pw, 14), Qt.AlignmentFlag.AlignLeft, f"-{self.span_s:.0f} s")
        p.drawText(QRectF(px, plot.bottom(), pw, 14), Qt.AlignmentFlag.AlignRight, "now")
        if self.threshold is not None and lo <= self.threshold <= hi:
            y = plot.bottom() - (self.threshold - lo) / (hi - lo) * ph
            p.setPen(QPen(BREACH, 1, Qt.PenStyle.DashLine))
            p.drawLine(QPointF(px, y), QPointF(px + pw, y))
        p.setClipRect(plot)
        # Cosmetic pens: antialiased non-cosmetic strokes of ~1000 points cost
        # ~20 ms each in the raster engine.
        for colour, t, v in visible:
            xs = (px + (t - t0) / self.span_s * pw).tolist()
            ys = (py + ph - (v - lo) / (hi - lo) * ph).tolist()
            pen = QPen(DIM if self.stale_s is not None else colour, 1.5)
            pen.setCosmetic(True)
            p.setPen(pen)
            pts = [QPointF(a, b) for a, b in zip(xs, ys)]
            p.drawPolyline(QPolygonF(pts))
            if len(pts) <= 60:  # sparse events (decisions): a dot each, so one sample shows too
                p.setBrush(pen.color())
                for q in pts:
                    p.drawEllipse(q, 2.0, 2.0)
                p.setBrush(Qt.BrushStyle.NoBrush)
        p.setClipping(False)
        x, y = area.x() + 46, area.y() + 12
        p.setPen(FG)
        title = f"{self.title} ({self.unit})"
        p.drawText(QPointF(x, y), title)
        x += p.fontMetrics().horizontalAdvance(title) + 12
        for name, (colour, _ts, vs) in self.series.items():
            label = f"{name} {vs[-1]:.0f}" if vs else name
            adv = p.fontMetrics().horizontalAdvance(label)
            if x + adv > area.right():  # wrap the legend inside the plot's top edge
                x, y = area.x() + 48, y + 14
            p.setPen(colour)
            p.drawText(QPointF(x, y), label)
            x += adv + 10
