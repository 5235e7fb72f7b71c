"""Synchronous simulation: one trial, the simulator's clock driving every part
(docs/architecture.md §10; CARLA's synchronous mode, ROS's ``use_sim_time``).

``SyncTrial`` runs the processes of ``dronesem up`` — camera, depth, detector,
vlm, orchestrator (with its vehicle layer and mission) — as their real node
objects, stepped in lockstep with the simulator in one OS process:

- the bus is in memory (``LocalBus``: the same publish / subscribe / newest-only
  semantics as ``bus.py``, without sockets), so no message is ever "in flight"
  when time moves;
- the serial link is in memory too, but carries the real bytes: sensor samples
  as type 0x01 frames, MAVLink as type 0x02 frames, parsed by ``FrameParser``
  on both ends (``MemoryReceiver``, ``HostSerial``), and MAVLink by pymavlink in
  the vehicle layer and the simulated flight controller;
- time is a ``clock.VirtualClock`` set to the simulator's time after each
  physics step; the mission and the vehicle's I/O run as clock participants;
- each decision period the runner waits (in wall time, up to
  ``sim.sync.wall_timeout_s``) for the LLM's answer, and the orchestrator applies
  it ``sim.sync.latency_s`` later in simulated time (0: the latency measured).

With a latency budget, a trial's outcome depends only on its seed and its
configuration, never on how loaded the host is.
"""

from __future__ import annotations

import copy
import logging
import time as wall
from collections import defaultdict, deque
from typing import Any, Callable, Iterable

from .. import clock
from ..bus import Liveness, RateMeter
from ..link import codec
from ..link.sensors import sensors_message
from ..topics import topic as lookup_topic
from ..vehicle.transport import Transport
from .receiver import Receiver

log = logging.getLogger("dronesem.sim.sync")

TRIAL_END_PHASES = ("landed", "failed")


class TrialError(RuntimeError):
    """A part of the trial died or hung; the message says which and why."""


# --- the in-memory bus ---------------------------------------------------------------------------
class LocalPublisher:
    def __init__(self, bus: "LocalBus", name: str):
        self.bus = bus
        self.topic = lookup_topic(name)
        self.address = f"local:{name}"
        self.seq = 0
        self.meter = RateMeter()

    def send(self, msg) -> None:
        msg.seq = self.seq
        self.seq += 1
        if not msg.stamp:
            msg.stamp = clock.time()
        self.meter.tick(clock.monotonic())
        for sub in self.bus.subs[self.topic.name]:
            sub._put(msg)

    def close(self) -> None:
        pass


class LocalSubscriber(Liveness):
    def __init__(self, bus: "LocalBus", name: str):
        self.topic = lookup_topic(name)
        self.name = name
        self.address = f"local:{name}"
        # Newest-only for large streams, as the ZeroMQ subscriber's small HWM and draining.
        self._q: deque = deque(maxlen=2 if self.topic.large else 10_000)
        self.meter = RateMeter()
        self.errors = 0
        self.last_error = ""
        self.latest: Any = None
        self.expected_hz = self.topic.rate_hz
        self._bus = bus
        bus.subs[name].append(self)

    def _put(self, msg) -> None:
        self._q.append(msg)

    def _take(self):
        msg = self._q.popleft()
        self.meter.tick(clock.monotonic())
        self.latest = msg
        return msg

    def drain(self) -> list:
        out = []
        while self._q:
            out.append(self._take())
        return out

    def recv(self, timeout_ms: int = 0):
        return self._take() if self._q else None

    def recv_latest(self, timeout_ms: int = 0):
        msgs = self.drain()
        return msgs[-1] if msgs else None

    def close(self) -> None:
        subs = self._bus.subs[self.name]
        if self in subs:
            subs.remove(self)


