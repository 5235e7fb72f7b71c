"""The orchestrator node end to end over real ZeroMQ sockets, with a fake
vehicle object injected in place of the MAVLink layer."""

import contextlib
import math
import threading
import time

import pytest

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.decide.llm.base import LlmBackend, LlmReply
from dronesem.decide.orchestrator import Mode, Orchestrator, Snapshot, select_mode
from dronesem.messages import Control, DetectedObject, Detections, Frame, Sensors, Tof

CLEAR = dict(front=3000, back=2000, right=1800, left=1500, up=1200, down=1100)


class FakeVehicle:
    def __init__(self):
        self.calls: list[tuple] = []
        self.lock = threading.Lock()

    def send_velocity(self, vx, vy, vz_up, yaw):
        with self.lock:
            self.calls.append(("velocity", vx, vy, vz_up, yaw))

    def hover(self):
        with self.lock:
            self.calls.append(("hover",))

    def land(self):
        with self.lock:
            self.calls.append(("land",))

    def of(self, kind):
        with self.lock:
            return [c for c in self.calls if c[0] == kind]


class FakeMission:
    def __init__(self, exploring=True, phase=None):
        self._exploring = exploring
        self.phase = phase or ("explore" if exploring else "sync")
        self.land_reasons = []
        self.reflex_active = False

    def exploring(self):
        return self._exploring and not self.land_reasons

    def airborne(self):
        return self.phase in ("takeoff", "sync", "explore") and not self.land_reasons

    def pad_seen(self, det, frame=None):
        return det is not None and any(o.class_name == "landing_pad" for o in det.objects)

    def sighting_text(self):
        return ""

    def request_land(self, reason):
        self.land_reasons.append(reason)

    def info(self):
        return {"phase": "explore" if self._exploring else "sync"}


def sensors(**tof):
    return Sensors(tof_mm=Tof(**{**CLEAR, **tof}), accel_mps2=[0.0, 0.0, 9.81], gyro_rps=[0.0, 0.0, 0.0],
                   src_stamp=time.time())


@contextlib.contextmanager
def running(config, **kw):
    node = Orchestrator(config, connect_vehicle=False, **kw)
    t = threading.Thread(target=node.run, kwargs={"duration_s": 30}, daemon=True)
    t.start()
    try:
        yield node
    finally:
        node.stop()
        t.join(5)
        assert not t.is_alive()


def wait_for(sub, pred, feed=None, timeout=5.0):
    """Receive commands until pred(cmd); call feed() between tries (keeps sensors coming)."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        if feed:
            feed()
        c = sub.recv(20)
        if c is not None:
            seen.append(c)
            if pred(c):
                return c
    raise AssertionError(f"no matching command in {timeout} s; got sources {[c.source for c in seen][-20:]}")


@pytest.fixture
def io(bus_config):
    pub = Publisher("sensors", bus_config)
    sub = Subscriber("commands", bus_config)
    yield pub, sub
    pub.close()
    sub.close()


@pytest.mark.parametrize("side,axis,sign", [("front", 0, -1), ("left", 1, +1), ("up", 2, -1)])
def test_reflex_command_at_once(bus_config, io, side, axis, sign):
    bus_config["orchestrator"]["policy"] = "rule"
    pub, sub = io
    veh = FakeVehicle()
    raw = {"front": 250, "back": 250, "right": 250, "left": 250, "up": 100, "down": 200}[side] + 20
    with running(bus_config, vehicle=veh):
        c = wait_for(sub, lambda c: c.source == "reflex", feed=lambda: pub.send(sensors(**{side: raw})))
        v = (c.vx, c.vy, c.vz)
        assert v[axis] * sign > 0, (side, v)
        assert side in c.reason and c.e2e_ms is not None and c.e2e_ms >= 0
        time.sleep(0.05)
        sent = veh.of("velocity")
        assert sent and any(s[1 + axis] * sign > 0 for s in sent)


def test_rule_decisions_then_stale_sensors_hover(bus_config, io):
    bus_config["orchestrator"].update(policy="rule", decision_hz=10.0)
    pub, sub = io
    veh = FakeVehicle()
    with running(bus_config, vehicle=veh) as node:
        c = wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors()))
        assert c.vx > 0  # front is the roomiest
        assert c.e2e_ms is not None
        # stop the sensors: after stale_sensors_s (0.2 s) the drone hovers
        c = wait_for(sub, lambda c: c.source == "hover", timeout=5.0)
        assert "stale" in c.reason and (c.vx, c.vy, c.vz, c.yaw) == (0, 0, 0, 0)
        assert veh.of("hover")
        n0 = node.counts["hover"]
        time.sleep(1.0)
        assert 1 <= node.counts["hover"] - n0 <= 1.0 * bus_config["orchestrator"]["decision_hz"] + 2


def test_commands_reach_the_vehicle_only_while_exploring(bus_config, io):
    bus_config["orchestrator"].update(policy="rule", decision_hz=20.0)
    pub, sub = io
    veh = FakeVehicle()
    # On the ground (before arming): no decisions are made, and the reflex does not move it.
    with running(bus_config, vehicle=veh, mission=FakeMission(exploring=False, phase="arming")) as node:
        wait_for(sub, lambda c: c.source == "reflex", feed=lambda: pub.send(sensors(front=260)))
        # This node's own reflex held back (a reflex on the bus can still be the
        # previous test's node shutting down on a loaded machine).
        # The node counts the held-back reflex before the same loop step sets its
        # mode, so both are waited for.
        deadline = time.monotonic() + 5.0
        while (node.counts["not_exploring"] < 1 or node.mode not in (Mode.WAITING, Mode.REFLEX)) \
                and time.monotonic() < deadline:
            pub.send(sensors(front=260))
            time.sleep(0.02)
        assert veh.calls == []
        assert node.counts["not_exploring"] >= 1 and node.counts["rule"] == 0
        assert node.mode in (Mode.WAITING, Mode.REFLEX)


@pytest.mark.parametrize("phase", ["takeoff", "sync"])
def test_the_reflex_flies_during_take_off_and_the_synchronisation_hover(bus_config, io, phase):
    """Airborne but not yet exploring: the shield's reflex reaches the vehicle
    (decisions do not), and the mission's hold hover waits while it acts."""
    bus_config["orchestrator"].update(policy="rule", decision_hz=20.0)
    pub, sub = io
    veh = FakeVehicle()
    mission = FakeMission(exploring=False, phase=phase)
    with running(bus_config, vehicle=veh, mission=mission) as node:
        for _ in range(20):
            pub.send(sensors())
            time.sleep(0.01)
        assert veh.of("velocity") == [] and node.counts["rule"] == 0  # no decisions before exploring
        wait_for(sub, lambda c: c.source == "reflex", feed=lambda: pub.send(sensors(left=260)))
        time.sleep(0.05)
        sent = veh.of("velocity")
        assert sent and sent[-1][2] > 0  # away from the left wall, to the right
        assert mission.reflex_active


