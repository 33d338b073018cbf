import math

import numpy as np
import pytest

from flightctl.config import configs_dir
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params, trim_theta0

PHYS = configs_dir() / "ardrone2_physics.toml"
PAPER = configs_dir() / "paper.toml"
NO_DRAG = {"physics": {"drag": {"linear_c": 0.0, "cd_area": 0.0}}}


def make(overrides=None, seed=0):
    return NonlinearPlant(load_nonlinear_params(PHYS, PAPER, overrides), seed)


def test_hover_trim_thrust_equals_weight_and_hover_holds():
    pl = make()
    p = pl.params
    T, lam = pl.rotor_thrust(p.omega_hover, 0.0, 0.0)
    assert 4 * T == pytest.approx(p.mass * p.gravity, rel=5e-3)
    # closed-form hover inflow (docs/physics.md): lambda_i = (sigma a / 16) [sqrt(1 + 64 theta0 / (3 sigma a)) - 1]
    sa = p.solidity * p.lift_slope
    assert lam == pytest.approx(sa / 16 * (math.sqrt(1 + 64 * p.theta0 / (3 * sa)) - 1), rel=1e-9)
    assert p.theta0 == pytest.approx(trim_theta0(p.mass, p.gravity, p.rho, p.radius, p.solidity, p.lift_slope,
                                                 p.omega_hover))
    pl.reset((0.0, 0.0, 1.0))
    for _ in range(200):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    tr = pl.truth()
    assert abs(tr.position[2] - 1.0) < 1e-6 and max(abs(v) for v in tr.velocity) < 1e-6
    assert sum(pl.thrusts) == pytest.approx(p.mass * p.gravity, rel=5e-3)


def test_free_fall_with_motors_off_matches_g():
    pl = make(NO_DRAG)
    pl.reset((0.0, 0.0, 10.0), armed=False)
    for _ in range(100):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    tr = pl.truth()
    g = pl.params.gravity
    assert tr.velocity[2] == pytest.approx(-g * 1.0, rel=1e-9)
    assert tr.position[2] == pytest.approx(10.0 - 0.5 * g, rel=1e-9)