class LocalSubMaster:
    def __init__(self, bus: "LocalBus", names: Iterable[str]):
        self.subs = {n: LocalSubscriber(bus, n) for n in names}
        self.updated = {n: False for n in self.subs}
        self.msgs: dict[str, list] = {n: [] for n in self.subs}

    def update(self, timeout_ms: int = 0) -> bool:
        for n, s in self.subs.items():
            got = s.drain()
            self.msgs[n] = (got[-1:] if s.topic.large else got)
            self.updated[n] = bool(got)
        return any(self.updated.values())

    def __getitem__(self, name: str):
        return self.subs[name].latest

    def alive(self, name: str) -> bool:
        return self.subs[name].alive

    def on_time(self, name: str) -> bool:
        return self.subs[name].on_time

    @property
    def all_alive(self) -> bool:
        return all(s.alive for s in self.subs.values())

    def errors(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        for s in self.subs.values():
            s.close()


class LocalBus:
    def __init__(self):
        self.subs: dict[str, list[LocalSubscriber]] = defaultdict(list)

    def pub(self, name: str) -> LocalPublisher:
        return LocalPublisher(self, name)

    def sub(self, name: str) -> LocalSubscriber:
        return LocalSubscriber(self, name)

    def submaster(self, names: Iterable[str]) -> LocalSubMaster:
        return LocalSubMaster(self, names)


# --- the in-memory serial link ---------------------------------------------------------------------
class MemoryReceiver(Receiver):
    """The simulated ESP32 receiver with a byte buffer for a pty."""

    def _open_port(self, link_path) -> None:
        self.to_host = bytearray()  # what the host reads
        self.from_host = bytearray()  # what the host wrote

    def _write(self, data: bytes) -> None:
        self.to_host += data
        self.written += len(data)

    def poll(self) -> int:
        if not self.from_host:
            return 0
        chunk = bytes(self.from_host)
        self.from_host.clear()
        return self.to_fc(chunk)

    def close(self) -> None:
        pass


class SerialTransport(Transport):
    """The vehicle layer's end of the in-memory link: MAVLink out as 0x02 frames,
    MAVLink in from the host parser. ``read`` waits in simulated time."""

    def __init__(self, receiver: MemoryReceiver):
        self.receiver = receiver
        self.inbox = bytearray()
        self.closed = False
        self.describe = "synchronous (in-memory serial link)"

    def write(self, data: bytes) -> int:
        for frame in codec.encode_mavlink(bytes(data)):
            self.receiver.from_host += frame
        return len(data)

    def read(self, timeout_s: float) -> bytes:
        clock.wait_until(lambda: bool(self.inbox) or self.closed, timeout_s)
        data = bytes(self.inbox)
        self.inbox.clear()
        return data

    def close(self) -> None:
        self.closed = True


class HostSerial:
    """The host's end: what the sensors process does with the bytes."""

    def __init__(self, receiver: MemoryReceiver, transport: SerialTransport, sensors_pub: LocalPublisher):
        self.receiver = receiver
        self.transport = transport
        self.sensors_pub = sensors_pub
        self.parser = codec.FrameParser()
        self.samples = 0

    def pump(self) -> None:
        if not self.receiver.to_host:
            return
        chunk = bytes(self.receiver.to_host)
        self.receiver.to_host.clear()
        for d in self.parser.feed(chunk):
            if d.ftype == codec.TYPE_SENSOR:
                self.sensors_pub.send(sensors_message(d.value, clock.time()))
                self.samples += 1
            elif d.ftype == codec.TYPE_MAVLINK:
                self.transport.inbox += d.value


# --- the trial ----------------------------------------------------------------------------------------
def sync_config(config: dict) -> dict:
    """The configuration a synchronous trial runs with: stepped (not real time),
    no window, the synchronous render rate, no report files of its own."""
    c = copy.deepcopy(config)
    sc = c["sim"]
    sc["realtime"] = False
    sc["gui"] = "off"
    sc["render_fps"] = float(sc["sync"]["render_fps"])
    sc["report"] = False
    return c


class SyncTrial:
    """Build with a config (``sync_config`` applied here), ``run(max_s)``, read
    ``report()``; ``close()`` always."""

    def __init__(self, config: dict, *, backend=None, progress: Callable[[float], None] | None = None):
        from ..decide.orchestrator import Orchestrator
        from ..perception.camera_node import CameraNode
        from ..perception.depth_node import DepthNode
        from ..perception.detector_node import DetectorNode
        from ..perception.sources import SimSource
        from ..vehicle import Mission, Vehicle
        from ..vlm.process import VlmNode
        from .node import Simulation

        self.config = c = sync_config(config)
        self.clock = clock.VirtualClock(wall_timeout_s=float(c["sim"]["sync"]["wall_timeout_s"]))
        self._previous_clock = clock.get()
        clock.use(self.clock)
        self.progress = progress
        self.closed = False
        self.sim = None
        self.vehicle = None
        self.mission = None
        self.orch = None
        self.nodes: list = []
        self.error = ""
        self.decisions_waited = 0
        self.wall_waiting_s = 0.0
        self.backend = backend
        self._classes = (Orchestrator, CameraNode, DepthNode, DetectorNode, SimSource, Mission, Vehicle, VlmNode)
        self.restarts: list[dict] = []
        self._pending: list[tuple[float, str, dict]] = []  # (simulated time, process, its restart record)
        try:
            self.sim = s = Simulation(c, gui=False, camera=True, receiver=False, udp=False)
            s.receiver = MemoryReceiver(s.fc, None, s.rng)
            bus = self.bus = LocalBus()
            self.cam_pub = bus.pub("sim_camera")
            self.transport = SerialTransport(s.receiver)
            self.host = HostSerial(s.receiver, self.transport, bus.pub("sensors"))
            self.commands = bus.sub("commands")
            for name in ("camera", "depth", "detector", "vlm"):
                self._start(name)
            self._start("orchestrator")
        except BaseException:
            self.close()
            raise
        self.vlm_period = 1.0 / max(float(c["vlm"]["rate_hz"]), 1e-3)
        self._next_vlm = 0.0
        self.command_log: list[dict] = []
        self.llm_ms: list[float] = []

    # --- the processes ----------------------------------------------------------------------------
    PROCESSES = ("camera", "depth", "detector", "vlm", "orchestrator")

    def _start(self, name: str) -> None:
        Orchestrator, CameraNode, DepthNode, DetectorNode, SimSource, Mission, Vehicle, VlmNode = self._classes
        self._stop(name)  # never two of one process
        c, bus = self.config, self.bus
        health = bus.pub("health")
        if name == "camera":
            self.camera = CameraNode(c, source=SimSource(c, subscriber=bus.sub("sim_camera")),
                                     frames=bus.pub("frames"), health=health)
            node = self.camera
        elif name == "depth":
            self.depth = node = DepthNode(c, depth=bus.pub("depth"), sm=bus.submaster(["frames", "sensors"]),
                                          sim_sub=bus.sub("sim_camera"), health=health)
        elif name == "detector":
            self.detector = node = DetectorNode(c, detections=bus.pub("detections"), sm=bus.submaster(["frames", "sensors"]),
                                                sim_sub=bus.sub("sim_camera"), depth_sub=bus.sub("depth"),
                                                health=health)
        elif name == "vlm":
            self.vlm = node = VlmNode(c, health=health, sm=bus.submaster(["frames", "detections", "depth"]),
                                      scene=bus.pub("scene"))
        elif name == "orchestrator":
            from ..decide.orchestrator import INPUT_TOPICS

            self.transport.closed = False
            transport = self.transport
            self.vehicle = Vehicle(c, transport_factory=lambda _cfg, _url: transport)
            self.mission = Mission(self.vehicle, c)
            topics = INPUT_TOPICS + (("frames",) if c["mission"]["pad_detect"] in ("marker", "either") else ())
            self.orch = node = Orchestrator(c, sm=bus.submaster(topics), commands=bus.pub("commands"),
                                            health=health, vehicle=self.vehicle, mission=self.mission,
                                            backend=self.backend, connect_vehicle=False)
            # No preflight: the trial steps every process from its first tick (depth and
            # detections are there within a frame) and waits for the LLM itself
            # (_wait_llm_loaded), and the flight tables stay comparable across versions.
            self.mission.ready_check = None
        else:
            raise ValueError(f"no process {name!r} in a synchronous trial; one of {', '.join(self.PROCESSES)}")
        node.setup()
        if name == "orchestrator":
            self._wait_llm_loaded()
            self.vehicle.connect(timeout_s=0)
            self.mission.start()
        self.nodes = [n for n in self.nodes if n.name != node.name] + [node]

    def _stop(self, name: str) -> None:
        node = next((n for n in self.nodes if n.name == name), None)
        if node is None:
            return
        self.nodes.remove(node)
        if name == "orchestrator":
            self._stop_vehicle()
            self.orch = None
        try:
            node.teardown()
        finally:
            node.close()
        if name == "orchestrator" and self.backend is not None and self.orch is None:
            self.backend = None  # a restarted process loads its model again

    def _stop_vehicle(self) -> None:
        if self.mission is not None:
            self.mission.stop()
        if self.vehicle is not None:
            self.vehicle._stop.set()  # the I/O thread ends at its next wake...
        self.transport.close()  # ...which a closed link is
        if self.vehicle is not None:
            self.clock.settle()
            self.vehicle.close()
        self.transport.inbox.clear()

    def kill(self, name: str, down_s: float = 0.25) -> dict:
        """What a SIGKILL and the supervisor's restart do to the flight: the
        process is gone at once and a fresh one starts ``down_s`` simulated
        seconds later (the supervisor's first restart delay)."""
        if name not in self.PROCESSES:
            raise ValueError(f"no process {name!r} in a synchronous trial; one of {', '.join(self.PROCESSES)}")
        self._stop(name)
        # Killed again before its restart: the supervisor starts it once, later.
        for p in self._pending:
            if p[1] == name:
                p[2]["restarted_t"] = "killed again first"
        self._pending = [p for p in self._pending if p[1] != name]
        rec = {"process": name, "killed_t": round(self.sim.t, 3), "restarted_t": None}
        self.restarts.append(rec)
        self._pending.append((self.sim.t + down_s, name, rec))
        return rec

    def _restart_due(self) -> None:
        for item in list(self._pending):
            t, name, rec = item
            if self.sim.t + 1e-9 >= t:
                self._pending.remove(item)
                self._start(name)
                rec["restarted_t"] = round(self.sim.t, 3)

    def _running(self, name: str) -> bool:
        return any(n.name == name for n in self.nodes)

    def _wait_llm_loaded(self) -> None:
        w = self.orch.worker
        if w is None:
            return
        if not w.loaded.wait(float(self.config["sim"]["sync"]["wall_timeout_s"])):
            raise TrialError("the LLM backend did not load within sim.sync.wall_timeout_s")

    # --- stepping --------------------------------------------------------------------------------
    def step(self) -> None:
        s = self.sim
        frame = s.tick(render=True)
        self.host.pump()
        self.clock.advance_to(s.t)
        if self._pending:
            self._restart_due()
        if frame is not None:
            self.cam_pub.send(frame)
            for name in ("camera", "depth", "detector"):
                if self._running(name):
                    getattr(self, name).step()
        if s.t + 1e-9 >= self._next_vlm:
            self._next_vlm += self.vlm_period
            if self._running("vlm"):
                self.vlm.step()
        if self.orch is not None:
            self.orch.step()
            if self.orch.deciding:
                self._wait_decision()
        self.clock.settle()
        for cmd in self.commands.drain():
            self.command_log.append({"t": round(s.t, 3), "source": cmd.source, "vx": cmd.vx, "vy": cmd.vy,
                                     "vz": cmd.vz, "yaw": cmd.yaw, "reason": cmd.reason, "llm_ms": cmd.llm_ms})
            if cmd.llm_ms is not None:
                self.llm_ms.append(cmd.llm_ms)

    def _wait_decision(self) -> None:
        """The simulator waits for the model (wall time); the orchestrator then
        holds the answer for its latency in simulated time."""
        w = self.orch.worker
        limit = float(self.config["sim"]["sync"]["wall_timeout_s"])
        t0 = wall.monotonic()
        while w.busy_since is not None:
            if wall.monotonic() - t0 > limit:
                raise TrialError(f"the LLM did not answer within {limit:.0f} s of wall time (it hangs)")
            if not w.thread.is_alive():
                raise TrialError("the LLM worker thread died")
            wall.sleep(0.0005)
        self.decisions_waited += 1
        self.wall_waiting_s += wall.monotonic() - t0

    def finished(self) -> bool:
        return (self.orch is not None and self.mission.phase in TRIAL_END_PHASES
                and not self.sim.vehicle.airborne)

    def run(self, max_s: float) -> None:
        s = self.sim
        next_progress = 10.0
        while s.t + 1e-9 < max_s and not self.finished():
            self.step()
            if self.progress is not None and s.t >= next_progress:
                next_progress += 10.0
                self.progress(s.t)

    # --- results --------------------------------------------------------------------------------
    def report(self) -> dict:
        counts = defaultdict(int)
        for c in self.command_log:
            counts[c["source"]] += 1
        return self.sim.report({
            "mission": self.mission.info(),
            "mission_history": [[round(t, 3), p] for t, p in self.mission.history],
            "commands_by_source": dict(counts),
            "llm_ms": list(self.llm_ms),
            "orchestrator_counts": dict(self.orch.counts) if self.orch is not None else {},
            "restarts": self.restarts,
            "start": [round(v, 3) for v in self.sim.start],
            "seed": int(self.config["sim"]["seed"]),
        })

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if getattr(self, "transport", None) is not None:
                self._stop_vehicle()
            for n in self.nodes:
                try:
                    n.teardown()
                except Exception as e:  # noqa: BLE001 - a node's teardown must not hide the result
                    log.debug("teardown of %s: %s", n.name, e)
        finally:
            if self.sim is not None:
                self.sim.close()
            clock.use(self._previous_clock)
