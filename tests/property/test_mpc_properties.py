"""Whatever the state and reference, the command stays inside its input and rate bounds, and the
predicted positions respect their bounds within tolerance or the step reports the violation."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from flightctl.config import configs_dir, load_toml
from flightctl.control.mpc import LoopMPC, read_mpc_config
from flightctl.model.tf import read_model_config

ROOT = load_toml(configs_dir() / "paper.toml")
MC = read_model_config(ROOT)
MPCS = {loop: LoopMPC(MC.loop_model(loop), read_mpc_config(ROOT, loop)) for loop in ("pitch", "roll", "vertical")}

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
