"""The control step's fast path gives the same numbers, bit for bit, as the plain arithmetic it replaces.

Each test runs the straightforward form (the matvecs with ``@``, the references filled and clamped every
step, the messages through their constructors) next to the fast one and compares exactly.
"""

import math

import numpy as np
import pytest

from flightctl.control import hybrid
from flightctl.control.batched import BatchedEstimators, BatchedShortcut, _sum_finite
from flightctl.control.hybrid import Autopilot
from flightctl.control.slots import slot_setters
from flightctl.messages import Command, LoopStatus, Setpoint, StepResult, VehicleState
from flightctl.scenario import load_scenario
from flightctl.sim import build

LOOPS = ("pitch", "roll", "vertical")


def _autopilot(overrides=None):
    cfg, plant, _ = build(load_scenario("setpoints"), "hybrid", overrides=overrides)
    return Autopilot(cfg), plant


def _plain_check(sc: BatchedShortcut, states, refs) -> tuple[np.ndarray, list[float]]:
    """The batched check's vector ``G w - b`` and first moves, w filled the plain way (every segment, every
    step, then the clamp)."""
    W = np.zeros_like(sc._W)
    for m, xs, rs, x, ref in zip(sc.mpcs, sc._x_slices, sc._r_slices, states, refs, strict=True):
        W[xs] = x
        if type(ref) is np.ndarray and ref.ndim == 1 and ref.shape[0] >= m.N:
            W[rs] = ref[: m.N]
        else:
            m.reference_vector(ref, W[rs])
    R = W[sc._nx:sc._u0_at]
    np.minimum(R, sc._r_hi, out=R)
    np.maximum(R, sc._r_lo, out=R)
    W[sc._u0_at:] = [m.u_prev_m for m in sc.mpcs]
    gu = sc._G @ W - sc._b
    return W, gu[sc._m:].tolist()


def test_the_shortcut_fills_the_same_check_vector_as_the_plain_fill():
    ap, _ = _autopilot()
    mpcs = [ap.mpcs[lp] for lp in LOOPS]
    sc = BatchedShortcut(mpcs)
    rng = np.random.default_rng(7)
    settled = 0
    refs: list = [0.5, -0.3, 1.0]
    for k in range(600):
        states = [rng.normal(scale=rng.choice([0.01, 0.3]), size=m.nx) for m in mpcs]
        if k % 5 == 0:  # new references now and then; in between the same floats (left in place)
            refs = [float(rng.uniform(-4, 4)), float(rng.choice([0.0, -0.0, 2.5])), float(rng.uniform(0, 5))]
        if k % 7 == 3:  # a previewed sequence (longer than the horizon), clamped in the check
            refs = [rng.uniform(-4, 4, size=mpcs[0].N + 3), refs[1], refs[2]]
        if k % 11 == 5:  # an integer and a numpy scalar take reference_vector
            refs = [1, np.float64(-0.7), refs[2]]
        for m in mpcs:
            m.u_prev_m = float(rng.uniform(-0.2, 0.2)) * m.u_max_m
        W_plain, u_plain = _plain_check(sc, states, refs)
        stacked = np.concatenate(states) if k % 2 else None
        before = [m.u_prev_m for m in mpcs]
        got = sc.settle(stacked if stacked is not None else states, refs)
        np.testing.assert_array_equal(sc._W, W_plain)
        assert [np.signbit(v) for v in sc._W] == [np.signbit(v) for v in W_plain]  # -0.0 stays -0.0
        for m, u, g, u0 in zip(mpcs, u_plain, got, before, strict=True):
            if g is not None:
                settled += 1
                assert g == u and m.u_prev_m == u
            else:
                assert m.u_prev_m == u0
    assert settled > 100


def test_a_zero_bound_keeps_the_clamp_after_a_scalar_reference():
    ap, _ = _autopilot({"mpc": {"vertical": {"p_min": 0.0}}})
    mpcs = [ap.mpcs[lp] for lp in LOOPS]
    sc = BatchedShortcut(mpcs)
    assert not sc._clamp_idle
    states = [np.zeros(m.nx) for m in mpcs]
    for refs in ([0.0, 0.0, -0.0], [0.0, 0.0, -0.0], [0.2, -0.1, -1.0], [0.2, -0.1, -1.0]):
        W_plain, _ = _plain_check(sc, states, refs)
        sc.settle(states, refs)
        assert sc._W.tobytes() == W_plain.tobytes()


