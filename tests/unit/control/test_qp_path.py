"""The autopilot's QP path (``LoopMPC.advance``) gives the numbers of ``LoopMPC.step``, bit for bit, and the
tests it skips on the batched check's word (``infeasible=True``) would have failed and passed.

``check_fails`` may only say True when the loop's own check fails: every time the batched check says so in a
flight, the loop's own check is run beside it here and must fail, and the loop stepped with and without the
skip (two copies of the same MPC) must give the same input, status, iterations and solution.
"""

import math

import numpy as np
import pytest

from flightctl.control.hybrid import Autopilot
from flightctl.control.mpc import LoopMPC
from flightctl.messages import VehicleState
from flightctl.scenario import load_scenario
from flightctl.sim import build

LOOPS = ("pitch", "roll", "vertical")


def _twin(m: LoopMPC) -> LoopMPC:
    """Another LoopMPC of the same model and configuration, at the same last input."""
    t = LoopMPC(m.model, m.cfg)
    t.u_prev_m = m.u_prev_m
    return t


@pytest.mark.parametrize("offset_free", [False, True])
def test_a_flagged_loop_fails_its_own_check_and_steps_the_same_without_it(offset_free: bool) -> None:
    sc = load_scenario("crosscoupling")
    cfg, plant, _ = build(sc, "hybrid", overrides={"mpc": {"solver": "daqp", "offset_free": offset_free}})
    ap = Autopilot(cfg)
    flagged = 0
    orig = {loop: ap.mpcs[loop].advance for loop in LOOPS}

    def checked(loop: str):
        m = ap.mpcs[loop]

        def advance(x0, ref, infeasible=False):
            nonlocal flagged
            plain = _twin(m)
            if infeasible:
                flagged += 1
                w = plain._w
                w[: plain._n] = x0
                plain.reference_vector(ref, plain._w_ref)
                assert plain._unconstrained_if_feasible() is None  # its own check fails too
            want = plain.advance(np.array(x0), ref, False)  # every test run
            got = orig[loop](x0, ref, infeasible)
            assert got[0] == want[0] and math.copysign(1.0, got[0]) == math.copysign(1.0, want[0])
            assert got[1:3] == want[1:3]
            assert (got[4] is None) == (want[4] is None)
            if got[4] is not None:
                assert got[4].tobytes() == want[4].tobytes()
            return got

        return advance

    for loop in LOOPS:
        ap.mpcs[loop].advance = checked(loop)
    plant.reset(sc.initial)
    for k in range(400):
        t = k * cfg.T
        m = plant.measure()
        vs = VehicleState(round(t * 1e6), m.position, m.velocity, m.attitude)
        if k == 0:
            ap.reset(vs)
        ap.estimate(vs)
        c = ap.control(sc.reference.at(t)).command
        plant.step(c.theta_in, c.phi_in, c.v_z_in, c.yaw_rate, cfg.T)
    assert flagged > 20  # the manoeuvre's rate bound binds: the skip was taken


def test_advance_is_step_without_the_message() -> None:
    cfg, _, _ = build(load_scenario("setpoints"), "hybrid", overrides={"mpc": {"solver": "daqp"}})
    ap = Autopilot(cfg)
    rng = np.random.default_rng(3)
    for loop in LOOPS:
        a = ap.mpcs[loop]
        b = _twin(a)
        for k in range(300):
            x = rng.normal(scale=rng.choice([0.05, 2.0]), size=a.nx)
            ref = float(rng.uniform(-4, 4)) if k % 3 else rng.uniform(-4, 4, size=a.N)
            s = a.step(x, ref)
            u_m, status, iters, _, z = b.advance(x, ref)
            assert (s.u_model, s.status, s.iterations, s.fallback) == (u_m, status, iters, z is None)
            assert a.u_prev_m == b.u_prev_m and a.unconstrained_steps == b.unconstrained_steps


def test_check_fails_never_on_a_passing_or_marginal_value() -> None:
    cfg, _, _ = build(load_scenario("setpoints"), "hybrid")
    m = Autopilot(cfg).mpcs["pitch"]
    assert not m.check_fails(0.0, 1.0)
    assert not m.check_fails(-1e-18, 1.0)  # within the rounding margin: the loop's own check decides
    assert m.check_fails(-1e-3, 1.0)
    assert not m.check_fails(-1e-3, math.inf)  # an infinite state bound: no skip
    assert not m.check_fails(math.nan, 1.0)
    assert not m.check_fails(-1e-3, 1e200)  # a gradient that may overflow: its finiteness test runs
    assert m.check_margin(10.0) > m.check_margin(1.0) > 0.0


def test_the_direct_daqp_call_gives_daqp_solve_s_bits() -> None:
    import daqp

    from flightctl.control import mpc as mpc_mod

    cfg, _, _ = build(load_scenario("crosscoupling"), "hybrid", overrides={"mpc": {"solver": "daqp"}})
    ap = Autopilot(cfg)
    direct = mpc_mod._DIRECT
    if direct is None:  # another DAQP release: daqp.solve is called, nothing to compare
        pytest.skip("no direct DAQP call for this release")
    rng = np.random.default_rng(11)
    for loop in ("pitch", "roll"):
        m = ap.mpcs[loop]
        bound = m._bind_direct()
        assert m._qp_fast is not None and bound is not None and m._direct is bound
        quadprog, res, res_at, prob_at, settings_at, x = bound
        for _ in range(200):
            x0 = rng.normal(scale=rng.choice([0.1, 1.0, 5.0]), size=m.nx)
            m.u_prev_m = float(rng.uniform(-m.u_max_m, m.u_max_m))
            w = m._w
            w[: m._n] = x0
            m.reference_vector(float(rng.uniform(-4, 4)), m._w_ref)
            m._qz[: m.N] = m._F_q.dot(w)
            m._fill_bounds(x0)
            want = daqp.solve(m._H_c, m._qz, m._A_gen, m._u, m._l, m._sense)
            quadprog(res_at, prob_at, settings_at)
            assert (res.exitflag, res.iter) == (want[2], want[3]["iterations"])
            if want[2] == 1:
                assert x.tobytes() == want[0].tobytes()
