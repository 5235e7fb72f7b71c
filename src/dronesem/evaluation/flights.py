"""`dronesem eval flights`: seeded trials of the paper's mission in the
synchronous simulator (docs/architecture.md §12).

Each trial is its own OS process running ``sim.sync.SyncTrial`` (arm, take off
to 1 m, synchronise, explore, land on the "H" pad), with the seed moving the
start within room 1 (``sim.start_jitter_m`` / ``_deg``) and drawing the sensor
noise. A trial's result is written to ``OUT/trials/<policy>-seed<S>.json`` as
soon as it ends (atomically), so an interrupted run keeps what it measured and
a rerun skips what is already there.

Outcomes, in the paper's categories (``classify``):

- ``direct``: landed on the pad having flown the rooms 1 -> 2 -> 4 -> 6 in order;
- ``other_route``: landed on the pad after reaching room 6 another way;
- ``repetitive``: no landing, and the drone went through the same doorway the
  same way twice or more (circling the same loop of rooms);
- ``wandering``: no landing, more than one room, no loop repeated;
- ``failure``: never left the start room, or the trial failed (a part died or
  hung, the mission failed).

Path efficiency is SPL-style: the shortest path from the start to the pad
(through doorway centres, ``shortest_path_m``) divided by the longer of it and
the path flown, 0 when the pad was not reached.
"""

from __future__ import annotations

import heapq
import json
import math
import multiprocessing as mp
import os
import signal
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..stats import percentile

POLICIES = ("rule", "llm", "frontier")
OUTCOMES = ("direct", "other_route", "wandering", "repetitive", "failure")
OUTCOME_LABELS = {"direct": "direct route 1→2→4→6", "other_route": "other route to the pad",
                  "wandering": "random wandering", "repetitive": "repetitive navigation",
                  "failure": "failure to navigate"}
DIRECT_ROUTE = (1, 2, 4, 6)
NEAR_MISS_MM = 30  # an adjusted reading at or below the reflex distance
HIST_BINS = list(range(0, 4001, 200))


class EvalError(ValueError):
    """Bad arguments: refused before any trial starts."""


# --- metrics ---------------------------------------------------------------------------------------
def classify(rooms: list[int], landed_on_pad: bool, failed: bool, route=DIRECT_ROUTE) -> str:
    if landed_on_pad:
        return "direct" if tuple(rooms) == tuple(route) else "other_route"
    if failed or len(set(rooms)) <= 1:
        return "failure"
    crossings: dict[tuple[int, int], int] = {}
    for a, b in zip(rooms, rooms[1:]):
        crossings[(a, b)] = crossings.get((a, b), 0) + 1
    if any(n >= 2 for n in crossings.values()):
        return "repetitive"
    return "wandering"


