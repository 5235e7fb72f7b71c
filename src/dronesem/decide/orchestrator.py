"""The orchestrator process: protective shield, structured input, decisions,
commands (paper: Central Large Language Model for Decision-Making; docs/architecture.md §8).

The loop blocks on its subscriptions for a few milliseconds at a time, so a
sensors message is handled as soon as it arrives:

- every sensors message goes through the shield: a reflex (an adjusted reading
  at or below ``shield.reflex_mm``) is published on ``commands`` with source
  "reflex" and sent to the vehicle at once, overriding any decision;
- at ``orchestrator.decision_hz`` a decision is made from J_k: by the LLM
  (``policy: llm``) in a worker thread, so the reflex never waits for a model,
  or by the rule policy (``policy: rule``). An LLM answer later than
  ``llm_timeout_s``, or one that does not parse, is replaced by the rule policy
  (source "fallback");
- failsafes: sensors older than ``stale_sensors_s`` or no valid decision for
  ``no_decision_hover_s`` -> hover (source "hover");
- control messages: hover (hold until resume), resume, land;
- the landing pad seen -> the mission lands.

Every command is clamped to ``limits:`` before it is published or sent, a
decision's speed toward a side nearer than ``shield.slow_mm`` is scaled down
(the shield's slow zone), and commands reach the vehicle only while the
mission is exploring.
"""

from __future__ import annotations

import copy
import logging
import math
import queue
import threading
from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable

import msgspec

from .. import clock
from ..config import ConfigError
from ..conventions import wrap_pi
from ..messages import Command
from ..node import Node
from ..perception import corridor
from ..settings import LimitsSettings, OrchestratorSettings, ShieldSettings
from . import output, rule_policy, shield
from ..perception.calibration import camera_offset_fwd_m
from .frontier_policy import FrontierPolicy
from .near_memory import NearMemory
from .pad_approach import PROGRESS_M, PadApproach, Sighting
from .structured_input import MEMORY_FORMS, StructuredInput, build, with_way

log = logging.getLogger("dronesem.orchestrator")

DECISION_SOURCES = ("llm", "rule", "fallback", "frontier")  # what decides while exploring (the shield re-sends these)
GOVERN_PERIOD_S = 0.1  # the decision flying is sent again at most this often ...
GOVERN_STEP_MPS = 0.03  # ... and only when the shield changes it by this much
GOVERN_TURN_RAD = 0.02  # ... or starts or stops cutting its turn
NEAR_SLIDE_ASIDE_M = 0.1  # a kept point this far beside the axis is a jamb to slide from, not a wall ahead
COMMAND_STILL_MPS = 0.02  # a commanded velocity below this asks the drone to stand still
INPUT_TOPICS = ("detections", "scene", "sensors", "depth", "telemetry", "control")
# What the drone flies by, which must be up before it arms (Mission.ready_check),
# and how old its newest message may be to count as up.
NEEDED_TO_FLY = (("sensors", "the sensors"), ("depth", "the depth map"), ("detections", "the detections"))
UP_WITHIN_S = 1.0


class Mode(str, Enum):
    """What the orchestrator is doing, highest priority first (``select_mode``)."""

    NO_SENSORS = "no sensors"  # hover: nothing to act on yet
    STALE = "stale"  # hover: the newest sensors are older than stale_sensors_s
    LANDING = "landing"  # the mission lands; nothing is sent
    OPERATOR_HOLD = "operator hold"  # hover until the operator resumes
    REFLEX = "reflex"  # the shield's reflex flies (sent from on_sensors, at sensor rate)
    APPROACH = "approach"  # flying onto a confirmed landing pad
    WAITING = "waiting"  # the mission is not exploring (on the ground, taking off, synchronising)
    DECIDING = "deciding"  # the policy (LLM, rule fallback) decides at decision_hz


@dataclass(frozen=True)
class Snapshot:
    """The inputs of the safety logic, their freshness already measured."""

    sensors_age_s: float | None
    landing: bool
    operator_hold: bool
    reflex: bool
    approaching: bool
    exploring: bool = True


def select_mode(s: Snapshot, stale_sensors_s: float) -> Mode:
    """The whole priority order of docs/architecture.md §8, in one place."""
    if s.sensors_age_s is None:
        return Mode.NO_SENSORS
    if s.sensors_age_s > stale_sensors_s:
        return Mode.STALE
    if s.landing:
        return Mode.LANDING
    if s.operator_hold:
        return Mode.OPERATOR_HOLD
    if s.reflex:
        return Mode.REFLEX
    if s.approaching:
        return Mode.APPROACH
    if not s.exploring:
        return Mode.WAITING  # a decision could not fly: the model's time is not spent on it
    return Mode.DECIDING


@dataclass
class _Job:
    seq: int
    j: StructuredInput
    objects: list
    started: float  # clock.monotonic()
    # llm.memory: rule: the rule policy's state before this job moved it on, and how
    # many rule decisions had been made then (the undo of a decision that never flew)
    rule_before: Any = None
    rule_steps: int = 0


@dataclass
class _Result:
    job: _Job
    reply: Any = None  # LlmReply
    error: str = ""


