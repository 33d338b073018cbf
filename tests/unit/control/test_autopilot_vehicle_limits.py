"""The controller knows the vehicle: ``Autopilot.fly_vehicle`` narrows the MPCs' input (and rate) bounds to
the vehicle's own limits, never wider than paper.toml's, and starts the hand-over from the vehicle's own
take-off at the measured motion. Flown against plants that clip their commands at those limits, as the
AR.Drone firmware does (``control_vz_max``, ``euler_angle_max``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightctl.config import LOOPS, configs_dir, paper_config
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.messages import Setpoint, VehicleLimits, VehicleState
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params

T = 0.01
PAPER = configs_dir() / "paper.toml"
PHYS = configs_dir() / "ardrone2_physics.toml"
ARDRONE = VehicleLimits(theta=0.52, phi=0.52, climb=1.0, descent=1.0, yaw_rate=1.745)  # ardrone2.toml


def _autopilot(controller: str = "hybrid") -> Autopilot:
    return Autopilot(read_autopilot_config(paper_config(), controller, T=T))


def _bounds(ap: Autopilot) -> dict[str, tuple[float, float]]:
    return {loop: (ap.mpcs[loop].cfg.u_max, ap.mpcs[loop].cfg.du_max) for loop in LOOPS}


def test_the_bounds_become_the_vehicles_own() -> None:
    ap = _autopilot()
    paper = _bounds(ap)
    assert paper["vertical"][0] == 25.0 and paper["roll"][0] == pytest.approx(math.pi / 3)  # as printed
    lines = ap.fly_vehicle(ARDRONE)
    b = _bounds(ap)
    assert b["pitch"] == (0.52, paper["pitch"][1])  # pi/6 = 0.5236 narrowed to 0.52; no rate limit known
    assert b["roll"] == (0.52, paper["roll"][1])
    assert b["vertical"] == (1.0, math.inf)
    assert lines == ["pitch u_max 0.5236 -> 0.52 rad", "roll u_max 1.047 -> 0.52 rad",
                     "vertical u_max 25 -> 1 m/s"]
    assert ap.vehicle_limits == ARDRONE
    # the PD baselines clip at the same bounds (model units)
    pd = _autopilot("pd")
    pd.fly_vehicle(ARDRONE)
    assert pd.pds["vertical"].step(100.0) == pytest.approx(1.0)
    assert pd.pds["roll"].step(1e6) == pytest.approx(math.degrees(0.52))


def test_never_wider_than_paper_toml_and_unknown_limits_leave_the_bounds() -> None:
    ap = _autopilot()
    paper = _bounds(ap)
    assert ap.fly_vehicle(VehicleLimits(theta=1.2, phi=2.0, climb=40.0, descent=30.0)) == []
    assert _bounds(ap) == paper
    assert ap.fly_vehicle(VehicleLimits()) == []
    assert _bounds(ap) == paper
    # a vehicle with rate limits: the tighter rate bound wins, an unbounded one gets the vehicle's
    lines = ap.fly_vehicle(VehicleLimits(climb=2.5, descent=1.5, theta_rate=0.5, phi_rate=2.0, v_z_rate=3.0))
    b = _bounds(ap)
    assert b["pitch"] == (paper["pitch"][0], 0.5)
    assert b["roll"] == paper["roll"]  # pi/4 < 2
    assert b["vertical"] == (1.5, 3.0)  # the smaller of climb and descent, both ways
    assert lines == ["pitch du_max 0.7854 -> 0.5 rad/s", "vertical u_max 25 -> 1.5 m/s",
                     "vertical du_max inf -> 3 m/s/s"]


def test_the_commands_stay_inside_the_vehicles_limits() -> None:
    ap = _autopilot()
    ap.fly_vehicle(ARDRONE)
    vs = VehicleState(0, (0.0, 0.0, 0.2), (0.0, 0.0, 0.0))
    ap.reset(vs)
    ap.estimate(vs)
    for _ in range(100):  # far from the set point: every input on its bound
        cmd = ap.control(Setpoint(0, 3.0, -3.0, 3.0)).command
        ap.estimate(vs)
        assert abs(cmd.theta_in) <= 0.52 + 1e-9 and abs(cmd.phi_in) <= 0.52 + 1e-9
        assert abs(cmd.v_z_in - cmd.u_F) <= 1.0 + 1e-9


def _plant(kind: str) -> LinearPlant | NonlinearPlant:
    if kind == "linear":
        return LinearPlant(load_params(PAPER, {"position_noise": 0.005, "velocity_noise": 0.02}), seed=1)
    return NonlinearPlant(load_nonlinear_params(PHYS, PAPER, {"position_noise": 0.005}), seed=1)


def _climb(ap: Autopilot, plant: LinearPlant | NonlinearPlant, z0: float, z1: float, steps: int = 800) -> np.ndarray:
    """From hover at z0 to a set point at z1; the vehicle clips each command at the AR.Drone's limits."""
    plant.reset((0.0, 0.0, z0))
    zs = []
    for k in range(steps):
        m = plant.measure()
        vs = VehicleState(k * 10_000, m.position, m.velocity, m.attitude)
        if k == 0:
            ap.reset(vs)
        ap.estimate(vs)
        c = ap.control(Setpoint(0, 0.0, 0.0, z1)).command
        plant.step(max(-0.52, min(0.52, c.theta_in)), max(-0.52, min(0.52, c.phi_in)),
                   max(-1.0, min(1.0, c.v_z_in)), 0.0, T)
        zs.append(plant.truth().position[2])
    return np.array(zs)


