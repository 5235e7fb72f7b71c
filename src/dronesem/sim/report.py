"""The flight report: what a simulated flight did, from the logged samples.

Everything is computed from the flight log (one row per sensor sample, the
same raw ToF values the receiver sent), so the report can be recomputed from
the saved ``flight_log.csv`` and checked against it.

- duration: simulated seconds from the start; flight time: seconds airborne.
- path: positions while airborne (every 0.5 s in the JSON), and its length.
- rooms visited: the room sequence while airborne, consecutive repeats merged.
- collisions: new contacts with anything but the floor and the pad.
- shield breaches: a ToF reading inside that side's offset
  (``shield.offsets_mm``) while flying (take-off and landing excluded), a
  reading below the sensor's minimum range (contact: "too close") included;
  a breach is counted once when it starts (entries, not samples), per side.
- mean clearance: the mean of all six readings while flying, with readings
  out of range counted as 4000 mm (the ToF's limit, as the paper plots them)
  and readings below the minimum range as 0 mm.
- landed on pad: on the ground at the end, after flying, inside the "H".
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..link import codec

SIDES = codec.TOF_ORDER
LOG_FIELDS = ["t", "seq", "x", "y", "alt", "yaw", "room", "phase", "mode", "armed", "airborne",
              *[f"tof_{s}" for s in SIDES]]
REPORT_NAME = "flight_report.json"
LOG_NAME = "flight_log.csv"
FC_LOG_NAME = "flight_mavlink.json"
TOF_PLOT = "flight_tof.png"
PATH_PLOT = "flight_path.png"


@dataclass
class FlightLog:
    rows: list[tuple] = field(default_factory=list)

    def add(self, t: float, seq: int, x: float, y: float, alt: float, yaw: float, room: int | None, phase: str, mode: int,
            armed: bool, airborne: bool, tof_raw: list[int]) -> None:
        self.rows.append((round(t, 4), seq, round(x, 4), round(y, 4), round(alt, 4), round(yaw, 4),
                          -1 if room is None else room, phase, mode, int(armed), int(airborne), *tof_raw))

    def save(self, path: Path) -> None:
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(LOG_FIELDS)
            w.writerows(self.rows)

    @classmethod
    def load(cls, path: Path) -> "FlightLog":
        log = cls()
        with open(path, newline="") as f:
            r = csv.reader(f)
            header = next(r)
            if header != LOG_FIELDS:
                raise ValueError(f"{path}: not a dronesem flight log (columns {header[:4]}...)")
            for row in r:
                log.rows.append((float(row[0]), int(row[1]), float(row[2]), float(row[3]), float(row[4]),
                                 float(row[5]), int(row[6]), row[7], int(row[8]), int(row[9]), int(row[10]),
                                 *(int(v) for v in row[11:17])))
        return log

    def arrays(self) -> dict[str, np.ndarray]:
        if not self.rows:
            return {"t": np.zeros(0), "seq": np.zeros(0, int), "x": np.zeros(0), "y": np.zeros(0), "alt": np.zeros(0),
                    "room": np.zeros(0, int), "airborne": np.zeros(0, bool), "tof": np.zeros((0, 6), int),
                    "phase": np.zeros(0, object)}
        cols = list(zip(*self.rows))
        return {
            "t": np.array(cols[0]), "seq": np.array(cols[1], int), "x": np.array(cols[2]),
            "y": np.array(cols[3]), "alt": np.array(cols[4]), "room": np.array(cols[6], int),
            "phase": np.array(cols[7], object), "airborne": np.array(cols[10], bool),
            "tof": np.array(cols[11:17], int).T,
        }


def flying_mask(a: dict[str, np.ndarray]) -> np.ndarray:
    """Samples between the end of the take-off and the start of the landing: the
    floor is inside the down sensor's shield on every take-off and landing, and
    those are not breaches."""
    return a["airborne"] & (a["phase"] == "flying") if len(a["t"]) else a["airborne"]


def clearance_mm(tof: np.ndarray) -> np.ndarray:
    """Raw readings as the host reads them (``codec.tof_valid``), as floats: below the
    minimum range 0 ("too close"), 0xFFFF / 8190 / beyond 4000 mm NaN."""
    tof = np.asarray(tof)
    known = tof <= codec.TOF_MAX_MM  # 0xFFFF and 8190 are above it
    return np.where(known, np.where(tof < codec.TOF_MIN_MM, float(codec.TOF_TOO_CLOSE_MM), tof), np.nan)


def shield_breaches(tof: np.ndarray, airborne: np.ndarray, offsets_mm: dict[str, int]) -> tuple[dict[str, int], np.ndarray]:
    """Breach entries per side, and the per-sample breach mask (samples x 6). Contact
    (a reading below the minimum range) is a breach whatever the side's offset."""
    mm = clearance_mm(tof)
    off = np.array([offsets_mm[s] for s in SIDES])
    with np.errstate(invalid="ignore"):
        inside = ((mm < off[None, :]) | (mm <= codec.TOF_TOO_CLOSE_MM)) & airborne[:, None]
    prev = np.vstack([np.zeros((1, 6), bool), inside[:-1]]) if len(inside) else inside
    entries = inside & ~prev
    return {s: int(entries[:, i].sum()) for i, s in enumerate(SIDES)}, inside


