"""Offset-free MPC: the observer's input-disturbance state, the steady-state target, no standing offset."""

import math
from dataclasses import replace

import numpy as np
import pytest

from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.control.batched import BatchedEstimators
from flightctl.control.estimator import (
    LoopEstimator,
    check_disturbance_detectable,
    disturbance_model,
    read_estimator_config,
)
from flightctl.control.hybrid import AXIS_INDEX, Autopilot, read_autopilot_config
from flightctl.control.mpc import LoopMPC, read_mpc_config, steady_state_target
from flightctl.model.tf import read_model_config
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params

PAPER = configs_dir() / "paper.toml"
PHYS = configs_dir() / "ardrone2_physics.toml"
ROOT = load_toml(PAPER)
MC = read_model_config(ROOT)
EST = read_estimator_config(ROOT)


def test_flight_default_is_offset_free_and_the_paper_scenarios_pin_it_off():
    from flightctl.scenario import list_scenarios, load_scenario

    assert all(read_mpc_config(ROOT, loop).offset_free for loop in LOOPS)
    for name in list_scenarios():
        sc = load_scenario(name)
        assert sc.overrides["mpc"]["offset_free"] is False, name


@pytest.mark.parametrize("loop", LOOPS)
def test_augmented_model_is_detectable_and_target_is_r_and_minus_d(loop):
    m = MC.loop_model(loop)
    check_disturbance_detectable(m)  # no error
    A, b, Cm = disturbance_model(m)
    O = np.vstack([Cm @ np.linalg.matrix_power(A, k) for k in range(m.n + 1)])
    assert np.linalg.matrix_rank(O) == m.n + 1  # even observable, not only detectable
    xs, us = steady_state_target(m, 0.7, -2.0)
    assert us == pytest.approx(2.0)
    assert xs == pytest.approx(m.steady_state(0.7), abs=1e-9)
    # the target is an equilibrium of the disturbed model at the reference
    assert m.A @ xs + m.B[:, 0] * (us - 2.0) == pytest.approx(xs, abs=1e-9)


def test_undetectable_disturbance_is_refused():
    m = MC.loop_model("pitch")
    # without the position measurement's integrator the input disturbance and a velocity offset coincide:
    # a model whose position row is blind (C = 0, Cv = 0) cannot see d
    blind = replace(m, C=np.zeros_like(m.C), Cv=np.zeros_like(m.Cv))
    with pytest.raises(ValueError, match="detectable"):
        check_disturbance_detectable(blind)


@pytest.mark.parametrize("loop", LOOPS)
def test_observer_converges_on_its_own_model_with_a_constant_disturbance(loop):
    m = MC.loop_model(loop)
    est = LoopEstimator(m, EST, disturbance=True)
    assert est.nx == m.n + 1 and est.update_matrix.shape == (m.n + 1, m.n + 4)
    d_true = 1.5
    x = m.steady_state(0.3)
    rng = np.random.default_rng(1)
    u_prev = 0.0
    for k in range(3000):
        p, v = float(m.C[0] @ x), float(m.Cv[0] @ x)
        est.update(u_prev, p + 0.01 * rng.standard_normal(), v)
        u_prev = 0.5 * math.sin(0.01 * k)
        x = m.A @ x + m.B[:, 0] * (u_prev + d_true)
    assert est.disturbance_estimate == pytest.approx(d_true, rel=0.05)
    assert est.position == pytest.approx(p, abs=0.02)
    assert est.velocity == pytest.approx(v, abs=0.02)


def _windy_plant(kind: str, wind):
    if kind == "linear":
        return LinearPlant(load_params(PAPER, {"wind": wind}), 0)
    return NonlinearPlant(load_nonlinear_params(PHYS, PAPER, {"wind": wind}), 0)


