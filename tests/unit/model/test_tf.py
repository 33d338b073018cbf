import numpy as np
import pytest
from scipy import signal

from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.model.tf import discretize_tf, read_model_config


@pytest.fixture(scope="module")
def mc():
    return read_model_config(load_toml(configs_dir() / "paper.toml"))


@pytest.mark.parametrize("loop", LOOPS)
def test_zoh_reproduces_paper_eqs_5_to_7_within_rounding(mc, loop):
    num, den = discretize_tf(mc.tfs[loop], 0.01)
    p = mc.paper_discrete[loop]
    assert num.size == p.num().size and den.size == p.den().size
    assert np.max(np.abs(num - p.num()) / np.abs(p.num())) < 6e-3
    assert np.max(np.abs(den - p.den()) / np.abs(p.den())) < 2e-4


@pytest.mark.parametrize("loop", LOOPS)
def test_position_model_velocity_part_is_the_zoh_tf(mc, loop):
    m = mc.loop_model(loop)
    assert m.n == (3 if loop != "vertical" else 5)
    num, den = discretize_tf(mc.tfs[loop], m.T)
    u = np.random.default_rng(0).standard_normal(300)
    x = np.zeros(m.n)
    v = []
    for uk in u:
        v.append(float(m.Cv[0] @ x))
        x = m.A @ x + m.B[:, 0] * uk
    v_tf = signal.lfilter(np.concatenate([[0.0] * (den.size - num.size), num]), den, u)
    np.testing.assert_allclose(v, v_tf, atol=1e-9)


@pytest.mark.parametrize("loop", LOOPS)
def test_position_integrates_velocity(mc, loop):
    m = mc.loop_model(loop)
    x = np.zeros(m.n)
    for _ in range(2000):
        x = m.A @ x + m.B[:, 0] * 1.0
    # after the transient the position grows at the DC velocity gain per unit input
    tf = mc.tfs[loop]
    dc = tf.num[-1] / tf.den[-1]
    x2 = m.A @ x + m.B[:, 0]
    assert (x2[0] - x[0]) / m.T == pytest.approx(dc, rel=1e-3)


def test_input_units_are_degrees_for_attitude(mc):
    assert mc.loop_model("pitch").input_scale == pytest.approx(180 / np.pi)
    assert mc.loop_model("vertical").input_scale == 1.0
