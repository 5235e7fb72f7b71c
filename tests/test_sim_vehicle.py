"""The simulated copter: response to set-points, the 3 s GUIDED timeout, collisions, take-off, landing."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from dronesem.sim.node import Simulation  # noqa: E402


@pytest.fixture
def sim(bus_config, tmp_path):
    bus_config["sim"]["serial_link"] = str(tmp_path / "serial")
    s = Simulation(bus_config, camera=False, receiver=False, udp=False)
    yield s
    s.close()


def airborne(sim, alt=1.0):
    v = sim.vehicle
    v.start_motors()
    v.takeoff(alt)
    sim.run_for(6.0)
    assert v.phase == "flying"
    return v


def test_takeoff_reaches_altitude_without_overshoot(sim):
    v = sim.vehicle
    assert v.phase == "ground" and v.state.on_ground
    v.start_motors()
    v.takeoff(1.0)
    peak = 0.0
    for _ in range(int(6 / sim.dt)):
        sim.tick()
        peak = max(peak, v.altitude)
    assert v.phase == "flying" and v.airborne
    assert v.altitude == pytest.approx(1.0, abs=0.03)
    assert peak < 1.05


def test_first_order_velocity_response(sim):
    v = airborne(sim)
    tau = v.params.tau_s
    v.set_velocity_body(0.5, 0.0, 0.0, sim.t)
    sim.run_for(tau)
    fwd = np.array([math.cos(v.state.yaw), math.sin(v.state.yaw), 0.0])
    speed = float(v.state.vel @ fwd)
    # one time constant: 1 - 1/e of the step (the 0.5 m/s step needs less than accel_max)
    assert speed == pytest.approx(0.5 * (1 - math.exp(-1)), abs=0.03)
    sim.run_for(5 * tau)
    assert float(v.state.vel @ fwd) == pytest.approx(0.5, abs=0.01)


def test_acceleration_limit(sim):
    v = airborne(sim)
    v.params.accel_max = 1.0
    v.set_velocity_body(2.0, 0.0, 0.0, sim.t)
    sim.run_for(0.5)
    assert np.hypot(*v.state.vel[:2]) == pytest.approx(0.5, abs=0.05)  # 1 m/s^2 for 0.5 s


def test_body_frame_directions(sim):
    v = airborne(sim)
    yaw0 = v.state.yaw
    p0 = v.state.pos.copy()
    v.set_velocity_body(0.0, 0.4, 0.0, sim.t)  # right
    sim.run_for(2.0)
    d = v.state.pos - p0
    right = np.array([math.sin(yaw0), -math.cos(yaw0)])
    assert d[:2] @ right > 0.5 and abs(d[2]) < 0.02
    v.set_velocity_body(0.0, 0.0, 0.3, sim.t)  # up
    z0 = v.altitude
    sim.run_for(1.5)
    assert v.altitude > z0 + 0.25


def test_hover_after_three_seconds_without_a_setpoint(sim):
    v = airborne(sim)
    v.set_velocity_body(0.3, 0.0, 0.0, sim.t)
    sim.run_for(2.9)
    assert np.hypot(*v.state.vel[:2]) == pytest.approx(0.3, abs=0.02)
    assert v.hover_timeouts == 0
    sim.run_for(0.2)  # past 3 s: ArduCopter GUIDED stops
    assert v.hover_timeouts == 1
    sim.run_for(2.0)
    assert np.hypot(*v.state.vel[:2]) < 0.01
    # a fresh set-point every second keeps it moving
    for _ in range(5):
        v.set_velocity_body(0.3, 0.0, 0.0, sim.t)
        sim.run_for(1.0)
    assert v.hover_timeouts == 1 and np.hypot(*v.state.vel[:2]) > 0.25


def test_yaw_follows_heading_with_rate_limit(sim):
    v = airborne(sim)
    v.set_yaw(heading=v.state.yaw - math.pi / 2)  # 90 degrees to the right
    sim.run_for(0.5)
    assert v.state.yaw_rate < 0 and abs(v.state.yaw_rate) <= v.params.yaw_rate_max + 1e-6
    sim.run_for(3.0)
    assert v.state.yaw == pytest.approx(-math.pi / 2, abs=0.02)


def test_flying_into_a_wall_is_one_collision(sim):
    v = airborne(sim)
    # From the porch's centre, backwards (west) into the outer wall at x = 0.
    v.set_velocity_body(-1.0, 0.0, 0.0, sim.t)
    for _ in range(3):
        sim.run_for(1.0)
        v.set_velocity_body(-1.0, 0.0, 0.0, sim.t)
    assert len(v.collisions) == 1
    c = v.collisions[0]
    assert "wall" in c.name
    assert v.state.pos[0] == pytest.approx(0.05 + v.params.size_m / 2, abs=0.03)  # stopped at the face
    v.set_velocity_body(1.0, 0.0, 0.0, sim.t)
    sim.run_for(1.0)
    assert len(v.collisions) == 1  # leaving is not another collision
    assert sim.report()["collisions"] == 1


def test_land_and_stop_on_the_floor(sim):
    v = airborne(sim)
    v.land()
    sim.run_for(1.2)
    assert v.phase == "landing" and v.state.vel[2] == pytest.approx(-v.params.land_speed, abs=0.02)
    sim.run_for(2.5)
    assert v.phase == "ground" and v.state.on_ground and v.altitude < 0.02
    assert v.collisions == []  # the floor is not an obstacle