@pytest.mark.parametrize("kind", ["linear", "nonlinear"])
def test_observer_disturbance_converges_on_both_plants(kind):
    """Level hover commands in a steady wind: the vehicle drifts at a steady speed; each loop's d,
    as the steady speed it holds (d times the TF's DC gain), converges to the measured one, and the
    position estimate stays on the measured position."""
    wind = [0.6, -0.4, 0.15]
    plant = _windy_plant(kind, wind)
    plant.reset((0.0, 0.0, 1.0))
    ests = {loop: LoopEstimator(MC.loop_model(loop), EST, disturbance=True) for loop in LOOPS}
    ests_batch = {loop: LoopEstimator(MC.loop_model(loop), EST, disturbance=True) for loop in LOOPS}
    batch = BatchedEstimators([ests_batch[loop] for loop in LOOPS])
    for k in range(2500):
        s = plant.measure()
        for loop in LOOPS:
            i = AXIS_INDEX[loop]
            ests[loop].update(0.0, s.position[i], s.velocity[i])
            if not ests_batch[loop].initialized:
                ests_batch[loop].update(0.0, s.position[i], s.velocity[i])
        if k:
            assert batch.ready() and batch.update([0.0, 0.0, 0.0, *s.position, *s.velocity])
        plant.step(0.0, 0.0, 0.0, 0.0, 0.01)
    s = plant.measure()
    for loop in LOOPS:
        i = AXIS_INDEX[loop]
        tf = MC.loop_model(loop).tf
        held = ests[loop].disturbance_estimate * tf.num[-1] / tf.den[-1]
        assert held == pytest.approx(s.velocity[i], abs=0.01 + 0.03 * abs(s.velocity[i])), loop
        assert ests[loop].position == pytest.approx(s.position[i], abs=0.01), loop
        assert ests_batch[loop].x == pytest.approx(ests[loop].x, abs=1e-9)  # the stacked update is the same
    if kind == "linear":  # the linear plant adds the wind as the speed it holds: exactly the wind
        assert [s.velocity[i] for i in range(3)] == pytest.approx(wind, abs=1e-3)


def test_mpc_with_zero_disturbance_is_the_paper_mpc():
    for loop in LOOPS:
        cfg = read_mpc_config(ROOT, loop)
        of, paper = LoopMPC(MC.loop_model(loop), cfg), LoopMPC(MC.loop_model(loop), replace(cfg, offset_free=False))
        x = np.array([0.2] + [0.01] * (paper.nx - 1))
        a, b = of.step(np.append(x, 0.0), 1.0), paper.step(x, 1.0)
        assert a.u == pytest.approx(b.u, abs=1e-9)
        assert of.closed_loop_poles() == pytest.approx(paper.closed_loop_poles())


def _sim(wind, offset_free: bool, plant: str = "linear"):
    from flightctl.sim import run_sim

    return run_sim("hover", plant=plant, duration=40.0, plant_overrides={"wind": wind},
                   overrides={"mpc": {"offset_free": offset_free}}).result["metrics"]["final_abs_error"]


def test_steady_wind_leaves_the_paper_offset_and_offset_free_removes_it():
    wind = [0.8, -0.5, 0.0]
    old = _sim(wind, False)
    # the paper's MPC: about 1 m of standing offset per 1 m/s of wind, on x and y
    assert 0.9 < old["x"] / 0.8 < 1.5 and 0.8 < old["y"] / 0.5 < 1.3
    new = _sim(wind, True)
    assert new["x"] <= 0.03 and new["y"] <= 0.03


def test_offset_free_on_the_nonlinear_plant():
    new = _sim([0.8, -0.5, 0.0], True, "nonlinear")
    assert new["x"] <= 0.05 and new["y"] <= 0.05


def test_disturbance_turns_with_the_heading(fly_linear):
    """A yawed vehicle in a world-fixed wind: d is rotated with the estimates, and the offset still goes."""
    cfg = read_autopilot_config(load_toml(PAPER), "hybrid")
    ap = Autopilot(cfg)
    plant = LinearPlant(load_params(PAPER, {"wind": [0.5, 0.3, 0.0]}), 0)
    from flightctl.messages import Setpoint

    fly_linear(ap, plant, lambda k: Setpoint(k * 10_000, 0.0, 0.0, 1.0), 3000, yaw=0.7)
    assert abs(plant.position[0]) < 0.02 and abs(plant.position[1]) < 0.02
    kx, ky = ap._d_gain
    est = ap.estimators
    held = np.array([kx * est["pitch"].disturbance_estimate, ky * est["roll"].disturbance_estimate])
    assert np.linalg.norm(held) > 0.3  # the pair holds the wind's speed
    ap._rotate_estimates(ap.yaw + 0.3)
    turned = np.array([kx * est["pitch"].disturbance_estimate, ky * est["roll"].disturbance_estimate])
    c, s = math.cos(0.3), math.sin(0.3)
    assert turned == pytest.approx([c * held[0] + s * held[1], -s * held[0] + c * held[1]], abs=1e-12)