def shortest_path_m(plan, start_xy: tuple[float, float]) -> float | None:
    """Shortest path from the start to the pad's centre through doorway centres
    (straight lines inside each room; furniture ignored), or None when no door
    route joins them."""
    if plan.pad is None:
        return None
    start_room = plan.room_at(*start_xy)
    pad_room = plan.pad.room
    nodes: list[tuple[float, float, set[int]]] = [(start_xy[0], start_xy[1], {start_room})]
    for d in plan.doors:
        x, y = (d.line, d.center) if d.axis == "x" else (d.center, d.line)
        nodes.append((x, y, set(d.rooms)))
    nodes.append((plan.pad.x, plan.pad.y, {pad_room}))
    goal = len(nodes) - 1
    dist = {0: 0.0}
    heap = [(0.0, 0)]
    while heap:
        dcur, i = heapq.heappop(heap)
        if i == goal:
            return dcur
        if dcur > dist.get(i, math.inf):
            continue
        xi, yi, ri = nodes[i]
        for j, (xj, yj, rj) in enumerate(nodes):
            if j == i or not (ri & rj):
                continue
            nd = dcur + math.hypot(xj - xi, yj - yi)
            if nd < dist.get(j, math.inf):
                dist[j] = nd
                heapq.heappush(heap, (nd, j))
    return None


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k / n."""
    if n == 0:
        return (0.0, 0.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def trial_metrics(report: dict, log_arrays: dict, plan, offsets_mm: dict[str, int], failed: bool) -> dict:
    """Per-trial figures from the simulator's report and its flight log."""
    from ..sim import report as rep

    rooms = report["rooms_visited"]
    on_pad = bool(report["landed_on_pad"])
    outcome = classify(rooms, on_pad, failed)
    flying = rep.flying_mask(log_arrays)
    dt = float(np.median(np.diff(log_arrays["t"]))) if len(log_arrays["t"]) > 1 else 0.0
    flight_min = float(flying.sum()) * dt / 60.0
    mm = rep.clearance_mm(log_arrays["tof"])[flying]
    off = np.array([offsets_mm[s] for s in rep.SIDES], float)
    with np.errstate(invalid="ignore"):
        adjusted = mm - off[None, :]
        near = adjusted <= NEAR_MISS_MM
    prev = np.vstack([np.zeros((1, 6), bool), near[:-1]]) if len(near) else near
    near_misses = int((near & ~prev).sum())
    clip = np.where(np.isnan(mm), 4000.0, np.minimum(mm, 4000.0))
    hist = np.histogram(clip.ravel(), bins=HIST_BINS)[0].tolist() if clip.size else [0] * (len(HIST_BINS) - 1)
    start = report.get("start") or [0.0, 0.0, 0.0]
    shortest = shortest_path_m(plan, (start[0], start[1]))
    path = float(report["path_length_m"])
    spl = (shortest / max(path, shortest)) if (on_pad and shortest) else 0.0
    landed_t = None
    for t, phase in report.get("mission_history", []):
        if phase == "landed":
            landed_t = t
    llm_ms = report.get("llm_ms") or []
    breaches = int(report["shield_breaches"])
    final = report.get("final_position")
    landed = bool(report.get("landed"))
    pad = plan.pad
    return {
        "outcome": outcome,
        "landed_on_pad": on_pad,
        # On the ground after flying but outside the pad (and its margin): the
        # mission thought it was over the pad, or landed for another reason.
        "landed_off_pad": landed and not on_pad,
        "final_position": final,
        "pad_miss_m": (round(math.hypot(final[0] - pad.x, final[1] - pad.y), 3)
                       if landed and final is not None and pad is not None else None),
        "rooms": rooms,
        "time_to_land_s": landed_t if on_pad else None,
        "path_length_m": round(path, 3),
        "shortest_path_m": None if shortest is None else round(shortest, 3),
        "spl": round(spl, 4),
        "collisions": int(report["collisions"]),
        "collision_list": report.get("collision_list", [])[:10],
        "shield_breaches": breaches,
        "shield_breaches_by_side": report["shield_breaches_by_side"],
        "breaches_per_min": round(breaches / flight_min, 3) if flight_min > 0 else 0.0,
        "near_misses": near_misses,
        "mean_clearance_mm": report["mean_clearance_mm"],
        "clearance_hist": hist,
        "flight_min": round(flight_min, 3),
        "commands_by_source": report.get("commands_by_source", {}),
        "llm_latency_ms": {"median": percentile(llm_ms, 50), "p95": percentile(llm_ms, 95), "n": len(llm_ms)},
        "mission": report.get("mission", {}),
        "duration_s": report["duration_s"],
    }


# --- one trial, in its own process --------------------------------------------------------------------
def trial_config(base: dict, policy: str, seed: int, index: int) -> dict:
    import copy

    c = copy.deepcopy(base)
    c["orchestrator"]["policy"] = policy
    c["sim"]["seed"] = int(seed)
    # Its own ports, should any part open one (an HTTP backend, a debugging tap).
    c["bus"]["port_offset"] = int(c["bus"].get("port_offset", 0)) + 100 * (index + 1)
    return c


