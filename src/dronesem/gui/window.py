"""The ground-station window: every panel, fed by ``on_batch`` (the worker's
signal), greyed per stream when that stream stops."""

from __future__ import annotations

import math
import os
import time
from datetime import datetime

from PyQt6.QtCore import Qt, QTimer
from PyQt6.QtGui import QColor, QFont, QPalette
from PyQt6.QtWidgets import (
    QAbstractItemView, QApplication, QGridLayout, QGroupBox, QHBoxLayout, QHeaderView, QLabel, QMainWindow,
    QPlainTextEdit, QPushButton, QTableWidget, QTableWidgetItem, QTabWidget, QVBoxLayout, QWidget,
)

from ..api.state import BusState
from ..bus import connect_address
from ..messages import TOF_SIDES, Health
from ..topics import TOPICS
from .worker import GUI_TOPICS
from .widgets import BirdsEyeView, CameraView, DepthView, TimePlot, TofBars

VLM_CHARS = 50  # the paper: Truncate(desc, 50)

STAGE_NAMES = {
    "frames": "camera: capture to publish",
    "depth": "depth: frame to map",
    "detections": "detector: frame to boxes",
    "scene": "vlm: frame to scene",
    "scene.vlm": "vlm: inference",
    "sensors": "sensors: sample to publish",
    "commands": "decision: sample to command",
    "commands.llm": "llm: inference",
    "commands.e2e": "end to end",
}

SIDE_COLOURS = {
    "front": QColor(90, 200, 250), "back": QColor(170, 120, 250), "right": QColor(120, 220, 120),
    "left": QColor(250, 210, 90), "up": QColor(250, 130, 180), "down": QColor(200, 200, 200),
}

PROC_COLUMNS = ("process", "alive", "pid", "restarts", "exit", "up s", "hb s", "", "rates (Hz)")
RESTART_COL = 7


def truncate(text: str, n: int = VLM_CHARS) -> str:
    return text if len(text) <= n else text[: n - 1] + "\u2026"


def mavlink_line(cmd, when: float | None = None) -> str:
    """One log line: time, source, the MAVLink message it becomes, the reason."""
    t = datetime.fromtimestamp(when or cmd.stamp or time.time()).strftime("%H:%M:%S.%f")[:-3]
    if cmd.source == "land":
        what = "MAV_CMD_NAV_LAND"
    else:
        what = (f"SET_POSITION_TARGET_LOCAL_NED vx{cmd.vx:+.2f} vy{cmd.vy:+.2f} "
                f"vz{cmd.vz:+.2f} yaw{cmd.yaw:+.2f}")
    extra = []
    if cmd.llm_ms is not None:
        extra.append(f"llm {cmd.llm_ms:.0f} ms" + (f", {cmd.llm_tokens} tok" if cmd.llm_tokens else ""))
    if cmd.e2e_ms is not None:
        extra.append(f"e2e {cmd.e2e_ms:.0f} ms")
    tail = f"  ({', '.join(extra)})" if extra else ""
    reason = f"  {cmd.reason}" if cmd.reason else ""
    return f"{t} {cmd.source:<8} {what}{reason}{tail}"


def apply_theme() -> None:
    """Fusion with a dark palette, so the panels and the tables match."""
    app = QApplication.instance()
    if app is None or app.property("dronesem_theme"):
        return
    app.setStyle("Fusion")
    pal = QPalette()
    for role, colour in (
        (QPalette.ColorRole.Window, QColor(36, 38, 43)), (QPalette.ColorRole.WindowText, QColor(225, 228, 232)),
        (QPalette.ColorRole.Base, QColor(24, 26, 30)), (QPalette.ColorRole.AlternateBase, QColor(40, 43, 48)),
        (QPalette.ColorRole.Text, QColor(225, 228, 232)), (QPalette.ColorRole.Button, QColor(52, 55, 62)),
        (QPalette.ColorRole.ButtonText, QColor(225, 228, 232)), (QPalette.ColorRole.ToolTipBase, QColor(250, 250, 220)),
        (QPalette.ColorRole.ToolTipText, QColor(0, 0, 0)), (QPalette.ColorRole.Highlight, QColor(60, 110, 170)),
    ):
        pal.setColor(role, colour)
    pal.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.WindowText, QColor(110, 110, 110))
    pal.setColor(QPalette.ColorGroup.Disabled, QPalette.ColorRole.Text, QColor(110, 110, 110))
    app.setPalette(pal)
    app.setProperty("dronesem_theme", True)


