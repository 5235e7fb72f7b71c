"""The process's clock: real time, or the simulator's (docs/architecture.md §10).

Everything that stamps a message, checks freshness, times a failsafe or waits
asks this module instead of ``time``::

    from . import clock
    now = clock.monotonic()
    clock.wait_event(self._wake, 0.1)

Real time (``RealClock``) is the default and costs nothing: each call is the
``time`` function it stands for.

In synchronous mode (``VirtualClock``, set by the trial runner with
``clock.use``) time moves only when the simulator advances it, as in CARLA's
synchronous mode or ROS's ``use_sim_time``. Threads that take part in the
simulated world (the mission sequence, the vehicle's MAVLink I/O) are started
with ``clock.start_thread``; they run one at a time, handing the baton back
whenever they wait, so that every wait ends at a definite simulated instant and
a trial replays exactly from its seed. Their waits are predicates evaluated by
the runner: a waiter wakes when its predicate holds or its simulated deadline
has passed, never because the host was fast or slow.
"""

from __future__ import annotations

import threading
import time as _time
from typing import Callable

Predicate = Callable[[], bool]


class SyncTimeout(RuntimeError):
    """A participating thread did not yield within the wall-time limit (it hangs)."""


class RealClock:
    virtual = False

    @staticmethod
    def monotonic() -> float:
        return _time.monotonic()

    @staticmethod
    def time() -> float:
        return _time.time()

    @staticmethod
    def sleep(seconds: float) -> None:
        _time.sleep(max(seconds, 0.0))

    @staticmethod
    def wait_event(event: threading.Event, timeout_s: float) -> bool:
        return event.wait(max(timeout_s, 0.0))

    @staticmethod
    def wait_until(pred: Predicate, timeout_s: float, poll_s: float = 0.005) -> bool:
        deadline = _time.monotonic() + timeout_s
        while not pred():
            left = deadline - _time.monotonic()
            if left <= 0:
                return False
            _time.sleep(min(poll_s, left))
        return True

    @staticmethod
    def start_thread(target: Callable[[], None], name: str) -> threading.Thread:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        return t


class _Waiter:
    __slots__ = ("deadline", "pred", "go", "order")

    def __init__(self, deadline: float, pred: Predicate | None, order: int):
        self.deadline = deadline
        self.pred = pred
        self.go = False
        self.order = order


class VirtualClock:
    """Simulated time, advanced by one runner thread (``advance_to``)."""

    virtual = True

    def __init__(self, epoch: float = 1_767_225_600.0, wall_timeout_s: float = 30.0):
        self.epoch = epoch  # time() at simulated t = 0: a fixed date, so stamps replay too
        self.wall_timeout_s = wall_timeout_s
        self._t = 0.0
        self._cv = threading.Condition()
        self._order: dict[int, int] = {}  # participant thread ident -> start order
        self._names: dict[int, str] = {}
        self._waiting: dict[int, _Waiter] = {}
        self._running: set[int] = set()
        self._started = 0

    # --- reading ------------------------------------------------------------------------------
    def monotonic(self) -> float:
        return self._t

    def time(self) -> float:
        return self.epoch + self._t

    # --- waiting (participants) ---------------------------------------------------------------
    def wait_until(self, pred: Predicate | None, timeout_s: float) -> bool:
        """Wait in simulated time until ``pred()`` holds or ``timeout_s`` passed."""
        if pred is not None and pred():
            return True
        if timeout_s <= 0:
            return False
        me = threading.get_ident()
        with self._cv:
            if me not in self._order:
                # Not a participant (a worker thread, a test's helper): it cannot
                # hold the simulation, so it waits in real time for the predicate.
                pass
            else:
                w = _Waiter(self._t + timeout_s, pred, self._order[me])
                self._waiting[me] = w
                self._running.discard(me)
                self._cv.notify_all()
                while not w.go:
                    self._cv.wait()
                del self._waiting[me]
                return bool(pred()) if pred is not None else False
        return RealClock.wait_until(pred or (lambda: False), timeout_s)

    def sleep(self, seconds: float) -> None:
        self.wait_until(None, seconds)

    def wait_event(self, event: threading.Event, timeout_s: float) -> bool:
        return self.wait_until(event.is_set, timeout_s)

    def start_thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        """Start a participant and let it run until it first waits (or ends)."""
        registered = threading.Event()

        def run() -> None:
            me = threading.get_ident()
            with self._cv:
                self._order[me] = self._started
                self._names[me] = name
                self._started += 1
                self._running.add(me)
            registered.set()
            try:
                target()
            finally:
                with self._cv:
                    self._order.pop(me, None)
                    self._names.pop(me, None)
                    self._running.discard(me)
                    self._cv.notify_all()

        t = threading.Thread(target=run, name=name, daemon=True)
        t.start()
        registered.wait()
        self.settle()
        return t

    # --- driving (the runner) -----------------------------------------------------------------
    def settle(self) -> None:
        """Let every participant whose wait is over run, one at a time in start
        order, until all wait again; raises SyncTimeout if one does not yield."""
        with self._cv:
            while True:
                if self._running:
                    if not self._cv.wait_for(lambda: not self._running, self.wall_timeout_s):
                        names = ", ".join(self._names.get(i, str(i)) for i in self._running)
                        raise SyncTimeout(f"thread(s) {names} did not yield within "
                                          f"{self.wall_timeout_s:.0f} s of wall time: they hang")
                    continue
                due = [(w.order, i, w) for i, w in self._waiting.items()
                       if not w.go and (self._t >= w.deadline or (w.pred is not None and w.pred()))]
                if not due:
                    return
                _, ident, w = min(due, key=lambda x: x[0])
                w.go = True
                self._running.add(ident)
                self._cv.notify_all()

    def advance_to(self, t: float) -> None:
        self.settle()
        if t > self._t:
            self._t = t
        self.settle()

    @property
    def participants(self) -> list[str]:
        with self._cv:
            return sorted(self._names.values())


_clock: RealClock | VirtualClock = RealClock()


def use(c: RealClock | VirtualClock) -> None:
    """Make ``c`` the process's clock (the trial runner sets a VirtualClock)."""
    global _clock
    _clock = c


def get() -> RealClock | VirtualClock:
    return _clock


def virtual() -> bool:
    return _clock.virtual


def monotonic() -> float:
    return _clock.monotonic()


def time() -> float:
    return _clock.time()


def sleep(seconds: float) -> None:
    _clock.sleep(seconds)


def wait_event(event: threading.Event, timeout_s: float) -> bool:
    return _clock.wait_event(event, timeout_s)


def wait_until(pred: Predicate, timeout_s: float) -> bool:
    return _clock.wait_until(pred, timeout_s)


def start_thread(target: Callable[[], None], name: str) -> threading.Thread:
    return _clock.start_thread(target, name)
