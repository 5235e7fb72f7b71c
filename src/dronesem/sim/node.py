"""The ``sim`` process: world, vehicle, flight controller, receiver and camera.

``Simulation`` is the whole simulator without any bus: ``tick()`` advances
physics by one step of ``1 / sim.rate_hz`` and fires what falls due in
simulated time (the flight controller's streams, sensor samples at
``sim.sensor_hz``, link status at 1 Hz, camera renders at the camera rate), so
its behaviour does not depend on how fast it is stepped. ``SimNode`` paces it:
in real time (``sim.realtime: true``, scaled by ``sim.speed``) or as fast as
it goes (``realtime: false``), publishes the renders on ``sim_camera`` and
writes the flight report when it stops.
"""

from __future__ import annotations

import json
import logging
import math
import os
import stat
import sys
import time
from pathlib import Path

import numpy as np

from .. import clock
from .. import endpoints
from ..config import resolve_path
from ..node import Node
from . import report as rep
from .camera import Camera
from .flight_controller import FlightController, UdpLink, parse_hostport
from .receiver import Receiver, TofModel, serial_link_path
from .vehicle import Airframe, VehicleParams
from .world import World, load_floor_plan

log = logging.getLogger("dronesem.sim")


def want_gui(config: dict) -> bool:
    g = str(config["sim"]["gui"]).lower()
    if g in ("on", "true", "yes"):
        return True
    if g in ("off", "false", "no"):
        return False
    if config.get("gui", {}).get("enabled") == "off":
        return False
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux")


def gui_available(timeout_s: float = 20.0) -> bool:
    """Whether pybullet can open its window here. Tried in a child process:
    without a reachable X server pybullet's GUI calls exit() in the caller."""
    import subprocess

    code = "import pybullet as p; c = p.connect(p.GUI); p.disconnect(c)"
    try:
        return subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=timeout_s).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def external_simulator(config: dict) -> bool:
    """Whether another simulator serves this config: its serial link points at a live pty."""
    link = serial_link_path(config)
    try:
        return link.is_symlink() and stat.S_ISCHR(os.stat(link).st_mode)
    except OSError:  # a link left by a killed simulator points nowhere
        return False


