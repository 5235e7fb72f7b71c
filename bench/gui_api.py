"""How long the status API takes per route and the window per batch, and
whether the window keeps responding while the bus runs at full rate.

Inputs: the sample data of ``dronesem.gui.sample`` (a 320x240 JPEG, three
3D boxes, a 320x240 float32 depth map, 600 sensor samples, 40 commands, the
heartbeats of nine processes). The live part publishes frames at 30 Hz and
sensors at 100 Hz on real sockets for ``--seconds`` and measures the UI
thread's longest stall (the gap between ticks of a 10 ms timer)."""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.config import load_config  # noqa: E402


def ms(fn, n: int) -> tuple[float, float]:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000)
    times.sort()
    return statistics.median(times), times[int(0.95 * (len(times) - 1))]


def api_figures(config: dict, n: int) -> dict:
    from dronesem.api.app import ControlSender, create_app
    from dronesem.api.state import BusState
    from dronesem.gui import sample

    class Nowhere:
        def send(self, msg):
            pass

        def close(self):
            pass

    state = BusState(config)
    for t, msgs in sample.batch().items():
        if not t.startswith("_"):
            for m in msgs:
                state.ingest(t, m)
    client = create_app(state, config, ControlSender({}, publisher=Nowhere()), token="t").test_client()
    client.get("/api/system")  # the first call measures CPU over a short warm-up
    out = {}
    for route in ("/api/status", "/api/topics/detections/latest", "/api/frame.jpg", "/api/latency",
                  "/api/system", "/api/models"):
        out[route] = ms(lambda: client.get(route), n)
    out["POST /api/hover"] = ms(lambda: client.post("/api/hover", headers={"Authorization": "Bearer t"}), n)
    return out


def gui_figures(config: dict, n: int, seconds: float) -> tuple[dict, dict]:
    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    from dronesem.bus import Broker, Publisher
    from dronesem.gui import sample
    from dronesem.gui.window import MainWindow
    from dronesem.gui.worker import BusWorker, prepare_batch
    from dronesem.messages import Frame, Sensors, Tof

    app = QApplication.instance() or QApplication(sys.argv[:1])
    win = MainWindow(config)
    win.show()
    full = sample.batch()
    raw = {"frames": full["frames"], "depth": full["depth"], "detections": full["detections"]}
    out = {
        "prepare_batch (JPEG decode + depth colours)": ms(lambda: prepare_batch(raw), n),
        "on_batch (full sample batch)": ms(lambda: win.on_batch(full), max(3, n // 10)),
        "repaint of the whole window": ms(lambda: win.grab(), max(3, n // 10)),
    }

    # Live: real sockets at full rate; the UI thread's longest stall.
    broker = Broker(config)
    frames, sensors = Publisher("frames", config), Publisher("sensors", config)
    worker = BusWorker(config)
    worker.batch.connect(win.on_batch)
    worker.start()
    jpeg = sample.frame_jpeg()
    gaps, last = [], [time.perf_counter()]

    def tick():
        now = time.perf_counter()
        gaps.append((now - last[0]) * 1000)
        last[0] = now

    timer = QTimer()
    timer.timeout.connect(tick)
    timer.start(10)
    t0 = time.perf_counter()
    sent_frames = 0
    next_frame = next_sensor = t0
    while time.perf_counter() - t0 < seconds:
        now = time.perf_counter()
        if now >= next_frame:
            frames.send(Frame(frame_id=sent_frames, width=320, height=240, jpeg=jpeg, src_stamp=time.time()))
            sent_frames += 1
            next_frame += 1 / 30
        if now >= next_sensor:
            sensors.send(Sensors(tof_mm=Tof(front=1200, back=900, right=800, left=600, up=500, down=700),
                                 accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0], src_stamp=time.time()))
            next_sensor += 1 / 100
        app.processEvents()
        time.sleep(0.001)
    timer.stop()
    worker.stop()
    worker.wait(3000)
    frames.close()
    sensors.close()
    broker.close()
    gaps.sort()
    live = {
        "seconds": seconds, "frames_sent": sent_frames, "last_frame_shown": win.camera.frame_id,
        "batches": worker.batches, "ui_gap_median_ms": round(statistics.median(gaps), 1),
        "ui_gap_max_ms": round(gaps[-1], 1),
    }
    win.close()
    return out, live


def main() -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("-n", type=int, default=50, help="repetitions per figure")
    p.add_argument("--seconds", type=float, default=3.0, help="length of the live part")
    p.add_argument("--port-offset", type=int, default=8800, help="bus.port_offset for the live part")
    args = p.parse_args()
    config = load_config(overrides=[f"bus.port_offset={args.port_offset}"])
    api = api_figures(config, args.n)
    gui, live = gui_figures(config, args.n, args.seconds)
    rows = [[k, f"{v[0]:.2f}", f"{v[1]:.2f}"] for k, v in {**api, **gui}.items()]
    print_table("status API per route and GUI per batch (ms)", ["what", "median ms", "p95 ms"], rows,
                {"n": args.n, "frame": "320x240 JPEG", "depth": "320x240 float32"})
    print(f"live {live['seconds']:.0f} s (frames 30 Hz + sensors 100 Hz, real sockets): "
          f"{live['frames_sent']} frames sent, newest shown {live['last_frame_shown']}, "
          f"{live['batches']} batches, UI gap median {live['ui_gap_median_ms']} ms, "
          f"max {live['ui_gap_max_ms']} ms")
    if args.json:
        emit_json({"ms": {k: {"median": round(v[0], 3), "p95": round(v[1], 3)} for k, v in {**api, **gui}.items()},
                   "live": live})
    return 0


if __name__ == "__main__":
    sys.exit(main())
