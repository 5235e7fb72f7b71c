"""A cache of the bus, filled by a background thread.

It keeps the newest message of every topic, latency samples per stage
(``stamp - src_stamp`` of each topic, plus the ``e2e_ms``/``llm_ms`` of
commands and ``vlm_ms`` of scenes), the supervisor's process table and the
newest heartbeat of every process. Readers (Flask request threads, the GUI)
only ever take short locked snapshots; the socket work stays in the thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, Iterable

import msgspec
import zmq

from ..bus import RateMeter, SubMaster
from ..stats import percentile
from ..messages import Health, ProcessState
from ..topics import TOPICS

log = logging.getLogger("dronesem.api")

# A process whose newest heartbeat is older than this is shown as not alive
# when no supervisor says otherwise (heartbeats come every second).
HEARTBEAT_ALIVE_S = 3.0


class LatencyTracker:
    """Recent samples per stage (at most ``max_samples``, none older than
    ``window_s``), summarised as median and 95th percentile."""

    def __init__(self, max_samples: int = 200, window_s: float = 30.0):
        self.max_samples = max_samples
        self.window_s = window_s
        self._samples: dict[str, deque[tuple[float, float]]] = {}

    def add(self, stage: str, value_ms: float, now: float | None = None) -> None:
        if value_ms is None or not math.isfinite(value_ms):
            return
        now = time.time() if now is None else now
        d = self._samples.get(stage)
        if d is None:
            d = self._samples[stage] = deque(maxlen=self.max_samples)
        d.append((now, float(value_ms)))

    def add_message(self, topic: str, msg: Any, now: float | None = None) -> None:
        """The latency samples one message carries."""
        src = getattr(msg, "src_stamp", None)
        stamp = getattr(msg, "stamp", 0.0)
        if src and stamp:
            self.add(topic, (stamp - src) * 1000.0, now)
        if topic == "commands":
            if msg.e2e_ms is not None:
                self.add("commands.e2e", msg.e2e_ms, now)
                # Per source too: an LLM command's oldest input is the scene text
                # (held up to orchestrator.scene_refresh_s), a reflex's a ToF reading.
                if msg.source:
                    self.add(f"commands.e2e.{msg.source}", msg.e2e_ms, now)
            if msg.llm_ms is not None:
                self.add("commands.llm", msg.llm_ms, now)
        elif topic == "scene" and msg.vlm_ms is not None:
            self.add("scene.vlm", msg.vlm_ms, now)

    def summary(self, now: float | None = None) -> dict[str, dict[str, float | int]]:
        now = time.time() if now is None else now
        out: dict[str, dict[str, float | int]] = {}
        for stage, d in self._samples.items():
            vals = sorted(v for t, v in d if now - t <= self.window_s)
            if not vals:
                continue
            out[stage] = {
                "median_ms": round(percentile(vals, 50), 2),
                "p95_ms": round(percentile(vals, 95), 2),
                "last_ms": round(d[-1][1], 2),
                "n": len(vals),
            }
        return out

    def history(self, stage: str) -> list[tuple[float, float]]:
        return list(self._samples.get(stage, ()))


def to_jsonable(obj: Any) -> Any:
    """A message as plain JSON values: bytes become ``{"bytes": n}``, and
    non-finite floats ``None`` (JSON has no NaN)."""
    if isinstance(obj, msgspec.Struct):
        return {f: to_jsonable(getattr(obj, f)) for f in obj.__struct_fields__}
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return {"bytes": len(obj)}
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


class BusState:
    """Subscribes to ``topics`` (default: every topic in the table) and keeps
    what the API and the GUI show. ``start()`` runs the thread; ``ingest()``
    is what the thread calls for each message (tests may call it directly)."""

    def __init__(
        self,
        config: dict,
        topics: Iterable[str] | None = None,
        ctx: zmq.Context | None = None,
        max_samples: int = 200,
        window_s: float = 30.0,
    ):
        self.config = config
        self.topics = list(TOPICS) if topics is None else list(topics)
        for t in self.topics:
            if t not in TOPICS:
                raise KeyError(f"unknown topic {t!r}; known topics: {', '.join(TOPICS)}")
        self.ctx = ctx
        self.lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.received_at: dict[str, float] = {}  # wall time of the newest message
        self.counts: dict[str, int] = {t: 0 for t in self.topics}
        self.meters: dict[str, RateMeter] = {t: RateMeter() for t in self.topics}
        self.latency = LatencyTracker(max_samples, window_s)
        self.health: dict[str, tuple[Health, float]] = {}  # process -> (newest, wall time)
        self.supervisor: tuple[Health, float] | None = None
        self.malformed: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self.error: str | None = None

    # --- feeding ---------------------------------------------------------------------
    def ingest(self, topic: str, msg: Any, now: float | None = None) -> None:
        now = time.time() if now is None else now
        with self.lock:
            self.latest[topic] = msg
            self.received_at[topic] = now
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.meters.setdefault(topic, RateMeter()).tick()
            self.latency.add_message(topic, msg, now)
            if topic == "health":
                self.health[msg.process] = (msg, now)
                if msg.process == "supervisor" and msg.processes is not None:
                    self.supervisor = (msg, now)

    def start(self) -> "BusState":
        self._thread = threading.Thread(target=self._run, name="bus-state", daemon=True)
        self._thread.start()
        self._ready.wait(5.0)
        return self

    def _run(self) -> None:
        try:
            sm = SubMaster(self.topics, self.config, self.ctx)
        except Exception as e:  # a bad address: say so in the API instead of dying
            self.error = f"cannot subscribe: {e}"
            log.error(self.error)
            self._ready.set()
            return
        self._ready.set()
        try:
            while not self._stop.is_set():
                if not sm.update(100):
                    continue
                now = time.time()
                for t in self.topics:
                    for msg in sm.msgs[t]:
                        self.ingest(t, msg, now)
                bad = sm.errors()
                if bad:
                    with self.lock:
                        self.malformed = bad
        finally:
            sm.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    # --- reading ---------------------------------------------------------------------
    def get_latest(self, topic: str) -> tuple[Any, float] | None:
        with self.lock:
            if topic not in self.latest:
                return None
            return self.latest[topic], self.received_at[topic]

    def topic_table(self, now: float | None = None) -> dict[str, dict[str, Any]]:
        now = time.time() if now is None else now
        with self.lock:
            out = {}
            for t in self.topics:
                at = self.received_at.get(t)
                out[t] = {
                    "count": self.counts.get(t, 0),
                    "rate_hz": round(self.meters[t].rate(), 2),
                    "expected_hz": TOPICS[t].rate_hz,
                    "age_s": None if at is None else round(now - at, 3),
                    "malformed": self.malformed.get(t, 0),
                }
            return out

    def latency_summary(self, now: float | None = None) -> dict[str, dict[str, float | int]]:
        with self.lock:
            return self.latency.summary(now)

    def processes(self, now: float | None = None) -> list[dict[str, Any]]:
        """Every process the supervisor lists, merged with its own heartbeat;
        processes that only send heartbeats (run alone) are listed too."""
        now = time.time() if now is None else now
        with self.lock:
            health = dict(self.health)
            sup = self.supervisor
        rows: dict[str, dict[str, Any]] = {}
        if sup is not None:
            for p in sup[0].processes or []:
                rows[p.name] = to_jsonable(p)
                rows[p.name]["source"] = "supervisor"
        for name, (h, at) in health.items():
            age = now - at
            row = rows.get(name)
            if row is None:
                row = rows[name] = to_jsonable(
                    ProcessState(name=name, pid=h.pid, alive=age < HEARTBEAT_ALIVE_S)
                )
                row["source"] = "heartbeat"
                row["last_heartbeat_age_s"] = round(age, 3)
            row["rate_hz"] = dict(h.rate_hz)
            row["errors"] = dict(h.errors)
            row["lag_ms"] = h.lag_ms
            row["info"] = to_jsonable(h.info)
            row["health_age_s"] = round(age, 3)
        for row in rows.values():
            row.setdefault("rate_hz", {})
            row.setdefault("errors", {})
            row.setdefault("info", {})
            row.setdefault("health_age_s", None)
        return sorted(rows.values(), key=lambda r: r["name"])

    def supervisor_age_s(self, now: float | None = None) -> float | None:
        now = time.time() if now is None else now
        with self.lock:
            return None if self.supervisor is None else round(now - self.supervisor[1], 3)

    def pids(self, now: float | None = None) -> dict[str, int]:
        """process name -> pid of the running processes: the supervisor's
        table, else recent heartbeats (a process that stopped drops out)."""
        now = time.time() if now is None else now
        out: dict[str, int] = {}
        with self.lock:
            for name, (h, at) in self.health.items():
                if now - at < HEARTBEAT_ALIVE_S:
                    out[name] = h.pid
            if self.supervisor is not None:
                for p in self.supervisor[0].processes or []:
                    if p.pid and p.alive:
                        out[p.name] = p.pid
                    elif not p.alive:
                        out.pop(p.name, None)
        return out

    def model_infos(self) -> dict[str, dict[str, Any]]:
        """process -> its ``info["model"]`` entry, for processes that report one."""
        with self.lock:
            return {
                name: to_jsonable(h.info["model"])
                for name, (h, _at) in self.health.items()
                if isinstance(h.info.get("model"), dict)
            }