def build_report(log: FlightLog, *, offsets_mm: dict[str, int], collisions: list[dict], pad=None,
                 final_phase: str = "", final_xy: tuple[float, float] | None = None, world: str = "",
                 extra: dict | None = None) -> dict[str, Any]:
    a = log.arrays()
    t, air = a["t"], a["airborne"]
    breaches, _ = shield_breaches(a["tof"], flying_mask(a), offsets_mm)
    xs, ys = a["x"][air], a["y"][air]
    path_len = float(np.hypot(np.diff(xs), np.diff(ys)).sum()) if len(xs) > 1 else 0.0
    rooms: list[int] = []
    for r in a["room"][air]:
        if r >= 0 and (not rooms or rooms[-1] != r):
            rooms.append(int(r))
    clip = np.where(a["tof"] > codec.TOF_MAX_MM, float(codec.TOF_MAX_MM), clearance_mm(a["tof"]))
    clip_air = clip[flying_mask(a)]
    mean_clear = float(np.nanmean(clip_air)) if clip_air.size and not np.all(np.isnan(clip_air)) else None
    per_side = {s: (round(float(np.nanmean(clip_air[:, i])), 1) if clip_air.size else None)
                for i, s in enumerate(SIDES)}
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    flew = bool(air.any())
    landed = flew and final_phase == "ground"
    on_pad = bool(landed and pad is not None and final_xy is not None and pad.contains(*final_xy, margin=0.1))
    path = []
    if flew:
        step = max(1, int(round(0.5 / dt))) if dt > 0 else 1
        idx = np.flatnonzero(air)[::step]
        path = [[round(float(t[i]), 2), round(float(a["x"][i]), 3), round(float(a["y"][i]), 3),
                 round(float(a["alt"][i]), 3)] for i in idx]
    report = {
        "world": world,
        "duration_s": round(float(t[-1]) if len(t) else 0.0, 3),
        "flight_time_s": round(float(air.sum()) * dt, 3),
        "samples": int(len(t)),
        "path_length_m": round(path_len, 3),
        "rooms_visited": rooms,
        "collisions": len(collisions),
        "collision_list": collisions,
        "shield_breaches": int(sum(breaches.values())),
        "shield_breaches_by_side": breaches,
        "shield_offsets_mm": dict(offsets_mm),
        "mean_clearance_mm": None if mean_clear is None else round(mean_clear, 1),
        "mean_clearance_by_side_mm": per_side,
        "landed": landed,
        "landed_on_pad": on_pad,
        "final_position": None if final_xy is None else [round(final_xy[0], 3), round(final_xy[1], 3)],
        "path": path,
    }
    if extra:
        report.update(extra)
    return report


def format_report(r: dict) -> str:
    lines = [
        "flight report",
        f"  duration        {r['duration_s']:.1f} s (airborne {r['flight_time_s']:.1f} s)",
        f"  path            {r['path_length_m']:.2f} m",
        f"  rooms visited   {' -> '.join(str(x) for x in r['rooms_visited']) or '(none)'}",
        f"  collisions      {r['collisions']}"
        + (": " + ", ".join(f"{c['name']} at {c['t']:.1f} s" for c in r["collision_list"][:5]) if r["collisions"] else ""),
        f"  shield breaches {r['shield_breaches']} ("
        + ", ".join(f"{k} {v}" for k, v in r["shield_breaches_by_side"].items()) + ")",
        f"  mean clearance  {r['mean_clearance_mm'] if r['mean_clearance_mm'] is not None else '-'} mm",
        f"  landed          {'on the pad' if r['landed_on_pad'] else ('yes, off the pad' if r['landed'] else 'no')}",
    ]
    for k in ("commands_received", "realtime_factor"):
        if k in r:
            lines.append(f"  {k.replace('_', ' '):<15} {r[k]}")
    return "\n".join(lines)


