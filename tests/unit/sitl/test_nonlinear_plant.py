import math

import numpy as np
import pytest

from flightctl.config import configs_dir
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params, trim_theta0

PHYS = configs_dir() / "ardrone2_physics.toml"
PAPER = configs_dir() / "paper.toml"
NO_DRAG = {"physics": {"drag": {"linear_c": 0.0, "cd_area": 0.0}}}


def make(overrides=None, seed=0, compile_later=False):
    return NonlinearPlant(load_nonlinear_params(PHYS, PAPER, overrides), seed, compile_later=compile_later)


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


# ---- the compiled kernel and the plain-float path against a straightforward reference --------------------
def _quat_to_R(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def reference_field(pl, s, om, wind, lam, newton):
    """The vector field written plainly: matrices, cross products, a loop over rotors, J solved, eq. (1) by
    ``rotor_thrust`` (one warm-started Newton step, or none). Returns (ds/dt, inflow, thrusts)."""
    p = pl.params
    s = np.asarray(s, dtype=float)
    v, q, w = s[3:6], s[6:10], s[10:13]
    R = _quat_to_R(q)
    air = v - np.asarray(wind)
    u_body = R.T @ air
    khx, khy = pl.k_h
    F, M = np.zeros(3), np.zeros(3)
    lam_out, thr = list(lam), [0.0] * 4
    for i, hub in enumerate(pl.hubs):
        r = np.asarray(hub, dtype=float)
        u = u_body + np.cross(w, r)
        if om[i] * p.radius <= 1.0:
            continue
        T, lam_out[i] = pl.rotor_thrust(om[i], u[2], math.hypot(u[0], u[1]), lam[i], iters=1 if newton else 0)
        f = np.array([-khx * om[i] * u[0], -khy * om[i] * u[1], T])
        F += f
        M += np.cross(r, f) + np.array([0.0, 0.0, -p.spin[i] * pl.k_m * om[i] ** 2])
        thr[i] = T
    dv = R @ F / p.mass - 0.5 * p.rho * p.cd_area * np.linalg.norm(air) * air / p.mass - np.array([0, 0, p.gravity])
    qw, qx, qy, qz = q
    Omega = np.array([[0, -w[0], -w[1], -w[2]], [w[0], 0, w[2], -w[1]], [w[1], -w[2], 0, w[0]],
                      [w[2], w[1], -w[0], 0]])
    dq = 0.5 * Omega @ q
    dw = np.linalg.solve(pl.J, M - np.cross(w, pl.J @ w))
    return np.concatenate([v, dv, dq, dw]), np.array(lam_out), np.array(thr)


def _random_cases(pl, n, seed=7):
    rng = np.random.default_rng(seed)
    p = pl.params
    _, lam_h = pl.rotor_thrust(p.omega_hover, 0.0, 0.0)
    for _ in range(n):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        s = np.concatenate([rng.standard_normal(3), 2.0 * rng.standard_normal(3), q, 3.0 * rng.standard_normal(3)])
        om = p.omega_hover * (1.0 + 0.3 * rng.uniform(-1, 1, 4))
        om[rng.integers(4)] = 0.0 if rng.random() < 0.2 else om[0]  # a stopped rotor now and then
        yield s, om, rng.standard_normal(3), lam_h * (1.0 + 0.2 * rng.uniform(-1, 1, 4))


@pytest.mark.parametrize("newton", [True, False])
def test_kernel_vector_field_equals_reference(newton):
    from sitl.plant import nonlinear_kernel as nk
    from sitl.plant.nonlinear import kernel_tables

    pl = make()
    kc, rot, _ = kernel_tables(pl)
    for s, om, wind, lam in _random_cases(pl, 200):
        want, lam_want, thr_want = reference_field(pl, s, om, wind, lam, newton)
        out, lam_k, thr_k = np.zeros(13), lam.copy(), np.zeros(4)
        nk._deriv(s, om, wind, newton, kc, rot, lam_k, thr_k, out)
        np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        np.testing.assert_allclose(lam_k, lam_want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(thr_k, thr_want, rtol=1e-12, atol=1e-12)


def test_plain_float_substep_equals_reference_heun():
    pl = make()
    h = 1.0 / 2000.0
    for s, om0, wind, lam in _random_cases(pl, 100, seed=11):
        om1 = om0 * 0.99
        k1, lam1, _ = reference_field(pl, s, om0, wind, lam, True)
        k2, _, _ = reference_field(pl, s + h * k1, om1, wind, lam1, False)
        want = s + 0.5 * h * (k1 + k2)
        want[6:10] /= np.linalg.norm(want[6:10])
        pl.lam[:] = lam.tolist()
        got = np.array(pl._substep(s.tolist(), om0.tolist(), om1.tolist(), h, wind.tolist()))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        np.testing.assert_allclose(pl.lam, lam1, rtol=1e-12)


def _flight(pl):
    """Aggressive flight with turbulence and a gust, a landing, a disarm and a re-arm: the full state each step."""
    pl.reset((0.0, 0.0, 1.0))
    out = []
    for k in range(600):
        if k == 300:
            pl.arm(False)
        if k == 420:
            pl.arm(True)
        c = (0.4 * math.sin(0.05 * k), 0.4 * math.cos(0.07 * k), 0.8 * math.sin(0.03 * k), math.sin(0.02 * k))
        pl.step(*c, 0.01)
        out.append((pl.s, pl.lam[:], pl.thrusts[:], pl.omega, pl.omega_cmd, pl.landed, pl.measure()))
    return out


def test_compiled_kernel_is_bit_identical_to_plain_float_path(monkeypatch):
    from sitl.plant import nonlinear_kernel as nk

    pytest.importorskip("numba")
    opts = {"turbulence_std": [0.3, 0.2, 0.1], "position_noise": 0.01,
            "gusts": [{"axis": "y", "start_s": 1.0, "length_s": 1.0, "amplitude": 2.0}]}
    monkeypatch.delenv("SITL_NUMBA", raising=False)
    fast = make(opts, seed=5)
    assert fast._kernel is not None and nk.compiled_advance() is not None
    monkeypatch.setenv("SITL_NUMBA", "0")
    plain = make(opts, seed=5)
    assert plain._kernel is None and nk.compiled_advance() is None
    a, b = _flight(fast), _flight(plain)
    assert any(row[5] for row in b)  # the flight reaches the ground
    assert a == b


@pytest.mark.parametrize("path", ["compiled", "plain"])
def test_hover_and_free_fall_energy_on_both_paths(path, monkeypatch):
    if path == "compiled":
        pytest.importorskip("numba")
        monkeypatch.delenv("SITL_NUMBA", raising=False)
    else:
        monkeypatch.setenv("SITL_NUMBA", "0")
    pl = make()
    assert (pl._kernel is not None) == (path == "compiled")
    pl.reset((0.0, 0.0, 1.0))
    for _ in range(300):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    tr = pl.truth()
    assert abs(tr.position[2] - 1.0) < 1e-6 and max(abs(v) for v in tr.velocity) < 1e-6
    # motors off, no drag: potential energy turns into kinetic energy, to the integrator's accuracy
    pl = make(NO_DRAG)
    pl.reset((0.0, 0.0, 20.0), armed=False)
    m, g = pl.params.mass, pl.params.gravity
    for _ in range(150):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    e = 0.5 * m * sum(v * v for v in pl.s[3:6]) + m * g * pl.s[2]
    assert e == pytest.approx(m * g * 20.0, rel=1e-9)


def test_compile_later_switches_to_the_kernel_mid_run_with_the_same_numbers(monkeypatch):
    """A lockstep plant steps in plain floats until the process's first steps are taken, then in the compiled
    kernel: the trajectory is the plain-float one throughout."""
    from sitl.plant import nonlinear_kernel as nk

    pytest.importorskip("numba")
    opts = {"turbulence_std": [0.3, 0.2, 0.1], "position_noise": 0.01}
    monkeypatch.setenv("SITL_NUMBA", "0")
    plain = make(opts, seed=7)
    monkeypatch.delenv("SITL_NUMBA")
    monkeypatch.setattr(nk, "_KERNEL", None)  # as in a process that has not loaded it yet
    monkeypatch.setattr(nk, "_plain_steps", 0)
    monkeypatch.setenv("SITL_NUMBA_AFTER", "40")
    later = make(opts, seed=7, compile_later=True)
    assert later._kernel is None
    a, b = _flight(later), _flight(plain)
    assert later._kernel is not None  # switched during the flight
    assert a == b
    monkeypatch.setenv("SITL_NUMBA_AFTER", "100000")
    assert make(opts, seed=7, compile_later=True)._kernel is not None  # once loaded, every plant takes it


def test_compile_later_never_loads_the_kernel_for_a_short_run(monkeypatch):
    from sitl.plant import nonlinear_kernel as nk

    monkeypatch.delenv("SITL_NUMBA", raising=False)
    monkeypatch.setattr(nk, "_KERNEL", None)
    monkeypatch.setattr(nk, "_plain_steps", 0)
    monkeypatch.setenv("SITL_NUMBA_AFTER", "50")
    pl = make(compile_later=True)
    pl.reset((0.0, 0.0, 1.0))
    for _ in range(49):
        pl.step(0.0, 0.0, 0.0, 0.0, 0.01)
    assert pl._kernel is None and nk._KERNEL is None


def test_kernel_product_rounds_as_the_blas_or_is_not_used(monkeypatch):
    """The kernel's own matrix-vector product (fused multiply-adds in the BLAS's order) is used only for the
    shapes where it gives the BLAS call's numbers on this machine; the plant's trajectory is the same whichever
    product the kernel takes, and the fma is the exactly rounded one."""
    from sitl.plant import nonlinear_kernel as nk

    pytest.importorskip("numba")
    monkeypatch.delenv("SITL_NUMBA", raising=False)
    pl = make({"turbulence_std": [0.3, 0.2, 0.1]}, seed=3)
    assert pl._kernel is not None
    assert not nk.blas_order_holds((1, 4)) and not nk.blas_order_holds((6, 3))  # not what it was written for
    rng = np.random.default_rng(2)
    for m, n in ((9, 4), (10, 5)):
        A = rng.standard_normal((m, n)) * np.exp(rng.uniform(-20, 20, (m, n)))
        for _ in range(20):
            x = rng.standard_normal(n) * np.exp(rng.uniform(-20, 20, n))
            y, ref = np.empty(m), [0.0] * m
            nk._gemv_t(A.ravel(), 0, x, 0, y, 0, m, n)  # compiled: LLVM's fma
            for r in range(m):  # the same order with the exact rational fma
                a, f = A[r].tolist(), nk.fma_exact
                v = 0.0 + ((f(a[0], x[0], 0.0) + f(a[2], x[2], 0.0)) + (f(a[1], x[1], 0.0) + f(a[3], x[3], 0.0)))
                ref[r] = f(a[4], x[4], v) if n == 5 else v
            assert y.tolist() == ref
            if nk.blas_order_holds((m, n)):
                assert y.tolist() == A.dot(x).tolist()
    blas = make({"turbulence_std": [0.3, 0.2, 0.1]}, seed=3)
    blas._lay[7::8] = 0  # every product through the BLAS call
    a, b = _flight(pl), _flight(blas)
    assert a == b