class Simulation:
    def __init__(self, config: dict, *, gui: bool = False, camera: bool = True, receiver: bool = True,
                 udp: bool = True):
        import pybullet as p

        self.p = p
        self.config = config
        self.gui = gui
        self.gui_error = ""
        if gui and not gui_available():
            self.gui, self.gui_error = False, "pybullet cannot open a window on this display"
            log.warning("%s; running headless", self.gui_error)
            self.client = p.connect(p.DIRECT)
        elif gui:
            try:
                self.client = p.connect(p.GUI)
            except Exception as e:  # pybullet raises a bare error: no X server, no OpenGL
                self.gui, self.gui_error = False, str(e)
                log.warning("no pybullet window (%s); running headless", e)
                self.client = p.connect(p.DIRECT)
        else:
            self.client = p.connect(p.DIRECT)
        self.closed = False
        self.udp: UdpLink | None = None
        self.receiver: Receiver | None = None
        self.world: World | None = None
        try:
            self._build(config, self.gui, camera, receiver, udp)
        except BaseException:
            self.close()  # a half-built simulator must not leave a pty, a socket or a client behind
            raise

    def _build(self, config: dict, gui: bool, camera: bool, receiver: bool, udp: bool) -> None:
        p = self.p
        sc = config["sim"]
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self.dt = 1.0 / float(sc["rate_hz"])
        p.setGravity(0, 0, 0, physicsClientId=self.client)  # the copter holds itself up; nothing else moves
        p.setTimeStep(self.dt, physicsClientId=self.client)
        self.rng = np.random.default_rng(int(sc["seed"]))
        self.plan = load_floor_plan(sc["world"])
        self.world = World(self.plan, self.client)
        self.world.build()
        ground = {self.world.floor} | ({self.world.pad_uid} if self.world.pad_uid is not None else set())
        sx, sy, syaw = self.start = self.jittered_start(sc)
        self.vehicle = Airframe(self.client, (sx, sy, math.radians(syaw)), VehicleParams.from_config(sc["vehicle"]),
                               is_ground=lambda uid: uid in ground, name_of=self.world.name_of)
        self.fc = FlightController(self.vehicle, home_xy=(sx, sy))
        if udp:
            host, port = endpoints.sim_mavlink_udp(config)  # its port + bus.port_offset
            self.udp = self.fc.add_link(UdpLink(host, port))
        self.tof = TofModel(self.client, self.rng, sc["tof_noise_mm"], sc["tof_noise_per_m"], sc["tof_fov_deg"])
        self.receiver = Receiver(self.fc, serial_link_path(config), self.rng) if receiver else None
        cam = config["camera"]
        self.camera = Camera(self.world, cam["width"], cam["height"], sc["camera_fov_deg"],
                             sc["camera_pitch_deg"], offset_fwd_m=sc["camera_offset_fwd_m"]) if camera else None
        fps = float(sc["render_fps"]) or float(cam["fps"])
        self.frame_period = 1.0 / fps
        self.sensor_period = 1.0 / float(sc["sensor_hz"])
        self.t = 0.0
        self.ticks = 0
        self._next_sensor = 0.0
        self._next_link = 0.0
        self._next_frame = 0.0
        self.log = rep.FlightLog()
        self.frames = 0
        self.frames_dropped = 0
        self.render_s = 0.0
        self.last_tof: list[int] = [0] * 6
        self._seq = 0  # the receiver's sender_seq of each sample

    def jittered_start(self, sc: dict) -> tuple[float, float, float]:
        """The floor plan's start moved by up to ``start_jitter_m`` (staying 0.5 m
        inside the start room and clear of its furniture) and turned by up to
        ``start_jitter_deg``; drawn from the seed, so each trial has its own."""
        sx, sy, syaw = self.plan.start
        r_max, a_max = float(sc["start_jitter_m"]), float(sc["start_jitter_deg"])
        if r_max <= 0 and a_max <= 0:
            return sx, sy, syaw
        room = self.plan.room(self.plan.start_room)
        for _ in range(100):
            r, a = r_max * math.sqrt(self.rng.uniform()), self.rng.uniform(0, 2 * math.pi)
            x, y = sx + r * math.cos(a), sy + r * math.sin(a)
            inside = room.x0 + 0.5 <= x <= room.x1 - 0.5 and room.y0 + 0.5 <= y <= room.y1 - 0.5
            clear = all(math.hypot(x - o.x, y - o.y) > 0.5 + max(o.dims[1], o.dims[2]) / 2
                        for o in self.plan.objects)
            if inside and clear:
                return x, y, syaw + float(self.rng.uniform(-a_max, a_max))
        return sx, sy, syaw + float(self.rng.uniform(-a_max, a_max))

    # --- stepping -------------------------------------------------------------------------------
    def poll_links(self) -> None:
        if self.udp is not None:
            for m in self.udp.poll():
                self.fc.handle(m, self.udp)
        if self.receiver is not None:
            self.receiver.poll()

    def tick(self, render: bool = True):
        """One physics step; returns a SimFrame when a render fell due (else None)."""
        self.poll_links()
        v, p = self.vehicle, self.p
        self.fc.update(self.t)
        v.step(self.dt, self.t)
        p.stepSimulation(physicsClientId=self.client)
        self.t += self.dt
        self.ticks += 1
        v.after_step(self.t)
        frame = None
        if self.t + 1e-9 >= self._next_sensor:
            self._next_sensor += self.sensor_period
            self._sample()
        if self.t + 1e-9 >= self._next_link:
            self._next_link += 1.0
            if self.receiver is not None:
                self.receiver.link_status()
        if self.camera is not None and self.t + 1e-9 >= self._next_frame:
            self._next_frame += self.frame_period
            if not render:
                self.frames_dropped += 1
            else:
                t0 = time.perf_counter()
                frame = self.camera.frame(v.state.pos, v.state.yaw, clock.time(), hide_uid=v.uid)
                self.render_s += time.perf_counter() - t0
                self.frames += 1
        return frame

    def _sample(self) -> None:
        v, st = self.vehicle, self.vehicle.state
        raw, _ = self.tof.read(st.pos, st.yaw)
        acc, gyr = v.imu()
        sc = self.config["sim"]
        acc = [a + float(self.rng.normal(0.0, sc["accel_noise"])) for a in acc]
        gyr = [g + float(self.rng.normal(0.0, sc["gyro_noise"])) for g in gyr]
        self._seq += 1
        if self.receiver is not None:
            self.receiver.send_sample(self._seq, self.t, raw, acc, gyr)
        self.last_tof = raw
        self.log.add(self.t, self._seq, st.pos[0], st.pos[1], v.altitude, st.yaw, self.plan.room_at(st.pos[0], st.pos[1]),
                     v.phase, self.fc.mode, self.fc.armed, v.airborne, raw)

    def run_for(self, seconds: float, render: bool = False) -> list:
        frames = []
        end = self.t + seconds
        while self.t + 1e-9 < end:
            f = self.tick(render=render)
            if f is not None:
                frames.append(f)
        return frames

    # --- the report -------------------------------------------------------------------------------
    def collisions(self) -> list[dict]:
        return [{"t": round(c.t, 3), "name": c.name, "uid": c.uid, "position": list(c.position)}
                for c in self.vehicle.collisions]

    def report(self, extra: dict | None = None) -> dict:
        st = self.vehicle.state
        received = {}
        for _, link, kind in self.fc.received:
            received[kind] = received.get(kind, 0) + 1
        ex = {"commands_received": received, "hover_timeouts": self.vehicle.hover_timeouts,
              "statustexts": self.fc.statustexts[-20:]}
        ex.update(extra or {})
        return rep.build_report(
            self.log, offsets_mm=self.config["shield"]["offsets_mm"], collisions=self.collisions(),
            pad=self.plan.pad, final_phase=self.vehicle.phase, final_xy=(float(st.pos[0]), float(st.pos[1])),
            world=str(self.config["sim"]["world"]), extra=ex,
        )

    def save_report(self, run_dir: Path, extra: dict | None = None) -> tuple[dict, dict]:
        r = self.report(extra)
        files = rep.save(r, self.log, self.plan, self.config["shield"]["offsets_mm"], run_dir)
        # What reached the flight controller, for checking the loop end to end.
        fc_path = run_dir / rep.FC_LOG_NAME
        fc_path.write_text(json.dumps({"received": [list(x) for x in self.fc.received],
                                       "applied": self.fc.command_log}))
        files["fc_log"] = str(fc_path)
        return r, files

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.receiver is not None:
            self.receiver.close()
        if self.udp is not None:
            self.udp.close()
        if self.world is not None:
            self.world.close()
        try:
            self.p.disconnect(physicsClientId=self.client)
        except Exception:  # pybullet raises a bare error when already disconnected
            pass