def test_energy_and_angular_momentum_conserved_without_drag_or_motors():
    pl = make(NO_DRAG)
    pl.reset((0.0, 0.0, 50.0), armed=False)
    pl.s[3], pl.s[4] = 1.0, -0.5
    pl.s[10], pl.s[11], pl.s[12] = 2.0, -1.0, 3.0  # torque-free tumbling with an asymmetric inertia
    J = pl.J
    m, g = pl.params.mass, pl.params.gravity

    def invariants():
        s = pl.s
        w = np.array(s[10:13])
        q0, q1, q2, q3 = s[6:10]
        R = np.array([[1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
                      [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
                      [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)]])
        e = 0.5 * m * sum(v * v for v in s[3:6]) + m * g * s[2] + 0.5 * w @ J @ w
        return e, R @ (J @ w), m * np.array(s[3:5])

    e0, L0, p0 = invariants()
    for _ in range(200):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    e1, L1, p1 = invariants()
    assert e1 == pytest.approx(e0, rel=1e-6)
    np.testing.assert_allclose(L1, L0, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(p1, p0, rtol=1e-12)


def test_quaternion_norm_preserved_in_aggressive_flight():
    pl = make()
    pl.reset((0.0, 0.0, 2.0))
    norms = []
    for k in range(300):
        pl.step(0.4 * math.sin(0.05 * k), 0.4 * math.cos(0.07 * k), 0.5 * math.sin(0.03 * k), 1.0, 0.01)
        norms.append(math.sqrt(sum(c * c for c in pl.quaternion)))
    assert max(abs(n - 1.0) for n in norms) < 1e-12


def test_symmetric_commands_give_mirrored_responses():
    out = {}
    for sgn in (1.0, -1.0):
        pl = make()
        pl.reset((0.0, 0.0, 1.0))
        for _ in range(200):
            pl.step(sgn * math.radians(5), sgn * math.radians(5), 0.0, 0.0, 0.01)
        out[sgn] = pl.truth()
    a, b = out[1.0], out[-1.0]
    assert a.velocity[0] > 0.2 and a.velocity[1] > 0.2  # positive theta_in -> +x, positive phi_in -> +y
    np.testing.assert_allclose(a.velocity[:2], [-v for v in b.velocity[:2]], rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(a.attitude[:2], [-v for v in b.attitude[:2]], rtol=1e-3, atol=1e-7)
    assert a.position[2] == pytest.approx(b.position[2], abs=1e-5)
    assert a.attitude[0] > 0 and a.attitude[1] > 0  # reported phi, theta carry the command's sign


# Measured (plant_fit_study, 3 deg / 0.1 m/s steps, per-axis drag c = g / K from the TF DC gains):
# pitch 96.3 %, roll 92.0 %, vertical 99.4 %.
FIT_PINS = {"pitch": 94.0, "roll": 90.0, "vertical": 97.0}


@pytest.mark.parametrize("loop", ["pitch", "roll", "vertical"])
def test_small_signal_fit_to_identified_tf(loop):
    from flightctl.analysis.plant_fit import DURATION, SMALL, nrmse_fit, step_response

    nl = make()
    lin = LinearPlant(load_params(PAPER, {"crosscoupling": False}))
    a = step_response(nl, loop, SMALL[loop], DURATION[loop])
    b = step_response(lin, loop, SMALL[loop], DURATION[loop])
    assert nrmse_fit(a["v"], b["v"]) >= FIT_PINS[loop]


def test_ground_contact_and_landed_state():
    pl = make()
    pl.reset((0.0, 0.0, 0.0), armed=False)
    for _ in range(50):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    tr = pl.truth()
    assert tr.position[2] == 0.0 and pl.landed and tr.velocity == (0.0, 0.0, 0.0)
    # dropped from 0.5 m with the motors off: stops on the floor, never below it
    pl.reset((0.0, 0.0, 0.5), armed=False)
    zs = []
    for _ in range(100):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
        zs.append(pl.truth().position[2])
    assert min(zs) == 0.0 and pl.landed
    # armed on the ground with a climb command: takes off
    pl.reset((0.0, 0.0, 0.0))
    for _ in range(100):
        pl.step(0.0, 0.0, 0.5, 0.0, 0.01)
    assert pl.truth().position[2] > 0.1 and not pl.landed


def test_options_as_the_linear_plant_and_seeded_noise():
    opts = {"position_noise": [0.1, 0.1, 0.1], "velocity_noise": 0.05, "turbulence_std": [0.0, 0.2, 0.0],
            "gusts": [{"axis": "x", "start_s": 0.0, "length_s": 2.0, "amplitude": 1.0}], "crosscoupling": True}
    p = load_nonlinear_params(PHYS, PAPER, opts)
    assert p.ignored_options == ("crosscoupling",)

    def run(seed):
        pl = NonlinearPlant(p, seed)
        pl.reset((0.0, 0.0, 1.0))
        out = []
        for _ in range(100):
            pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
            out.append(pl.measure().position)
        return np.array(out), pl.truth()

    a, tr = run(3)
    np.testing.assert_array_equal(a, run(3)[0])
    assert not np.array_equal(a, run(4)[0])
    assert tr.wind[0] > 0.5 and tr.velocity[0] > 0  # the gust pushes the drone downwind
    with pytest.raises(ValueError):
        load_nonlinear_params(PHYS, PAPER, {"bogus": 1})
    with pytest.raises(ValueError):
        load_nonlinear_params(PHYS, PAPER, {"pole_shift": 0.2})


def test_tilt_changes_vertical_thrust_and_gamma_reports_it():
    pl = make()
    pl.reset((0.0, 0.0, 1.0))
    for _ in range(30):
        pl.step(math.radians(25), math.radians(25), 0.0, 0.0, 0.01)
    tr = pl.truth()
    assert tr.gamma < 0.0  # thrust loss from the tilt, referred to v_z_in


@pytest.mark.parametrize("loop", ["pitch", "roll"])
def test_achieved_attitude_matches_command_in_steady_state(loop):
    """Drag consistent with the TFs (c = g / K): a held theta_in / phi_in is achieved, at the TF's speed."""
    pl = make()
    assert pl.params.linear_c[0] == pytest.approx(9.80665 / (0.7995 / 7.1429 * 180 / math.pi), rel=1e-9)
    assert pl.params.linear_c[1] == pytest.approx(9.80665 / (67.2488 / 301.338 * 180 / math.pi), rel=1e-9)
    pl.reset((0.0, 0.0, 1.0))
    cmd = [0.0, 0.0, 0.0, 0.0]
    idx = 0 if loop == "pitch" else 1
    cmd[idx] = math.radians(3.0)
    for _ in range(1500):
        pl.step(cmd[0], cmd[1], cmd[2], cmd[3], 0.01)
    tr = pl.truth()
    achieved = tr.attitude[1] if loop == "pitch" else tr.attitude[0]
    assert achieved == pytest.approx(cmd[idx], rel=2e-3)
    k_deg = 0.7995 / 7.1429 if loop == "pitch" else 67.2488 / 301.338
    assert tr.velocity[idx] == pytest.approx(3.0 * k_deg, rel=0.02)  # quadratic body drag: ~1 % slower


def test_linear_drag_options():
    assert make({"physics": {"drag": {"linear_c": 0.58}}}).params.linear_c == (0.58, 0.58)
    assert make({"physics": {"drag": {"linear_c": [1.0, 2.0]}}}).params.linear_c == (1.0, 2.0)


def test_hold_on_ground_keeps_xy_yaw_time_and_stops_motors():
    pl = make()
    pl.reset((1.0, 2.0, 1.0), t=3.0)
    for _ in range(100):
        pl.step(0.0, 0.0, 0.0, 0.5, 0.01)
    x, y, _ = pl.truth().position
    psi = pl.truth().attitude[2]
    pl.hold_on_ground()
    tr = pl.truth()
    assert tr.position == (x, y, 0.0) and tr.velocity == (0.0, 0.0, 0.0)
    assert tr.attitude[2] == pytest.approx(psi, abs=1e-12) and tr.t == pytest.approx(4.0)
    assert pl.landed and not pl.armed and pl.omega == [0.0] * 4
    for _ in range(50):  # disarmed: stays down
        pl.step(0.0, 0.0, 0.5, 0.0, 0.01)
    assert pl.truth().position[2] == 0.0 and pl.landed
    pl.arm(True)
    for _ in range(200):
        pl.step(0.0, 0.0, 0.5, 0.0, 0.01)
    assert pl.truth().position[2] > 0.3 and not pl.landed
