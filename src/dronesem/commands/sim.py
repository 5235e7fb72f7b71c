"""`dronesem sim`: the simulated world alone (flight controller, receiver, camera).

For use with a separate `dronesem up --config ...` (or `--only`) that runs the
other processes against it, e.g. on another terminal.
"""

from __future__ import annotations

import sys

from ..cli import add_config_args
from ..config import load_config
from ..logs import setup_logging


def register(sub) -> None:
    p = sub.add_parser("sim", help="run the simulated world alone",
                       description="Run the simulator (world, MAVLink flight controller on sim.mavlink_udp, "
                                   "ESP32 receiver pty at sim.serial_link, camera on sim_camera) until Ctrl-C; "
                                   "then print and save the flight report.")
    add_config_args(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--fast", action="store_true", help="step as fast as possible (sim.realtime=false)")
    p.add_argument("--gui", choices=("auto", "on", "off"), help="pybullet window (default: sim.gui)")
    p.set_defaults(func=cmd_sim)


def cmd_sim(args) -> int:
    overrides = list(args.overrides)
    if args.duration is not None:
        overrides.append(f"sim.duration_s={args.duration}")
    if args.fast:
        overrides.append("sim.realtime=false")
    if args.gui:
        overrides.append(f"sim.gui={args.gui}")
    config = load_config(args.config, overrides)
    from .up import new_run_dir

    run_dir = new_run_dir(config, "sim")
    config["run"]["dir"] = str(run_dir)
    setup_logging("sim", run_dir, config["run"]["log_level"])
    from ..sim.node import SimNode
    from ..sim.world import WorldError

    try:
        node = SimNode(config)
        rc = node.run()
    except WorldError as e:
        print(f"dronesem sim: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"dronesem sim: {e} (is another simulator using sim.mavlink_udp?)", file=sys.stderr)
        return 1
    return rc