class SimNode(Node):
    name = "sim"
    rate_hz = None  # paced in step() against simulated time

    def __init__(self, config: dict, *, camera_pub=None, gui: bool | None = None, exit_at_end: bool = True,
                 **kw):
        super().__init__(config, **kw)
        self.exit_at_end = exit_at_end
        self.finished = False
        self._camera_pub = camera_pub
        self._gui = want_gui(config) if gui is None else gui
        self.sim: Simulation | None = None
        self.report: dict | None = None
        self.report_files: dict | None = None

    def setup(self) -> None:
        sc = self.config["sim"]
        self.realtime = bool(sc["realtime"])
        # In real time the camera renders in a process of its own, so that a slow
        # render never stalls physics, the 100 Hz sensor frames or MAVLink; stepped
        # as fast as possible, it renders in line, frame for frame deterministic.
        use_proc = self.realtime and self._camera_pub is None
        self.render = None
        self.pub = None
        self.render_restarts = 0
        self.external = False
        try:
            self.sim = Simulation(self.config, gui=self._gui, camera=not use_proc)
            self._gui = self.sim.gui
        except OSError:
            if not external_simulator(self.config):
                raise
            # `dronesem sim` already runs this world: serve nothing, just stay up,
            # so that `dronesem up` can be started beside it unchanged.
            self.external = True
            self.sim = None
            link = serial_link_path(self.config)
            self.info["sim"] = {"external": True, "serial_link": str(link), "pty": os.readlink(link)}
            self.log.warning("a simulator is already running (%s -> %s, MAVLink UDP %s); using it",
                             link, os.readlink(link), "%s:%d" % endpoints.sim_mavlink_udp(self.config))
            return
        if use_proc:
            from .camera import RenderProcess

            self.render = RenderProcess(self.config, 1.0 / self.sim.frame_period)
        else:
            self.pub = self.publisher("sim_camera", self._camera_pub)
        self.speed = max(1e-3, float(sc["speed"]))
        self.duration = float(sc["duration_s"])
        self.t0 = time.monotonic()
        self.sim_t0 = 0.0
        self.slips = 0
        self._start_wall = self.t0
        self._next_info = 0.0
        self._next_view = 0.0
        s = self.sim
        self.info["sim"] = {
            "world": sc["world"], "serial_link": str(serial_link_path(self.config)),
            "pty": s.receiver.slave_name if s.receiver else None,
            "mavlink_udp": f"{parse_hostport(sc['mavlink_udp'])[0]}:{s.udp.port}" if s.udp else None,
            "gui": self._gui, "gui_error": s.gui_error, "realtime": self.realtime, "speed": self.speed,
        }
        self.log.info("simulator up: world %s, receiver pty %s -> %s, MAVLink UDP %s",
                      sc["world"], self.info["sim"]["serial_link"], self.info["sim"]["pty"],
                      self.info["sim"]["mavlink_udp"])

    def _publish(self, frame) -> None:
        if frame is not None and self.pub is not None:
            self.pub.send(frame)

    def _frames(self) -> tuple[int, float]:
        if self.render is not None:
            return self.render.frames, self.render.render_s
        return self.sim.frames, self.sim.render_s

    def step(self) -> None:
        s = self.sim
        if s is None or self.finished:  # an external simulator serves, or the flight is over
            time.sleep(0.1)
            return
        if self.realtime:
            target = self.sim_t0 + (time.monotonic() - self.t0) * self.speed
            n = 0
            while s.t + s.dt <= target and n < 240 and not self._done():
                # More than a frame period behind: skip the render that falls due, so
                # physics, sensors and MAVLink stay on time (a camera drops frames too).
                self._publish(s.tick(render=target - s.t < s.frame_period))
                n += 1
            if target - s.t > 0.25:
                # Too slow to keep up: let simulated time slip rather than run a burst.
                self.slips += 1
                self.sim_t0 = s.t
                self.t0 = time.monotonic()
            else:
                wait = (s.t + s.dt - target) / self.speed
                if wait > 0:
                    time.sleep(min(wait, 0.01))
        else:
            for _ in range(24):
                if self._done():
                    break
                self._publish(s.tick())
        if self.render is not None:
            v = s.vehicle.state
            self.render.update(v.pos, v.yaw, s.t)
            if not self.render.alive and self.render_restarts < 5:
                self.count_error("render_died", "the camera's render process died; starting it again")
                from .camera import RenderProcess

                self.render_restarts += 1
                self.render = RenderProcess(self.config, 1.0 / s.frame_period)
        now = time.monotonic()
        wall = now - self._start_wall
        if self._gui and now >= self._next_view:
            self._next_view = now + 0.1
            self._follow_camera()
        if now >= self._next_info:
            self._next_info = now + 0.5
            frames, render_s = self._frames()
            v = s.vehicle
            self.info["state"] = {
                "t": round(s.t, 2), "rtf": round(s.t / wall, 3) if wall > 0 else None,
                "pos": [round(float(x), 2) for x in v.state.pos], "yaw_deg": round(math.degrees(v.state.yaw), 1),
                "phase": v.phase, "mode": s.fc.mode, "armed": s.fc.armed, "collisions": len(v.collisions),
                "room": s.plan.room_at(v.state.pos[0], v.state.pos[1]), "slips": self.slips,
                "frames": frames, "frames_dropped": s.frames_dropped,
                "render_ms": round(1000 * render_s / frames, 1) if frames else None,
            }
        if self._done():
            if self.exit_at_end:
                self.stop()
            elif not self.finished:
                # Under the supervisor an exit would be a restart (a new flight):
                # end this one, report it, and stay up, frozen, until stopped.
                self._write_report()
                self.finished = True
                self.info.setdefault("state", {})["finished"] = True

    def _follow_camera(self) -> None:
        """Keep the pybullet window's view behind and above the drone."""
        s = self.sim
        st = s.vehicle.state
        try:
            s.p.resetDebugVisualizerCamera(cameraDistance=2.5, cameraYaw=math.degrees(st.yaw) - 90.0,
                                           cameraPitch=-35.0, cameraTargetPosition=[float(v) for v in st.pos],
                                           physicsClientId=s.client)
        except Exception as e:  # a closed window must not stop the flight
            self.count_error("gui", f"pybullet window: {e}")

    def _done(self) -> bool:
        return self.duration > 0 and self.sim.t + 1e-9 >= self.duration

    def _write_report(self) -> None:
        s = self.sim
        if not self.config["sim"]["report"] or self.report is not None:
            return
        wall = time.monotonic() - self._start_wall
        extra = {"realtime_factor": round(s.t / wall, 3) if wall > 0 else None,
                 "camera_frames": self._frames()[0], "camera_frames_dropped": s.frames_dropped,
                 "time_slips": self.slips}
        run_dir = resolve_path(self.config["run"]["dir"])
        self.report, self.report_files = s.save_report(run_dir, extra)
        print(rep.format_report(self.report), flush=True)
        self.log.info("flight report written to %s", self.report_files["report"])

    def teardown(self) -> None:
        s = self.sim
        if s is None:
            return
        if self.render is not None:
            self.render.close()
        try:
            self._write_report()
        finally:
            s.close()


def main(config: dict) -> int:
    # Supervised: at sim.duration_s the flight ends but the process stays up.
    return SimNode(config, exit_at_end=False).run()
