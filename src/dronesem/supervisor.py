"""The supervisor: starts every enabled process of the table, restarts one
that exits or stops sending heartbeats, and stops them all on Ctrl-C.

A restart waits ``backoff`` seconds, doubling per failure up to
``supervisor.backoff_max_s``; a process that stayed up ``stable_s`` has its
backoff reset. A critical process is restarted forever; another one is given
up after ``GIVE_UP_AFTER`` failures in a row. Shutdown is SIGINT, a grace
period, SIGTERM, a grace period, SIGKILL.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .bus import Broker, Publisher, Subscriber
from .messages import Health, ProcessState
from .processes import ProcessSpec, table as process_table
from .runner import EXIT_CONFIG, die_with_parent

log = logging.getLogger("dronesem.supervisor")

GIVE_UP_AFTER = 8


@dataclass
class Managed:
    spec: ProcessSpec
    proc: subprocess.Popen | None = None
    started: float = 0.0  # monotonic
    restarts: int = 0
    failures: int = 0  # in a row
    last_exit: int | None = None
    last_heartbeat: float | None = None  # monotonic, of the current pid
    next_start: float = 0.0
    gave_up: bool = False
    reason: str = ""
    info: dict = field(default_factory=dict)

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    def __init__(
        self,
        config: dict,
        run_dir: Path,
        table: list[ProcessSpec] | None = None,
        only: list[str] | None = None,
        env: dict | None = None,
    ):
        self.config = config
        self.cfg = config["supervisor"]
        self.run_dir = Path(run_dir)
        table = process_table() if table is None else table
        if only:
            known = {p.name for p in table}
            unknown = [n for n in only if n not in known]
            if unknown:
                raise ValueError(
                    f"--only: unknown process {', '.join(unknown)}; known: {', '.join(sorted(known))}"
                )
            chosen = [p for p in table if p.name in only]
        else:
            chosen = [p for p in table if p.enabled(config)]
        self.disabled = [p.name for p in table if p not in chosen]
        self.procs = {p.name: Managed(p) for p in chosen}
        self.env = dict(os.environ, **(env or {}))
        self._stop = threading.Event()
        self.config_file = self.run_dir / "config.yaml"
        self.broker: Broker | None = None

    # --- lifecycle ------------------------------------------------------------------------------
    def _spawn(self, m: Managed) -> None:
        cmd = [sys.executable, "-m", "dronesem.runner", m.spec.name, str(self.config_file)]
        m.proc = subprocess.Popen(cmd, env=self.env, preexec_fn=die_with_parent)
        m.started = time.monotonic()
        m.last_heartbeat = None
        log.info("started %s (pid %d)", m.spec.name, m.proc.pid)

    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.config_file.write_text(yaml.safe_dump(self.config, sort_keys=False))
        self.broker = Broker(self.config)
        self.health_pub = Publisher("health", self.config)
        self.health_sub = Subscriber("health", self.config)
        self.control_sub = Subscriber("control", self.config)
        for m in self.procs.values():
            self._spawn(m)

    def _schedule_restart(self, m: Managed, why: str) -> None:
        m.reason = why
        up_for = time.monotonic() - m.started
        m.failures = 1 if up_for >= self.cfg["stable_s"] else m.failures + 1
        if not m.spec.critical and m.failures >= GIVE_UP_AFTER:
            m.gave_up = True
            log.error("%s failed %d times in a row (%s); giving up on it", m.spec.name, m.failures, why)
            return
        delay = min(self.cfg["backoff_initial_s"] * 2 ** (m.failures - 1), self.cfg["backoff_max_s"])
        m.next_start = time.monotonic() + delay
        log.warning("%s %s; restarting in %.2f s", m.spec.name, why, delay)

    def _kill(self, m: Managed) -> None:
        if m.proc and m.proc.poll() is None:
            m.proc.kill()
            try:
                m.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass

    def request_restart(self, name: str, why: str = "restart requested") -> bool:
        m = self.procs.get(name)
        if m is None:
            return False
        log.info("%s: %s", name, why)
        self._terminate([m], grace_s=min(self.cfg["grace_s"], 1.0))
        m.last_exit = m.proc.returncode if m.proc else None
        m.proc = None
        m.reason = why
        m.gave_up = False
        m.failures = 0
        m.next_start = time.monotonic()
        return True

    def tick(self) -> None:
        now = time.monotonic()
        for h in self.health_sub.drain():
            m = self.procs.get(h.process)
            if m is not None and h.pid == m.pid:
                m.last_heartbeat = now
                m.info = h.info
        for c in self.control_sub.drain():
            if c.action == "restart" and c.target:
                if not self.request_restart(c.target, f"restart requested by {c.origin or 'operator'}"):
                    log.warning("restart request for unknown process %r ignored", c.target)
        for m in self.procs.values():
            if m.gave_up or self._stop.is_set():
                continue
            if m.proc is None:
                if now >= m.next_start:
                    m.restarts += 1
                    self._spawn(m)
                continue
            code = m.proc.poll()
            if code is not None:
                m.last_exit = code
                m.proc = None
                if code == 0 and not m.spec.restart_on_exit_0:
                    m.gave_up = True
                    m.reason = "exited normally (closed)"
                    log.info("%s exited normally; not restarting it", m.spec.name)
                    continue
                if code == EXIT_CONFIG:
                    m.gave_up = True
                    m.reason = "exited with a configuration error (see its last log line)"
                    log.error("%s exited with a configuration error; not restarting it (fix the "
                              "setting or the model file named above and start again)", m.spec.name)
                    if m.spec.critical:
                        log.error("%s is critical: stopping the system", m.spec.name)
                        self._stop.set()
                    continue
                self._schedule_restart(m, f"exited with code {code}")
                continue
            # A hung process counts: no heartbeat for watchdog_s (startup_s before the first).
            if m.last_heartbeat is None:
                limit, since, what = self.cfg["startup_s"], m.started, "sent no heartbeat"
            else:
                limit, since, what = m.spec.watchdog_s, m.last_heartbeat, "stopped sending heartbeats"
            if now - since > limit:
                log.warning("%s (pid %d) %s for %.1f s; killing it", m.spec.name, m.pid, what, now - since)
                self._kill(m)
                m.last_exit = m.proc.returncode
                m.proc = None
                self._schedule_restart(m, f"{what} for {now - since:.1f} s (watchdog)")

    def states(self) -> list[ProcessState]:
        now = time.monotonic()
        return [
            ProcessState(
                name=m.spec.name,
                pid=m.pid if m.alive else None,
                alive=m.alive,
                restarts=m.restarts,
                last_exit=m.last_exit,
                uptime_s=round(now - m.started, 1) if m.alive else 0.0,
                critical=m.spec.critical,
                enabled=True,
                last_heartbeat_age_s=None if m.last_heartbeat is None else round(now - m.last_heartbeat, 2),
                reason="gave up: " + m.reason if m.gave_up else m.reason,
            )
            for m in self.procs.values()
        ] + [ProcessState(name=n, pid=None, alive=False, enabled=False) for n in self.disabled]

    def publish_state(self) -> None:
        self.health_pub.send(
            Health(process="supervisor", pid=os.getpid(), processes=self.states(),
                   info={"run_dir": str(self.run_dir)})
        )

    def run(self, duration_s: float | None = None) -> None:
        """Supervise until stop() (or SIGINT/SIGTERM when run from the main thread)."""
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, lambda signum, _f: self._stop.set())
        t_end = None if duration_s is None else time.monotonic() + duration_s
        last_pub = 0.0
        try:
            while not self._stop.is_set():
                self.tick()
                if time.monotonic() - last_pub >= 1.0:
                    self.publish_state()
                    last_pub = time.monotonic()
                if t_end is not None and time.monotonic() >= t_end:
                    break
                self._stop.wait(0.05)
        finally:
            self.shutdown()

    def stop(self) -> None:
        self._stop.set()

    def _terminate(self, ms: list[Managed], grace_s: float) -> None:
        live = [m for m in ms if m.alive]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for m in live:
                try:
                    m.proc.send_signal(sig)
                except ProcessLookupError:
                    pass
            wait = max([grace_s] + [m.spec.grace_s or 0.0 for m in live]) if sig == signal.SIGINT else grace_s
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(m.proc.poll() is None for m in live):
                time.sleep(0.02)
            live = [m for m in live if m.proc.poll() is None]
            if not live:
                break
            if sig != signal.SIGKILL:
                log.warning("still running after %s: %s", sig.name, ", ".join(m.spec.name for m in live))
        for m in ms:
            if m.proc is not None:
                try:
                    m.proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    pass

    def shutdown(self) -> None:
        self._stop.set()
        log.info("stopping %d processes", sum(m.alive for m in self.procs.values()))
        self._terminate(list(self.procs.values()), self.cfg["grace_s"])
        for m in self.procs.values():
            if m.proc is not None:
                m.last_exit = m.proc.returncode
        for s in ("health_pub", "health_sub", "control_sub"):
            if hasattr(self, s):
                getattr(self, s).close()
        if self.broker:
            self.broker.close()
            self.broker = None
        log.info("all processes stopped")