def run_trial(config: dict, max_s: float) -> dict:
    """One synchronous trial in this process; returns its result (never raises)."""
    from ..sim.sync import SyncTrial

    t0 = time.monotonic()
    trial = None
    failed_reason = ""
    label = f"{config['orchestrator']['policy']} seed {config['sim']['seed']}"

    def progress(t: float) -> None:
        if int(round(t)) % 30 == 0:  # a line every 30 simulated seconds: a long trial is visibly alive
            print(f"  {label}: {t:.0f} s simulated, {time.monotonic() - t0:.0f} s wall", flush=True)

    try:
        trial = SyncTrial(config, progress=progress)
        try:
            trial.run(max_s)
        except Exception as e:  # noqa: BLE001 - a trial that breaks is a failed trial, with its reason
            failed_reason = f"{type(e).__name__}: {e}"
        report = trial.report()
        arrays = trial.sim.log.arrays()
        plan = trial.sim.plan
        mission = report.get("mission", {})
        failed = bool(failed_reason) or mission.get("phase") == "failed"
        result = trial_metrics(report, arrays, plan, config["shield"]["offsets_mm"], failed)
        if mission.get("phase") == "failed" and not failed_reason:
            failed_reason = f"mission failed: {mission.get('reason') or mission.get('error')}"
    except Exception as e:  # noqa: BLE001
        result = {"outcome": "failure", "landed_on_pad": False}
        failed_reason = failed_reason or f"{type(e).__name__}: {e}"
    finally:
        if trial is not None:
            trial.close()
    result.update(failed=bool(failed_reason), reason=failed_reason,
                  wall_s=round(time.monotonic() - t0, 2))
    return result


def _trial_process(config: dict, max_s: float, path: str) -> None:
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = run_trial(config, max_s)
    result.update(policy=config["orchestrator"]["policy"], seed=int(config["sim"]["seed"]), max_s=max_s)
    write_json(Path(path), result)


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)  # a reader never sees half a result


def trial_path(out: Path, policy: str, seed: int) -> Path:
    return out / "trials" / f"{policy}-seed{seed}.json"


def load_trial(path: Path) -> dict | None:
    try:
        r = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return r if isinstance(r, dict) and "outcome" in r else None


def run_trials(base: dict, policies: list[str], seeds: list[int], max_s: float, jobs: int, out: Path,
               trial_timeout_s: float, say=print, target=None) -> list[dict]:
    """Every (policy, seed) trial not already in ``out``, ``jobs`` at a time;
    ``target(config, max_s, result_path)`` runs one (a process of its own)."""
    target = target or _trial_process
    (out / "trials").mkdir(parents=True, exist_ok=True)
    todo = []
    for p in policies:
        for i, s in enumerate(seeds):
            path = trial_path(out, p, s)
            if load_trial(path) is None:
                todo.append((p, s, i, path))
            else:
                say(f"  {p} seed {s}: already measured ({path.name})")
    ctx = mp.get_context("spawn")
    running: list[tuple[Any, str, int, Path, float]] = []
    # SIGTERM (a `kill`, a CI timeout) must not leave the trials flying on: it
    # ends the runner like Ctrl-C, and the finally below stops what still runs.
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        while todo or running:
            while todo and len(running) < jobs:
                p, s, i, path = todo.pop(0)
                proc = ctx.Process(target=target, args=(trial_config(base, p, s, i), max_s, str(path)),
                                   name=f"trial-{p}-{s}", daemon=True)
                proc.start()
                running.append((proc, p, s, path, time.monotonic()))
            time.sleep(0.2)
            for item in list(running):
                proc, p, s, path, started = item
                if proc.is_alive():
                    if time.monotonic() - started > trial_timeout_s:
                        proc.kill()
                        proc.join(5)
                        _mark_failed(path, p, s, max_s, f"hung: no result within {trial_timeout_s:.0f} s of wall time")
                        running.remove(item)
                        say(f"  {p} seed {s}: killed, it hung")
                    continue
                proc.join()
                running.remove(item)
                r = load_trial(path)
                if r is None:
                    code = proc.exitcode
                    why = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                    r = _mark_failed(path, p, s, max_s, f"the trial process died ({why})")
                say(f"  {p} seed {s}: {r['outcome']}{' (' + r['reason'] + ')' if r.get('reason') else ''}, "
                    f"rooms {r.get('rooms')}, {r.get('path_length_m')} m, {r.get('wall_s', '?')} s wall")
    finally:
        for proc, *_ in running:
            if proc.is_alive():
                proc.terminate()
        for proc, *_ in running:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return [r for p in policies for s in seeds if (r := load_trial(trial_path(out, p, s))) is not None]


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _mark_failed(path: Path, policy: str, seed: int, max_s: float, reason: str) -> dict:
    r = {"outcome": "failure", "landed_on_pad": False, "failed": True, "reason": reason,
         "policy": policy, "seed": seed, "max_s": max_s}
    write_json(path, r)
    return r


