import math

import numpy as np
import pytest
from scipy import signal

from flightctl.config import configs_dir
from sitl.plant.linear import LinearPlant, apply_options, load_params, shift_poles

PAPER = configs_dir() / "paper.toml"


def test_x_velocity_step_matches_transfer_function_2_per_degree():
    p = load_params(PAPER, {"crosscoupling": False})
    plant = LinearPlant(p)
    theta = math.radians(5.0)
    vx = []
    for _ in range(300):
        plant.step(theta, 0.0, 0.0, 0.0, 0.01)
        vx.append(plant.truth().velocity[0])
    t = np.arange(0, 301) * 0.01
    _, y = signal.step(([0.7995 * 5.0], [1, 4.1881, 7.1429]), T=t)
    np.testing.assert_allclose(vx, y[1:], atol=1e-6)  # truth after k steps is at t = k T


def test_crosscoupling_pulls_altitude_down_when_tilted():
    plant = LinearPlant(load_params(PAPER))
    plant.reset((0.0, 0.0, 1.0))
    for _ in range(300):
        plant.step(math.radians(20), math.radians(10), 0.0, 0.0, 0.01)
    tr = plant.truth()
    assert tr.gamma < 0 and tr.position[2] < 0.95
    assert tr.gamma == pytest.approx(-3.2 * (1 - math.cos(math.radians(20)) * math.cos(math.radians(10))), rel=1e-3)


def test_same_seed_same_noise_and_different_seed_differs():
    p = apply_options(load_params(PAPER), {"position_noise": [0.1, 0.1, 0.1], "turbulence_std": [0.1, 0.1, 0.1]})

    def run(seed):
        pl = LinearPlant(p, seed)
        out = []
        for _ in range(50):
            pl.step(0.01, 0.0, 0.0, 0.0, 0.01)
            out.append(pl.measure().position)
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_pole_shift_scales_natural_frequency_and_damping():
    den = (1.0, 4.1881, 7.1429)
    shifted = shift_poles(den, 0.2)
    r0, r1 = np.roots(den)[0], np.roots(shifted)[0]
    assert abs(r1) == pytest.approx(1.2 * abs(r0), rel=1e-9)
    assert -r1.real / abs(r1) == pytest.approx(min(1.2 * -r0.real / abs(r0), 0.999), rel=1e-9)


def test_one_cosine_gust_pushes_in_its_direction():
    p = apply_options(load_params(PAPER), {"gusts": [{"axis": "y", "start_s": 0.0, "length_s": 2.0, "amplitude": 1.0}]})
    plant = LinearPlant(p)
    for _ in range(300):
        plant.step(0.0, 0.0, 0.0, 0.0, 0.01)
    assert plant.truth().position[1] > 0.2


def test_unknown_plant_option_is_an_error():
    with pytest.raises(ValueError, match="unknown plant option"):
        apply_options(load_params(PAPER), {"gravity": 3})


def test_stacked_step_equals_each_axis_stepped_on_its_own():
    """The plant steps its three axes in one block-diagonal matvec; each axis's own ZOH transition,
    [dp; w+] = M [w; u], applied alone gives the same positions and velocities."""
    p = load_params(PAPER, {"crosscoupling": False, "attitude_tau": 0.0, "yaw_tau": 0.0})
    plant = LinearPlant(p)
    axes = [plant.axes[a] for a in ("x", "y", "z")]
    w = [np.zeros(ax.n) for ax in axes]
    pos = np.zeros(3)
    rng = np.random.default_rng(2)
    for _ in range(200):
        cmd = [float(v) for v in rng.normal(scale=0.2, size=3)]
        plant.step(cmd[0], cmd[1], cmd[2], 0.0, 0.01)
        for i, ax in enumerate(axes):
            z = ax.transition(0.01) @ np.append(w[i], cmd[i] * ax.scale)
            pos[i] += z[0]
            w[i] = z[1:]
        tr = plant.truth()
        np.testing.assert_allclose(tr.position, pos, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tr.velocity, [float(ax.Cv @ wi) for ax, wi in zip(axes, w, strict=True)],
                                   rtol=1e-12, atol=1e-12)


NOISE_OPTIONS = [
    {},
    {"position_noise": [0.01, 0.02, 0.03], "velocity_noise": 0.05, "attitude_noise": 0.001},
    {"position_noise": [0.0, 0.0, 0.005], "velocity_noise": [0.01, 0.01, 0.01], "attitude_noise": 0.0,
     "turbulence_std": [0.2, 0.1, 0.3],
     "gusts": [{"axis": "z", "start_s": 0.2, "length_s": 0.5, "amplitude": -0.4}]},
]


def _flat(st):
    return [st.t, *st.position, *st.velocity, *st.attitude, st.gamma, *st.wind]


@pytest.mark.parametrize("opts", NOISE_OPTIONS)
def test_flat_values_are_the_plant_states_bit_for_bit(opts):
    """truth_values / measure_and_truth_values (the lockstep SITL's) = truth / measure_and_truth: the same
    floats (signs of zero included) and the same noise draws, step after step."""
    p = apply_options(load_params(PAPER), opts)
    a, b = LinearPlant(p, seed=4), LinearPlant(p, seed=4)
    for pl in (a, b):
        pl.reset((0.5, -0.25, 1.0))
    rng = np.random.default_rng(1)
    for k in range(120):
        u = rng.normal(0, 0.2, 4).tolist()
        a.step(*u, 0.01)
        b.step(*u, 0.01)
        if k == 60:  # attitude -0.0 + noise 0.0: must come out +0.0 in both
            a.phi = b.phi = -0.0
        assert a.truth_values() == _flat(a.truth())
        m_vals, t_vals = a.measure_and_truth_values()
        m, tr = b.measure_and_truth()
        assert t_vals == _flat(tr) and m_vals == _flat(m)[:10]
        assert [math.copysign(1.0, v) for v in m_vals] == [math.copysign(1.0, v) for v in _flat(m)[:10]]
    assert a.rng.standard_normal() == b.rng.standard_normal()  # as many draws taken by both