def test_the_batched_kalman_update_is_the_plain_matvec_bit_for_bit():
    ap, _ = _autopilot()
    est = [ap.estimators[lp] for lp in LOOPS]
    for e in est:
        e.reset(0.3, 0.1)
    batch = BatchedEstimators(est)
    rng = np.random.default_rng(5)
    Z = np.zeros(batch._F.shape[1])
    for k in range(200):
        if k % 9 == 4:  # an estimate changed in place (the yaw turn) is read back through the stack
            est[0].x[0] += 0.25
        if k % 13 == 6:  # a replaced estimate too
            est[1].x = est[1].x.copy() * 0.5
        upv = rng.normal(size=9).tolist()
        for e, sl in zip(est, batch._slices, strict=True):
            Z[sl] = e.x
        Z[batch.nx:] = upv
        want = batch._F @ Z
        assert batch.update(upv)
        np.testing.assert_array_equal(np.concatenate([e.x for e in est]), want)
        assert batch.stacked() is not None
    est[2].x = est[2].x.copy()
    assert batch.stacked() is None  # replaced since the update: read one by one


@pytest.mark.parametrize("a", [
    np.zeros(12), np.full(12, 1e160), np.full(12, 1e307), np.array([1e308, 1e308, -1e308]),
    np.array([np.inf, 1.0]), np.array([np.nan, 1.0]), np.array([-np.inf, np.inf]), np.arange(7.0),
])
def test_sum_finite_is_the_finiteness_of_the_sum(a):
    with np.errstate(over="ignore", invalid="ignore"):
        assert _sum_finite(a) == math.isfinite(float(a.sum()))


def test_the_message_builders_give_the_constructors_values():
    s = hybrid._loop_status("roll", "solved", 3, 1.5, True)
    assert type(s) is LoopStatus and s == LoopStatus("roll", "solved", 3, 1.5, True)
    c = hybrid._command(7, 0.1, -0.2, 0.3, 0.0, 0.05, False)
    assert type(c) is Command and c == Command(t_us=7, theta_in=0.1, phi_in=-0.2, v_z_in=0.3, yaw_rate=0.0, u_F=0.05)
    r = hybrid._step_result(c, "hybrid", (s,), (0.1, 0.2))
    assert type(r) is StepResult and r == StepResult(c, "hybrid", (s,), (0.1, 0.2))
    with pytest.raises(AttributeError):
        s.loop = "pitch"  # still frozen
    assert hash(s) == hash(LoopStatus("roll", "solved", 3, 1.5, True))


def test_a_message_of_another_shape_is_built_by_its_constructor():
    from dataclasses import dataclass

    @dataclass(frozen=True, slots=True)
    class Checked:
        a: int

        def __post_init__(self) -> None:
            if self.a < 0:
                raise ValueError("a < 0")

    assert slot_setters(Checked, ("a",)) is None  # __post_init__ must run
    assert slot_setters(LoopStatus, ("loop", "status")) is None  # not its fields
    assert slot_setters(LoopStatus, ("loop", "status", "iterations", "solve_us", "fallback")) is not None