def test_the_floor_is_no_obstacle_while_taking_off(bus_config, io):
    bus_config["orchestrator"].update(policy="rule", decision_hz=20.0)
    pub, sub = io
    veh = FakeVehicle()
    with running(bus_config, vehicle=veh, mission=FakeMission(exploring=False, phase="takeoff")) as node:
        for _ in range(30):
            pub.send(sensors(down=150))
            time.sleep(0.01)
        assert veh.of("velocity") == [] and node.counts["reflex"] == 0


def test_control_hover_resume_land(bus_config, io):
    bus_config["orchestrator"].update(policy="rule", decision_hz=20.0)
    pub, sub = io
    broker = Broker(bus_config)
    ctl = Publisher("control", bus_config)
    veh = FakeVehicle()
    mission = FakeMission()
    try:
        with running(bus_config, vehicle=veh, mission=mission):
            feed = lambda: pub.send(sensors())  # noqa: E731
            wait_for(sub, lambda c: c.source == "rule", feed=feed)
            sent = [False]

            def hover_feed():
                feed()
                if not sent[0]:
                    ctl.send(Control(action="hover", origin="test"))
            c = wait_for(sub, lambda c: c.source == "hover", feed=hover_feed)
            assert "operator" in c.reason
            # held: no rule decision while hovering
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                feed()
                c = sub.recv(20)
                if c is not None:
                    assert c.source in ("hover", "reflex"), c.source
            ctl.send(Control(action="resume", origin="test"))
            wait_for(sub, lambda c: c.source == "rule", feed=feed)
            ctl.send(Control(action="land", origin="test"))
            c = wait_for(sub, lambda c: c.source == "land", feed=feed)
            assert mission.land_reasons and "operator" in mission.land_reasons[0]
    finally:
        ctl.close()
        broker.close()