class _LlmWorker:
    """Loads the backend and answers jobs in its own thread (the model's C code
    releases the GIL, so the node's loop keeps running meanwhile)."""

    def __init__(self, backend, on_loaded=None):
        self.backend = backend
        self.jobs: queue.Queue[_Job | None] = queue.Queue(maxsize=1)
        self.results: queue.Queue[_Result] = queue.Queue()
        self.loaded = threading.Event()
        self.load_error = ""
        self.busy_since: float | None = None
        self.on_loaded = on_loaded
        self.thread = threading.Thread(target=self._run, name="llm-worker", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.backend.load()
        except Exception as e:  # any load failure means: rule policy, said in the info
            self.load_error = f"{type(e).__name__}: {e}"
            log.error("LLM backend failed to load, decisions use the rule policy: %s", e)
        self.loaded.set()
        if self.on_loaded:
            self.on_loaded()
        if self.load_error:
            return
        while True:
            job = self.jobs.get()
            if job is None:
                return
            try:
                reply = self.backend.decide(job.j.text)
                self.results.put(_Result(job, reply=reply))
            except Exception as e:
                self.results.put(_Result(job, error=f"{type(e).__name__}: {e}"))
            finally:
                self.busy_since = None

    @property
    def ready(self) -> bool:
        return self.loaded.is_set() and not self.load_error

    def submit(self, job: _Job) -> bool:
        if not self.ready or self.busy_since is not None:
            return False
        self.busy_since = job.started
        try:
            self.jobs.put_nowait(job)
        except queue.Full:
            self.busy_since = None
            return False
        return True

    def stop(self) -> None:
        try:
            self.jobs.get_nowait()  # a job not started yet is dropped, so the stop fits in the queue
        except queue.Empty:
            pass
        try:
            self.jobs.put_nowait(None)
        except queue.Full:
            pass
        self.thread.join(timeout=10.0)
        if self.thread.is_alive():
            # Still inside a decision: freeing the model under it would crash the process.
            log.warning("LLM worker still busy at shutdown; leaving the model loaded")
            return
        try:
            self.backend.close()
        except Exception:
            pass


class Orchestrator(Node):
    name = "orchestrator"
    rate_hz = None  # step blocks on the sockets for a few ms

    def __init__(self, config: dict, *, ctx=None, health=None, sm=None, commands=None,
                 vehicle=None, mission=None, backend=None, connect_vehicle: bool = True):
        super().__init__(config, ctx=ctx, health=health)
        # Typed, validated sections (dronesem.settings): a wrong value is a ConfigError here.
        self.oc = OrchestratorSettings.from_config(config)
        self.scfg = ShieldSettings.from_config(config)
        self.limits = LimitsSettings.from_config(config)
        self.policy = self.oc.policy
        # Frames only for the "H" marker check: decoding 30 Hz JPEGs is not free.
        self.topics = INPUT_TOPICS + (
            ("frames",) if config["mission"]["pad_detect"] in ("marker", "either") else ())
        self.sm = self.submaster(self.topics, sm)
        self.pub = self.publisher("commands", commands)
        self.vehicle = vehicle
        self.mission = mission
        self.rule = rule_policy.RulePolicy(config)  # holds the exploration state
        # llm.memory: rule puts the rule policy's exploration state into J_k; the
        # policy then follows every decision, the LLM's too (see _decide).
        # llm.memory: frontier puts the frontier map's way into J_k.
        self.memory = str(config["llm"].get("memory", "none"))
        if self.memory not in MEMORY_FORMS:
            raise ConfigError(f"llm.memory must be one of {', '.join(MEMORY_FORMS)}, got {self.memory!r}")
        # orchestrator.policy: frontier (and the LLM with llm.memory: frontier) keeps a map of
        # what it has seen (decide/frontier_map.py).
        mapping = self.policy == "frontier" or (self.policy == "llm" and self.memory == "frontier")
        self.frontier = FrontierPolicy(config) if mapping else None
        self._rule_steps = 0  # rule decisions made (llm.memory: rule undoes one that never flew)
        # Taps on every rule decision and, with llm.memory: frontier, every frontier decision,
        # called with (J_k, objects, decision): the DAgger data of the student's own flights
        # and the teacher's (evaluation/dagger.py).
        self.on_rule_decision: Callable[[StructuredInput, list, rule_policy.RuleDecision], None] | None = None
        self.on_frontier_decision: Callable[[StructuredInput, list, rule_policy.RuleDecision], None] | None = None
        self.approach = PadApproach(config)
        # What the camera saw beside the frame a moment ago (decide/near_memory.py), and the
        # frame it is measured from: half its side, and the sides' offset beyond its edge.
        self.near = NearMemory(self.scfg.memory_s, camera_offset_fwd_m(config),
                               float(config["depth"]["tof_fov_deg"]) if self.scfg.memory_tof else 0.0)
        self._half_frame_m = self.scfg.frame_mm / 2000.0
        self._frame_margin_mm = min(self.scfg.offsets_mm[s] for s in shield.HORIZONTAL) - self.scfg.frame_mm / 2
        self._next_vehicle_info = 0.0
        self._connect_vehicle = connect_vehicle and vehicle is None
        self.backend = backend
        self.worker: _LlmWorker | None = None
        if mission is not None:
            mission.ready_check = self.missing_for_flight

        self.latest: dict[str, Any] = {}
        self.arrived: dict[str, float] = {}  # topic -> clock.monotonic() of the newest message
        self.adjusted: dict[str, int | None] = {}
        self.reflex_active = False
        self._reflex_last_send = 0.0
        self._reflex_last_cmd: tuple | None = None
        self.hold = ""  # why the drone is held in hover ("" when not)
        self.hold_source = ""
        self._hold_last_send = 0.0
        self.operator_hover = False
        self.landing = False
        self.mode = Mode.NO_SENSORS
        self.last_valid_decision = clock.monotonic()
        self.next_decision = clock.monotonic()
        self._job_seq = 0
        self.counts = {"reflex": 0, "llm": 0, "fallback": 0, "rule": 0, "frontier": 0, "hover": 0, "land": 0,
                       "not_exploring": 0}
        self.last_llm_ms: float | None = None
        # Synchronous simulation: an answer reaches the vehicle only once its
        # latency has passed in simulated time (the budget, or the measured one).
        self.latency_budget_s: float | None = (
            float(config["sim"]["sync"]["latency_s"]) if clock.virtual() else None)
        self._held: _Result | None = None
        # The scene in J_k, when its text was first shown, when it arrived (_scene).
        self._scene_held: tuple[Any, float, float] | None = None
        self._owed = False  # a tick found the LLM busy but not late: its answer is that tick's decision
        # The decision flying (as decided, as sent, when, the heading it turns to): _govern.
        self._flying: tuple[Command, Command, float, float | None, bool] | None = None  # ..., turn cut
        self._governed_at = -math.inf

    # --- set-up ------------------------------------------------------------------------------------
    def setup(self) -> None:
        if self.policy == "llm":
            if self.backend is None:
                from .llm import make_backend

                try:
                    self.backend = make_backend(self.config)
                except Exception as e:
                    self.info["llm"] = {"standin": True, "policy": "rule",
                                        "why": f"{type(e).__name__}: {e}"}
                    log.error("no LLM backend (%s); decisions use the rule policy", e)
            if self.backend is not None:
                self.info["llm"] = {**self.backend.describe(), "loading": True}
                self.worker = _LlmWorker(self.backend, on_loaded=self._on_loaded)
        else:
            self.info["llm"] = {"policy": self.policy, "standin": False, "why": f"orchestrator.policy: {self.policy}"}
        self.info["policy"] = self.policy
        self.last_valid_decision = clock.monotonic()
        if self._connect_vehicle:  # after the LLM's worker exists: the preflight waits for it
            self._open_vehicle()

    def _on_loaded(self) -> None:
        if self.worker and self.worker.load_error:
            self.info["llm"] = {**self.backend.describe(), "standin": True, "policy": "rule",
                                "why": self.worker.load_error}
        else:
            self.info["llm"] = {**self.backend.describe(), "loading": False}

    def _open_vehicle(self) -> None:
        from ..vehicle import Mission, Vehicle

        try:
            self.vehicle = Vehicle(self.config, ctx=self.ctx)
            self.vehicle.connect(timeout_s=0)
        except Exception as e:
            self.count_error("vehicle", f"MAVLink link not opened: {e}")
            self.info["vehicle"] = {"error": str(e)}
            self.vehicle = None
            return
        if self.mission is None and self.config["mission"]["enabled"]:
            self.mission = Mission(self.vehicle, self.config)
            self.mission.ready_check = self.missing_for_flight
            self.mission.start()

    def teardown(self) -> None:
        if self.worker is not None:
            self.worker.stop()
        if self._connect_vehicle:
            if self.mission is not None:
                self.mission.stop()
            if self.vehicle is not None:
                self.vehicle.close()

    # --- the loop --------------------------------------------------------------------------------------
    def step(self) -> None:
        self.sm.update(5)
        now = clock.monotonic()
        for t in self.topics:
            if self.sm.updated[t]:
                self.arrived[t] = now
                self.latest[t] = self.sm.msgs[t][-1]
        for c in self.sm.msgs["control"]:
            self._control(c.action, c.origin)
        for s in self.sm.msgs["sensors"]:
            self.on_sensors(s)
        self.approach.observe_heading(self._heading())
        if self.near.enabled:
            self._remember(now)
        if self.sm.updated["detections"] or self.sm.updated.get("frames"):
            self._check_pad(self.latest.get("detections"), self.latest.get("frames"))
        self._collect_result(now)
        self._tick(now)
        if self.sm.updated["sensors"] or self.sm.updated["depth"]:
            self._govern(now)
        if self.mission is not None:
            try:
                self.info["mission"] = self.mission.info()
            except Exception:
                pass
        if self.vehicle is not None and hasattr(self.vehicle, "info") and now >= self._next_vehicle_info:
            # With a direct MAVLink URL nobody publishes telemetry: this is how
            # the vehicle's state reaches the API and the GUI (with the heartbeat).
            self._next_vehicle_info = now + 0.5
            try:
                self.info["vehicle"] = self.vehicle.info()
            except Exception:
                pass
        self.info["counts"] = dict(self.counts)
        if self.frontier is not None:
            self.info["frontier"] = self.frontier.info()

    # --- layer 2: the reflex ---------------------------------------------------------------------------
    def on_sensors(self, s) -> None:
        self.adjusted = shield.adjust(s.tof_mm, self.scfg.offsets_mm)
        seen = self.adjusted
        if self._phase() == "takeoff":
            # Climbing off the floor: the floor is near by design, not an obstacle.
            seen = {**seen, "down": None}
        r = shield.reflex(seen, self.scfg.reflex_mm, self.scfg.reflex_speed,
                          self.limits.vz, self.oc.centre_deadband_mm)
        if self.mission is not None:
            self.mission.reflex_active = r is not None and self._airborne()
        if r is None:
            if self.reflex_active:
                # The last decision predates the reflex: hover until a new one comes.
                self.reflex_active = False
                self._reflex_last_cmd = None
                self._send_hover("reflex cleared, waiting for a new decision", "hover", force=True)
                self.next_decision = clock.monotonic()
            return
        self.reflex_active = True
        self._flying = None
        self.counts["reflex"] += 1
        cmd = self._command(r.vx, r.vy, r.vz, 0.0, "reflex", r.reason, src=[s.src_stamp])
        now = clock.monotonic()
        key = (round(cmd.vx, 3), round(cmd.vy, 3), round(cmd.vz, 3))
        # A new or changed reflex goes out at once; a held one at reflex_send_hz,
        # so a slow radio is not flooded at the sensor rate.
        if key != self._reflex_last_cmd or now - self._reflex_last_send >= 1.0 / self.oc.reflex_send_hz:
            self._to_vehicle(cmd, reflex=True)
            self._reflex_last_cmd, self._reflex_last_send = key, now
        self.pub.send(cmd)

    def missing_for_flight(self) -> str | None:
        """What the mission still waits for before arming (its preflight): each of
        NEEDED_TO_FLY with no message within UP_WITHIN_S, and the LLM while it loads;
        None once all is up. Called from the mission's thread: it only reads."""
        now = clock.monotonic()
        missing = [what for topic, what in NEEDED_TO_FLY
                   if (t := self.arrived.get(topic)) is None or now - t > UP_WITHIN_S]
        if self.worker is not None and not self.worker.loaded.is_set():
            missing.append("the LLM (loading)")
        return ", ".join(missing) or None

    # --- decisions -------------------------------------------------------------------------------------
    def _fresh(self, topic: str, max_age_s: float, now: float):
        t = self.arrived.get(topic)
        if t is None or now - t > max_age_s:
            return None
        return self.latest.get(topic)

    def _inputs(self, now: float) -> tuple[StructuredInput, list]:
        det = self._fresh("detections", self.oc.detections_max_age_s, now)
        scene = self._scene(now)
        depth = self._fresh("depth", self.oc.depth_max_age_s, now)
        memory = self.rule.memory() if self.memory == "rule" and self.policy == "llm" else None
        j = build(self.latest.get("sensors"), det, scene, depth, self.config, memory=memory)
        return j, (list(det.objects) if det is not None else [])

    def _scene(self, now: float):
        """The scene description J_k carries: a newer one is taken at most every
        ``scene_refresh_s``. The scene line comes first in J_k, so each new text
        makes the model compute the whole J_k again; the VLM's context changes
        slowly, the clearances and detections after it carry the fast news."""
        scene = self._fresh("scene", self.oc.scene_max_age_s, now)
        held = self._scene_held
        if scene is None:
            self._scene_held = None
            return None
        if held is None or held[0] is scene:
            self._scene_held = held or (scene, now, self.arrived["scene"])
            return scene
        kept, shown_since, arrived = held
        if scene.description == kept.description:  # the same text, newer: nothing to compute again
            self._scene_held = (scene, shown_since, self.arrived["scene"])
            return scene
        if now - shown_since < self.oc.scene_refresh_s and now - arrived <= self.oc.scene_max_age_s:
            return kept
        self._scene_held = (scene, now, self.arrived["scene"])
        return scene

    def sensors_age(self, now: float) -> float | None:
        t = self.arrived.get("sensors")
        return None if t is None else now - t

    def snapshot(self, now: float) -> Snapshot:
        return Snapshot(sensors_age_s=self.sensors_age(now), landing=self.landing,
                        operator_hold=self.operator_hover, reflex=self.reflex_active,
                        approaching=self.approach.active, exploring=self._exploring())

    def _tick(self, now: float) -> None:
        """One pass of the safety logic: the mode the inputs put it in, and what that mode does."""
        self.mode = mode = select_mode(self.snapshot(now), self.oc.stale_sensors_s)
        if mode in (Mode.NO_SENSORS, Mode.STALE):
            age = self.sensors_age(now)
            what = "no sensors yet" if age is None else f"sensors stale ({age * 1000:.0f} ms old)"
            self._send_hover(what, "hover", key=mode.value)
            self.last_valid_decision = now  # hovering is the decision; do not also count it missing
        elif mode is Mode.OPERATOR_HOLD:
            self._send_hover("operator hover", "hover")
        elif mode is Mode.REFLEX:
            self.last_valid_decision = now  # the reflex is in charge; it is not a missing decision
        elif mode in (Mode.APPROACH, Mode.DECIDING):
            if now >= self.next_decision:
                self.next_decision = now + 1.0 / self.oc.decision_hz
                (self._approach if mode is Mode.APPROACH else self._decide)(now)
            if now - self.last_valid_decision > self.oc.no_decision_hover_s:
                self._send_hover(f"no valid decision for {now - self.last_valid_decision:.1f} s", "hover",
                                 key="no decision")
        elif mode is Mode.WAITING:
            self.last_valid_decision = self.next_decision = now  # decide at once when exploring starts
        # Mode.LANDING: the mission flies the landing; nothing to send.

    def _decide(self, now: float) -> None:
        j, objects = self._inputs(now)
        if self.policy == "rule":
            self._publish_rule(j, objects, "rule", "")
            return
        if self.policy == "frontier":
            d, why, j = self._frontier_decide(now, j, objects)
            if d is None:
                self._publish_rule(j, objects, "rule", why)
                return
            self._accept(self._command(d.vx, d.vy, d.vz, d.yaw, "frontier", d.reason, src=j.src_stamps))
            return
        w = self.worker
        if w is None or (w.loaded.is_set() and w.load_error):
            why = "no LLM backend" if w is None else "LLM unavailable"
            self._publish_rule(j, objects, "fallback", why)
            return
        if not w.loaded.is_set():
            self._publish_rule(j, objects, "fallback", "LLM loading")
            return
        if w.busy_since is not None or self._held is not None:
            late = now - (w.busy_since if w.busy_since is not None else self._held.job.started)
            if late < self.oc.llm_wait_s:
                # Nearly there: its answer will be this tick's decision, and the
                # next one starts as soon as it is in (``_collect_result``).
                self._owed = True
                return
            self._owed = False
            if self.oc.fallback == "rule":
                # The loop never starves: while the model works on the last input,
                # the rule policy answers this one at once.
                what = "late" if late > self.oc.llm_timeout_s else "busy"
                self._publish_rule(j, objects, "fallback", f"LLM {what} ({late * 1000:.0f} ms)")
            return
        if self.frontier is not None:
            # The way the frontier map leads goes into J_k; its decision does not fly.
            _, _, j = self._frontier_decide(now, j, objects)
        job = _Job(self._job_seq + 1, j, objects, now)
        if self.memory == "rule":
            # The exploration state moves on with this decision as the rule policy
            # would make it: the next J_k's mode line is what it leads to.
            job.rule_before = copy.deepcopy(self.rule.state)
            self._rule_decide(j, objects)
            job.rule_steps = self._rule_steps
        self._job_seq = job.seq
        log.debug("J_k %d:\n%s", self._job_seq, j.text)
        w.submit(job)

    def _frontier_decide(self, now: float, j: StructuredInput, objects: list
                         ) -> tuple[rule_policy.RuleDecision | None, str, StructuredInput]:
        """The frontier policy's decision from J_k's clearances, why there is none, and J_k
        with the way it leads (llm.memory: frontier; else J_k as it was)."""
        d, why = self.frontier.decide(now, self._pose(), j.adjusted, self.config)
        if self.memory == "frontier":
            j = with_way(j, self.frontier.way, self.config)
            if d is not None and self.on_frontier_decision is not None:
                self.on_frontier_decision(j, objects, d)
        return d, why, j

    def _rule_decide(self, j: StructuredInput, objects: list) -> rule_policy.RuleDecision:
        self._rule_steps += 1
        d = self.rule.decide(j.adjusted, objects, self.config, ahead=j.ahead)
        if self.on_rule_decision is not None:
            self.on_rule_decision(j, objects, d)
        return d

    def _undo_rule_step(self, job: _Job) -> None:
        """The LLM's answer to ``job`` will not fly: take back the step its submission
        moved the rule policy on, unless the policy has decided since (the fallback
        that answers in its place then moves the state once, not twice)."""
        if job.rule_before is not None and self._rule_steps == job.rule_steps:
            self.rule.state = job.rule_before
            self._rule_steps -= 1

    def _collect_result(self, now: float) -> None:
        if self.worker is None:
            return
        while True:
            if self._held is None:
                try:
                    self._held = self.worker.results.get_nowait()
                except queue.Empty:
                    return
            res = self._held
            if self.latency_budget_s is not None:
                charge = self.latency_budget_s
                if charge <= 0:
                    charge = (res.reply.ms / 1000.0) if res.reply is not None else 0.0
                if now < res.job.started + charge:
                    return  # still "thinking" in simulated time
            self._held = None
            self._handle_result(res, now)
            if self._owed:
                self._owed = False
                if select_mode(self.snapshot(now), self.oc.stale_sensors_s) is Mode.DECIDING:
                    self.next_decision = now + 1.0 / self.oc.decision_hz
                    self._decide(now)

    @property
    def deciding(self) -> bool:
        """An LLM answer is being computed (wall time) and not yet collected."""
        w = self.worker
        return w is not None and w.busy_since is not None

    def _handle_result(self, res: _Result, now: float) -> None:
        job = res.job
        elapsed = now - job.started
        if res.error:
            self.count_error("llm", f"LLM call failed: {res.error}")
            self._undo_rule_step(job)
            j, objects = self._inputs(now)
            self._publish_rule(j, objects, "fallback", f"LLM error: {res.error}"[:120])
            return
        reply = res.reply
        self.last_llm_ms = reply.ms
        self.info["last_llm"] = {"ms": round(reply.ms, 1), "prompt_tokens": reply.prompt_tokens,
                                 "evaluated_tokens": reply.evaluated_tokens,
                                 "output_tokens": reply.output_tokens}
        if self.landing or self.reflex_active or self.operator_hover:
            return  # the world moved on while the model thought
        if elapsed > self.oc.llm_timeout_s:
            # Too old to fly: the rule policy answered the ticks it took; this one too.
            self._undo_rule_step(job)
            j, objects = self._inputs(now)
            self._publish_rule(j, objects, "fallback", f"LLM late ({elapsed * 1000:.0f} ms)",
                               raw=reply.text, llm_ms=reply.ms)
            self.count_error("llm_late")
            return
        try:
            v = output.parse(reply.text, self.config["limits"])
        except output.OutputError as e:
            self.count_error("llm_invalid", f"invalid LLM output: {e}")
            self._undo_rule_step(job)
            j, objects = self._inputs(now)
            self._publish_rule(j, objects, "fallback", f"invalid LLM output: {e}"[:120],
                               raw=reply.text, llm_ms=reply.ms)
            return
        reason = "llm" + (" (clamped)" if v.clamped else "")
        cmd = self._command(v.vx, v.vy, v.vz, v.yaw, "llm", reason, src=job.j.src_stamps,
                            llm_ms=reply.ms, raw=reply.text, llm_tokens=reply.evaluated_tokens)
        self._accept(cmd)

    def _publish_rule(self, j: StructuredInput, objects: list, source: str, why: str,
                      raw: str | None = None, llm_ms: float | None = None) -> None:
        if source == "fallback" and self.oc.fallback == "none":
            self.counts["no_fallback"] = self.counts.get("no_fallback", 0) + 1
            return  # no answer: the no-decision hover acts after no_decision_hover_s
        d = self._rule_decide(j, objects)
        reason = f"{why}; {d.reason}" if why else d.reason
        cmd = self._command(d.vx, d.vy, d.vz, d.yaw, source, reason, src=j.src_stamps,
                            llm_ms=llm_ms, raw=raw)
        self._accept(cmd)

    def _accept(self, cmd: Command) -> None:
        decision = cmd
        cmd = self._slowed(cmd)
        if cmd is not decision:
            self.counts["slowed"] = self.counts.get("slowed", 0) + 1
        if cmd.source in DECISION_SOURCES:
            heading = self._heading()
            # The decision's whole turn: what the near memory cut is flown once it is clear.
            self._flying = (decision, cmd, clock.monotonic(), None if heading is None else heading + decision.yaw,
                            abs(cmd.yaw - decision.yaw) > GOVERN_TURN_RAD)
        else:
            self._flying = None
        self.counts[cmd.source] = self.counts.get(cmd.source, 0) + 1
        self.last_valid_decision = clock.monotonic()
        self.hold = ""
        self._to_vehicle(cmd)
        self.pub.send(cmd)

    # --- hover, land, control ----------------------------------------------------------------------
    def _send_hover(self, reason: str, source: str, force: bool = False, key: str | None = None) -> None:
        """Hover, repeated at the decision rate while the same cause (``key``) holds."""
        key = key or reason
        now = clock.monotonic()
        period = 1.0 / self.oc.decision_hz
        if not force and self.hold == key and now - self._hold_last_send < period:
            return
        if self.hold != key:
            log.info("hover: %s", reason)
        self.hold, self._hold_last_send = key, now
        self._flying = None
        self.counts[source] = self.counts.get(source, 0) + 1
        cmd = self._command(0.0, 0.0, 0.0, 0.0, source, reason, src=[])
        if self.vehicle is not None and self._exploring():
            try:
                self.vehicle.hover()
                self.approach.sent(0.0, 0.0, 0.0, now)
            except Exception as e:
                self.count_error("vehicle", f"hover not sent: {e}")
        self.pub.send(cmd)

    def _control(self, action: str, origin: str) -> None:
        if action == "hover":
            self.operator_hover = True
            self._send_hover("operator hover", "hover", force=True)
        elif action == "resume":
            self.operator_hover = False
            self.last_valid_decision = self.next_decision = clock.monotonic()
            log.info("resume (from %s)", origin or "?")
        elif action == "land":
            self._land(f"operator land ({origin or '?'})")
        # "restart" is the supervisor's

    def _land(self, reason: str) -> None:
        if self.landing:
            return
        self.landing = True
        self.counts["land"] += 1
        log.info("land: %s", reason)
        if self.mission is not None:
            self.mission.request_land(reason)
        elif self.vehicle is not None:
            try:
                self.vehicle.land()
            except Exception as e:
                self.count_error("vehicle", f"LAND failed: {e}")
        self.pub.send(self._command(0.0, 0.0, 0.0, 0.0, "land", reason, src=[]))

    def _check_pad(self, det, frame=None) -> None:
        if self.mission is None or self.landing:
            return
        try:
            if not self.mission.pad_seen(det, frame=frame):
                return
        except Exception as e:
            self.count_error("mission", f"pad check failed: {e}")
            return
        was = self.approach.active
        now = clock.monotonic()
        depth = self._fresh("depth", self.oc.depth_max_age_s, now)
        seen = self.approach.sighting(det, now, depth=depth, nearest_mm=self._nearest_mm(depth))
        if seen is Sighting.PLACED and not was:
            t = self.approach.target
            log.info("landing pad seen %.1f m ahead, %.1f m right: flying onto it", t.forward_m, t.right_m)
            self.next_decision = now
        elif seen is Sighting.BLOCKED and was:
            log.info("pad approach paused: %s; exploring on", self.approach.last_blocked)
            self.next_decision = now
        elif seen is Sighting.NONE and not was:
            # A marker sighting alone places no pad: land here (saying how it was seen).
            self._land("landing pad seen" + self.mission.sighting_text())

    def _heading(self) -> float | None:
        """The flight controller's heading, fresh, for the pad approach's dead reckoning."""
        return self._from_vehicle("heading")

    def _from_vehicle(self, reading: str):
        """A fresh reading of the vehicle's (``heading``, ``position``), or None when it
        has none, or no such reading (a vehicle stand-in in a test)."""
        get = getattr(self.vehicle, reading, None)
        if get is None:
            return None
        try:
            return get()
        except Exception:
            return None

    def _pose(self) -> tuple[float, float, float] | None:
        """(north, east, heading) from the flight controller, fresh; None without a position."""
        heading = self._heading()
        pos = None if heading is None else self._from_vehicle("position")
        return None if pos is None else (pos[0], pos[1], heading)

    def _remember(self, now: float) -> None:
        """The near memory: the pose now, the newest ToF readings, and a new depth
        message's scan placed at its capture."""
        pose = self._pose()
        self.near.track(now, pose)
        mapping = self.frontier is not None and pose is not None and self._exploring()
        s = self.latest.get("sensors") if self.sm.updated["sensors"] else None
        if s is not None and (self.near.keeps_beams or mapping):
            beams = {side: getattr(s.tof_mm, side) for side in shield.HORIZONTAL}
            if self.near.keeps_beams:
                self.near.observe_beams(beams, now, s.tof_far)
            if mapping:
                self.frontier.observe_beams(now, pose, beams, s.tof_far)
        d = self.latest.get("depth") if self.sm.updated["depth"] else None
        if d is not None and d.scan_mm:
            age = max(0.0, clock.time() - d.src_stamp) if d.src_stamp else 0.0
            self.near.observe(d.scan_mm, d.scan_step_deg, now - age, now)
            if mapping:
                # The map wants the pose at the frame's capture, as the near memory places its scan.
                self.frontier.observe_scan(self.near.pose_at(now - age) or pose, d.scan_mm,
                                           corridor.profile_bearings_deg(len(d.scan_mm), d.scan_step_deg),
                                           camera_offset_fwd_m(self.config))

    def _nearest_mm(self, depth) -> float | None:
        """The nearest adjusted horizontal clearance, the depth corridor's ahead included."""
        near = [v for s, v in self.adjusted.items() if s in shield.HORIZONTAL and v is not None]
        ahead = corridor.adjusted_ahead(depth, self.config)
        if ahead is not None:
            near.append(ahead[0])
        return float(min(near)) if near else None

    def _approach(self, now: float) -> None:
        if self.approach.stalled(now):
            log.info("pad approach given up: no %.1f m of progress in %.0f s; exploring for as long",
                     PROGRESS_M, self.approach.stall_s)
            self.counts["approach_stalled"] = self.counts.get("approach_stalled", 0) + 1
            self.approach.give_up(now)
            self._decide(now)
            return
        v = self.approach.command(now)
        if v is None:
            self._land("over the landing pad")
            return
        t = self.approach.target
        if v == (0.0, 0.0, 0.0):
            what = "stopping before it turns"
        elif v[0] == 0.0 and v[1] == 0.0:
            what = f"turning to face it ({math.degrees(t.bearing_rad):+.0f}°)"
        else:
            what = f"seen {now - t.seen_at:.1f} s ago"
        cmd = self._command(v[0], v[1], 0.0, v[2], "land",
                            f"approaching the landing pad ({t.distance_m:.1f} m; {what})", src=[])
        self._accept(cmd)

    # --- commands ----------------------------------------------------------------------------------------
    def _slowed(self, cmd: Command) -> Command:
        """Shield layer 3 on a decision: ``cmd`` with the velocity and turn ``_shielded``
        gives, its notes added to the reason (``cmd`` itself when the shield leaves it alone)."""
        vx, vy, vz, yaw, notes = self._shielded(cmd)
        if not notes:
            return cmd
        return msgspec.structs.replace(cmd, vx=vx, vy=vy, vz=vz, yaw=yaw,
                                       reason=f"{cmd.reason}; {'; '.join(notes)}")

    def _shielded(self, cmd: Command, yaw: float | None = None) -> tuple[float, float, float, float, list[str]]:
        """Shield layer 3: the velocity slower toward a near side, and sliding away
        from a jamb the depth corridor sees beside the front beam, then slower toward
        the points the near memory keeps beside the frame, and the turn (``yaw``, the
        command's by default) short of sweeping a corner into one (decide/shield.py),
        with what was done (none: as it was). The pad approach is slowed too (it
        dead-reckons by the set-points sent, slowed ones included:
        decide/pad_approach.py), but it slides not: it aims by its own line check."""
        yaw = cmd.yaw if yaw is None else yaw
        near_by = dict(self.adjusted)
        depth = self._fresh("depth", self.oc.depth_max_age_s, clock.monotonic())
        ahead = corridor.adjusted_ahead(depth, self.config)
        front = near_by.get("front")
        # The beam out of range (None) through a doorway is exactly when a jamb beside it counts.
        by_corridor = ahead is not None and (front is None or ahead[0] < front)
        if by_corridor:
            near_by["front"] = ahead[0]  # what the frame would meet beside the beam (perception/corridor.py)
        vx, vy, vz, sides = shield.slow_near(cmd.vx, cmd.vy, cmd.vz, near_by,
                                             self.scfg.reflex_mm, self.scfg.slow_mm)
        notes = []
        if sides:
            notes.append("slowed: " + ", ".join(
                f"{s} {near_by[s]} mm" + (" (depth corridor)" if s == "front" and by_corridor else "")
                for s in sides))
        if (cmd.source in DECISION_SOURCES and cmd.vx > 0
                and corridor.jamb_beside(ahead, front, self.scfg.slow_mm)):
            slid = shield.slide_from_jamb(vy, ahead, near_by, self.scfg.slow_mm)
            if slid is not None:
                vy = slid[0]
                notes.append(f"slid {slid[1]} from a jamb {ahead[0]} mm ahead")
        points = self.near.near(clock.monotonic()) if self.near.enabled else []
        if points:
            m = shield.slow_near_points(vx, vy, yaw, points, self._half_frame_m, self._frame_margin_mm,
                                        self.scfg.reflex_mm, self.scfg.memory_slow_mm)
            if m.nearest_mm is not None and math.hypot(m.vx - vx, m.vy - vy) >= 0.005:
                notes.append(f"slowed: a point {m.nearest_mm} mm beside the frame (near memory)")
                if (cmd.source in DECISION_SOURCES and cmd.vx > 0
                        and abs(m.nearest_right_m) >= NEAR_SLIDE_ASIDE_M):
                    # A jamb at a front corner: slide off it, as from one the corridor sees, so
                    # the frame threads the doorway instead of stopping before it.
                    slid = shield.slide_from_jamb(m.vy, (m.nearest_mm, int(m.nearest_right_m * 1000)),
                                                  near_by, self.scfg.slow_mm)
                    if slid is not None:
                        m.vy = slid[0]
                        notes.append(f"slid {slid[1]} from it")
            if m.turn_cut:
                notes.append(f"turn {yaw:+.2f} -> {m.yaw:+.2f} rad: a corner would meet a point (near memory)")
            step_mps = self.scfg.room_to_turn_mps
            if (m.away is not None and step_mps > 0 and cmd.source in DECISION_SOURCES
                    and math.hypot(m.vx, m.vy) < COMMAND_STILL_MPS):
                # Room to turn (shield.room_to_turn_mps): refused whole, a turn that is left
                # standing still (in place, or its velocity slowed to nothing) would hold the
                # drone while the same answer comes again (traced: 14 s motionless at the
                # porch's door jamb; 20 s on seed 5, asking left and turning left beside a
                # wall). The step away goes through the ToF's slow zone and past the other
                # kept points like any velocity.
                bx, by, _, _ = shield.slow_near(step_mps * m.away[0], step_mps * m.away[1], 0.0,
                                                near_by, self.scfg.reflex_mm, self.scfg.slow_mm)
                step = shield.slow_near_points(bx, by, 0.0, points, self._half_frame_m, self._frame_margin_mm,
                                               self.scfg.reflex_mm, self.scfg.memory_slow_mm)
                bx, by = step.vx, step.vy
                if math.hypot(bx, by) >= COMMAND_STILL_MPS:
                    m.vx, m.vy = bx, by
                    notes.append(f"stepping away ({bx:+.2f}, {by:+.2f}) m/s to make room for the turn")
            vx, vy, yaw = m.vx, m.vy, m.yaw
        return vx, vy, vz, yaw, notes

    def _govern(self, now: float) -> None:
        """Shield layer 3 between decisions: the decision flying is checked again
        against the newest ToF, depth corridor and near memory and, where they call
        for it, sent again slowed, sliding or turning less (source "shield"), with
        what is left of its turn by the vehicle's heading. At 0.5 m/s the drone
        flies 0.25 m between two decisions: a jamb first seen 0.3 m off was met
        before the next one."""
        f = self._flying
        if f is None or self.mode is not Mode.DECIDING or self.reflex_active or self.landing:
            return
        decision, sent, at, heading_to, was_cut = f
        if now - at > 2.0 / self.oc.decision_hz or now - self._governed_at < GOVERN_PERIOD_S:
            return
        heading = self._heading()
        if heading_to is None or heading is None:
            left = 0.0  # no heading to tell what is left: the turn already asked for, not again
        else:
            left = wrap_pi(heading_to - heading)
        vx, vy, vz, yaw, notes = self._shielded(decision, yaw=left)
        cut = abs(yaw - left) > GOVERN_TURN_RAD
        if (max(abs(vx - sent.vx), abs(vy - sent.vy), abs(vz - sent.vz)) < GOVERN_STEP_MPS
                and not cut and not was_cut):
            return
        # Not the model's answer again: no LLM latency, tokens or text to count twice, and
        # no end-to-end time (what it answers is the newest ToF and depth, not the decision's inputs).
        cmd = msgspec.structs.replace(decision, vx=vx, vy=vy, vz=vz, yaw=yaw, source="shield", llm_ms=None,
                                      llm_tokens=None, raw=None, e2e_ms=None, src_stamp=None,
                                      reason=f"shield: the {decision.source} decision again; " +
                                      ("; ".join(notes) or "clear again"))
        self._governed_at = now
        self._flying = (decision, cmd, at, heading_to, cut)
        self.counts["resent"] = self.counts.get("resent", 0) + 1  # by the shield
        self._to_vehicle(cmd)
        self.pub.send(cmd)

    def _command(self, vx, vy, vz, yaw, source: str, reason: str, src: list, llm_ms=None, raw=None,
                 llm_tokens=None) -> Command:
        v = output.clamp(vx, vy, vz, yaw, self.config["limits"])  # never a command outside the limits
        stamps = [t for t in src if t]
        e2e = (clock.time() - min(stamps)) * 1000 if stamps else None
        return Command(vx=v.vx, vy=v.vy, vz=v.vz, yaw=v.yaw, source=source, reason=reason,
                       llm_ms=None if llm_ms is None else round(llm_ms, 2),
                       e2e_ms=None if e2e is None else round(e2e, 2), raw=raw, llm_tokens=llm_tokens,
                       src_stamp=min(stamps) if stamps else None)

    def _exploring(self) -> bool:
        if self.mission is None:
            return True
        try:
            return bool(self.mission.exploring())
        except Exception:
            return False

    def _phase(self) -> str:
        if self.mission is None:
            return ""
        try:
            return str(self.mission.phase)
        except Exception:
            return ""

    def _airborne(self) -> bool:
        """The shield's reflex flies whenever the drone is in the air: take-off
        and the synchronisation hover as well as exploring (docs/architecture.md §8)."""
        if self.mission is None:
            return True
        try:
            return bool(self.mission.airborne())
        except Exception:
            return False

    def _to_vehicle(self, cmd: Command, reflex: bool = False) -> None:
        if self.vehicle is None:
            return
        if not (self._airborne() if reflex else self._exploring()):
            self.counts["not_exploring"] += 1
            return
        try:
            self.vehicle.send_velocity(cmd.vx, cmd.vy, cmd.vz, cmd.yaw)
        except Exception as e:
            self.count_error("vehicle", f"command not sent: {e}")
            return
        self.approach.sent(cmd.vx, cmd.vy, cmd.yaw, clock.monotonic())


def main(config: dict) -> int:
    return Orchestrator(config).run()
