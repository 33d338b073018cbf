import math

import numpy as np
import pytest

from flightctl.analysis.paper_models import PAPER_FORMULATION, pole_match_error
from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.control.mpc import LoopMPC, MPCConfig, read_mpc_config, unconstrained_gain
from flightctl.model.tf import read_model_config

ROOT = load_toml(configs_dir() / "paper.toml")
MC = read_model_config(ROOT)


def make(loop, **kw):
    """The loop's MPC from paper.toml; the paper's formulation (no disturbance state) unless ``kw`` says
    ``offset_free=True``."""
    from dataclasses import replace

    cfg = replace(read_mpc_config(ROOT, loop), **{"offset_free": False, **kw})
    return MC.loop_model(loop), LoopMPC(MC.loop_model(loop), cfg)


@pytest.mark.parametrize("loop", LOOPS)
def test_closed_loop_step_settles_with_real_daqp_solves(loop):
    m, mpc = make(loop)
    x = np.zeros(m.n)
    for _ in range(1500):
        s = mpc.step(x, 1.0)
        assert s.status == "solved", s.status
        x = m.A @ x + m.B[:, 0] * s.u_model
    assert x[0] == pytest.approx(1.0, abs=2e-3)


def test_pitch_command_respects_input_and_rate_bounds_on_a_big_step():
    m, mpc = make("pitch")
    x = np.zeros(m.n)
    prev = 0.0
    peak = 0.0
    for _ in range(400):
        s = mpc.step(x, 3.0)
        assert abs(s.u) <= math.pi / 6 + 1e-9
        assert abs(s.u - prev) <= math.pi / 4 * m.T + 1e-9
        peak = max(peak, abs(s.u))
        prev = s.u
        x = m.A @ x + m.B[:, 0] * s.u_model
    assert peak > 0.9 * math.pi / 6  # the bound is actually reached (the test can fail)


def test_position_bound_holds_when_reference_lies_beyond_it():
    m, mpc = make("pitch")
    x = np.zeros(m.n)
    worst = 0.0
    for _ in range(1500):
        s = mpc.step(x, 5.0)
        x = m.A @ x + m.B[:, 0] * s.u_model
        worst = max(worst, x[0])
    assert worst <= 3.0 + 5e-3
    assert worst > 2.9


def test_unconstrained_gain_equals_qp_when_no_bound_is_active():
    m, mpc = make("vertical")
    x = np.array([0.9, 0.01, -0.02, 0.0, 0.01])
    s = mpc.step(x, 1.0)
    u_unc = mpc.unconstrained_model(x, mpc.reference_vector(1.0))
    assert s.u_model == pytest.approx(u_unc, abs=2e-3)


def test_non_finite_state_falls_back_without_raising():
    m, mpc = make("roll")
    s = mpc.step(np.full(m.n, np.nan), 1.0)
    assert s.fallback and s.status.startswith("fallback:")
    assert math.isfinite(s.u) and abs(s.u) <= math.pi / 3


def test_solver_failure_falls_back_to_clipped_unconstrained_law():
    m, mpc = make("pitch", max_iter=10, solver="osqp")
    x = np.zeros(m.n)
    s = mpc.step(x, 3.0)
    assert s.fallback and "fallback" in s.status
    assert abs(s.u) <= math.pi / 4 * m.T + 1e-12  # clipped to the rate window from u_prev = 0


@pytest.mark.parametrize("loop", LOOPS)
def test_documented_formulation_reproduces_paper_N10_poles(loop):
    m = MC.loop_model(loop)
    cfg = read_mpc_config(ROOT, loop)
    k = unconstrained_gain(m, cfg.Q, cfg.R, 10, PAPER_FORMULATION[loop])
    ours = np.linalg.eigvals(m.A - m.B @ k[None, :])
    paper = np.array([complex(a, b) for a, b in ROOT.raw()["paper_poles"][loop]])
    assert pole_match_error(ours, paper) < 1e-3


@pytest.mark.parametrize("loop", LOOPS)
@pytest.mark.parametrize("form", ["tracking", "paper", "output"])
def test_all_closed_loops_stable_for_N_2_to_12(loop, form):
    m = MC.loop_model(loop)
    cfg = read_mpc_config(ROOT, loop)
    for N in range(2, 13):
        k = unconstrained_gain(m, cfg.Q, cfg.R, N, form)
        assert np.max(np.abs(np.linalg.eigvals(m.A - m.B @ k[None, :]))) < 1.0


def test_paper_formulation_leaves_position_pole_near_one_and_tracking_does_not():
    m = MC.loop_model("pitch")
    rho = {}
    for form in ("paper", "tracking"):
        k = unconstrained_gain(m, 300.0, 1.0, 10, form)
        rho[form] = np.max(np.abs(np.linalg.eigvals(m.A - m.B @ k[None, :])))
    assert rho["paper"] > 0.9999
    assert rho["tracking"] < 0.99


def test_daqp_backend_gives_the_same_command_as_osqp():
    pytest.importorskip("daqp")
    m, a = make("pitch")
    m, a = make("pitch", solver="osqp")
    _, b = make("pitch", solver="daqp")
    x = np.zeros(m.n)
    for _ in range(300):
        sa = a.step(x, 2.0)
        sb = b.step(x, 2.0)
        assert sb.status == "solved"
        assert sa.u_model == pytest.approx(sb.u_model, abs=1e-2)  # OSQP eps 1e-4 (deg)
        x = m.A @ x + m.B[:, 0] * sa.u_model


