"""The live default system: who decides, and how fast, in `dronesem up`.

Starts `dronesem up --headless --duration S` (every process, real time, the
simulator with the default models), subscribes to `commands` over ZeroMQ as
any client would, and at the end reads GET /api/latency and /api/system.
Reports the commands by source, the LLM's share of the decisions made while
exploring (llm / (llm + fallback + rule + no-decision hovers); the reflex
and the mission's hovers are not decisions), how many distinct answers the
LLM gave, the prompt tokens it computed per answer, and the live LLM latency
(`commands.llm`) and end-to-end (`commands.e2e`) medians and p95.

    python bench/live.py [--duration 180] [--set KEY=VALUE ...] [--json]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.stats import percentile  # noqa: E402
from dronesem.bus import Subscriber  # noqa: E402
from dronesem.config import load_config  # noqa: E402
from dronesem.endpoints import api_port  # noqa: E402

DECISIONS = ("llm", "fallback", "rule")


def kind(cmd) -> str:
    if cmd.source == "hover" and "no valid decision" in cmd.reason:
        return "no-decision hover"
    return cmd.source


def get_json(url: str) -> dict | None:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return json.loads(r.read())
    except (OSError, ValueError):
        return None


def main() -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=180.0, help="seconds of `dronesem up`")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    # The default ports, as a user's `dronesem up` (the simulator's MAVLink UDP port
    # plus a large offset would pass 65535); --set bus.port_offset=N to move them.
    overrides = ["gui.enabled=\"off\"", *args.overrides]
    config = load_config(None, overrides)
    cmd = [sys.executable, "-c", "from dronesem.cli import main; raise SystemExit(main())", "up", "--headless",
           "--duration", str(args.duration)] + [a for o in overrides for a in ("--set", o)]
    sub = Subscriber("commands", config)
    # Its log goes to a file: a pipe read only at the end fills up and blocks the processes.
    log_file = tempfile.NamedTemporaryFile("w+", prefix="dronesem-live-", suffix=".log", delete=False)
    up = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log_file, text=True)
    counts: Counter = Counter()
    answers: Counter = Counter()
    reasons: Counter = Counter()
    tokens: list[int] = []
    first_decision = None
    latency = system = None
    url = f"http://127.0.0.1:{api_port(config)}"
    t_end = time.monotonic() + args.duration
    try:
        while up.poll() is None:
            c = sub.recv(200)
            now = time.monotonic()
            if c is not None:
                k = kind(c)
                counts[k] += 1
                reasons[f"{c.source}: {c.reason.split(';')[0][:48]}"] += 1
                if k in DECISIONS and first_decision is None:
                    first_decision = now
                if k == "llm":
                    answers[(c.vx, c.vy, c.vz, c.yaw)] += 1
                    if c.llm_tokens is not None:
                        tokens.append(c.llm_tokens)
            if latency is None and now > t_end - 8:  # the API's window, before the processes stop
                latency = get_json(url + "/api/latency")
                system = get_json(url + "/api/system")
    finally:
        if up.poll() is None:
            up.terminate()
        up.wait(timeout=60)
        sub.close()
        log_file.seek(0)
        err = log_file.read()
        log_file.close()
    decisions = sum(counts[k] for k in (*DECISIONS, "no-decision hover"))
    stages = (latency or {}).get("stages", {})

    def stage(name):
        s = stages.get(name) or {}
        return s.get("median_ms"), s.get("p95_ms")

    def figures_of(s):
        s = s or {}
        return {"median": s.get("median_ms"), "p95": s.get("p95_ms"), "n": s.get("n")}

    llm_ms, e2e_ms = stage("commands.llm"), stage("commands.e2e")
    # What the LLM's gain costs perception: how old its outputs are and how many
    # came in the API's window (api.latency_window_s).
    perception = {name: figures_of(stages.get(name)) for name in ("depth", "detections")}
    e2e_by_source = {k.rsplit(".", 1)[1]: figures_of(v)
                     for k, v in sorted(stages.items()) if k.startswith("commands.e2e.")}
    figures = {
        "duration_s": args.duration, "overrides": args.overrides, "counts": dict(counts),
        "decisions": decisions,
        "llm_share": counts["llm"] / decisions if decisions else None,
        "no_decision_hover_share": counts["no-decision hover"] / decisions if decisions else None,
        "exploring_s": round(t_end - first_decision, 1) if first_decision else None,
        "distinct_llm_answers": len(answers),
        # The percentile of the latencies reported beside them (dronesem.stats).
        "llm_tokens_computed": {q: percentile(tokens, v)
                                for q, v in (("median", 50), ("p95", 95))},
        "top_reasons": reasons.most_common(8),
        "top_llm_answers": [[list(a), n] for a, n in answers.most_common(5)],
        "llm_ms": {"median": llm_ms[0], "p95": llm_ms[1]}, "e2e_ms": {"median": e2e_ms[0], "p95": e2e_ms[1]},
        "e2e_ms_by_source": e2e_by_source,
        "perception_ms": perception,
        "cpu_percent": {r["name"]: r.get("cpu_percent") for r in (system or {}).get("processes") or []
                        if isinstance(r, dict) and "name" in r},
        "exit_code": up.returncode,
    }
    pct = (lambda x: "-" if x is None else f"{100 * x:.0f} %")
    rows = [[f"commands: {k}", n, ""] for k, n in counts.most_common()]
    rows += [
        ["LLM share of the decisions while exploring", pct(figures["llm_share"]), ">= 90 %"],
        ["no-decision hovers among them", pct(figures["no_decision_hover_share"]), "<= 5 %"],
        ["distinct LLM answers", len(answers), ""],
        ["LLM latency live (commands.llm) median / p95", f"{llm_ms[0]} / {llm_ms[1]} ms", "438 / 600 ms"],
        ["prompt tokens computed per LLM answer, median / p95",
         "{median} / {p95}".format(**figures["llm_tokens_computed"]), ""],
        ["end to end (commands.e2e) median / p95", f"{e2e_ms[0]} / {e2e_ms[1]} ms", ""],
    ]
    rows += [[f"  of the {src} commands (commands.e2e.{src})", f"{v['median']} / {v['p95']} ms", f"n {v['n']}"]
             for src, v in e2e_by_source.items()]
    rows += [[f"{name}: capture to output, median / p95", f"{v['median']} / {v['p95']} ms", f"n {v['n']}"]
             for name, v in perception.items()]
    print_table("the live default system (dronesem up)", ["figure", "value", "target"], rows,
                inputs={"duration_s": args.duration, "overrides": " ".join(args.overrides) or "none",
                        "load_avg_1m": round(os.getloadavg()[0], 2)})
    print("most frequent reasons:", "; ".join(f"{r} ({n})" for r, n in reasons.most_common(8)))
    if figures["cpu_percent"]:
        print("CPU % per process:", ", ".join(f"{k} {v}" for k, v in figures["cpu_percent"].items()))
    if up.returncode not in (0, None):
        print(f"dronesem up exited with {up.returncode}: {err.strip().splitlines()[-1:] if err else ''}")
    if args.json:
        emit_json(figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
