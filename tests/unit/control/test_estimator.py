"""The per-loop Kalman observer reconstructs the TF's unmeasured internal states."""

import numpy as np
import pytest

from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.control.estimator import EstimatorConfig, LoopEstimator
from flightctl.model.tf import read_model_config

MC = read_model_config(load_toml(configs_dir() / "paper.toml"))


@pytest.mark.parametrize("loop", LOOPS)
def test_converges_to_the_true_state_from_a_wrong_start(loop):
    m = MC.loop_model(loop)
    est = LoopEstimator(m, EstimatorConfig(sigma_p=0.01, sigma_v=0.01))
    rng = np.random.default_rng(0)
    x = np.zeros(m.n)
    est.reset(0.5, 0.0)  # wrong position, internal states unknown
    u_prev = 0.0
    for k in range(1500):
        # update(u_prev, y_k): predict with the input applied over the last period, correct with y_k
        est.update(u_prev, float(m.C[0] @ x), float(m.Cv[0] @ x))
        u = float(np.sin(0.02 * k)) * (5.0 if loop != "vertical" else 0.3)
        x = m.A @ x + m.B[:, 0] * u
        u_prev = u
    est.update(u_prev, float(m.C[0] @ x), float(m.Cv[0] @ x))
    assert np.abs(est.x - x).max() < 1e-3 * max(1.0, np.abs(x).max())  # roll observer pole ~0.995: slow
    assert rng is not None


def test_noise_is_filtered():
    m = MC.loop_model("vertical")
    est = LoopEstimator(m, EstimatorConfig(sigma_p=0.1, sigma_v=0.05))
    rng = np.random.default_rng(1)
    est.reset(1.0, 0.0)
    errs = []
    for _ in range(2000):
        est.update(0.0, 1.0 + 0.1 * rng.standard_normal(), 0.05 * rng.standard_normal())
        errs.append(est.position - 1.0)
    assert np.std(errs[200:]) < 0.5 * 0.1  # at least halves the raw 10 cm noise


def test_predict_only_advances_the_model():
    m = MC.loop_model("pitch")
    est = LoopEstimator(m, EstimatorConfig())
    est.reset(0.0, 0.0)
    x = est.x.copy()
    est.predict(2.0)
    np.testing.assert_allclose(est.x, m.A @ x + m.B[:, 0] * 2.0)


@pytest.mark.parametrize("loop", LOOPS)
def test_fused_update_is_the_predict_then_correct_kalman_step(loop):
    m = MC.loop_model(loop)
    est = LoopEstimator(m, EstimatorConfig())
    est.reset(0.2, 0.1)
    rng = np.random.default_rng(3)
    x = est.x.copy()
    for _ in range(50):
        u, p, v = (float(a) for a in rng.normal(size=3))
        xp = m.A @ x + m.B[:, 0] * u
        x = xp + est.L @ (np.array([p, v]) - est.Cm @ xp)
        np.testing.assert_allclose(est.update(u, p, v), x, rtol=1e-10, atol=1e-12)