# --- summary ----------------------------------------------------------------------------------------
def summarise(results: list[dict], policies: list[str]) -> dict:
    out: dict[str, Any] = {}
    for p in policies:
        rs = [r for r in results if r.get("policy") == p]
        n = len(rs)
        ok = [r for r in rs if r.get("landed_on_pad")]
        lo, hi = wilson(len(ok), n)
        sources: dict[str, int] = {}
        for r in rs:
            for k, v in (r.get("commands_by_source") or {}).items():
                sources[k] = sources.get(k, 0) + v
        lat = [x for r in rs for x in ([r["llm_latency_ms"]["median"]] if r.get("llm_latency_ms", {}).get("median") is not None else [])]
        hist = np.sum([r["clearance_hist"] for r in rs if r.get("clearance_hist")], axis=0).tolist() if any(
            r.get("clearance_hist") for r in rs) else []
        sides: dict[str, int] = {}
        for r in rs:
            for k, v in (r.get("shield_breaches_by_side") or {}).items():
                sides[k] = sides.get(k, 0) + v

        def mean(key):
            xs = [r[key] for r in rs if r.get(key) is not None]
            return round(statistics.fmean(xs), 3) if xs else None

        out[p] = {
            "trials": n,
            "success": len(ok),
            "success_rate": round(len(ok) / n, 3) if n else 0.0,
            "success_ci95": [round(lo, 3), round(hi, 3)],
            "landed_off_pad": sum(1 for r in rs if r.get("landed_off_pad")),
            "outcomes": {o: sum(1 for r in rs if r.get("outcome") == o) for o in OUTCOMES},
            "failed_trials": [{"seed": r.get("seed"), "reason": r.get("reason")} for r in rs if r.get("failed")],
            "no_collision_rate": round(sum(1 for r in rs if r.get("collisions", 0) == 0 and not r.get("failed")) / n, 3) if n else 0.0,
            "collisions": sum(r.get("collisions", 0) for r in rs),
            "shield_breaches": sum(r.get("shield_breaches", 0) for r in rs),
            "shield_breaches_by_side": sides,
            "breaches_per_min": mean("breaches_per_min"),
            "near_misses": sum(r.get("near_misses", 0) for r in rs),
            "mean_clearance_mm": mean("mean_clearance_mm"),
            "spl": mean("spl"),
            "path_length_m": mean("path_length_m"),
            "time_to_land_s": mean("time_to_land_s"),
            "commands_by_source": sources,
            "llm_latency_ms_median": round(statistics.median(lat), 1) if lat else None,
            "clearance_hist": hist,
            "wall_s": round(sum(r.get("wall_s", 0) for r in rs), 1),
            "sim_s": round(sum(r.get("duration_s", 0) for r in rs), 1),
        }
    return out


