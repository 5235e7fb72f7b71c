"""The paper's experiment as a sequence: connect, arm, take off, hover to
synchronise, explore under the orchestrator, land on the "H" pad.

    mission = Mission(vehicle, config)
    mission.start()                       # blocking steps run in their own thread
    ...in the orchestrator loop...
    if mission.pad_seen(detections):
        mission.request_land("landing pad seen")
    if mission.exploring():
        vehicle.send_velocity(vx, vy, vz, yaw)

Phases: connecting -> preflight -> arming -> takeoff -> sync -> explore ->
landing -> landed; any step that fails (a refused command, a take-off that
never reaches height) ends in "failed", after a LAND attempt when airborne.

Preflight keeps the drone on the ground until what it will fly by is up: the
orchestrator's ``ready_check`` names what is still missing (the depth map, the
detections, the sensors, the LLM loading), for ``mission.preflight_timeout_s``
at most; then the mission fails on the ground, naming it. The networks take
tens of seconds to load on a laptop, and a drone exploring before them flies
on its ToF sensors alone.

The mode is set before arming: ArduCopter's GUIDED arming checks need the
mode, and MAV_CMD_NAV_TAKEOFF is only taken in GUIDED once armed. With
``control: guided_nogps`` or ``rc_override`` (``mission.takeoff: auto``)
there is no take-off command; the mission climbs at ``mission.climb_mps``
until the altitude reads ``takeoff_m``. ``takeoff: command`` sends
MAV_CMD_NAV_TAKEOFF in any mode, ``takeoff: climb`` climbs in any mode.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from .. import clock
from ..perception.calibration import FrameCameras, camera_pitch_deg
from ..settings import MavlinkSettings, MissionSettings
from .vehicle import CONTROL_MODE, Vehicle, VehicleCommandError, VehicleLinkError

log = logging.getLogger("dronesem.vehicle")

# A marker blob may cover this many times the pad's diagonal of floor (the
# vehicle's roll, blur, a pad seen far off at a slant) and still be the pad.
PAD_FLOOR_SLACK = 2.0
MIN_CHECK_HEIGHT_M = 0.2  # below this (on the ground, taking off) the height says too little

PHASES = ("idle", "connecting", "preflight", "arming", "takeoff", "sync", "explore", "landing", "landed", "failed")


class _Stopped(Exception):
    pass


class Mission:
    def __init__(self, vehicle: Vehicle, config: dict):
        self.vehicle = vehicle
        # The typed sections: wrong settings fail here (ConfigError naming the key),
        # on the ground, not half-way up.
        s = self.settings = MissionSettings.from_config(config)
        self.control = MavlinkSettings.from_config(config).control
        self.pad_class = s.pad_class
        self.pad_min_score = s.pad_min_score
        self.pad_max_distance_m = s.pad_max_distance_m
        self.pad_confirm = s.pad_confirm
        self.pad_detect = s.pad_detect
        self.takeoff_how = s.takeoff
        self.last_marker = None
        self.rejected_markers = 0  # H-shaped blobs too big for the pad on the floor (``_on_floor``)
        self._camera_down_rad = math.radians(camera_pitch_deg(config))
        self._cameras = FrameCameras(config)
        self.last_hit_by: str | None = None  # "class" or "marker": what confirmed the last sighting
        self._lock = threading.Lock()
        self._phase = "idle"
        self.reason = ""  # why the last phase change happened (failure text, land reason)
        self.error: str = ""
        self._land_reason: str | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._pad_hits = 0
        self.explore_started: float | None = None
        self.link_lost = False
        self.history: list[tuple[float, str]] = []  # (clock.monotonic(), phase)
        self.reflex_active = False  # set by the orchestrator: the shield flies, the hold hover waits
        self.resumed = False  # started with the vehicle already flying (an orchestrator restart)
        # What the flight still waits for before arming ("depth, detections"), or None once
        # all is up; set by the orchestrator. None: nothing to wait for.
        self.ready_check: Callable[[], str | None] | None = None

    # --- public ----------------------------------------------------------------------
    @property
    def phase(self) -> str:
        with self._lock:
            return self._phase

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = clock.start_thread(self._run, "mission")

    def exploring(self) -> bool:
        with self._lock:
            return self._phase == "explore" and self._land_reason is None

    def airborne(self) -> bool:
        """In the air under this mission (take-off, synchronisation, exploring):
        where the shield's reflex may move the drone."""
        with self._lock:
            return self._phase in ("takeoff", "sync", "explore") and self._land_reason is None

    def pad_seen(self, detections: Any, frame: Any = None) -> bool:
        """True once the landing pad was seen in ``pad_confirm`` calls in a row
        (a single false positive must not land the drone); False while
        ``mission.land_on`` is ``never``.

        ``mission.pad_detect``: ``class`` looks for ``pad_class`` in
        ``detections``; ``marker`` runs the "H" marker check on ``frame`` (a
        messages.Frame, a SimFrame or an image array); ``either`` takes both.
        A call with neither input leaves the count as it is."""
        if self.settings.land_on != "pad":
            return False
        use_class = self.pad_detect in ("class", "either") and detections is not None
        use_marker = self.pad_detect in ("marker", "either") and frame is not None
        if not use_class and not use_marker:
            with self._lock:
                return self._pad_hits >= self.pad_confirm
        by_class = use_class and self._class_hit(detections)
        by_marker = not by_class and use_marker and self._marker_hit(frame)
        hit = by_class or by_marker
        with self._lock:
            if hit:
                self.last_hit_by = "class" if by_class else "marker"
            self._pad_hits = self._pad_hits + 1 if hit else 0
            return self._pad_hits >= self.pad_confirm

    def sighting_text(self) -> str:
        """How the last sighting was made, for the land reason: '' or
        ' (H marker, 40 px at 160,201)' so that a false marker is traceable."""
        m = self.last_marker
        if self.last_hit_by != "marker" or m is None:
            return ""
        return f" (H marker, {m.size_px:.0f} px at {m.center_px[0]:.0f},{m.center_px[1]:.0f})"

    def _marker_hit(self, frame: Any) -> bool:
        from .pad_marker import find_h_marker

        try:
            m = find_h_marker(frame, min_area_px=self.settings.pad_marker_min_px)
        except ValueError as e:
            log.warning("pad marker check skipped: %s", e)
            return False
        if m is not None and not self._on_floor(m, frame):
            self.rejected_markers += 1
            log.debug("H-shaped blob of %.0f px at rows %.0f-%.0f is not on the floor: not the pad",
                      m.size_px, *m.rows_px)
            return False
        if m is not None:
            self.last_marker = m
        return m is not None

    def _on_floor(self, m, frame: Any) -> bool:
        """Could this blob be the pad lying on the floor? Its rows must cover at most
        PAD_FLOOR_SLACK times the pad's diagonal of floor, seen from the vehicle's
        height with the camera's tilt plus the vehicle's pitch. True when the
        height is not known (no check) or ``mission.pad_size_m`` is 0."""
        from .pad_marker import floor_depth_m

        size = self.settings.pad_size_m
        if size <= 0:
            return True
        st = getattr(self.vehicle, "state", None)  # a vehicle that reports no state: no check
        if st is None or not st.alt_source or st.alt_m < MIN_CHECK_HEIGHT_M:
            return True
        fy, cy = self._camera(frame)
        depth = floor_depth_m(m.rows_px, fy, cy, self._camera_down_rad - float(st.pitch), float(st.alt_m))
        return depth <= PAD_FLOOR_SLACK * size * math.sqrt(2.0)

    def _camera(self, frame: Any) -> tuple[float, float]:
        """(fy, cy) of the frame: its own intrinsics (the simulator's), or the
        calibration file scaled to its size."""
        if isinstance(frame, np.ndarray):
            cal = self._cameras.for_size(frame.shape[1], frame.shape[0])
        else:
            cal = self._cameras(frame)
        return float(cal.fy), float(cal.cy)

    def _class_hit(self, detections: Any) -> bool:
        for obj in getattr(detections, "objects", []) or []:
            if obj.class_name != self.pad_class or obj.score < self.pad_min_score:
                continue
            if self.pad_max_distance_m > 0:
                d = obj.distance_m
                if d is None and obj.center_m:
                    d = float(obj.center_m[2]) if len(obj.center_m) > 2 else None
                if d is None or d <= 0 or d > self.pad_max_distance_m:
                    continue
            return True
        return False

    def request_land(self, reason: str) -> None:
        with self._lock:
            if self._land_reason is None:
                self._land_reason = reason or "requested"
                log.info("mission: land requested: %s", self._land_reason)
        self._wake.set()

    def stop(self) -> None:
        """End the sequence thread. It does not land: a stop while airborne
        leaves the vehicle hovering (the orchestrator or the pilot decides)."""
        self._stop.set()
        self._wake.set()
        if clock.virtual():
            clock.get().settle()  # in simulated time the woken thread runs only when handed the baton
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def info(self) -> dict:
        with self._lock:
            return {"phase": self._phase, "reason": self.reason, "land_reason": self._land_reason,
                    "error": self.error, "link_lost": self.link_lost,
                    "rejected_markers": self.rejected_markers}

    # --- sequence ------------------------------------------------------------------------
    def _set(self, phase: str, reason: str = "") -> None:
        with self._lock:
            self._phase = phase
            if reason:
                self.reason = reason
            self.history.append((clock.monotonic(), phase))
        log.info("mission: %s%s", phase, f" ({reason})" if reason else "")

    def _check(self) -> None:
        if self._stop.is_set():
            raise _Stopped

    def _land_wanted(self) -> bool:
        with self._lock:
            return self._land_reason is not None

    def _preflight(self) -> None:
        """On the ground until ``ready_check`` has nothing missing, or fail naming what is."""
        timeout = self.settings.preflight_timeout_s
        if self.ready_check is None or timeout <= 0:
            return
        missing = self.ready_check()
        if missing is None:
            return
        self._set("preflight", f"waiting for {missing} before arming")
        deadline = clock.monotonic() + timeout
        while missing is not None and not self._land_wanted():
            if clock.monotonic() > deadline:
                raise TimeoutError(f"{missing} not up within mission.preflight_timeout_s ({timeout:g} s); the "
                                   "drone stays on the ground: `dronesem status` shows each process")
            self._sleep(0.2)
            now_missing = self.ready_check()
            if now_missing is not None and now_missing != missing:
                with self._lock:
                    self.reason = f"waiting for {now_missing} before arming"
                log.info("preflight: %s", self.reason)
            missing = now_missing
        with self._lock:
            self.reason = ""  # the wait is over: it says nothing of the phases after it
        log.info("preflight: all up after %.1f s", timeout - (deadline - clock.monotonic()))

    def _sleep(self, s: float) -> None:
        clock.wait_event(self._wake, max(s, 0.0))
        self._wake.clear()
        self._check()

    def _run(self) -> None:
        v = self.vehicle
        airborne = False
        try:
            self._set("connecting")
            timeout = self.settings.connect_timeout_s
            deadline = clock.monotonic() + timeout
            while not v.wait_heartbeat(0.2):
                self._check()
                if timeout > 0 and clock.monotonic() > deadline:
                    raise VehicleLinkError(f"no heartbeat from the flight controller within {timeout:.0f} s")
            if self._in_flight():
                # A restarted orchestrator finds the drone flying: carry on exploring,
                # never arm or take off again in the air.
                airborne = True
                self.resumed = True
                st = v.state
                self._set("explore", f"resumed in flight ({st.mode}, {st.alt_m:.2f} m)")
                self.explore_started = clock.monotonic()
                self._explore()
                self._land()
                return
            if self._land_wanted():
                self._set("landed", "land requested before take-off")
                return

            self._preflight()
            if self._land_wanted():
                self._set("landed", "land requested before take-off")
                return

            self._set("arming")
            v.set_mode(CONTROL_MODE[self.control])
            v.arm()
            airborne = True  # from here a failure tries to land

            self._set("takeoff")
            self._takeoff()

            if not self._land_wanted():
                self._set("sync")
                self._hold(self.settings.sync_s)

            if not self._land_wanted():
                self._set("explore")
                self.explore_started = clock.monotonic()
                self._explore()

            self._land()
        except _Stopped:
            log.info("mission stopped in phase %s", self.phase)
            if airborne:
                try:
                    v.hover()
                except Exception:  # the link may be gone
                    pass
        except (VehicleCommandError, VehicleLinkError, TimeoutError, ValueError) as e:
            self.error = str(e)
            log.error("mission failed in phase %s: %s", self.phase, e)
            if airborne:
                try:
                    v.land()
                except Exception as e2:
                    log.error("emergency LAND failed too: %s", e2)
            self._set("failed", str(e))

    def _in_flight(self) -> bool:
        """Armed, in this mission's flight mode and at height: a flight already under way."""
        v = self.vehicle
        if not v.state.armed:
            return False
        # The altitude comes with the streams a moment after the first heartbeat.
        clock.wait_until(lambda: v.state.alt_source != "", 2.0)
        st = v.state
        reach = self.settings.takeoff_m * self.settings.takeoff_tolerance
        return st.mode == CONTROL_MODE[self.control] and st.alt_m >= 0.5 * reach

    def _hover_period(self) -> float:
        return 1.0 / self.settings.hover_hz

    def _takeoff(self) -> None:
        v = self.vehicle
        s = self.settings
        target = s.takeoff_m
        reach = target * s.takeoff_tolerance
        timeout = s.takeoff_timeout_s
        deadline = clock.monotonic() + timeout
        how = self.takeoff_how
        use_command = how == "command" or (how == "auto" and self.control == "guided")
        if use_command:
            v.takeoff(target)
        climb = s.climb_mps
        while v.state.alt_m < reach:
            if self._land_wanted():
                return
            if clock.monotonic() > deadline:
                raise TimeoutError(f"take-off: altitude {v.state.alt_m:.2f} m after {timeout:.0f} s, wanted {target:.2f} m")
            if not use_command:
                v.send_velocity(0.0, 0.0, climb, 0.0)
            self._sleep(0.05 if use_command else self._hover_period())
        v.hover()

    def _hold(self, seconds: float) -> None:
        end = clock.monotonic() + seconds
        while clock.monotonic() < end and not self._land_wanted():
            if not self.reflex_active:  # a hover now would cancel the reflex's escape
                self.vehicle.hover()
            self._sleep(min(self._hover_period(), end - clock.monotonic()))

    def _explore(self) -> None:
        max_s = self.settings.max_flight_s
        warned = False
        while not self._land_wanted():
            st = self.vehicle.state
            if not st.connected and not warned:
                # ArduPilot's GCS failsafe (FS_GCS_ENABLE) acts on its side; here we say so.
                warned = True
                log.warning("mission: no heartbeat from the flight controller for %.1f s",
                            st.heartbeat_age_s or 0.0)
            elif st.connected:
                warned = False
            with self._lock:
                self.link_lost = not st.connected
            if max_s > 0 and clock.monotonic() - (self.explore_started or 0) > max_s:
                self.request_land(f"max flight time {max_s:.0f} s")
                break
            if st.mode in ("LAND", "RTL", "SMART_RTL"):
                # ArduPilot's own failsafe (or the pilot) took over.
                self.request_land(f"flight controller switched to {st.mode}")
                break
            if not st.armed:
                raise VehicleCommandError("explore", None, "the vehicle disarmed in flight")
            self._sleep(0.1)

    def _land(self) -> None:
        v = self.vehicle
        with self._lock:
            reason = self._land_reason or "sequence end"
        self._set("landing", reason)
        if v.state.mode != "LAND":
            v.land()
        timeout = self.settings.land_timeout_s
        deadline = clock.monotonic() + timeout
        while v.state.armed:  # ArduCopter disarms on its own once landed
            if clock.monotonic() > deadline:
                raise TimeoutError(f"landing: still armed after {timeout:.0f} s (altitude {v.state.alt_m:.2f} m)")
            self._sleep(0.1)
        if self.control == "rc_override":
            # Only now: released channels with no transmitter would be a radio failsafe.
            v.release_rc()
        self._set("landed", reason)