@pytest.mark.parametrize("front", [3000, 400])  # 400 mm: a wall 150 mm beyond the shield, in the slow zone
def test_landing_pad_requests_land(bus_config, io, front):
    """The pad approach flies straight at a pad nearly ahead, slowed near a wall
    like any decision, and lands once its dead reckoning of the set-points sent
    covers the distance (so a slowed approach does not land short)."""
    bus_config["orchestrator"]["policy"] = "rule"
    bus_config["mission"]["approach_lag_s"] = 0.0  # an instant vehicle: the distance is the set-points' (the lag: test_pad_approach)
    bus_config["sim"]["camera_offset_fwd_m"] = 0.0  # the camera at the centre (its offset: test_pad_approach)
    pub, sub = io
    det = Publisher("detections", bus_config)
    mission = FakeMission()
    # 1.5 m along the optical axis, 0.5 m below it: with the simulator's 10° camera
    # pitch, 1.5 cos 10° - 0.5 sin 10° = 1.39 m ahead, 0.2 m to the right (8° off: no turn first).
    pad = Detections(frame_id=1, objects=[DetectedObject(bbox=[0, 0, 9, 9], score=0.9, class_id=80,
                                                         class_name="landing_pad", center_m=[0.2, 0.5, 1.5])])
    slow = 1.0 if front == 3000 else (400 - 250 - 30) / (300 - 30)  # shield.slow_near's factor
    try:
        with running(bus_config, vehicle=FakeVehicle(), mission=mission):
            wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors(front=front)))  # connected
            sent = [0]

            def once():
                pub.send(sensors())  # room to turn when it starts; the wall comes after
                if not sent[0]:
                    det.send(pad)
                    sent[0] = 1
            c = wait_for(sub, lambda c: c.source == "land", feed=once)
            assert "stopping before it turns" in c.reason and (c.vx, c.vy, c.yaw) == (0.0, 0.0, 0.0)
            c = wait_for(sub, lambda c: c.source == "land", feed=lambda: pub.send(sensors(front=front)))
            t0 = time.monotonic()
            # It flies onto the pad first, straight at it, at mission.approach_speed, yawing toward it...
            assert c.reason.startswith("approaching the landing pad (1.4 m")
            assert c.vx == pytest.approx(0.3 * 1.39 / 1.404 * slow, abs=0.01)
            assert c.vy == pytest.approx(0.3 * 0.2 / 1.404, abs=0.01)
            assert c.yaw == pytest.approx(math.atan2(0.2, 1.39), abs=0.01)
            assert mission.land_reasons == []
            # ...and lands once that distance is flown by dead reckoning (less land_within_m 0.3 m).
            c = wait_for(sub, lambda c: c.source == "land" and c.reason == "over the landing pad",
                         feed=lambda: pub.send(sensors(front=front)), timeout=20.0)
            assert mission.land_reasons == ["over the landing pad"]
            if front == 400:
                assert time.monotonic() - t0 > 1.1 / 0.3  # slower than the unslowed 1.1 m at 0.3 m/s
    finally:
        det.close()


def test_a_pad_seen_past_a_door_frame_is_not_flown_at_nor_landed_beside(bus_config, io):
    """The depth map's line to the pad is blocked, and no bearing near it is free (a
    wall 1 m off): the drone neither flies the straight line nor lands where it is;
    the policy flies on, and once the line is free the approach starts."""
    import numpy as np

    from dronesem.messages import Depth

    bus_config["orchestrator"]["policy"] = "rule"
    pub, sub = io
    det, dep = Publisher("detections", bus_config), Publisher("depth", bus_config)
    mission = FakeMission()
    pad = Detections(frame_id=1, objects=[DetectedObject(bbox=[0, 0, 9, 9], score=0.9, class_id=80,
                                                         class_name="landing_pad", center_m=[1.5, 0.5, 2.5])])
    n = 7
    blocked, free = [1000] * (2 * n + 1), [5000] * (2 * n + 1)  # a wall 1 m off across the view

    def depth(profile):
        return Depth(frame_id=1, width=4, height=4, dtype="float32", scale=1.0, kind="metric",
                     conversion="ground-truth", free_mm=profile, free_step_deg=5.0,
                     data=np.full((4, 4), 3.0, np.float32).tobytes(), src_stamp=time.time())
    try:
        with running(bus_config, vehicle=FakeVehicle(), mission=mission) as node:
            wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors()))
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                pub.send(sensors())
                dep.send(depth(blocked))
                det.send(pad)
                c = sub.recv(20)
                assert c is None or c.source in ("rule", "hover"), (c.source, c.reason)
            assert mission.land_reasons == [] and not node.approach.active
            c = wait_for(sub, lambda c: c.source == "land" and "stopping" not in c.reason,
                         feed=lambda: (pub.send(sensors()), dep.send(depth(free)), det.send(pad)))
            assert "turning to face it" in c.reason and c.yaw == pytest.approx(0.5)  # 31° off: turn first
    finally:
        det.close()
        dep.close()


def test_a_marker_sighting_alone_lands_where_the_drone_is(bus_config, io):
    bus_config["orchestrator"]["policy"] = "rule"
    pub, sub = io
    mission = FakeMission()
    mission.pad_seen = lambda det, frame=None: True  # the "H" on the frame: no 3D position
    det = Publisher("detections", bus_config)
    try:
        with running(bus_config, vehicle=FakeVehicle(), mission=mission):
            wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors()))  # connected
            c = wait_for(sub, lambda c: c.source == "land",
                         feed=lambda: (pub.send(sensors()), det.send(Detections(frame_id=1, objects=[]))))
            assert c.reason == "landing pad seen" and mission.land_reasons == ["landing pad seen"]
    finally:
        det.close()


class MarkerMission(FakeMission):
    """Sees the pad when the frame given to it is the one with the H."""

    def pad_seen(self, det, frame=None):
        return frame is not None and frame.source == "pad-in-view"


@pytest.mark.parametrize("pad_detect", ["marker", "default"])
def test_marker_mode_gives_the_mission_the_frames(bus_config, io, pad_detect):
    bus_config["orchestrator"]["policy"] = "rule"
    if pad_detect == "default":
        assert bus_config["mission"]["pad_detect"] == "either"  # the default frames the marker check too
    else:
        bus_config["mission"]["pad_detect"] = pad_detect
    pub, sub = io
    frames = Publisher("frames", bus_config)
    mission = MarkerMission()
    frame = Frame(frame_id=3, width=2, height=2, source="pad-in-view", jpeg=b"\xff\xd8")
    try:
        with running(bus_config, vehicle=FakeVehicle(), mission=mission):
            wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors()))
            c = wait_for(sub, lambda c: c.source == "land", feed=lambda: (pub.send(sensors()), frames.send(frame)))
            assert mission.land_reasons == ["landing pad seen"] and c.reason == "landing pad seen"
    finally:
        frames.close()