def mavlink_packet_line(stamp: float, name: str, fields: dict) -> str:
    t = datetime.fromtimestamp(stamp or time.time()).strftime("%H:%M:%S.%f")[:-3]
    parts = []
    for k, v in fields.items():
        if isinstance(v, float):
            v = f"{v:.3g}"
        elif isinstance(v, (list, bytes, bytearray)):
            continue
        parts.append(f"{k}={v}")
    return f"{t} {name} " + " ".join(parts)


class MainWindow(QMainWindow):
    def __init__(self, config: dict, api=None, health_pub=None, parent=None):
        super().__init__(parent)
        self.config = config
        self.api = api
        self.health_pub = health_pub
        g = config["gui"]
        self.stale_s = float(g["stale_s"])
        self.state = BusState(config, topics=GUI_TOPICS)
        self.last_seen: dict[str, float] = {}  # stream -> monotonic time of its newest message
        self.started = time.monotonic()
        self.health_address = connect_address(TOPICS["health"], config, out=True)
        self.batches = 0
        apply_theme()
        self.setWindowTitle("dronesem ground station")
        self.resize(g["width"], g["height"])
        self._build()
        if api is not None:
            api.finished.connect(self._api_done)
        self.stale_timer = QTimer(self)
        self.stale_timer.timeout.connect(self.refresh)
        self.stale_timer.start(200)
        self.hb_timer = QTimer(self)
        self.hb_timer.timeout.connect(self.heartbeat)
        if health_pub is not None:
            self.hb_timer.start(1000)

    # --- layout --------------------------------------------------------------------------
    def _group(self, title: str, *widgets, stretch=None) -> QGroupBox:
        box = QGroupBox(title)
        box.setProperty("base_title", title)
        lay = QVBoxLayout(box)
        lay.setContentsMargins(4, 4, 4, 4)
        for i, w in enumerate(widgets):
            lay.addWidget(w, (stretch or [1] * len(widgets))[i])
        return box

    def _build(self) -> None:
        cfg = self.config
        self.camera = CameraView()
        self.vlm = QLabel("VLM: waiting for a scene description")
        self.vlm.setWordWrap(False)
        self.vlm.setStyleSheet("QLabel { background: #1d2a3a; color: #f0f0f0; padding: 4px;"
                               " font-size: 11pt; }")
        self.vlm.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.depth = DepthView()
        self.bev = BirdsEyeView()
        shield = cfg["shield"]
        self.tof = TofBars(shield["offsets_mm"], shield["reflex_mm"], cfg["gui"]["tof_max_mm"])
        self.imu = QLabel("IMU: waiting for sensors")
        self.imu.setFont(QFont("monospace", 9))
        span = float(cfg["gui"]["history_s"])
        self.tof_plot = TimePlot("clearance after shield", "mm", span, threshold=shield["reflex_mm"])
        self.llm_text = QPlainTextEdit()
        self.llm_text.setReadOnly(True)
        self.llm_text.setPlaceholderText("the LLM's last response")
        self.llm_text.setFont(QFont("monospace", 9))
        self.log = QPlainTextEdit()
        self.log.setReadOnly(True)
        self.log.setMaximumBlockCount(int(cfg["gui"]["log_lines"]))
        self.log.setFont(QFont("monospace", 8))
        self.log.setLineWrapMode(QPlainTextEdit.LineWrapMode.NoWrap)
        self.mav_log = QPlainTextEdit()
        self.mav_log.setReadOnly(True)
        self.mav_log.setMaximumBlockCount(int(cfg["gui"]["log_lines"]))
        self.mav_log.setFont(QFont("monospace", 8))
        self.mav_log.setLineWrapMode(QPlainTextEdit.LineWrapMode.NoWrap)
        self.mav_log.setPlaceholderText("MAVLink packets on mavlink_tx (bridge mode), decoded by pymavlink; "
                                        "heartbeats counted, not listed")
        self.mav_heartbeats = 0
        self.log_tabs = QTabWidget()
        self.log_tabs.addTab(self.log, "commands by source")
        self.log_tabs.addTab(self.mav_log, "MAVLink out (decoded)")
        self.latency = QTableWidget(0, 4)
        self.latency.setHorizontalHeaderLabels(["stage", "median ms", "p95 ms", "n"])
        self._table_style(self.latency)
        self.latency.horizontalHeader().setStretchLastSection(False)
        self.latency.horizontalHeader().setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        self.latency_plot = TimePlot("decision latency", "ms", span)
        self.procs = QTableWidget(0, len(PROC_COLUMNS))
        self.procs.setHorizontalHeaderLabels(PROC_COLUMNS)
        self._table_style(self.procs)
        self.proc_rows: dict[str, int] = {}
        self.restart_buttons: dict[str, QPushButton] = {}
        self.hover_btn = QPushButton("HOVER")
        self.land_btn = QPushButton("LAND")
        self.resume_btn = QPushButton("resume")
        self.resume_btn.setToolTip("end an operator hover: the orchestrator decides again")
        for b, colour in ((self.hover_btn, "#b07a10"), (self.land_btn, "#b02a2a"),
                          (self.resume_btn, "#2a6a3a")):
            b.setStyleSheet(f"QPushButton {{ background: {colour}; color: white; font-weight: bold;"
                            " padding: 6px 18px; }")
        self.hover_btn.clicked.connect(lambda: self._post("/api/hover"))
        self.land_btn.clicked.connect(lambda: self._post("/api/land"))
        self.resume_btn.clicked.connect(lambda: self._post("/api/resume"))
        self.api_status = QLabel("")
        self.api_status.setWordWrap(True)

        self.g_camera = self._group("Camera", self.camera, self.vlm, stretch=[10, 0])
        self.g_depth = self._group("Depth", self.depth)
        self.g_bev = self._group("3D boxes, top view", self.bev)
        self.g_tof = self._group("ToF (shield envelope shaded) and IMU", self.tof, self.imu, self.tof_plot,
                                 stretch=[5, 0, 4])
        self.g_llm = self._group("LLM response", self.llm_text)
        self.g_log = self._group("MAVLink commands", self.log_tabs)
        self.g_lat = self._group("Latency per stage", self.latency, self.latency_plot, stretch=[3, 2])
        buttons = QWidget()
        bl = QHBoxLayout(buttons)
        bl.setContentsMargins(0, 0, 0, 0)
        bl.addWidget(self.hover_btn)
        bl.addWidget(self.land_btn)
        bl.addWidget(self.resume_btn)
        bl.addWidget(self.api_status, 1)
        self.g_procs = self._group("Processes", self.procs, buttons, stretch=[10, 0])

        central = QWidget()
        grid = QGridLayout(central)
        grid.setContentsMargins(6, 6, 6, 6)
        grid.addWidget(self.g_camera, 0, 0, 2, 1)
        grid.addWidget(self.g_depth, 0, 1)
        grid.addWidget(self.g_bev, 1, 1)
        grid.addWidget(self.g_tof, 0, 2, 2, 1)
        left = QWidget()
        ll = QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        ll.addWidget(self.g_llm, 1)
        ll.addWidget(self.g_log, 2)
        grid.addWidget(left, 2, 0)
        grid.addWidget(self.g_lat, 2, 1)
        grid.addWidget(self.g_procs, 2, 2)
        grid.setColumnStretch(0, 5)
        grid.setColumnStretch(1, 3)
        grid.setColumnStretch(2, 4)
        grid.setRowStretch(0, 3)
        grid.setRowStretch(1, 3)
        grid.setRowStretch(2, 4)
        self.setCentralWidget(central)
        def limit(section: str, key: str) -> float:
            """Stale after gui.stale_s and at least three periods of the stream's rate."""
            rate = float(cfg.get(section, {}).get(key, 0.0) or 0.0)
            return max(self.stale_s, 3.0 / rate if rate > 0 else 5.0)

        self.streams = {
            "frames": (self.g_camera, [self.camera], limit("camera", "fps")),
            "depth": (self.g_depth, [self.depth], limit("depth", "rate_hz")),
            "detections": (self.g_bev, [self.bev], limit("detector", "rate_hz")),
            "scene": (None, [], limit("vlm", "rate_hz")),
            "sensors": (self.g_tof, [self.tof, self.tof_plot], limit("sensors", "rate_hz")),
            "commands": (self.g_log, [self.latency_plot], limit("orchestrator", "decision_hz")),
            "supervisor": (self.g_procs, [], 3.0),
        }
        self.stale: dict[str, float | None] = {k: None for k in self.streams}

    @staticmethod
    def _table_style(t: QTableWidget) -> None:
        t.verticalHeader().setVisible(False)
        t.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        t.setSelectionMode(QAbstractItemView.SelectionMode.NoSelection)
        t.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        t.horizontalHeader().setStretchLastSection(True)
        t.verticalHeader().setDefaultSectionSize(22)
        t.setFont(QFont("sans", 8))

    # --- data in -------------------------------------------------------------------------
    def on_batch(self, batch: dict) -> None:
        """One batch of the worker: {topic: [messages]}, "_frame", "_depth"."""
        self.batches += 1
        mono, now = time.monotonic(), time.time()
        for topic, msgs in batch.items():
            if topic.startswith("_"):
                continue
            for m in msgs:
                self.state.ingest(topic, m, now)
            self.last_seen[topic] = mono
        if "_frame" in batch:
            f = batch["frames"][-1]
            self.camera.set_frame(batch["_frame"], f.frame_id)
            if f.intrinsics and f.intrinsics[0] > 0:  # the top view's field of view lines
                self.bev.fov_deg = math.degrees(2 * math.atan(f.width / 2 / f.intrinsics[0]))
        if "_depth" in batch:
            rgb, caption = batch["_depth"]
            self.depth.set_depth(rgb, f"#{batch['depth'][-1].frame_id} {caption}")
        if "detections" in batch:
            det = batch["detections"][-1]
            self.camera.set_detections(det)
            self.bev.set_objects(det.objects)
        if "scene" in batch:
            self.set_scene(batch["scene"][-1].description, batch["scene"][-1].standin)
        if "sensors" in batch:
            for s in batch["sensors"]:
                for side in TOF_SIDES:
                    v = getattr(s.tof_mm, side)
                    if v is not None:
                        self.tof_plot.add(side, s.stamp or now,
                                          v - self.tof.offsets[side], SIDE_COLOURS[side])
            last = batch["sensors"][-1]
            self.tof.set_tof(last.tof_mm)
            a, gy = last.accel_mps2, last.gyro_rps
            self.imu.setText(
                "accel m/s\u00b2  " + "  ".join(f"{k} {v:+6.2f}" for k, v in zip("xyz", a))
                + "\ngyro rad/s  " + "  ".join(f"{k} {v:+6.3f}" for k, v in zip("xyz", gy))
                + ("   BREACH: " + ", ".join(self.tof.breached()) if self.tof.breached() else ""))
        if "commands" in batch:
            # One append per batch: appending line by line costs a layout each.
            self.log.appendPlainText("\n".join(mavlink_line(c) for c in batch["commands"]))
            for c in batch["commands"]:
                self.latency_plot.add("e2e", c.stamp or now, c.e2e_ms, QColor(90, 200, 250))
                self.latency_plot.add("llm", c.stamp or now, c.llm_ms, QColor(250, 170, 60))
            said = [c for c in batch["commands"] if c.raw is not None]
            if said:
                c = said[-1]
                self.llm_text.setPlainText(
                    f"[{c.source}] {c.raw}" + (f"\n\nreason: {c.reason}" if c.reason else ""))
        if batch.get("_mavlink"):
            lines = []
            for stamp, name, fields in batch["_mavlink"]:
                if name == "HEARTBEAT":
                    self.mav_heartbeats += 1
                else:
                    lines.append(mavlink_packet_line(stamp, name, fields))
            if lines:
                self.mav_log.appendPlainText("\n".join(lines))
            self.log_tabs.setTabText(1, f"MAVLink out (decoded, {self.mav_heartbeats} heartbeats)")
        if "health" in batch:
            if any(h.process == "supervisor" and h.processes is not None for h in batch["health"]):
                self.last_seen["supervisor"] = mono
            self.update_processes()

    def set_scene(self, description: str, standin: bool = False) -> None:
        self.vlm.setText(("VLM (stand-in): " if standin else "VLM: ") + truncate(description))
        self.vlm.setToolTip(description)

    # --- periodic ------------------------------------------------------------------------
    def refresh(self) -> None:
        """Stale marks, the latency table, the plots' time axis (5 Hz)."""
        mono = time.monotonic()
        for name, (box, widgets, limit) in self.streams.items():
            seen = self.last_seen.get(name)
            age = None if seen is None or mono - seen <= limit else mono - seen
            changed = (age is None) != (self.stale[name] is None)
            self.stale[name] = age
            for w in widgets:
                w.set_stale(age)
            if box is not None:
                base = box.property("base_title")
                box.setTitle(base if age is None else f"{base}  \u2014  stale {age:.1f} s")
            if changed:  # restyling re-polishes the widget: only on a change
                grey = "" if age is None else "color: gray;"
                if name == "scene":
                    self.vlm.setEnabled(age is None)
                elif name == "commands":
                    self.llm_text.setStyleSheet(grey)
                elif name == "supervisor":
                    self.procs.setStyleSheet(grey)
            if name == "supervisor":
                if seen is None and mono - self.started > 3.0:
                    box.setTitle(f"{box.property('base_title')}  \u2014  no supervisor heartbeat on "
                                 f"{self.health_address} (is `dronesem up` running?)")
        now = time.time()
        for plot in (self.tof_plot, self.latency_plot):
            plot.now = now
            plot.update()
        self.update_latency()
        if "supervisor" not in self.last_seen and self.state.health:
            self.update_processes()

    def update_latency(self) -> None:
        summary = self.state.latency_summary()
        order = [s for s in STAGE_NAMES if s in summary] + [s for s in summary if s not in STAGE_NAMES]
        self.latency.setRowCount(len(order))
        for i, s in enumerate(order):
            row = summary[s]
            for j, v in enumerate((STAGE_NAMES.get(s, s), f"{row['median_ms']:.1f}",
                                   f"{row['p95_ms']:.1f}", str(row["n"]))):
                item = self.latency.item(i, j)
                if item is None:
                    item = QTableWidgetItem()
                    self.latency.setItem(i, j, item)
                item.setText(v)

    def update_processes(self) -> None:
        rows = [r for r in self.state.processes() if r["name"] != "supervisor"]
        names = [r["name"] for r in rows]
        if names != list(self.proc_rows):
            self.procs.setRowCount(len(rows))
            self.proc_rows = {n: i for i, n in enumerate(names)}
            self.restart_buttons = {}
            for i, n in enumerate(names):
                b = QPushButton("restart")
                b.clicked.connect(lambda _=False, name=n: self.restart(name))
                self.procs.setCellWidget(i, RESTART_COL, b)
                self.restart_buttons[n] = b
        for r in rows:
            i = self.proc_rows[r["name"]]
            hb = r.get("last_heartbeat_age_s")
            rates = ", ".join(f"{t} {v:.3g}" for t, v in r.get("rate_hz", {}).items())
            off = not r.get("enabled", True)
            cells = (r["name"], "alive" if r["alive"] else ("off" if off else "DOWN"),
                     "" if r["pid"] is None else str(r["pid"]), str(r.get("restarts", 0)),
                     "" if r.get("last_exit") is None else str(r["last_exit"]),
                     f"{r.get('uptime_s') or 0:.0f}", "" if hb is None else f"{hb:.1f}", "", rates)
            for j, v in enumerate(cells):
                if j == RESTART_COL:
                    continue
                item = self.procs.item(i, j)
                if item is None:
                    item = QTableWidgetItem()
                    self.procs.setItem(i, j, item)
                item.setText(v)
                if j == 1:
                    item.setBackground(QColor(40, 130, 60) if r["alive"] else (
                        QColor(70, 72, 78) if off else QColor(170, 40, 40)))
                    item.setForeground(QColor(255, 255, 255))
            info = r.get("info", {})
            model = info.get("model") if isinstance(info, dict) else None
            tip = r.get("reason") or ""
            name_item = self.procs.item(i, 0)
            standin = isinstance(model, dict) and bool(model.get("standin"))
            if isinstance(model, dict):
                tip += f"\nmodel: {model.get('path')}" + (
                    f" (stand-in: {model.get('why') or 'weights missing'})" if standin else "")
            # docs/architecture.md §9: a stand-in says so in the GUI, not only in the log.
            name_item.setText(r["name"] + (" (stand-in)" if standin else ""))
            name_item.setData(Qt.ItemDataRole.ForegroundRole, QColor(240, 170, 40) if standin else None)
            name_item.setToolTip(tip.strip())
            self.procs.item(i, len(PROC_COLUMNS) - 1).setToolTip(rates)

    # --- actions ---------------------------------------------------------------------------
    def restart(self, name: str) -> None:
        self._post(f"/api/processes/{name}/restart")

    def _post(self, path: str) -> None:
        if self.api is None:
            self.api_status.setText("no API configured")
            return
        self.api_status.setText(f"{path}: sent")
        self.api.post(path)

    def _api_done(self, path: str, status: int, body) -> None:
        if status == 0:
            text = f"{path}: {body}"
        elif 200 <= status < 300:
            text = f"{path}: accepted ({status})"
        else:
            err = body.get("error") if isinstance(body, dict) else body
            text = f"{path}: HTTP {status}: {err}"
        self.api_status.setText(text)
        self.statusBar().showMessage(text, 10000)

    def heartbeat(self) -> None:
        if self.health_pub is None:
            return
        stale = [k for k, v in self.stale.items() if v is not None]
        self.health_pub.send(Health(process="gui", pid=os.getpid(),
                                    info={"batches": self.batches, "stale": stale}))