@pytest.mark.parametrize("kind", ["linear", "nonlinear"])
def test_a_climb_the_vehicle_clips_does_not_overshoot(kind: str) -> None:
    paper = _climb(_autopilot(), _plant(kind), 0.5, 1.5)  # plans with |v_z_in| <= 25 m/s
    ap = _autopilot()
    ap.fly_vehicle(ARDRONE)
    own = _climb(ap, _plant(kind), 0.5, 1.5)
    assert paper.max() - 1.5 > 0.2  # it asked for more than the vehicle climbs, and overshot
    assert own.max() - 1.5 < 0.03  # within 2 % of the altitude
    assert abs(own[-1] - 1.5) < 0.02


def test_the_hand_over_starts_from_the_measured_motion() -> None:
    """Handed over in a steady climb (the firmware's take-off): the estimate moves as the vehicle does
    and the last input is the one that holds that climb, so the first commands carry on from it."""
    plant = LinearPlant(load_params(PAPER, {"crosscoupling": False}), seed=1)
    plant.reset((0.0, 0.0, 0.0))
    for _ in range(1000):  # climbing on the firmware's 0.9 m/s command, at the TF's steady speed
        plant.step(0.0, 0.0, 0.9, 0.0, T)
    m = plant.truth()
    vs = VehicleState(0, m.position, m.velocity, m.attitude)
    ap = _autopilot("mpc")
    ap.fly_vehicle(ARDRONE)
    ap.reset(vs)
    e = ap.estimators["vertical"]
    assert e.position == pytest.approx(m.position[2]) and e.velocity == pytest.approx(m.velocity[2])
    u0 = ap.mpcs["vertical"].u_prev_m
    assert u0 == pytest.approx(0.9, rel=1e-3)  # the input that holds the measured climb
    for _ in range(20):  # 0.2 s on with that input: the same climb, that much higher
        e.predict(u0)
    assert e.velocity == pytest.approx(m.velocity[2], rel=1e-6)
    assert e.position == pytest.approx(m.position[2] + 0.2 * m.velocity[2], rel=1e-4)
    # the simulations' reset (no vehicle): the last input zero, so the model sees the climb stopping
    sim = _autopilot("mpc")
    sim.reset(vs)
    assert sim.mpcs["vertical"].u_prev_m == 0.0
    for _ in range(20):
        sim.estimators["vertical"].predict(0.0)
    assert sim.estimators["vertical"].velocity < 0.8 * m.velocity[2]