class ScriptedBackend(LlmBackend):
    name = "scripted"

    def __init__(self, text, delay_s=0.0):
        self.text, self.delay_s = text, delay_s
        self.inputs = []

    def load(self):
        pass

    def decide(self, dynamic):
        self.inputs.append(dynamic)
        time.sleep(self.delay_s)
        return LlmReply(text=self.text, ms=self.delay_s * 1000, prompt_tokens=10, evaluated_tokens=5,
                        output_tokens=3)

    def describe(self):
        return {"backend": self.name, "standin": False}


def test_llm_decision_is_clamped_and_published(bus_config, io):
    bus_config["orchestrator"]["decision_hz"] = 10.0
    bus_config["llm"]["input"] = "paper"  # J_k in the paper's JSON: the clearances by name
    pub, sub = io
    veh = FakeVehicle()
    backend = ScriptedBackend('{"output":{"vx":3.0,"vy":-0.2,"vz":0.0,"yaw":0.1}}')
    with running(bus_config, vehicle=veh, backend=backend) as node:
        c = wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors()))
        assert (c.vx, c.vy, c.yaw) == (0.5, -0.2, 0.1) and "clamped" in c.reason
        assert c.raw == backend.text and c.llm_ms is not None and c.e2e_ms is not None
        assert '"Left Clearance":1250' in backend.inputs[0]  # J_k after the shield offsets
        assert node.info["llm"]["backend"] == "scripted"
        time.sleep(0.05)
        assert ("velocity", 0.5, -0.2, 0.0, 0.1) in veh.calls


def test_a_decision_toward_a_near_wall_is_slowed_before_it_flies(bus_config, io):
    bus_config["orchestrator"]["decision_hz"] = 10.0
    pub, sub = io
    veh = FakeVehicle()
    backend = ScriptedBackend('{"output":{"vx":0.5,"vy":0.0,"vz":0.3,"yaw":0.0}}')
    # front 400 mm raw = 150 mm adjusted: inside the 300 mm slow zone; the ceiling is far
    with running(bus_config, vehicle=veh, backend=backend) as node:
        c = wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors(front=400)))
        assert c.vx == pytest.approx(0.5 * (150 - 30) / 270) and c.vz == 0.3
        assert "slowed: front 150 mm" in c.reason
        time.sleep(0.05)
        assert any(v[1] == pytest.approx(c.vx) for v in veh.of("velocity"))
        assert node.counts["slowed"] >= 1
    bus_config["shield"]["slow_mm"] = 0  # off: the model's speed flies as it is
    with running(bus_config, vehicle=FakeVehicle(), backend=backend):
        c = wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors(front=400)))
        assert c.vx == 0.5 and "slowed" not in c.reason


def test_invalid_llm_output_falls_back_to_the_rule_policy(bus_config, io):
    bus_config["orchestrator"]["decision_hz"] = 10.0
    pub, sub = io
    with running(bus_config, vehicle=FakeVehicle(), backend=ScriptedBackend('{"output": {"vx": NaN')):
        c = wait_for(sub, lambda c: c.source == "fallback" and "invalid" in c.reason,
                     feed=lambda: pub.send(sensors()))
        assert c.vx > 0 and c.raw == '{"output": {"vx": NaN'


class GatedBackend(LlmBackend):
    """A model that answers only when the test opens the gate: "still busy" is a
    fact the test controls, not a guess about how long an answer takes."""

    name = "gated"

    def __init__(self, text):
        self.text = text
        self.gate = threading.Event()
        self.started = threading.Event()
        self.returned = threading.Event()

    def load(self):
        pass

    def decide(self, dynamic):
        self.started.set()
        self.gate.wait(60)
        self.returned.set()
        return LlmReply(text=self.text, ms=1.0, prompt_tokens=10, evaluated_tokens=5, output_tokens=3)

    def describe(self):
        return {"backend": self.name, "standin": False}


def test_late_llm_falls_back_and_reflex_does_not_wait(bus_config, io):
    """Ordered by cause, not by the clock: the model is held busy until the test
    lets it answer, so the late fallback and the reflex must both come out while
    it is busy, however slowly the machine runs (timeouts are only upper bounds)."""
    bus_config["orchestrator"].update(decision_hz=10.0, llm_timeout_s=0.2, no_decision_hover_s=60.0)
    pub, sub = io
    backend = GatedBackend('{"output":{"vx":0.1,"vy":0,"vz":0,"yaw":0}}')
    with running(bus_config, vehicle=FakeVehicle(), backend=backend) as node:
        try:
            wait_for(sub, lambda c: c.source == "fallback" and "late" in c.reason,
                     feed=lambda: pub.send(sensors()), timeout=30)
            assert backend.started.is_set() and not backend.returned.is_set()
            # the model is still busy (the gate is shut); the reflex comes out anyway
            busy = []
            wait_for(sub, lambda c: c.source == "reflex" and not busy.append(
                         (node.worker.busy_since is not None, backend.returned.is_set())),
                     feed=lambda: pub.send(sensors(left=260)), timeout=30)
            assert busy[-1] == (True, False), "the reflex waited for the model"
        finally:
            backend.gate.set()  # let the model answer, so that the node can stop