def test_previewed_reference_moves_earlier_than_a_constant_one():
    m, mpc = make("vertical")
    x = m.steady_state(1.0)
    ref = np.concatenate([np.full(5, 1.0), np.full(5, 2.0)])
    s_prev = mpc.step(x, ref)
    _, mpc2 = make("vertical")
    s_const = mpc2.step(x, 1.0)
    assert s_prev.u > 0.0 and abs(s_const.u) < 1e-3


def test_mpc_config_rejects_inverted_position_bounds():
    from flightctl.config import ConfigError, Section

    data = ROOT.raw()
    bad = {**data, "mpc": {**data["mpc"], "pitch": {**data["mpc"]["pitch"], "p_min": 5.0}}}
    with pytest.raises(ConfigError, match="mpc.pitch.p_min"):
        read_mpc_config(Section(bad, "paper.toml"), "pitch")


def test_mpcconfig_is_frozen():
    cfg = MPCConfig(Q=1.0, R=1.0, N=5, u_max=1.0)
    with pytest.raises(AttributeError):
        cfg.N = 3  # type: ignore[misc]


def test_osqp_qp_respects_rate_bounds_along_the_whole_horizon():
    m, mpc = make("pitch", solver="osqp")
    x = np.zeros(m.n)
    mpc.reset(0.0)
    mpc.step(x, 3.0)
    U = mpc._solver.solve(raise_error=False).x[: mpc.N]  # the solution of the last update, warm
    dU = np.diff(np.concatenate([[0.0], U]))
    assert np.all(np.abs(U) <= mpc.u_max_m + 1e-3)
    assert np.all(np.abs(dU[1:]) <= mpc.du_step_m + 1e-3)


def test_osqp_backend_settles_too():
    m, mpc = make("roll", solver="osqp")
    x = np.zeros(m.n)
    for _ in range(1200):
        s = mpc.step(x, -1.0)
        assert s.status == "solved"
        x = m.A @ x + m.B[:, 0] * s.u_model
    assert x[0] == pytest.approx(-1.0, abs=5e-3)


@pytest.mark.parametrize("loop", LOOPS)
def test_unconstrained_shortcut_gives_the_solver_s_answer_step_for_step(loop):
    """The same closed loop with and without the shortcut: identical commands (to solver precision),
    with the shortcut taken on the settled part and the solver on the constrained transient."""
    m, fast = make(loop)
    _, slow = make(loop, check_unconstrained=False)
    x = m.steady_state(-20.0)  # far off: saturation, and (pitch, roll) a violated position bound
    for k in range(600):
        ref = 2.0 if k < 300 else -0.5
        a, b = fast.step(x, ref, predict=True), slow.step(x, ref, predict=True)
        assert a.status == b.status == "solved"
        assert a.u_model == pytest.approx(b.u_model, abs=1e-8)
        assert a.position_violation == pytest.approx(b.position_violation, abs=1e-8)
        np.testing.assert_allclose(a.predicted_positions, b.predicted_positions, atol=1e-8)
        x = m.A @ x + m.B[:, 0] * a.u_model
    assert slow.unconstrained_steps == 0
    assert 0 < fast.unconstrained_steps < 600  # both paths ran (the test can fail either way)


@pytest.mark.parametrize("loop", LOOPS)
def test_offset_free_shortcut_gives_the_solver_s_answer_and_the_qp_holds_its_bounds(loop):
    """Offset-free: the state is [x; d] with a disturbance d acting on the plant. The shortcut (with the
    extra d column) and the solver agree step for step; the QP's own first move respects the input
    bound on the applied u, not on u + d; the loop ends on the reference with u = -d."""
    m, fast = make(loop, offset_free=True)
    _, slow = make(loop, offset_free=True, check_unconstrained=False)
    d = 0.4 * fast.u_max_m
    x = m.steady_state(-20.0)
    for k in range(2500):
        ref = 2.0 if k < 700 else -0.5
        xa = np.append(x, d)  # the disturbance as a perfect observer would give it
        a, b = fast.step(xa, ref, predict=True), slow.step(xa, ref, predict=True)
        assert a.status == b.status == "solved"
        assert a.u_model == pytest.approx(b.u_model, abs=1e-7)
        np.testing.assert_allclose(a.predicted_positions, b.predicted_positions, atol=1e-7)
        assert abs(b.u_raw_model) <= fast.u_max_m + 1e-6
        x = m.A @ x + m.B[:, 0] * (a.u_model + d)
    assert 0 < fast.unconstrained_steps < 2500
    assert float(m.C[0] @ x) == pytest.approx(-0.5, abs=1e-3)
    assert fast.u_prev_m == pytest.approx(-d, abs=1e-3)


def test_unconstrained_shortcut_is_refused_when_a_bound_would_be_violated():
    m, mpc = make("pitch")
    x = np.zeros(m.n)
    s = mpc.step(x, 3.0)  # from rest toward 3 m: the rate bound binds at once
    assert mpc.unconstrained_steps == 0 and s.iterations > 0
    assert abs(s.u) <= math.pi / 4 * m.T + 1e-12
    x = m.steady_state(0.0)
    mpc.reset(0.0)
    s = mpc.step(x, 0.0)  # at rest on the setpoint: nothing binds
    assert mpc.unconstrained_steps == 1 and s.iterations == 0 and s.u == 0.0