def plot_tof(log: FlightLog, offsets_mm: dict[str, int], path: Path) -> None:
    """Six clearances over time, red where inside the shield, black rings at each breach (paper's figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = log.arrays()
    t, tof = a["t"], a["tof"].astype(float)
    _, inside = shield_breaches(a["tof"], flying_mask(a), offsets_mm)
    fig = plt.figure(figsize=(10, 12))
    grid = fig.add_gridspec(7, 1, height_ratios=[1] * 6 + [1.3])
    axes = [fig.add_subplot(grid[0])]
    axes += [fig.add_subplot(grid[i], sharex=axes[0]) for i in range(1, 6)]
    for i, (side, ax) in enumerate(zip(SIDES, axes)):
        v = np.where(tof[:, i] > codec.TOF_MAX_MM, codec.TOF_MAX_MM, tof[:, i]) if len(t) else tof[:, i]
        ax.plot(t, v, lw=0.8, color="tab:blue")
        if len(t):
            red = np.where(inside[:, i], v, np.nan)
            ax.plot(t, red, lw=1.2, color="red")
            starts = np.flatnonzero(inside[:, i] & ~np.concatenate([[False], inside[:-1, i]]))
            ax.scatter(t[starts], v[starts], s=60, facecolors="none", edgecolors="black", label="breach")
        ax.axhline(offsets_mm[side], color="grey", ls="--", lw=0.8)
        ax.set_ylabel(f"{side}\nmm")
        ax.set_ylim(0, 4200)
    axes[0].set_title("ToF clearances (dashed: shield offset; red: inside the shield; rings: breaches)")
    axes[-1].set_xlabel("simulated time (s)")
    # The paper's histogram of clearances: every valid reading while flying, 4000 mm at most.
    hist = fig.add_subplot(grid[6])
    fly = flying_mask(a)
    vals = np.where(tof > codec.TOF_MAX_MM, codec.TOF_MAX_MM, clearance_mm(a["tof"]))[fly] if len(t) else tof
    hist.hist(vals.ravel(), bins=40, range=(0, 4000), color="tab:blue")
    hist.set_xlabel("clearance (mm), all sensors while flying")
    hist.set_ylabel("samples")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_path(log: FlightLog, plan, collisions: list[dict], path: Path) -> None:
    """Top view: walls, objects, the pad and the path (coloured by time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    fig, ax = plt.subplots(figsize=(10, 7))
    for w in plan.walls():
        if w.z0 == 0.0:
            ax.plot([w.x0, w.x1], [w.y0, w.y1], color="black", lw=2.5)
    for r in plan.rooms:
        ax.text(*r.center, f"{r.id} {r.name}", ha="center", va="center", color="grey", fontsize=9)
    for o in plan.objects:
        if o.shape == "cylinder":
            ax.add_patch(Circle((o.x, o.y), o.dims[1] / 2, color=o.color, alpha=0.7))
        else:
            c, s = math.cos(math.radians(o.yaw_deg)), math.sin(math.radians(o.yaw_deg))
            hl, hw = o.dims[2] / 2, o.dims[1] / 2
            pts = [(o.x + c * u - s * v, o.y + s * u + c * v) for u, v in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))]
            ax.add_patch(Polygon(pts, color=o.color, alpha=0.7))
        ax.text(o.x, o.y, o.class_name, fontsize=6, ha="center")
    if plan.pad is not None:
        s = plan.pad.size / 2
        ax.add_patch(Polygon([(plan.pad.x - s, plan.pad.y - s), (plan.pad.x + s, plan.pad.y - s),
                              (plan.pad.x + s, plan.pad.y + s), (plan.pad.x - s, plan.pad.y + s)],
                             fill=False, ec="blue", lw=1.5))
        ax.text(plan.pad.x, plan.pad.y, "H", color="blue", ha="center", va="center", fontsize=14, weight="bold")
    a = log.arrays()
    if len(a["t"]):
        sc = ax.scatter(a["x"], a["y"], c=a["t"], s=2, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="simulated time (s)")
        ax.plot(a["x"][0], a["y"][0], "go", ms=8, label="start")
        ax.plot(a["x"][-1], a["y"][-1], "rs", ms=8, label="end")
    for c in collisions:
        ax.plot(c["position"][0], c["position"][1], "rx", ms=10, mew=2)
    x0, x1, y0, y1 = plan.bounds
    ax.set_xlim(x0 - 0.3, x1 + 0.3)
    ax.set_ylim(y0 - 0.3, y1 + 0.3)
    ax.set_aspect("equal")
    ax.set_title("flight path (top view)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def save(report: dict, log: FlightLog, plan, offsets_mm: dict[str, int], run_dir: Path) -> dict[str, str]:
    run_dir.mkdir(parents=True, exist_ok=True)
    files = {"report": run_dir / REPORT_NAME, "log": run_dir / LOG_NAME, "tof_plot": run_dir / TOF_PLOT,
             "path_plot": run_dir / PATH_PLOT}
    log.save(files["log"])
    plot_tof(log, offsets_mm, files["tof_plot"])
    plot_path(log, plan, report.get("collision_list", []), files["path_plot"])
    report = dict(report, files={k: v.name for k, v in files.items()})
    files["report"].write_text(json.dumps(report, indent=2))
    return {k: str(v) for k, v in files.items()}


def load(run_dir: str | Path) -> dict:
    p = Path(run_dir)
    if p.is_dir():
        p = p / REPORT_NAME
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"no flight report at {p}; a simulated flight writes {REPORT_NAME} into run.dir") from None