def test_llm_policy_with_a_real_tiny_model(bus_config, io, tmp_path):
    from dronesem.decide.llm.llama_backend import LlamaCppBackend
    from dronesem.decide.llm.tiny_gguf import write_tiny_llama

    bus_config["orchestrator"].update(decision_hz=5.0, llm_timeout_s=20.0, no_decision_hover_s=30.0)
    backend = LlamaCppBackend(write_tiny_llama(tmp_path / "tiny.gguf"), n_ctx=4096, example=False)
    pub, sub = io
    with running(bus_config, vehicle=FakeVehicle(), backend=backend) as node:
        c = wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors()), timeout=30)
        assert c.raw.startswith('{"output":{"vx":') and c.llm_ms > 0
        assert node.info["last_llm"]["evaluated_tokens"] < node.info["last_llm"]["prompt_tokens"]


class SilentBackend(LlmBackend):
    """A model that never answers (until the test lets it go)."""

    name = "silent"

    def __init__(self):
        self.release = threading.Event()
        self.calls = 0

    def load(self):
        pass

    def decide(self, dynamic):
        self.calls += 1
        self.release.wait(30)
        return LlmReply(text='{"output":{"vx":0.4,"vy":0,"vz":0,"yaw":0}}', ms=30000.0, prompt_tokens=1,
                        evaluated_tokens=1, output_tokens=1)

    def describe(self):
        return {"backend": self.name, "standin": False}


@contextlib.contextmanager
def on_virtual_clock(cfg, backend, vehicle):
    """An orchestrator on an in-memory bus and a virtual clock (the synchronous
    simulator's), set up with its model loaded: yields (clock, node, the sensors
    publisher, the commands subscriber); tears down and restores the clock after."""
    from dronesem import clock
    from dronesem.sim.sync import LocalBus

    vc = clock.VirtualClock()
    previous = clock.get()
    clock.use(vc)
    bus = LocalBus()
    sensors_pub, commands = bus.pub("sensors"), bus.sub("commands")
    node = Orchestrator(cfg, sm=bus.submaster(["detections", "scene", "sensors", "depth", "telemetry",
                                                "control", "frames"]),
                        commands=bus.pub("commands"), health=bus.pub("health"), vehicle=vehicle,
                        mission=FakeMission(), backend=backend, connect_vehicle=False)
    try:
        node.setup()
        assert node.worker.loaded.wait(10)
        yield vc, node, sensors_pub, commands
    finally:
        node.teardown()
        clock.use(previous)


def test_no_decision_failsafe_hovers_after_the_default_1_5_s():
    """The default no_decision_hover_s (1.5 s), on a virtual clock so that the
    host's load cannot move it: a model that never answers, and no rule
    fallback, leave the drone without a valid decision; the first step past
    1.5 s after the orchestrator began publishes a hover and sends it to the vehicle."""
    from dronesem.config import load_config

    cfg = load_config(None, ["orchestrator.fallback=none"])
    assert cfg["orchestrator"]["no_decision_hover_s"] == 1.5
    backend = SilentBackend()
    veh = FakeVehicle()
    with on_virtual_clock(cfg, backend, veh) as (vc, node, sensors_pub, commands):
        try:
            seen = []
            t = 0.0
            while t < 3.0:
                t = round(t + 0.01, 2)
                vc.advance_to(t)
                sensors_pub.send(sensors())
                node.step()
                seen += [(t, c) for c in commands.drain()]
            hovers = [(t, c) for t, c in seen if c.source == "hover" and "no valid decision" in c.reason]
            assert hovers, [(t, c.source, c.reason) for t, c in seen][:10]
            t_hover, cmd = hovers[0]
            assert t_hover == pytest.approx(1.51, abs=1e-6)  # the first step past 1.5 s since it began (t = 0)
            assert (cmd.vx, cmd.vy, cmd.vz, cmd.yaw) == (0.0, 0.0, 0.0, 0.0)
            assert cmd.reason.startswith("no valid decision for 1.5 s"), cmd.reason
            before = [c.source for tt, c in seen if tt < t_hover]
            assert "llm" not in before and "fallback" not in before  # nothing valid came from the model
            # The worker is a real thread: on a loaded machine it may take up the request
            # only after the steps above (wall time), so wait for it, but not for long.
            deadline = time.monotonic() + 10
            while backend.calls == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert backend.calls == 1 and node.worker.busy_since is not None  # it is still "thinking"
            assert veh.of("hover")  # the vehicle was told to hover too
        finally:
            backend.release.set()  # before the teardown: the worker waits on it


