"""Whatever the state and reference, the command stays inside its input and rate bounds, and the
predicted positions respect their bounds within tolerance or the step reports the violation. With
the disturbance state (offset-free), a constant input disturbance leaves no offset, and the bounds
still hold at every step."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightctl.config import configs_dir, load_toml
from flightctl.control.estimator import LoopEstimator, read_estimator_config
from flightctl.control.mpc import LoopMPC, read_mpc_config
from flightctl.model.tf import read_model_config

ROOT = load_toml(configs_dir() / "paper.toml")
MC = read_model_config(ROOT)
LOOPS = ("pitch", "roll", "vertical")
# the paper's MPC (the state is the model's); the offset-free one is exercised below
MPCS = {loop: LoopMPC(MC.loop_model(loop), replace(read_mpc_config(ROOT, loop), offset_free=False)) for loop in LOOPS}

floats = st.floats(-5.0, 5.0, allow_nan=False)


@given(loop=st.sampled_from(["pitch", "roll", "vertical"]),
       x=st.lists(floats, min_size=5, max_size=5),
       ref=st.lists(st.floats(-6.0, 6.0), min_size=1, max_size=10),
       u_prev=st.floats(-1.0, 1.0))
def test_command_within_input_and_rate_bounds(loop, x, ref, u_prev):
    mpc = MPCS[loop]
    cfg = mpc.cfg
    x0 = np.array(x[: mpc.model.n]) * np.array([1.0] + [0.05] * (mpc.model.n - 1))
    u_prev = max(-cfg.u_max, min(cfg.u_max, u_prev * cfg.u_max))
    mpc.reset(u_prev)
    s = mpc.step(x0, np.array(ref), predict=True)
    assert math.isfinite(s.u)
    assert abs(s.u) <= cfg.u_max * (1 + 1e-12)
    if math.isfinite(cfg.du_max):
        assert abs(s.u - u_prev) <= cfg.du_max * mpc.model.T * (1 + 1e-9) + 1e-12
    if not s.fallback:
        # the QP itself respects the bounds (not only the final clip): within the solver tolerance
        scale = mpc.scale
        assert abs(s.u_raw_model) <= cfg.u_max * scale + 1e-6
        if math.isfinite(cfg.du_max):
            assert abs(s.u_raw_model - u_prev * scale) <= cfg.du_max * mpc.model.T * scale + 1e-6
    if not s.fallback and s.predicted_positions is not None:
        tol = 1e-3 + s.position_violation
        assert np.all(s.predicted_positions <= cfg.p_max + tol)
        assert np.all(s.predicted_positions >= cfg.p_min - tol)


@settings(max_examples=25, deadline=None)
@given(loop=st.sampled_from(list(LOOPS)),
       d_frac=st.floats(-0.6, 0.6),
       ref=st.floats(-2.0, 2.0),
       p0=st.floats(-2.0, 2.0))
def test_offset_free_removes_a_constant_input_disturbance_within_bounds(loop, d_frac, ref, p0):
    """The model itself as the plant, with a constant input disturbance d (up to 60 % of the input
    bound): the offset-free loop reaches the reference with no offset, and every applied input keeps
    its bounds (|u| <= u_max, |du| <= du_max T)."""
    model = MC.loop_model(loop)
    cfg = read_mpc_config(ROOT, loop)
    assert cfg.offset_free
    mpc = LoopMPC(model, cfg)
    est = LoopEstimator(model, read_estimator_config(ROOT), disturbance=True)
    u_max = cfg.u_max * mpc.scale
    du = cfg.du_max * model.T * mpc.scale
    d = d_frac * u_max
    x = model.steady_state(p0)
    est.reset(p0, 0.0)
    u_prev = 0.0
    for _ in range(4000 if loop == "roll" else 2500):
        xa = est.update(u_prev, float(model.C[0] @ x), float(model.Cv[0] @ x))
        s = mpc.step(xa, ref)
        u = s.u_model
        assert abs(u) <= u_max * (1 + 1e-12)
        if math.isfinite(du):
            assert abs(u - u_prev) <= du * (1 + 1e-9) + 1e-12
        x = model.A @ x + model.B[:, 0] * (u + d)
        u_prev = u
    assert abs(float(model.C[0] @ x) - ref) < 1e-3  # no standing offset
    assert est.disturbance_estimate == pytest.approx(d, abs=1e-3 * max(1.0, abs(d)))
    assert u_prev == pytest.approx(-d, abs=1e-3 * max(1.0, abs(d)))  # u_s = -d: the target's input
