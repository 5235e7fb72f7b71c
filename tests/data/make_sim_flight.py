"""Records a short simulated flight into tests/data/sim_flight.dslog (run once; the log is committed).

`dronesem up` flies the simulator with the sensors bridge, the camera at
160x120 / 5 fps, the depth and detector stand-ins and the orchestrator's rule
policy; `dronesem record` takes the topics below for RECORD_S seconds from
just before the take-off. Play it back with `dronesem replay tests/data/sim_flight.dslog`
to feed other processes without a simulator.

    .venv/bin/python tests/data/make_sim_flight.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

OUT = Path(__file__).with_name("sim_flight.dslog")
TOPICS = "sensors,telemetry,commands,detections,frames,scene,mavlink_tx"
RECORD_S = 12.0
OFFSET = 4700  # ports of their own


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        cfg = {
            "bus": {"port_offset": OFFSET}, "run": {"dir": f"{d}/runs"},
            "camera": {"width": 160, "height": 120, "fps": 5.0},
            "orchestrator": {"policy": "rule"}, "mission": {"sync_s": 2.0, "land_on": "never"},
            "sim": {"serial_link": f"{d}/sim-serial", "mavlink_udp": "127.0.0.1:0", "gui": "off", "seed": 1},
            "api": {"enabled": False}, "vlm": {"enabled": False}, "gui": {"enabled": "off"},
            "depth": {"rate_hz": 2.0}, "detector": {"rate_hz": 5.0},
        }
        path = Path(d) / "config.yaml"
        path.write_text(yaml.safe_dump(cfg))
        up = subprocess.Popen([sys.executable, "-m", "dronesem.cli", "up", "--headless", "--config", str(path),
                               "--only", "sim,sensors,camera,depth,detector,orchestrator",
                               "--duration", str(RECORD_S + 20)])
        time.sleep(6.0)  # start-up; the mission arms and takes off meanwhile
        rc = subprocess.call([sys.executable, "-m", "dronesem.cli", "record", str(OUT), "--topics", TOPICS,
                              "--duration", str(RECORD_S), "--config", str(path)])
        up.wait()
    print(f"{OUT}: {OUT.stat().st_size / 1024:.0f} KiB")
    return rc


if __name__ == "__main__":
    sys.exit(main())