def test_the_loop_never_starves_while_the_llm_is_busy(bus_config, io):
    """The default fallback: a model that never answers does not leave the drone
    without decisions: each decision tick the rule policy answers at once."""
    pub, sub = io
    backend = SilentBackend()
    with running(bus_config, vehicle=FakeVehicle(), backend=backend):
        try:
            wait_for(sub, lambda c: c.source == "fallback" and "LLM busy" in c.reason,
                     feed=lambda: pub.send(sensors()))
            seen = []
            t_end = time.monotonic() + 2.5
            while time.monotonic() < t_end:
                pub.send(sensors())
                c = sub.recv(20)
                if c is not None:
                    seen.append(c)
            reasons = [c.reason for c in seen]
            assert not any("no valid decision" in r for r in reasons), reasons
            assert sum(c.source == "fallback" for c in seen) >= 3  # 2 Hz for 2.5 s
            assert any("LLM late" in r for r in reasons)  # past llm_timeout_s it says so
            assert backend.calls == 1  # one job in flight, never a queue of them
        finally:
            backend.release.set()


@pytest.mark.parametrize("snap, mode", [
    (dict(sensors_age_s=None), Mode.NO_SENSORS),
    (dict(sensors_age_s=0.5, landing=True, reflex=True), Mode.STALE),
    (dict(landing=True, operator_hold=True, reflex=True), Mode.LANDING),
    (dict(operator_hold=True, reflex=True), Mode.OPERATOR_HOLD),
    (dict(reflex=True, approaching=True), Mode.REFLEX),
    (dict(approaching=True, exploring=False), Mode.APPROACH),
    (dict(exploring=False), Mode.WAITING),
    (dict(), Mode.DECIDING),
])
def test_select_mode_priorities(snap, mode):
    base = dict(sensors_age_s=0.01, landing=False, operator_hold=False, reflex=False, approaching=False)
    assert select_mode(Snapshot(**{**base, **snap}), 0.2) is mode


class ThinkingBackend(LlmBackend):
    """A model whose every answer takes exactly ``think_s`` of (virtual) time:
    the test lets each one out when the clock has moved that far."""

    name = "gated"

    def __init__(self):
        self.gate = threading.Semaphore(0)
        self.started: list[float] = []
        self.answered = 0

    def load(self):
        pass

    def decide(self, dynamic):
        from dronesem import clock

        self.started.append(clock.monotonic())
        self.gate.acquire(timeout=30)
        self.answered += 1
        return LlmReply(text='{"output":{"vx":0.3,"vy":0,"vz":0,"yaw":0}}', ms=700.0, prompt_tokens=1,
                        evaluated_tokens=1, output_tokens=1)

    def describe(self):
        return {"backend": self.name, "standin": False}


def test_a_tick_waits_for_a_busy_llm_that_is_not_late():
    """A model slower than the decision period (0.7 s against 0.5 s) but within
    orchestrator.llm_wait_s (0.6 s at the tick) stays in charge: the tick it
    is busy on waits for its answer, the next job starts as soon as that answer
    is in, and the rule policy never answers (on a virtual clock: exact times)."""
    from dronesem.config import load_config

    cfg = load_config(None, [])
    assert cfg["orchestrator"]["llm_wait_s"] == 0.6 and cfg["orchestrator"]["decision_hz"] == 2.0
    backend = ThinkingBackend()
    with on_virtual_clock(cfg, backend, FakeVehicle()) as (vc, node, sensors_pub, commands):
        try:
            seen, t = [], 0.0
            while t < 3.0:
                t = round(t + 0.01, 2)
                vc.advance_to(t)
                if len(backend.started) > backend.answered and t >= round(backend.started[-1] + 0.7, 2):
                    backend.gate.release()  # 0.7 s after it began: the answer is in
                    deadline = time.monotonic() + 10
                    while node.worker.results.empty() and time.monotonic() < deadline:
                        time.sleep(0.001)
                sensors_pub.send(sensors())
                node.step()
                seen += [(t, c) for c in commands.drain()]
                deadline = time.monotonic() + 10  # a job submitted this step is taken up before time moves on
                while node.worker.busy_since is not None and len(backend.started) == backend.answered \
                        and time.monotonic() < deadline:
                    time.sleep(0.001)
            sources = [c.source for _, c in seen]
            assert sources and set(sources) == {"llm"}, [(tt, c.source, c.reason) for tt, c in seen]
            times = [tt for tt, _ in seen]
            assert times == pytest.approx([0.71, 1.41, 2.11, 2.81], abs=1e-6)  # one answer every 0.7 s
            assert backend.started == pytest.approx([0.01, 0.71, 1.41, 2.11, 2.81], abs=1e-6)
        finally:
            for _ in range(3):
                backend.gate.release()  # before the teardown: the worker waits on it