def markdown(summary: dict) -> str:
    pols = list(summary)
    rows = [
        ("trials", lambda s: str(s["trials"])),
        ("landed on the pad", lambda s: f"{s['success']} ({100 * s['success_rate']:.0f} %, 95 % CI "
                                        f"{100 * s['success_ci95'][0]:.0f}–{100 * s['success_ci95'][1]:.0f} %)"),
        ("landed beside the pad", lambda s: str(s.get("landed_off_pad", 0))),
        *[(OUTCOME_LABELS[o], (lambda o: lambda s: str(s["outcomes"][o]))(o)) for o in OUTCOMES],
        ("trials without a collision", lambda s: f"{100 * s['no_collision_rate']:.0f} %"),
        ("collisions (all trials)", lambda s: str(s["collisions"])),
        ("shield breaches (per min)", lambda s: f"{s['shield_breaches']} ({s['breaches_per_min']})"),
        ("near misses (≤ 30 mm)", lambda s: str(s["near_misses"])),
        ("mean clearance", lambda s: f"{s['mean_clearance_mm']} mm"),
        ("path efficiency (SPL)", lambda s: str(s["spl"])),
        ("mean path length", lambda s: f"{s['path_length_m']} m"),
        ("mean time to landing", lambda s: f"{s['time_to_land_s']} s" if s["time_to_land_s"] is not None else "–"),
        ("commands by source", lambda s: ", ".join(f"{k} {v}" for k, v in sorted(s["commands_by_source"].items()))),
        ("LLM latency (median of trials)", lambda s: f"{s['llm_latency_ms_median']} ms" if s["llm_latency_ms_median"] else "–"),
        ("wall time / simulated time", lambda s: f"{s['wall_s']} s / {s['sim_s']} s"),
    ]
    lines = ["| | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, f in rows:
        lines.append(f"| {name} | " + " | ".join(f(summary[p]) for p in pols) + " |")
    return "\n".join(lines)


def plots(summary: dict, out: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    pols = list(summary)

    def grouped_bars(name: str, labels: list[str], values, title: str, ylabel: str, size) -> None:
        fig, ax = plt.subplots(figsize=size)
        w = 0.8 / max(len(pols), 1)
        for i, p in enumerate(pols):
            ax.bar([j + i * w for j in range(len(labels))], values(summary[p]), w, label=p)
        ax.set_xticks([j + w * (len(pols) - 1) / 2 for j in range(len(labels))])
        ax.set_xticklabels(labels, rotation=15 if len(labels) < 6 else 0, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend()
        fig.tight_layout()
        files[name] = str(out / f"{name}.png")
        fig.savefig(files[name], dpi=110)
        plt.close(fig)

    grouped_bars("outcomes", [OUTCOME_LABELS[o] for o in OUTCOMES], lambda s: [s["outcomes"][o] for o in OUTCOMES],
                 "Navigation outcomes", "trials", (7, 3.5))
    sides = ["front", "back", "right", "left", "up", "down"]
    grouped_bars("breaches", sides, lambda s: [s["shield_breaches_by_side"].get(x, 0) for x in sides],
                 "Shield breaches per side", "breaches", (6, 3.2))

    fig, ax = plt.subplots(figsize=(6, 3.2))
    centres = [(a + b) / 2 for a, b in zip(HIST_BINS, HIST_BINS[1:])]
    for p in pols:
        h = summary[p]["clearance_hist"]
        if h:
            tot = sum(h) or 1
            ax.plot(centres, [x / tot for x in h], marker="o", ms=3, label=p)
    ax.set_xlabel("ToF clearance (mm, 4000 = out of range)")
    ax.set_ylabel("fraction of readings")
    ax.set_title("Clearance while flying")
    ax.legend()
    fig.tight_layout()
    files["clearance"] = str(out / "clearance.png")
    fig.savefig(files["clearance"], dpi=110)
    plt.close(fig)
    return files


# --- the command -----------------------------------------------------------------------------------
def register(sub) -> None:
    from ..cli import add_config_args

    p = sub.add_parser("flights", help="seeded trials of the paper's mission in the synchronous simulator",
                       description="Run N seeded trials of the mission (arm, take off, synchronise, explore, "
                                   "land on the pad) per policy in the synchronous simulator and summarise them.")
    p.add_argument("--trials", type=int, default=20, help="trials per policy (default 20)")
    p.add_argument("--seed", type=int, default=0, help="first seed; trial i uses seed S+i (default 0)")
    p.add_argument("--policy", action="append", default=None,
                   help="rule, llm or frontier (repeat, or rule,frontier, for several side by side; default rule)")
    p.add_argument("--world", help="floor plan YAML (default sim.world)")
    p.add_argument("--max-s", type=float, default=300.0, help="simulated seconds per trial at most (default 300)")
    p.add_argument("--jobs", type=int, default=1, help="trials run in parallel (default 1)")
    p.add_argument("--out", default="runs/eval-flights", help="results folder (default runs/eval-flights)")
    p.add_argument("--latency-s", type=float, default=None,
                   help="simulated seconds charged per LLM decision (default sim.sync.latency_s; 0 = measured)")
    p.add_argument("--trial-timeout-s", type=float, default=3600.0,
                   help="wall seconds after which a trial counts as hung (default 3600)")
    p.add_argument("--json", action="store_true", help="print one JSON object of the summary as the last line")
    add_config_args(p)
    p.set_defaults(func=cmd_flights)


def parse_policies(values: list[str] | None) -> list[str]:
    pols: list[str] = []
    for v in values or ["rule"]:
        for x in v.split(","):
            x = x.strip()
            if x not in POLICIES:
                raise EvalError(f"unknown policy {x!r}; use one of {', '.join(POLICIES)}")
            if x not in pols:
                pols.append(x)
    return pols


def check_world(path: str) -> None:
    """Refuse a floor plan that does not load or build, before any trial."""
    import pybullet as pb

    from ..sim.world import World, WorldError, load_floor_plan

    try:
        plan = load_floor_plan(path)
    except (WorldError, OSError, ValueError) as e:
        raise EvalError(f"world {path}: {e}") from None
    if plan.pad is None:
        raise EvalError(f"world {path}: it has no landing pad; the mission needs one")
    client = pb.connect(pb.DIRECT)
    try:
        World(plan, client).build()
    except Exception as e:  # noqa: BLE001 - pybullet raises bare errors
        raise EvalError(f"world {path}: does not build: {e}") from None
    finally:
        pb.disconnect(client)


def prepare(args) -> tuple[dict, list[str], list[int]]:
    from ..config import load_config

    if args.trials <= 0:
        raise EvalError(f"--trials must be at least 1, got {args.trials}")
    if args.jobs <= 0:
        raise EvalError(f"--jobs must be at least 1, got {args.jobs}")
    if args.max_s <= 0:
        raise EvalError(f"--max-s must be above 0, got {args.max_s}")
    policies = parse_policies(args.policy)
    overrides = list(args.overrides)
    if args.world:
        overrides.append(f"sim.world={args.world}")
    if args.latency_s is not None:
        if args.latency_s < 0:
            raise EvalError(f"--latency-s must be 0 or more, got {args.latency_s}")
        overrides.append(f"sim.sync.latency_s={args.latency_s}")
    config = load_config(args.config, overrides)
    # The paper's trials start anywhere in the porch, facing roughly into the house.
    if float(config["sim"]["start_jitter_m"]) == 0.0 and not any(o.startswith("sim.start_jitter_m") for o in overrides):
        config["sim"]["start_jitter_m"] = 0.4
    if float(config["sim"]["start_jitter_deg"]) == 0.0 and not any(o.startswith("sim.start_jitter_deg") for o in overrides):
        config["sim"]["start_jitter_deg"] = 20.0
    check_world(config["sim"]["world"])
    seeds = [args.seed + i for i in range(args.trials)]
    return config, policies, seeds


def cmd_flights(args) -> int:
    from ..config import ConfigError, resolve_path

    try:
        config, policies, seeds = prepare(args)
    except (EvalError, ConfigError) as e:
        print(f"dronesem eval flights: {e}", file=sys.stderr)
        return 2
    out = resolve_path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    print(f"eval flights: {len(seeds)} trials x {', '.join(policies)}, seeds {seeds[0]}..{seeds[-1]}, "
          f"max {args.max_s:g} s, {args.jobs} job(s), latency budget {config['sim']['sync']['latency_s']} s, "
          f"world {config['sim']['world']} -> {out}", flush=True)
    try:
        results = run_trials(config, policies, seeds, args.max_s, args.jobs, out, args.trial_timeout_s,
                             say=lambda s: print(s, flush=True))
    except KeyboardInterrupt:
        print(f"interrupted; the trials finished so far are kept in {out / 'trials'}", file=sys.stderr)
        return 130
    summary = summarise(results, policies)
    meta = {"world": config["sim"]["world"], "seeds": [seeds[0], seeds[-1]], "max_s": args.max_s,
            "latency_s": config["sim"]["sync"]["latency_s"], "jobs": args.jobs,
            "wall_s": round(time.monotonic() - t0, 1), "machine": _machine()}
    table = markdown(summary)
    files = plots(summary, out)
    write_json(out / "summary.json", {"meta": meta, "policies": summary, "plots": files})
    (out / "summary.md").write_text(table + "\n")
    print(table)
    print(f"plots: {', '.join(files.values())}; summary: {out / 'summary.json'}")
    if args.json:
        print(json.dumps({"meta": meta, "policies": {p: {k: v for k, v in s.items() if k != "clearance_hist"}
                                                      for p, s in summary.items()}}))
    return 0


def _machine() -> str:
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"
