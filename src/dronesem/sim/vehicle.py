"""The simulated quadcopter: an F450-sized body that follows velocity and yaw
set-points like ArduCopter's position controller does.

Rotor thrust is not simulated: the flight controller of a real copter already
turns a velocity set-point into a smooth velocity, so the body's velocity
follows the set-point with a first-order response (time constant ``tau_s``)
under an acceleration limit, and its yaw follows a heading or a rate under a
rate limit. pybullet integrates the motion and resolves contacts, so walls and
furniture stop the body; every new contact with something other than the
floor is counted as a collision.

Frames: the world is x east, y north, z up; ``yaw`` is the heading in radians,
counter-clockwise from +x. Set-points come in the body frame the rest of
dronesem uses: forward, right, up, and yaw changes positive to the right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..conventions import wrap_pi

GRAVITY = 9.80665


@dataclass
class Collision:
    t: float
    uid: int
    name: str
    position: tuple[float, float, float]


@dataclass
class VehicleParams:
    mass_kg: float = 1.2
    size_m: float = 0.32  # frame square: 0.45 m motor-to-motor diagonal (F450)
    height_m: float = 0.12
    tau_s: float = 0.35
    accel_max: float = 3.0  # m/s^2 horizontal
    speed_max: float = 2.0  # m/s horizontal
    climb_max: float = 1.5  # m/s
    yaw_rate_max: float = 1.57  # rad/s
    yaw_tau_s: float = 0.15
    setpoint_timeout_s: float = 3.0  # ArduCopter GUIDED stops after 3 s without a set-point
    takeoff_speed: float = 0.5  # m/s (ArduCopter PILOT_TKOFF / WPNAV_SPEED_UP order of magnitude)
    land_speed: float = 0.5  # m/s (LAND_SPEED 50 cm/s)

    @classmethod
    def from_config(cls, cfg: dict) -> "VehicleParams":
        return cls(**{k: float(v) for k, v in cfg.items() if k in cls.__dataclass_fields__})


@dataclass
class State:
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world
    acc: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world, without gravity
    yaw: float = 0.0
    yaw_rate: float = 0.0  # rad/s counter-clockwise
    roll: float = 0.0  # rad, right wing down positive
    pitch: float = 0.0  # rad, nose up positive
    on_ground: bool = True


class Airframe:
    """The simulated copter (the airframe; the ground station's MAVLink link is
    ``dronesem.vehicle.Vehicle``): the body in pybullet client ``client``.

    Phases: "ground" (motors idle or off), "takeoff" (climbing to the take-off
    altitude), "flying" (following set-points), "landing" (descending at
    ``land_speed`` until touchdown).
    """

    def __init__(self, client: int, start_xy_yaw: tuple[float, float, float], params: VehicleParams | None = None,
                 is_ground=None, name_of=None):
        import pybullet as p

        self.p = p
        self.client = client
        self.params = params or VehicleParams()
        pr = self.params
        half = [pr.size_m / 2, pr.size_m / 2, pr.height_m / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.1, 0.1, 0.1, 1], physicsClientId=client)
        x, y, yaw = start_xy_yaw
        self.uid = p.createMultiBody(pr.mass_kg, col, vis, [x, y, pr.height_m / 2 + 0.002],
                                     p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=client)
        p.changeDynamics(self.uid, -1, lateralFriction=0.3, restitution=0.0, linearDamping=0.0, angularDamping=0.0,
                         physicsClientId=client)
        self.state = State(pos=np.array([x, y, pr.height_m / 2]), yaw=yaw)
        self.phase = "ground"
        self.motors = False
        self._is_ground = is_ground or (lambda uid: False)
        self._name_of = name_of or (lambda uid: f"body {uid}")
        # set-points, body frame: forward, right, up (m/s)
        self.cmd_vel = np.zeros(3)  # world frame: east, north, up
        self.cmd_pos: np.ndarray | None = None
        self.cmd_accel: np.ndarray | None = None
        self.cmd_yaw_target: float | None = None  # absolute heading (world, CCW)
        self.cmd_yaw_rate: float | None = None  # CCW rad/s
        self.last_setpoint_t: float | None = None
        self.hover_timeouts = 0
        self.takeoff_alt = 1.0
        self.time = 0.0
        self.contacts: set[int] = set()
        self.collisions: list[Collision] = []
        self.landed_events = 0

    # --- set-points -----------------------------------------------------------------------------
    def set_velocity_body(self, forward: float, right: float, up: float, t: float) -> None:
        """Velocity in the body frame (forward, right, up). Like ArduCopter, the
        set-point is turned into a world velocity once, at the current heading,
        so a yaw while it runs does not swing the direction of travel."""
        c, s = math.cos(self.state.yaw), math.sin(self.state.yaw)
        self.set_velocity_world(forward * c + right * s, forward * s - right * c, up, t)

    def set_velocity_world(self, east: float, north: float, up: float, t: float) -> None:
        self.cmd_vel = np.array([east, north, up], float)
        self.cmd_pos = None
        self.cmd_accel = None
        self._setpoint(t)

    def set_position_world(self, target: tuple[float, float, float], t: float) -> None:
        """Fly to a point (x, y, altitude above the floor)."""
        self.cmd_pos = np.array(target, float)
        self.cmd_accel = None
        self._setpoint(t)

    def set_accel_body(self, forward: float, right: float, climb: float, t: float) -> None:
        """Horizontal acceleration (from a lean angle) and a climb rate, as GUIDED_NOGPS's attitude targets give."""
        c, s = math.cos(self.state.yaw), math.sin(self.state.yaw)
        self.cmd_accel = np.array([forward * c + right * s, forward * s - right * c, climb], float)
        self.cmd_pos = None
        self._setpoint(t)

    def _setpoint(self, t: float) -> None:
        self.last_setpoint_t = t
        if self.phase == "takeoff":
            self.phase = "flying"  # ArduCopter: a new set-point ends the take-off

    def set_yaw(self, heading: float | None = None, rate_ccw: float | None = None) -> None:
        """Absolute world heading (CCW from +x) or a rate (CCW rad/s); None keeps the current heading."""
        self.cmd_yaw_target = None if heading is None else wrap_pi(heading)
        self.cmd_yaw_rate = rate_ccw
        if heading is None and rate_ccw is None:
            self.cmd_yaw_target = self.state.yaw

    def hold(self) -> None:
        """Stop where it is (zero velocity, keep heading)."""
        self.cmd_vel = np.zeros(3)
        self.cmd_pos = None
        self.cmd_accel = None
        self.cmd_yaw_rate = None
        self.cmd_yaw_target = self.state.yaw
        self.last_setpoint_t = None

    def start_motors(self) -> None:
        self.motors = True

    def stop_motors(self) -> None:
        self.motors = False
        if self.phase != "ground":
            self.phase = "falling"

    def takeoff(self, altitude_m: float) -> None:
        self.takeoff_alt = max(0.2, float(altitude_m))
        self.hold()
        self.phase = "takeoff"

    def land(self) -> None:
        if self.phase != "ground":
            self.hold()
            self.phase = "landing"

    @property
    def altitude(self) -> float:
        """Height of the body's bottom above the floor."""
        return float(self.state.pos[2] - self.params.height_m / 2)

    @property
    def airborne(self) -> bool:
        return self.phase in ("takeoff", "flying", "landing") and not self.state.on_ground

    # --- physics ---------------------------------------------------------------------------------
    def _desired_world_velocity(self, t: float) -> np.ndarray:
        pr, st = self.params, self.state
        if self.phase in ("ground",):
            return np.zeros(3)
        if self.phase == "falling":
            return np.array([0.0, 0.0, -3.0])
        if self.phase == "takeoff":
            err = self.takeoff_alt - self.altitude
            # Gain 1 / (4 tau): critically damped with the velocity lag, no overshoot.
            up = float(np.clip(err / (4 * pr.tau_s), -pr.takeoff_speed, pr.takeoff_speed))
            if abs(err) < 0.02:
                self.phase = "flying"
                self.hold()
            return np.array([0.0, 0.0, up])
        if self.phase == "landing":
            return np.array([0.0, 0.0, -pr.land_speed])
        # flying: the last set-point, unless it is older than the timeout
        if self.last_setpoint_t is not None and t - self.last_setpoint_t > pr.setpoint_timeout_s:
            self.hold()
            self.hover_timeouts += 1
        if self.cmd_pos is not None:
            err = self.cmd_pos - np.array([st.pos[0], st.pos[1], self.altitude])
            v = 1.0 * err
        elif self.cmd_accel is not None:
            v = np.array([st.vel[0], st.vel[1], 0.0]) + self.cmd_accel * pr.tau_s
            v[2] = self.cmd_accel[2]
        else:
            v = self.cmd_vel.copy()
        h = np.hypot(v[0], v[1])
        if h > pr.speed_max:
            v[:2] *= pr.speed_max / h
        v[2] = float(np.clip(v[2], -pr.climb_max, pr.climb_max))
        return v

    def _ground_distance(self) -> float:
        """Distance from the body's bottom to whatever is below it."""
        p, st, pr = self.p, self.state, self.params
        start = [st.pos[0], st.pos[1], st.pos[2]]
        end = [st.pos[0], st.pos[1], st.pos[2] - 5.0]
        hit = p.rayTest(start, end, physicsClientId=self.client)[0]
        if hit[0] < 0:
            return 5.0
        return max(0.0, hit[2] * 5.0 - pr.height_m / 2)

    def step(self, dt: float, t: float) -> None:
        """Set the body's velocity for the next physics step (call before stepSimulation)."""
        p, pr, st = self.p, self.params, self.state
        self.time = t
        pos, _ = p.getBasePositionAndOrientation(self.uid, physicsClientId=self.client)
        lin, _ = p.getBaseVelocity(self.uid, physicsClientId=self.client)
        st.pos = np.array(pos)
        measured = np.array(lin)
        want = self._desired_world_velocity(t)
        # First-order response toward the set-point from the velocity the body
        # really has (a wall stops it), limited in acceleration.
        dv = (want - measured) * min(1.0, dt / pr.tau_s)
        h = np.hypot(dv[0], dv[1])
        if h > pr.accel_max * dt:
            dv[:2] *= pr.accel_max * dt / h
        dv[2] = float(np.clip(dv[2], -pr.accel_max * dt, pr.accel_max * dt))
        if self.phase in ("landing", "falling") and st.on_ground:
            dv = -measured
        new_v = measured + dv
        st.acc = dv / dt
        # yaw
        if self.phase in ("flying", "takeoff", "landing"):
            if self.cmd_yaw_rate is not None:
                want_rate = self.cmd_yaw_rate
            elif self.cmd_yaw_target is not None:
                want_rate = 2.0 * wrap_pi(self.cmd_yaw_target - st.yaw)
            else:
                want_rate = 0.0
            want_rate = float(np.clip(want_rate, -pr.yaw_rate_max, pr.yaw_rate_max))
        else:
            want_rate = 0.0
        st.yaw_rate += (want_rate - st.yaw_rate) * min(1.0, dt / pr.yaw_tau_s)
        st.yaw = wrap_pi(st.yaw + st.yaw_rate * dt)
        # Tilt the copter would need for this acceleration (for ATTITUDE and the IMU).
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        a_fwd = st.acc[0] * c + st.acc[1] * s
        a_right = st.acc[0] * s - st.acc[1] * c
        st.pitch = -math.atan2(a_fwd, GRAVITY) if self.motors else 0.0
        st.roll = math.atan2(a_right, GRAVITY) if self.motors else 0.0
        # Only the yaw is a body rotation here: the physics body stays level so
        # the rays and the camera see what the drone's level-mounted sensors see.
        p.resetBasePositionAndOrientation(self.uid, pos, p.getQuaternionFromEuler([0, 0, st.yaw]),
                                          physicsClientId=self.client)
        p.resetBaseVelocity(self.uid, new_v.tolist(), [0, 0, 0], physicsClientId=self.client)
        st.vel = new_v

    def after_step(self, t: float) -> None:
        """Read contacts and ground state after stepSimulation."""
        p, st = self.p, self.state
        pos, _ = p.getBasePositionAndOrientation(self.uid, physicsClientId=self.client)
        st.pos = np.array(pos)
        now: set[int] = set()
        for cp in p.getContactPoints(bodyA=self.uid, physicsClientId=self.client):
            other = cp[2]
            if not self._is_ground(other):
                now.add(other)
        touching_ground = self._ground_distance() < 0.02
        for uid in sorted(now - self.contacts):
            # Resting on furniture after a landing is not a collision.
            if self.phase in ("ground", "landing") and touching_ground and self._below(uid):
                continue
            self.collisions.append(Collision(t, uid, self._name_of(uid), tuple(round(v, 3) for v in pos)))
        self.contacts = now
        st.on_ground = touching_ground
        if st.on_ground and self.phase in ("landing", "falling"):
            self.phase = "ground"
            self.cmd_vel = np.zeros(3)
            self.landed_events += 1
            p.resetBaseVelocity(self.uid, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
            st.vel = np.zeros(3)

    def _below(self, uid: int) -> bool:
        p = self.p
        _, aabb_max = p.getAABB(uid, physicsClientId=self.client)
        return aabb_max[2] <= self.state.pos[2]

    # --- sensors ---------------------------------------------------------------------------------
    def imu(self) -> tuple[list[float], list[float]]:
        """Specific force (forward, right, up; m/s^2) and rates (roll, pitch, yaw right; rad/s)."""
        st = self.state
        if not self.motors and st.on_ground:
            return [0.0, 0.0, GRAVITY], [0.0, 0.0, 0.0]
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        a_fwd = st.acc[0] * c + st.acc[1] * s
        a_right = st.acc[0] * s - st.acc[1] * c
        return [a_fwd, a_right, st.acc[2] + GRAVITY], [0.0, 0.0, -st.yaw_rate]