@pytest.mark.parametrize("refresh_s", [4.0, 0.0])
def test_a_new_scene_text_enters_j_k_at_most_every_scene_refresh_s(refresh_s):
    """The scene line comes first in J_k: each new text makes the model compute
    all of J_k again, so a newer description is taken at most every
    ``scene_refresh_s`` (0: every new one). The clearances after it are always
    the newest."""
    from dronesem.config import load_config
    from dronesem.messages import Scene

    cfg = load_config(None, [f"orchestrator.scene_refresh_s={refresh_s}", "orchestrator.decision_hz=2"])
    backend = ScriptedBackend('{"output":{"vx":0.1,"vy":0.0,"vz":0.0,"yaw":0.0}}')
    with on_virtual_clock(cfg, backend, FakeVehicle()) as (vc, node, sensors_pub, commands):
        texts = {0.0: "In view: a sofa 2.1 m ahead.", 1.0: "In view: a sofa 1.9 m ahead.",
                 2.0: "In view: a sofa 1.7 m ahead."}
        seen = []
        t = 0.0
        while t < 5.0:
            t = round(t + 0.05, 2)
            vc.advance_to(t)
            for at, text in texts.items():
                if abs(t - at - 0.05) < 1e-9:
                    node.latest["scene"] = Scene(description=text, src_stamp=time.time())
                    node.arrived["scene"] = t
            sensors_pub.send(sensors(front=3000 - int(t * 100)))
            node.step()
            j, _ = node._inputs(t)
            seen.append((t, j.text.splitlines()[0], j.text))
        by_t = {t: line for t, line, _ in seen}
        assert by_t[0.5] == "scene: In view: a sofa 2.1 m ahead."
        if refresh_s:
            assert by_t[1.5] == by_t[3.95] == "scene: In view: a sofa 2.1 m ahead."  # held for 4 s
            assert by_t[4.1] == "scene: In view: a sofa 1.7 m ahead."  # then the newest
        else:
            assert by_t[1.5] == "scene: In view: a sofa 1.9 m ahead."
            assert by_t[2.5] == "scene: In view: a sofa 1.7 m ahead."
        clears = {text.split("clear: ")[1].split()[4] for _, _, text in seen}
        assert len(clears) > 3  # the front clearance follows the sensors meanwhile


def test_the_same_scene_text_again_does_not_hold_back_the_next_one():
    """The hold counts from when a text was first shown: a repeat of it (newer,
    the same words) is taken at once and does not start the hold again."""
    from dronesem.config import load_config
    from dronesem.messages import Scene

    cfg = load_config(None, ["orchestrator.scene_refresh_s=4.0"])
    backend = ScriptedBackend('{"output":{"vx":0.1,"vy":0.0,"vz":0.0,"yaw":0.0}}')
    with on_virtual_clock(cfg, backend, FakeVehicle()) as (vc, node, sensors_pub, commands):
        def arrive(t, text):
            vc.advance_to(t)
            node.latest["scene"] = Scene(description=text, src_stamp=time.time())
            node.arrived["scene"] = t
            sensors_pub.send(sensors())
            node.step()
            return node._inputs(t)[0].text.splitlines()[0]

        assert arrive(0.1, "A sofa ahead.") == "scene: A sofa ahead."
        assert arrive(3.0, "A sofa ahead.") == "scene: A sofa ahead."  # the same words, newer
        assert arrive(3.5, "A table ahead.") == "scene: A sofa ahead."  # held: shown 3.4 s
        assert arrive(4.2, "A table ahead.") == "scene: A table ahead."  # 4.1 s since first shown


def _compact_llm(cfg, memory):
    """The config for an LLM reading the compact J_k at 10 Hz with ``llm.memory``, and
    a backend that always flies ahead slowly."""
    cfg["orchestrator"]["decision_hz"] = 10.0
    cfg["llm"]["input"], cfg["llm"]["memory"] = "compact", memory
    return ScriptedBackend('{"output":{"vx":0.2,"vy":0.0,"vz":0.0,"yaw":0.0}}')


def test_llm_memory_rule_gives_j_k_the_exploration_state(bus_config, io):
    """llm.memory: rule: each J_k the model reads carries the rule policy's state
    as its mode line, and the policy follows the LLM's decisions too, so the
    mode moves on (seek, then following the near wall) while the LLM flies."""
    backend = _compact_llm(bus_config, "rule")
    pub, sub = io
    with running(bus_config, vehicle=FakeVehicle(), backend=backend) as node:
        for _ in range(3):
            wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors(right=800)))
        modes = [next(line for line in j.splitlines() if line.startswith("mode: ")) for j in backend.inputs]
        assert modes[0] == "mode: seek" and "mode: follow right" in modes[1:], modes
        assert node.counts["llm"] >= 3 and node.counts["fallback"] == 0


