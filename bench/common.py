"""Shared by the benchmarks: the machine description and the output format
(a table for people; with --json, one JSON object of figures as the last line)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

from dronesem.stats import percentile


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "os": f"{platform.system()} {platform.release()}"}


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures last")
    return p


def print_table(title: str, header: list[str], rows: list[list], inputs: dict | None = None) -> None:
    m = machine()
    print(f"# {title}")
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, {m['os']}")
    if inputs:
        print("inputs: " + ", ".join(f"{k}={v}" for k, v in inputs.items()))
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for r in cells:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))


def emit_json(figures: dict) -> None:
    print(json.dumps({"machine": machine(), **figures}))


def timeit(fn, n: int, warmup: int = 1) -> list[float]:
    """``n`` timed calls of ``fn`` after ``warmup`` untimed ones, in ms."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def stats(ms: list[float]) -> dict:
    """The median and 90th percentile (ms) of :func:`timeit`'s times, and how many."""
    s = sorted(ms)
    return {
        "median_ms": round(statistics.median(s), 4),
        "p90_ms": round(percentile(s, 90), 4),
        "runs": len(s),
    }
