"""The simulator's speed: real-time factor (simulated s per wall s) with the
camera at 320x240 and 640x480, alone and with the full pipeline running.

For each size:
- ``fast``: stepped as fast as it goes (``sim.realtime: false``): the headroom;
- ``realtime``: paced at 1x: the factor it really keeps (1.0 = on time), how
  often simulated time had to slip, and the renders per wall second it kept
  up (when behind, renders are dropped so physics and sensors stay on time);
- per physics tick (ms, camera off) and per render (ms), and the CPU the sim
  process used (% of one core).

With ``--pipeline`` the rest of the system (`dronesem up --only sensors,camera,
depth,detector,orchestrator,vlm`) runs against this simulator while it is
measured, so the figures include the competition for the machine's cores.

    python bench/sim.py [--seconds 10] [--pipeline] [--json]
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.config import load_config  # noqa: E402
from dronesem.sim.node import SimNode, Simulation  # noqa: E402

SIZES = ((320, 240), (640, 480))
PIPELINE = "sensors,camera,depth,detector,orchestrator,vlm"


def make_config(tmp: Path, w: int, h: int, offset: int, policy: str) -> dict:
    cfg = load_config(overrides=[f"bus.port_offset={offset}", f"run.dir={tmp / 'run'}"])
    cfg["sim"].update({"serial_link": str(tmp / "sim-serial"), "mavlink_udp": "127.0.0.1:0", "gui": "off",
                       "report": False})
    cfg["camera"].update({"width": w, "height": h, "source": "sim"})
    cfg["api"]["enabled"] = False
    cfg["gui"]["enabled"] = "off"
    cfg["orchestrator"]["policy"] = policy
    cfg["mission"]["sync_s"] = 2.0
    return cfg


def physics_ms(cfg: dict, seconds: float) -> float:
    s = Simulation(cfg, camera=False, udp=False)
    try:
        s.vehicle.start_motors()
        s.vehicle.takeoff(1.0)
        t0 = time.perf_counter()
        s.run_for(seconds)
        return 1000 * (time.perf_counter() - t0) / s.ticks
    finally:
        s.close()


def measure(node: SimNode, seconds: float, realtime: bool, spin: bool) -> dict:
    """Step the node for ``seconds`` of wall time; simulated s per wall s."""
    node.realtime = realtime
    s = node.sim
    procs = [psutil.Process()] + ([psutil.Process(node.render.proc.pid)] if node.render is not None else [])
    for pr in procs:
        pr.cpu_percent(None)
    frames0, render0 = node._frames()
    t_sim0, slips0, drop0 = s.t, node.slips, s.frames_dropped
    node.t0, node.sim_t0 = time.monotonic(), s.t
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        node.step()
        node.heartbeat()
        if spin and s.vehicle.phase == "flying" and s.vehicle.cmd_yaw_rate is None:
            s.vehicle.set_yaw(rate_ccw=0.3)  # a slow turn, so that every render sees something new
    wall = time.monotonic() - t0
    frames1, render1 = node._frames()
    n = frames1 - frames0
    return {
        "rtf": round((s.t - t_sim0) / wall, 3),
        "render_ms": round(1000 * (render1 - render0) / n, 1) if n else None,
        "frames_per_sim_s": round(n / max(1e-9, s.t - t_sim0), 1),
        "frames_dropped": s.frames_dropped - drop0,
        "slips": node.slips - slips0,
        "cpu_pct": round(sum(pr.cpu_percent(None) for pr in procs), 1),
    }


def run_size(w: int, h: int, seconds: float, pipeline: bool, policy: str, offset: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="dronesem-bench-sim-") as d:
        tmp = Path(d)
        cfg = make_config(tmp, w, h, offset, policy)
        out = {"size": f"{w}x{h}", "pipeline": pipeline, "physics_ms_per_tick": round(physics_ms(cfg, 5.0), 3)}
        node = SimNode(cfg, gui=False)
        node.setup()
        sup = None
        try:
            if pipeline:
                path = tmp / "config.yaml"
                path.write_text(yaml.safe_dump(cfg))
                sup = subprocess.Popen(
                    [sys.executable, "-m", "dronesem.cli", "up", "--headless", "--only", PIPELINE,
                     "--config", str(path)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                )
                measure(node, 25.0, True, False)  # the pipeline loads its models and takes off meanwhile
                if sup.poll() is not None:
                    raise RuntimeError(f"dronesem up exited with {sup.returncode}; run it by hand to see why")
            else:
                node.sim.vehicle.start_motors()
                node.sim.vehicle.takeoff(1.0)
                measure(node, 2.0, True, True)
            out["realtime"] = measure(node, seconds, True, not pipeline)
            out["sim_state"] = {"phase": node.sim.vehicle.phase, "mode": node.sim.fc.mode,
                                "commands_received": len(node.sim.fc.received)}
        finally:
            if sup is not None and sup.poll() is None:
                sup.send_signal(signal.SIGINT)
                try:
                    sup.wait(60)
                except subprocess.TimeoutExpired:
                    sup.kill()
            node.teardown()
            node.close()
        if not pipeline:
            # As fast as it goes, rendering in line (what tests use): the headroom.
            cfg["sim"]["realtime"] = False
            node = SimNode(cfg, gui=False)
            node.setup()
            try:
                node.sim.vehicle.start_motors()
                node.sim.vehicle.takeoff(1.0)
                out["fast"] = measure(node, seconds / 2, False, True)
            finally:
                node.teardown()
                node.close()
    return out


def main() -> int:
    ap = parser(__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="wall seconds per measurement")
    ap.add_argument("--pipeline", action="store_true", help="also measure with the full pipeline running")
    ap.add_argument("--policy", default="rule", choices=("rule", "llm"), help="orchestrator policy for --pipeline")
    args = ap.parse_args()
    results = []
    for i, (w, h) in enumerate(SIZES):
        results.append(run_size(w, h, args.seconds, False, args.policy, 4000 + 100 * i))
        if args.pipeline:
            results.append(run_size(w, h, args.seconds, True, args.policy, 4500 + 100 * i))
    cfg = load_config()
    rows = []
    for r in results:
        fast = r.get("fast", {})
        rows.append([r["size"], "yes" if r["pipeline"] else "no", r["physics_ms_per_tick"],
                     r["realtime"]["rtf"], r["realtime"]["slips"], r["realtime"]["cpu_pct"],
                     r["realtime"]["render_ms"], r["realtime"]["frames_per_sim_s"], fast.get("rtf", "-"),
                     fast.get("render_ms", "-"), r["sim_state"]["commands_received"]])
    print_table(
        "simulator real-time factor (simulated s / wall s)",
        ["camera", "pipeline", "physics ms/tick", "rt factor", "slips", "sim cpu %", "render ms", "fps",
         "fast factor", "fast render ms", "MAVLink msgs in"],
        rows,
        {"rate_hz": cfg["sim"]["rate_hz"], "camera_fps": cfg["camera"]["fps"], "seconds": args.seconds,
         "policy": args.policy if args.pipeline else "-"},
    )
    if args.json:
        emit_json({"sim": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