def test_llm_memory_rule_moves_the_state_once_when_the_llm_answer_does_not_fly(bus_config, io):
    """An LLM answer that cannot fly (here: not JSON) is answered by the rule policy;
    the step its submission moved the exploration state on is taken back first, so
    the state moves once per decision that flew, as in the rule policy's own flights."""
    _compact_llm(bus_config, "rule")
    backend = ScriptedBackend("not json at all")
    pub, sub = io
    with running(bus_config, vehicle=FakeVehicle(), backend=backend) as node:
        for _ in range(8):
            wait_for(sub, lambda c: c.source == "fallback", feed=lambda: pub.send(sensors(right=800)))
        steps, fallbacks = node.rule.state.steps, node.counts["fallback"]
        assert node.rule.state.mode.value == "follow"
        # The first decision entered FOLLOW (its counter starting at 0), each later one
        # counted once; a job in flight may have moved it one more. Counted twice: ~2n.
        assert fallbacks - 1 <= steps <= fallbacks + 1, (steps, fallbacks)
        assert node.counts.get("llm", 0) == 0 and node.errors.get("llm_invalid", 0) >= 8


def test_llm_memory_none_keeps_the_papers_j_k_and_a_wrong_value_is_refused(bus_config, io):
    backend = _compact_llm(bus_config, "none")
    pub, sub = io
    with running(bus_config, vehicle=FakeVehicle(), backend=backend) as node:
        wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors(right=800)))
        assert not any("mode:" in j for j in backend.inputs)
        assert node.rule.state.steps == 0  # the rule policy did not decide: nothing fell back
    bus_config["llm"]["memory"] = "planner"
    with pytest.raises(ValueError, match=r"llm.memory must be one of none, rule, frontier, got 'planner'"):
        Orchestrator(bus_config, connect_vehicle=False, backend=backend)


def test_the_mission_is_told_what_it_still_waits_for_before_arming(bus_config, io):
    """The mission's preflight asks the orchestrator what is not up: every input the
    drone flies by until a fresh message of it arrived, then nothing."""
    import numpy as np

    from dronesem.messages import Depth

    bus_config["orchestrator"].update(policy="rule", decision_hz=20.0)
    pub, _ = io
    det, dep = Publisher("detections", bus_config), Publisher("depth", bus_config)
    mission = FakeMission(exploring=False, phase="preflight")
    try:
        with running(bus_config, vehicle=FakeVehicle(), mission=mission):
            assert mission.ready_check() == "the sensors, the depth map, the detections"
            deadline = time.monotonic() + 5.0
            while mission.ready_check() is not None and time.monotonic() < deadline:
                pub.send(sensors())
                if "the sensors" not in mission.ready_check():
                    dep.send(Depth(frame_id=1, width=2, height=2, dtype="float32", scale=1.0, kind="metric",
                                   data=np.full((2, 2), 2.0, np.float32).tobytes(), src_stamp=time.time()))
                    det.send(Detections(frame_id=1, objects=[]))
                time.sleep(0.02)
            assert mission.ready_check() is None
    finally:
        det.close()
        dep.close()


class PositionedVehicle(FakeVehicle):
    """A vehicle whose flight controller reports a local position and a heading."""

    def heading(self):
        return 0.0

    def position(self):
        return (1.0, 2.0, -1.0)


def test_frontier_policy_decides_with_a_position_and_hands_over_without_one(bus_config, io):
    bus_config["orchestrator"].update(policy="frontier", decision_hz=10.0)
    pub, sub = io
    with running(bus_config, vehicle=PositionedVehicle(), mission=FakeMission()) as node:
        c = wait_for(sub, lambda c: c.source == "frontier", feed=lambda: pub.send(sensors()))
        assert c.reason.startswith("frontier:")
        assert node.frontier.map.explored_m2() > 0  # the beams went into the map
    with running(bus_config, vehicle=FakeVehicle(), mission=FakeMission()):
        c = wait_for(sub, lambda c: c.source == "rule", feed=lambda: pub.send(sensors()))
        assert c.reason.startswith("frontier: no local position from the flight controller; rule:")


def test_llm_memory_frontier_gives_j_k_the_way_and_taps_the_frontier_decisions(bus_config, io):
    """llm.memory: frontier: the LLM flies and each J_k it reads carries the way the
    frontier map leads (the map filled from the beams and the vehicle's position);
    the frontier policy's decision beside each submission is tapped, with that J_k,
    for DAgger, and it does not fly. Without a position the way is 'none'."""
    backend = _compact_llm(bus_config, "frontier")
    pub, sub = io
    tapped = []
    with running(bus_config, vehicle=PositionedVehicle(), backend=backend, mission=FakeMission()) as node:
        node.on_frontier_decision = lambda j, objects, d: tapped.append((j, d))
        for _ in range(3):
            wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors()))
        assert node.counts.get("frontier", 0) == 0 and node.frontier.map.explored_m2() > 0
    ways = [next(line for line in j.splitlines() if line.startswith("way: ")) for j in backend.inputs]
    assert all(w != "way: none" for w in ways), ways
    assert tapped and all(j.data["way"] == j.text.split("way: ")[1].splitlines()[0] for j, _ in tapped)
    assert all(d.reason.startswith("frontier: ") for _, d in tapped)
    assert not any("mode: " in j for j in backend.inputs)
    backend.inputs.clear()
    with running(bus_config, vehicle=FakeVehicle(), backend=backend, mission=FakeMission()):
        wait_for(sub, lambda c: c.source == "llm", feed=lambda: pub.send(sensors()))
    assert "way: none" in backend.inputs[0]