@pytest.mark.parametrize("yaw", [0.0, 0.4])
def test_a_flight_through_the_fast_path_equals_the_per_loop_path_where_they_share_arithmetic(fly_linear, yaw):
    """With every loop on its own solver path (batch off) and on the fast path, the commands of steps whose
    loops all settled differ only by the batched matvec's order of sums; the statuses are the same."""
    fast, plant_f = _autopilot()
    slow, plant_s = _autopilot()
    slow.batched = False
    a, b = [], []
    sp = [Setpoint(0, 0.4, -0.3, 1.2), Setpoint(0, 2.5, -2.0, 1.6)]

    fly_linear(fast, plant_f, lambda k: sp[k // 300], 600, yaw, lambda r, _p: a.append(r))
    fly_linear(slow, plant_s, lambda k: sp[k // 300], 600, yaw, lambda r, _p: b.append(r))
    assert [r.controller for r in a] == [r.controller for r in b]
    assert [[s.status for s in r.loops] for r in a] == [[s.status for s in r.loops] for r in b]
    for ra, rb in zip(a, b, strict=True):
        assert ra.command.theta_in == pytest.approx(rb.command.theta_in, abs=1e-9)
        assert ra.command.v_z_in == pytest.approx(rb.command.v_z_in, abs=1e-9)
        assert ra.command.hover is False and ra.command.yaw_rate == 0.0


def test_estimate_at_yaw_zero_skips_the_rotation_and_keeps_the_measurement():
    ap, _ = _autopilot()
    vs = VehicleState(0, (0.5, -0.25, 1.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
    ap.reset(vs)
    out = ap.estimate(vs)
    assert set(out) == set(LOOPS) and all(out[lp] is ap.estimators[lp].x for lp in LOOPS)
    turned = VehicleState(10_000, (0.5, -0.25, 1.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.3))
    ap.estimate(turned)
    assert ap.yaw == 0.3


def test_a_constant_preview_is_read_once_and_a_writeable_one_every_step():
    ap, _ = _autopilot()
    mpcs = [ap.mpcs[lp] for lp in LOOPS]
    sc = BatchedShortcut(mpcs)
    N = mpcs[0].N
    const = np.full(N, 3.7)  # beyond p_max: the check holds it clamped
    const.flags.writeable = False
    moving = np.linspace(-1.0, 1.0, N + 2)  # writeable: it may change between steps
    states = [np.zeros(m.nx) for m in mpcs]
    for k in range(6):
        moving[:] = moving * 1.1 + 0.01 * k  # changed in place: the same object, new values
        refs = [const, moving, 1.2]
        W_plain, u_plain = _plain_check(sc, states, refs)
        got = sc.settle(states, refs)
        assert sc._W.tobytes() == W_plain.tobytes()
        assert [g for g in got if g is not None] == [u for u, g in zip(u_plain, got, strict=True) if g is not None]
    assert sc._r_held[0] is const and sc._r_held[1] is not moving


def test_without_slot_setters_the_builders_call_the_constructors_by_field_name(monkeypatch):
    from flightctl.control import mpc
    from flightctl.control.mpc import MPCStep

    monkeypatch.setattr(hybrid, "slot_setters", lambda cls, names: None)
    monkeypatch.setattr(mpc, "slot_setters", lambda cls, names: None)
    s = hybrid._loop_status_builder()("pitch", "solved", 2, 3.5, False)
    assert s == LoopStatus(loop="pitch", status="solved", iterations=2, solve_us=3.5, fallback=False)
    c = hybrid._command_builder()(1, 0.1, 0.2, 0.3, 0.4, 0.5, True)
    assert c == Command(t_us=1, theta_in=0.1, phi_in=0.2, v_z_in=0.3, yaw_rate=0.4, u_F=0.5, hover=True)
    r = hybrid._step_result_builder()(c, "mpc", (s,), (0.0, 0.1))
    assert r == StepResult(command=c, controller="mpc", loops=(s,), fuzzy_inputs=(0.0, 0.1))
    m = mpc._mpc_step_builder()(0.1, 0.2, "solved", False, 3, 4.0, None, 0.0, 0.2)
    assert m == MPCStep(0.1, 0.2, "solved", False, 3, 4.0, None, 0.0, 0.2)
    assert mpc._mpc_step(0.1, 0.2, "solved", False, 3, 4.0, None, 0.0, 0.2) == m  # the slot-set one too


def _plain_turned_estimate(ap: Autopilot, meas: VehicleState) -> None:
    """``Autopilot.estimate`` as plain arithmetic: the state's position (numpy scalars) and the measurement
    turned with fresh cos/sin, then the batched update."""
    yaw = meas.attitude[2]
    d = yaw - ap.yaw
    if d != 0.0:
        c, s = math.cos(d), math.sin(d)
        xx, xy = ap.estimators["pitch"].x, ap.estimators["roll"].x
        px, py = xx[0], xy[0]
        xx[0] = c * px + s * py
        xy[0] = -s * px + c * py
    ap.yaw = yaw
    c, s = math.cos(yaw), math.sin(yaw)
    pos = (c * meas.position[0] + s * meas.position[1], -s * meas.position[0] + c * meas.position[1],
           meas.position[2])
    vel = (c * meas.velocity[0] + s * meas.velocity[1], -s * meas.velocity[0] + c * meas.velocity[1],
           meas.velocity[2])
    ap._meas = meas
    u = ap._u_model
    assert ap._est_batch.update([u["pitch"], u["roll"], u["vertical"], *pos, *vel])


def test_at_a_drifting_yaw_the_turned_preview_and_estimate_are_the_plain_arithmetic_bit_for_bit():
    """A flight whose heading drifts every step, previewed (held flat read-only arrays, moving ones at the set
    point changes, a flat one beyond p_max): the autopilot's turned floats and buffers give the commands and
    estimates of the plain expressions (new arrays each step, numpy scalars), and so do writeable copies."""
    sc = load_scenario("crosscoupling")
    aps, plants = [], []
    for _ in range(3):
        ap, plant = _autopilot()
        plant.reset((0.0, 0.0, 1.0))
        aps.append(ap)
        plants.append(plant)
    fast, copies, plain = aps
    plain._turned_preview = lambda c, s, px, py, pz: (c * px + s * py, -s * px + c * py, pz)
    N = fast.horizon
    beyond = {k: np.full(N, v) for k, v in (("pitch", 3.7), ("roll", 0.0), ("vertical", 1.0))}
    for a in beyond.values():
        a.flags.writeable = False
    kinds = set()
    for k in range(700):
        t = k * 0.01
        sp = sc.reference.at(t)
        pv = beyond if 400 <= k < 450 else sc.reference.preview(t, N, 0.01)
        outs = []
        for ap, plant in zip(aps, plants, strict=True):
            plant.psi = 0.05 * math.sin(0.013 * k) + 1e-4 * k  # a heading that never holds
            m = plant.measure()
            vs = VehicleState(k * 10_000, m.position, m.velocity, m.attitude)
            if k == 0:
                ap.reset(vs)
            if ap is plain:
                _plain_turned_estimate(ap, vs)
            else:
                ap.estimate(vs)
            prev = {lp: np.array(v) for lp, v in pv.items()} if ap is copies else pv
            res = ap.control(sp, prev)
            c = res.command
            plant.step(c.theta_in, c.phi_in, c.v_z_in, 0.0, 0.01)
            outs.append(([float(v).hex() for v in (c.theta_in, c.phi_in, c.v_z_in, c.u_F)],
                         [s.status for s in res.loops],
                         b"".join(ap.estimators[lp].x.tobytes() for lp in LOOPS)))
        kinds.add(tuple(type(r).__name__ for r in fast._turned_preview(
            fast._cos, fast._sin, pv["pitch"], pv["roll"], pv["vertical"])))
        assert outs[0] == outs[1] == outs[2], k
    assert {("float", "float", "ndarray"), ("ndarray", "ndarray", "ndarray")} <= kinds


def test_a_flat_pair_is_one_float_repeated_bit_for_bit_in_read_only_arrays():
    def ro(a):
        a = np.array(a, dtype=float)
        a.flags.writeable = False
        return a

    assert hybrid._flat_pair(ro([1.5, 1.5]), ro([-0.0, -0.0])) == (1.5, -0.0)
    assert hybrid._flat_pair(ro([0.0, -0.0]), ro([1.0, 1.0])) is None  # equal, not the same bits
    assert hybrid._flat_pair(ro([1.0, 1.0]), np.array([1.0, 1.0])) is None  # writeable: may change
    assert hybrid._flat_pair(ro([1.0, 1.0, 1.0])[:2], ro([1.0, 1.0])) is None  # a view
    assert hybrid._flat_pair(ro([]), ro([])) is None


def test_two_new_horizontal_floats_beside_a_held_third_fill_what_the_plain_fill_does():
    """The turned set points: new floats for pitch and roll each step (beyond the bounds, signed zeros,
    infinities and NaN among them), the vertical reference the same object (a float, or a held preview)."""
    ap, _ = _autopilot()
    mpcs = [ap.mpcs[lp] for lp in LOOPS]
    sc = BatchedShortcut(mpcs)
    states = [np.full(m.nx, 0.01) for m in mpcs]
    flat = np.full(mpcs[2].N, 1.3)
    flat.flags.writeable = False
    values = [0.4, -0.0, 0.0, 3.5, -7.0, math.inf, -math.inf, math.nan, 2.999, -3.0, 3.0]
    for z in (1.25, flat):
        for i, x in enumerate(values):
            refs = [float(x), float(values[(i * 3 + 1) % len(values)]), z]
            W_plain, _ = _plain_check(sc, states, refs)
            sc.settle(states, refs)
            assert sc._W.tobytes() == W_plain.tobytes(), refs
