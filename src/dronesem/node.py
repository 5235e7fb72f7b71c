"""The node base every process is built on.

A node owns its publishers and subscribers (injectable for tests), runs
``step()`` in a rate-kept loop, sends a heartbeat on ``health`` every second
from that same loop (so a hung step is a missed heartbeat, which the
supervisor's watchdog acts on), and exits cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from typing import Any, Iterable

import zmq

from .bus import Publisher, SubMaster, Subscriber
from .messages import Health


class Ratekeeper:
    """Keeps a loop at ``rate_hz``; ``lagging`` when a step overran its period."""

    def __init__(self, rate_hz: float, lag_warn_s: float | None = None):
        self.period = 1.0 / rate_hz
        self.next = time.monotonic() + self.period
        self.frame = 0
        self.lag_s = 0.0  # how late the last step ended (0 when on time)
        self.lag_warn_s = lag_warn_s
        self.lagging = False

    def keep_time(self) -> bool:
        """Sleep until the next period; returns True when this step was late."""
        self.frame += 1
        now = time.monotonic()
        remaining = self.next - now
        if remaining > 0:
            time.sleep(remaining)
            self.lag_s = 0.0
            self.lagging = False
            self.next += self.period
        else:
            self.lag_s = -remaining
            self.lagging = True
            # Do not try to catch up with a burst: restart the schedule from now.
            self.next = now + self.period
        return self.lagging


class Node:
    """Subclass, set ``name`` and ``rate_hz`` (None: step blocks on its own
    sockets with a short timeout), and implement ``step``."""

    name = "node"
    rate_hz: float | None = 10.0
    heartbeat_s = 1.0

    def __init__(self, config: dict, *, ctx: zmq.Context | None = None, health: Publisher | None = None):
        self.config = config
        self.ctx = ctx or zmq.Context.instance()
        self.log = logging.getLogger(f"dronesem.{self.name}")
        self.pid = os.getpid()
        self.publishers: dict[str, Publisher] = {}
        self.subscribers: list[Subscriber] = []
        self.errors: dict[str, int] = {}
        self.info: dict[str, Any] = {}
        self._health = health if health is not None else Publisher("health", config, self.ctx)
        self._stop = threading.Event()
        self._last_heartbeat = 0.0
        self.ratekeeper: Ratekeeper | None = None
        self.steps = 0

    # --- sockets ---------------------------------------------------------------------------------
    def publisher(self, topic: str, pub: Publisher | None = None) -> Publisher:
        """A publisher for ``topic`` (or the injected one), reported in heartbeats."""
        p = pub if pub is not None else Publisher(topic, self.config, self.ctx)
        self.publishers[topic] = p
        return p

    def submaster(self, topics: Iterable[str], sm: SubMaster | None = None, **kw) -> SubMaster:
        s = sm if sm is not None else SubMaster(topics, self.config, self.ctx, **kw)
        self.subscribers.extend(s.subs.values())
        return s

    def subscriber(self, topic: str, sub: Subscriber | None = None, **kw) -> Subscriber:
        s = sub if sub is not None else Subscriber(topic, self.config, self.ctx, **kw)
        self.subscribers.append(s)
        return s

    # --- bookkeeping -----------------------------------------------------------------------------
    def count_error(self, kind: str, message: str | None = None) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1
        if message and (self.errors[kind] <= 3 or self.errors[kind] % 100 == 0):
            self.log.warning("%s (%s #%d)", message, kind, self.errors[kind])

    def heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_heartbeat < self.heartbeat_s:
            return
        self._last_heartbeat = now
        errors = dict(self.errors)
        for s in self.subscribers:
            if s.errors:
                errors[f"malformed:{s.name}"] = s.errors
        self._health.send(
            Health(
                process=self.name,
                pid=self.pid,
                alive=True,
                rate_hz={t: round(p.meter.rate(), 2) for t, p in self.publishers.items()},
                errors=errors,
                lag_ms=round((self.ratekeeper.lag_s if self.ratekeeper else 0.0) * 1000, 2),
                info=self.info,
            )
        )

    # --- lifecycle -------------------------------------------------------------------------------
    def setup(self) -> None:
        """Open devices, load models. Heartbeats are sent before and after."""

    def step(self) -> None:
        raise NotImplementedError

    def teardown(self) -> None:
        """Release devices."""

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, _frame):
            self.log.info("received %s, stopping", signal.Signals(signum).name)
            self._stop.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self, max_steps: int | None = None, duration_s: float | None = None) -> int:
        self._install_signals()
        self.heartbeat(force=True)
        try:
            self.setup()
            self.heartbeat(force=True)
            self.log.info("%s running (pid %d)", self.name, self.pid)
            self.ratekeeper = Ratekeeper(self.rate_hz) if self.rate_hz else None
            t_end = None if duration_s is None else time.monotonic() + duration_s
            while not self._stop.is_set():
                self.step()
                self.steps += 1
                self.heartbeat()
                if max_steps is not None and self.steps >= max_steps:
                    break
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if self.ratekeeper:
                    self.ratekeeper.keep_time()
        finally:
            try:
                self.teardown()
            finally:
                self.close()
        return 0

    def close(self) -> None:
        for p in self.publishers.values():
            p.close()
        for s in self.subscribers:
            s.close()
        self._health.close()
