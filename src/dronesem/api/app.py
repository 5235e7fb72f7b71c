"""The Flask status API (docs/architecture.md §11).

Read routes serve the bus cache (``BusState``); mutating routes publish a
``Control`` message on the ``control`` topic (the supervisor restarts, the
orchestrator hovers or lands) and need ``Authorization: Bearer <token>``.
Every answer, errors included, is JSON (except the frame, a JPEG).
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import os
import shutil
import subprocess
import sys
import threading
import time
from typing import Any, Callable

from flask import Flask, Response, jsonify, request
from werkzeug.exceptions import HTTPException

from ..messages import Control
from ..topics import TOPICS
from .state import BusState, to_jsonable

log = logging.getLogger("dronesem.api")


class ApiConfigError(ValueError):
    """The api section cannot be served as configured; the message says how to fix it."""


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(config: dict) -> None:
    """Refuse to serve beyond loopback without a token (one-line error)."""
    host = config["api"]["host"]
    if not is_loopback(host) and not config["api"]["token"]:
        raise ApiConfigError(
            f"api.host is {host!r} (reachable from other machines) but api.token is empty: "
            "set api.token (e.g. --set api.token=$(python -c 'import secrets; "
            "print(secrets.token_urlsafe())')) or keep api.host: 127.0.0.1"
        )


class ControlSender:
    """A thread-safe sender of Control messages (ZeroMQ sockets are not)."""

    def __init__(self, config: dict, publisher=None):
        from ..bus import Publisher

        self._pub = publisher if publisher is not None else Publisher("control", config)
        self._lock = threading.Lock()
        self.sent: list[Control] = []

    def send(self, msg: Control) -> None:
        with self._lock:
            self._pub.send(msg)
            self.sent.append(msg)
            del self.sent[:-50]

    def close(self) -> None:
        self._pub.close()


# --- system usage -----------------------------------------------------------------------------
def gpu_usage(probe: str = "auto") -> list[dict[str, Any]]:
    """GPUs and their use, by nvidia-smi when present, else torch.cuda.

    ``auto`` imports torch only if something in this process already did (a
    torch import costs seconds and hundreds of MB); ``torch`` forces it."""
    if probe == "off":
        return []
    if probe in ("auto", "nvidia-smi") and shutil.which("nvidia-smi"):
        return _nvidia_smi()
    if probe == "torch" or (probe == "auto" and "torch" in sys.modules):
        try:
            import torch
        except ImportError:
            return []
        if not torch.cuda.is_available():
            return []
        out = []
        for i in range(torch.cuda.device_count()):
            free, total = torch.cuda.mem_get_info(i)
            out.append({
                "index": i, "name": torch.cuda.get_device_name(i), "source": "torch",
                "memory_used_mb": round((total - free) / 2**20, 1),
                "memory_total_mb": round(total / 2**20, 1), "utilization_percent": None,
            })
        return out
    return []


def parse_nvidia_smi(gpus_csv: str, apps_csv: str = "") -> list[dict[str, Any]]:
    """The CSV of ``nvidia-smi --query-gpu=index,name,utilization.gpu,memory.used,
    memory.total,uuid`` (and of ``--query-compute-apps=gpu_uuid,pid,used_memory``)."""

    def num(s: str) -> float | None:
        try:
            return float(s)
        except ValueError:  # "[N/A]" on some boards
            return None

    apps: dict[str, list[dict[str, Any]]] = {}
    for line in apps_csv.strip().splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) >= 3 and parts[1].isdigit():
            apps.setdefault(parts[0], []).append({"pid": int(parts[1]), "memory_used_mb": num(parts[2])})
    out = []
    for line in gpus_csv.strip().splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < 5:
            continue
        uuid = parts[5] if len(parts) > 5 else ""
        out.append({
            "index": int(parts[0]) if parts[0].isdigit() else parts[0], "name": parts[1],
            "source": "nvidia-smi", "utilization_percent": num(parts[2]),
            "memory_used_mb": num(parts[3]), "memory_total_mb": num(parts[4]),
            "processes": apps.get(uuid, []),
        })
    return out


def _nvidia_smi() -> list[dict[str, Any]]:
    try:
        gpus = subprocess.run(
            ["nvidia-smi", "--query-gpu=index,name,utilization.gpu,memory.used,memory.total,uuid",
             "--format=csv,noheader,nounits"], capture_output=True, text=True, timeout=3,
        )
        apps = subprocess.run(
            ["nvidia-smi", "--query-compute-apps=gpu_uuid,pid,used_memory",
             "--format=csv,noheader,nounits"], capture_output=True, text=True, timeout=3,
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        return [{"error": f"nvidia-smi failed: {e}"}]
    if gpus.returncode != 0:
        return [{"error": f"nvidia-smi failed: {gpus.stderr.strip() or gpus.returncode}"}]
    return parse_nvidia_smi(gpus.stdout, apps.stdout if apps.returncode == 0 else "")


class SystemSampler:
    """CPU and memory of the machine and of each known process, by psutil.

    psutil measures a CPU percentage between two calls on the same ``Process``
    object, and its first call returns 0.0. So a background thread measures
    every known process (and the machine) every ``interval_s`` and a request
    reads the latest figures: each is the real share over a full interval, no
    matter how close together requests come. A process seen for the first time
    is measured once over ``warmup_s`` in the request that finds it, so no
    answer carries a made-up 0."""

    warmup_s = 0.25

    def __init__(self, gpu_probe: str = "auto", gpu_every_s: float = 5.0, interval_s: float = 1.0):
        import psutil

        self.psutil = psutil
        self.gpu_probe = gpu_probe
        self.gpu_every_s = gpu_every_s
        self.interval_s = float(interval_s)
        self._procs: dict[int, Any] = {}
        self._cpu: dict[int, float] = {}  # pid -> percent of one core over the last interval
        self._machine_cpu: float | None = None
        self._gpu: tuple[float, list] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_machine = time.monotonic()
        psutil.cpu_percent(None)

    def _measure(self, pids) -> None:
        ps = self.psutil
        for pid in list(pids):
            p = self._procs.get(pid)
            if p is None:
                continue
            try:
                self._cpu[pid] = p.cpu_percent(None)
            except (ps.NoSuchProcess, ps.ZombieProcess, ps.AccessDenied):
                self._procs.pop(pid, None)
                self._cpu.pop(pid, None)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            with self._lock:
                self._measure(list(self._procs))
                self._machine_cpu = self.psutil.cpu_percent(None)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def sample(self, pids: dict[str, int]) -> dict[str, Any]:
        ps = self.psutil
        with self._lock:
            new = []
            for pid in set(pids.values()):
                if pid not in self._procs:
                    try:
                        p = self._procs[pid] = ps.Process(pid)
                        p.cpu_percent(None)
                        new.append(pid)
                    except (ps.NoSuchProcess, ps.AccessDenied):
                        pass
            first = self._machine_cpu is None
            if new or first:
                time.sleep(self.warmup_s)
                self._measure(new)
                if first:
                    self._machine_cpu = ps.cpu_percent(None)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="api-cpu-sampler", daemon=True)
                self._thread.start()
            vm = ps.virtual_memory()
            procs = []
            for name, pid in sorted(pids.items()):
                row: dict[str, Any] = {"name": name, "pid": pid}
                try:
                    p = self._procs.get(pid) or ps.Process(pid)
                    with p.oneshot():
                        row.update(
                            cpu_percent=round(self._cpu.get(pid, 0.0), 1),
                            rss_mb=round(p.memory_info().rss / 2**20, 1),
                            threads=p.num_threads(),
                            status=p.status(),
                        )
                except (ps.NoSuchProcess, ps.ZombieProcess):
                    self._procs.pop(pid, None)
                    self._cpu.pop(pid, None)
                    row["error"] = "no such process"
                except ps.AccessDenied:
                    row["error"] = "access denied"
                procs.append(row)
            now = time.monotonic()
            if self._gpu is None or now - self._gpu[0] > self.gpu_every_s:
                self._gpu = (now, gpu_usage(self.gpu_probe))
            try:
                load = list(os.getloadavg())
            except OSError:
                load = None
            gpu_mem = {a["pid"]: a["memory_used_mb"] for g in self._gpu[1] for a in g.get("processes", ())}
            for row in procs:
                if row["pid"] in gpu_mem:
                    row["gpu_memory_mb"] = gpu_mem[row["pid"]]
            return {
                "cpu_percent": self._machine_cpu,
                "cpu_count": ps.cpu_count(),
                "cpu_interval_s": self.interval_s,
                "load_avg": load,
                "memory": {
                    "total_mb": round(vm.total / 2**20, 1),
                    "used_mb": round((vm.total - vm.available) / 2**20, 1),
                    "available_mb": round(vm.available / 2**20, 1),
                    "percent": vm.percent,
                },
                "gpu": self._gpu[1],
                "processes": procs,
            }


# --- the app -------------------------------------------------------------------------------------
def _known_processes(state: BusState, config: dict) -> set[str]:
    names = {r["name"] for r in state.processes()}
    from ..processes import table

    names |= {p.name for p in table()}
    names.discard("supervisor")  # it cannot restart itself
    return names


def models_report(state: BusState, config: dict) -> dict[str, Any]:
    """Each model role: the registry's view (file, present, stand-in) merged
    with what the running processes say they use."""
    in_use = state.model_infos()
    by_role: dict[str, dict[str, Any]] = {}
    source, problem = "health", None
    try:
        from .. import models as registry

        for st in registry.statuses(config):
            by_role[st.role] = dict(st.as_dict(), reported_by=[])
        source = "registry"
    except ImportError:
        pass
    except Exception as e:  # a registry bug must not hide what the processes report
        problem = f"model registry failed: {type(e).__name__}: {e}"
        log.warning(problem)
    for proc, m in sorted(in_use.items()):
        role = m.get("role") or proc
        row = by_role.setdefault(role, {"role": role})
        row.setdefault("reported_by", []).append({"process": proc, **m})
        if "standin" in m:  # what runs beats what the files suggest
            row["running_standin"] = bool(m["standin"])
    out: dict[str, Any] = {"source": source, "roles": list(by_role.values())}
    if problem:
        out["error"] = problem
    return out


def create_app(
    state: BusState,
    config: dict,
    control: ControlSender | None = None,
    token: str | None = None,
    system: SystemSampler | None = None,
) -> Flask:
    """The API over ``state``. ``token`` defaults to ``api.token``; an empty
    token leaves mutating routes closed (401) rather than open."""
    app = Flask("dronesem.api")
    app.json.sort_keys = False
    token = config["api"]["token"] if token is None else token
    control = control if control is not None else ControlSender(config)
    lazy: dict[str, SystemSampler] = {}
    app.extensions["dronesem"] = {"state": state, "control": control}

    def sampler() -> SystemSampler:
        if system is not None:
            return system
        if "s" not in lazy:
            lazy["s"] = SystemSampler(config["api"]["gpu_probe"])
        return lazy["s"]

    def error(status: int, message: str, **extra) -> Response:
        resp = jsonify({"error": message, "status": status, **extra})
        resp.status_code = status
        return resp

    def authorized(fn: Callable) -> Callable:
        def wrapper(*a, **kw):
            header = request.headers.get("Authorization", "")
            scheme, _, given = header.partition(" ")
            if not token:
                resp = error(401, "mutating routes are disabled: api.token is empty")
            elif scheme.lower() != "bearer" or not given:
                resp = error(401, "missing token: send 'Authorization: Bearer <api.token>'")
            elif not hmac.compare_digest(given.strip().encode(), token.encode()):
                resp = error(401, "wrong token")
            else:
                return fn(*a, **kw)
            resp.headers["WWW-Authenticate"] = 'Bearer realm="dronesem"'
            return resp

        wrapper.__name__ = fn.__name__
        return wrapper

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException):
        resp = error(e.code or 500, e.description or e.name, name=e.name)
        allow = e.get_response().headers.get("Allow") if e.code == 405 else None
        if allow:
            resp.headers["Allow"] = allow
        return resp

    @app.errorhandler(Exception)
    def internal_error(e: Exception):
        log.exception("API error on %s %s", request.method, request.path)
        return error(500, f"internal error: {type(e).__name__}: {e}")

    @app.get("/api/status")
    def status():
        now = time.time()
        return jsonify({
            "time": now,
            "supervisor_age_s": state.supervisor_age_s(now),
            "bus_error": state.error,
            "processes": state.processes(now),
            "topics": state.topic_table(now),
        })

    @app.get("/api/topics")
    def topics():
        return jsonify(state.topic_table())

    @app.get("/api/topics/<name>/latest")
    def topic_latest(name: str):
        if name not in TOPICS:
            return error(404, f"unknown topic {name!r}", known=list(TOPICS))
        got = state.get_latest(name)
        if got is None:
            return error(404, f"no message on {name!r} yet", topic=name)
        msg, at = got
        return jsonify({
            "topic": name, "type": type(msg).__name__, "age_s": round(time.time() - at, 3),
            "message": to_jsonable(msg),
        })

    @app.get("/api/frame.jpg")
    def frame():
        got = state.get_latest("frames")
        if got is None or not got[0].jpeg:
            return error(404, "no frame yet: is the camera process running?")
        msg = got[0]
        resp = Response(bytes(msg.jpeg), mimetype="image/jpeg")
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["X-Frame-Id"] = str(msg.frame_id)
        resp.headers["X-Frame-Age-S"] = f"{time.time() - got[1]:.3f}"
        return resp

    @app.get("/api/latency")
    def latency():
        return jsonify({
            "window_s": state.latency.window_s,
            "max_samples": state.latency.max_samples,
            "stages": state.latency_summary(),
        })

    @app.get("/api/system")
    def system_usage():
        out = sampler().sample(dict(state.pids(), api=os.getpid()))
        return jsonify(to_jsonable(out))

    @app.get("/api/models")
    def models():
        return jsonify(models_report(state, config))

    def send_control(action: str, target: str = "") -> Response:
        msg = Control(action=action, target=target, origin="api")
        control.send(msg)
        log.info("control %s %s from %s", action, target, request.remote_addr)
        resp = jsonify({"ok": True, "action": action, "target": target, "seq": msg.seq})
        resp.status_code = 202  # accepted: the supervisor/orchestrator acts on it
        return resp

    @app.post("/api/processes/<name>/restart")
    @authorized
    def restart(name: str):
        known = _known_processes(state, config)
        if name not in known:
            return error(404, f"unknown process {name!r}", known=sorted(known))
        return send_control("restart", name)

    @app.post("/api/hover")
    @authorized
    def hover():
        return send_control("hover")

    @app.post("/api/land")
    @authorized
    def land():
        return send_control("land")

    @app.post("/api/resume")
    @authorized
    def resume():
        return send_control("resume")

    return app
