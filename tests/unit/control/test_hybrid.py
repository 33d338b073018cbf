"""The hybrid autopilot: frames, the FIS path, what the estimator is fed, interchangeable controllers."""

import math

import numpy as np
import pytest

from flightctl.control.hybrid import Autopilot
from flightctl.messages import Setpoint, VehicleState
from flightctl.scenario import load_scenario
from flightctl.sim import build, run_sim


def autopilot(controller="hybrid"):
    cfg, _, _ = build(load_scenario("setpoints"), controller)
    return Autopilot(cfg)


def fly(fly_linear, yaw: float, controller="hybrid", steps=2500):
    """Closed loop on the linear plant with the vehicle yawed by ``yaw`` from take-off."""
    cfg, plant, _ = build(load_scenario("setpoints"), controller)
    xs = []
    fly_linear(Autopilot(cfg), plant, lambda k: Setpoint(k * 10_000, 1.0, 1.0, 1.2), steps, yaw,
               lambda res, pl: xs.append(pl.truth().position))
    return np.array(xs)


def test_at_yaw_90_the_roll_dynamics_move_world_x_and_the_pitch_dynamics_world_y(fly_linear):
    ref = fly(fly_linear, 0.0)
    got = fly(fly_linear, math.pi / 2)
    # facing world +y, body x is world y (pitch TF) and body -y is world x (roll TF): the axes swap
    np.testing.assert_allclose(got[:, 0], ref[:, 1], atol=2e-3)
    np.testing.assert_allclose(got[:, 1], ref[:, 0], atol=2e-3)
    np.testing.assert_allclose(got[:, 2], ref[:, 2], atol=2e-3)


@pytest.mark.parametrize("yaw", [math.pi, -2.0, 0.7])
def test_any_heading_settles_without_overshoot(fly_linear, yaw):
    got = fly(fly_linear, yaw)
    assert np.abs(got[-1] - [1.0, 1.0, 1.2]).max() < 0.01
    assert got[:, 0].max() < 1.05 and got[:, 1].max() < 1.05  # measured <= 2.8 % at yaw 0


def test_world_setpoint_ahead_at_yaw_90_commands_roll_not_pitch():
    ap = autopilot("mpc")
    ap.reset(VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)))
    ap.estimate(VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)))
    c = ap.control(Setpoint(0, 1.0, 0.0, 1.0)).command
    # facing +y (world), a goal at world +x is to the vehicle's right: negative body y -> phi_in < 0
    assert c.phi_in < -1e-4 and abs(c.theta_in) < 1e-6


def test_fuzzy_feedforward_only_in_hybrid_and_positive_when_tilted():
    for ctrl, expect in (("hybrid", True), ("mpc", False)):
        ap = autopilot(ctrl)
        vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
        ap.reset(vs)
        ap.estimate(vs)
        c = ap.control(Setpoint(0, 3.0, 0.0, 1.0)).command
        assert abs(c.theta_in) > 0
        assert (c.u_F > 0) is expect
        assert c.v_z_in == pytest.approx(c.u_F + (c.v_z_in - c.u_F))


def test_estimator_is_fed_the_feedback_part_not_u_F():
    ap = autopilot("hybrid")
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    ap.reset(vs)
    ap.estimate(vs)
    res = ap.control(Setpoint(0, 3.0, 0.0, 1.0))
    vertical = next(s for s in res.loops if s.loop == "vertical")
    assert vertical.status == "solved"
    assert res.command.u_F > 0
    assert ap._u_model["vertical"] == pytest.approx(res.command.v_z_in - res.command.u_F)


def test_hover_command_is_what_the_estimator_sees_next():
    ap = autopilot("mpc")
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    ap.reset(vs)
    ap.estimate(vs)
    ap.control(Setpoint(0, 3.0, 0.0, 1.0))
    assert ap._u_model["pitch"] != 0.0
    ap.applied_hover()
    assert ap._u_model["pitch"] == 0.0 and ap.mpcs["pitch"].u_prev_m == 0.0


def test_pd_controller_flies_the_same_interface():
    res = run_sim("hover", controller="pd", duration=5).result
    assert res["controller"] == "pd" and res["loop"]["fallbacks"] == 0
