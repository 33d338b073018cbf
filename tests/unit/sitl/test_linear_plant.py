import math

import numpy as np
import pytest
from scipy import signal

from flightctl.config import configs_dir
from sitl.plant.linear import LinearPlant, apply_options, load_params, plant_normals, shift_poles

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
    assert -r1.real / abs(r1) == pytest.approx(1.2 * -r0.real / abs(r0), rel=1e-9)  # 0.79 * 1.2: still a pair


def test_a_pole_pair_shifted_past_critical_damping_becomes_two_real_poles():
    # the paper's roll loop (eq. 3): damping 0.895; +20 % takes it to 1.074, and its natural frequency x 1.2:
    # the two real poles of that (zeta, wn), not a pair held at zeta 0.999
    den = load_params(PAPER).tfs["y"][1]
    pair = [r for r in np.roots(den) if abs(r.imag) > 1e-9]
    assert len(pair) == 2
    wn, zeta = abs(pair[0]), -pair[0].real / abs(pair[0])
    assert 0.85 < zeta < 0.95
    shifted = np.roots(shift_poles(tuple(den), 0.2))
    z2, w2 = 1.2 * zeta, 1.2 * wn
    want = sorted([-z2 * w2 + w2 * np.sqrt(z2 * z2 - 1.0), -z2 * w2 - w2 * np.sqrt(z2 * z2 - 1.0)])
    assert all(abs(r.imag) < 1e-9 for r in shifted)
    got = [r.real for r in shifted]
    for w in want:
        assert min(abs(g - w) for g in got) < 1e-6, (want, got)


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


def _flat(st):
    return [st.t, *st.position, *st.velocity, *st.attitude, st.gamma, *st.wind]


def _zoh_output(num, den, u, integrate=False):
    """scipy's own ZOH discretisation of num/den (times 1/s with ``integrate``): the output after len(u) steps."""
    den_ = [*den, 0.0] if integrate else list(den)
    A, B, C, D, _ = signal.cont2discrete(signal.tf2ss(num, den_), 0.01, method="zoh")
    _, y, _ = signal.dlsim((A, B, C, D, 0.01), np.append(u, 0.0))
    return float(y[-1, 0])


def test_truth_is_the_world_frame_state_of_the_transfer_functions_in_its_documented_layout():
    """Yaw to 0.5 rad, then tilt and climb: the flat truth (t, x, y, z, vx, vy, vz, phi, theta, psi, gamma,
    wind) against scipy's ZOH of the paper's TFs, body axes turned by psi into the world frame."""
    p = load_params(PAPER, {"crosscoupling": False, "attitude_tau": 0.0, "yaw_tau": 0.0})
    plant = LinearPlant(p)
    plant.reset((0.5, -0.25, 1.0))
    for _ in range(100):
        plant.step(0.0, 0.0, 0.0, 0.5, 0.01)  # yaw only: nothing moves
    theta, phi, vz_in = math.radians(5.0), math.radians(-3.0), 0.2
    for _ in range(200):
        plant.step(theta, phi, vz_in, 0.0, 0.01)
    u = {"x": np.full(200, 5.0), "y": np.full(200, -3.0), "z": np.full(200, vz_in)}  # model units: deg, deg, m/s
    body_v = {a: _zoh_output(*p.tfs[a], u[a]) for a in "xyz"}
    body_p = {a: _zoh_output(*p.tfs[a], u[a], integrate=True) for a in "xyz"}
    c, s = math.cos(0.5), math.sin(0.5)
    want = [3.0,
            0.5 + c * body_p["x"] - s * body_p["y"], -0.25 + s * body_p["x"] + c * body_p["y"], 1.0 + body_p["z"],
            c * body_v["x"] - s * body_v["y"], s * body_v["x"] + c * body_v["y"], body_v["z"],
            phi, theta, 0.5, 0.0, 0.0, 0.0, 0.0]
    assert body_p["x"] > 0.5 and body_p["y"] < -0.1 and body_p["z"] > 0.1  # it did move, each axis its way
    for got in (plant.truth_values(), _flat(plant.truth())):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)


def test_truth_carries_gamma_and_the_gust_wind():
    tilt = math.radians(20)
    p = load_params(PAPER, {"attitude_tau": 0.0, "gusts": [{"axis": "y", "start_s": 0.0, "length_s": 2.0,
                                                             "amplitude": 1.5}]})
    plant = LinearPlant(p)
    for _ in range(101):  # the last step starts at t = 1.0 s, the gust's peak
        plant.step(tilt, 0.0, 0.0, 0.0, 0.01)
    v = plant.truth_values()
    assert v[10] == pytest.approx(-3.2 * (1.0 - math.cos(tilt)), rel=1e-12)  # gamma = -c (1 - cos theta cos phi)
    assert v[11:14] == pytest.approx([0.0, 1.5, 0.0], abs=1e-12)


NOISE = {"position_noise": [0.01, 0.02, 0.03], "velocity_noise": 0.05, "attitude_noise": 0.001}


def test_measurement_noise_is_the_configured_std_times_the_seeded_draws_in_order():
    """Each measurement takes 9 standard normals from the plant's seeded generator: position x, y, z,
    velocity x, y, z, attitude phi, theta, psi, times their std, whichever form is asked for."""
    p = load_params(PAPER, NOISE)
    plant = LinearPlant(p, seed=4)
    plant.reset((0.5, -0.25, 1.0))
    ref = np.random.default_rng(4)
    std = [0.01, 0.02, 0.03, 0.05, 0.05, 0.05, 0.001, 0.001, 0.001]
    for k in range(30):
        plant.step(0.1, -0.05, 0.2, 0.3, 0.01)
        if k % 3 == 0:
            m, tr = plant.measure_and_truth_values()
        elif k % 3 == 1:
            ms, ts = plant.measure_and_truth()
            m, tr = _flat(ms)[:10], _flat(ts)
        else:
            tr, m = plant.truth_values(), _flat(plant.measure())[:10]
        z = ref.standard_normal(9)
        assert m[0] == tr[0]
        assert m[1:] == [t + sd * zi for t, sd, zi in zip(tr[1:10], std, z.tolist(), strict=True)]
        assert 0 < max(abs(a - b) for a, b in zip(m[1:], tr[1:10], strict=True)) < 0.2
    # no draw more, none fewer: the plant's next normal is the generator's next (its stream reads ahead)
    assert plant_normals(plant).take(1) == ref.standard_normal(1).tolist()


def test_without_attitude_noise_six_draws_and_the_attitude_exact_with_zero_signed_plus():
    p = load_params(PAPER, {**NOISE, "attitude_noise": 0.0})
    plant = LinearPlant(p, seed=9)
    ref = np.random.default_rng(9)
    plant.step(0.1, 0.0, 0.0, 0.0, 0.01)
    plant.phi = -0.0
    for m, tr in (plant.measure_and_truth_values(), (_flat(plant.measure())[:10], plant.truth_values())):
        z = ref.standard_normal(6).tolist()
        assert m[1:4] == [tr[1] + 0.01 * z[0], tr[2] + 0.02 * z[1], tr[3] + 0.03 * z[2]]
        assert m[7:10] == tr[7:10] and math.copysign(1.0, tr[7]) == -1.0
        assert math.copysign(1.0, m[7]) == 1.0  # -0.0 + the zero noise: +0.0, as a noisy sum would round
    assert plant_normals(plant).take(1) == ref.standard_normal(1).tolist()  # six a measurement, not nine
