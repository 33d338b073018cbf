"""The batched hot path (flightctl.control.batched) gives the per-loop path's numbers."""

import math

import numpy as np
import pytest

from flightctl.control.batched import BatchedEstimators, BatchedShortcut
from flightctl.control.hybrid import Autopilot
from flightctl.control.mpc import LoopMPC
from flightctl.messages import Setpoint, VehicleState
from flightctl.scenario import load_scenario
from flightctl.sim import build, run_sim


def _autopilot(overrides=None, controller="hybrid"):
    cfg, plant, _ = build(load_scenario("setpoints"), controller, overrides=overrides)
    return Autopilot(cfg), plant


def _fly(fly_linear, batched: bool, yaw: float = 0.0, steps: int = 1500, overrides=None):
    """Closed loop on the linear plant through big set-point steps (bounds active, solver used)."""
    ap, plant = _autopilot(overrides)
    ap.batched = batched
    cmds, statuses = [], []

    def setpoint(k):
        return Setpoint(k * 10_000, 2.5, -2.0, 1.6) if k < 700 else Setpoint(k * 10_000, -1.0, 0.5, 0.8)

    def record(res, _plant):
        c = res.command
        cmds.append((c.theta_in, c.phi_in, c.v_z_in, c.u_F))
        statuses.append(tuple(s.status for s in res.loops))

    fly_linear(ap, plant, setpoint, steps, yaw, record)
    return np.array(cmds), statuses, ap


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_batched_path_commands_equal_the_per_loop_path_over_a_flight(fly_linear, yaw):
    fast, st_fast, ap_fast = _fly(fly_linear, True, yaw)
    slow, st_slow, ap_slow = _fly(fly_linear, False, yaw)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
    assert st_fast == st_slow
    sc = ap_fast._shortcut
    assert sc is not None and sc.batched_steps > 100  # the one check settled whole steps
    # ... and the big steps saturated some loop, so the solver path ran inside batched steps too
    assert sc.batched_steps < len(st_fast)
    for loop in ("pitch", "roll", "vertical"):
        assert ap_fast.mpcs[loop].unconstrained_steps == ap_slow.mpcs[loop].unconstrained_steps
        assert ap_fast.mpcs[loop].u_prev_m == pytest.approx(ap_slow.mpcs[loop].u_prev_m, abs=1e-9)


def test_batched_sim_metrics_match_the_per_loop_sim():
    import flightctl.control.hybrid as hybrid

    fast = run_sim("crosscoupling", duration=10.0)
    orig = hybrid.Autopilot.__init__

    def per_loop(self, cfg):
        orig(self, cfg)
        self.batched = False

    hybrid.Autopilot.__init__ = per_loop
    try:
        slow = run_sim("crosscoupling", duration=10.0)
    finally:
        hybrid.Autopilot.__init__ = orig
    a, b = fast.trace.arrays(), slow.trace.arrays()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9, err_msg=k)
    assert fast.loop.autopilot._shortcut.batched_steps > 0


def test_batched_kalman_update_equals_each_loop_alone():
    ap, _ = _autopilot()
    rng = np.random.default_rng(3)
    est = [ap.estimators[lp] for lp in ("pitch", "roll", "vertical")]
    for e in est:
        e.reset(0.3, 0.1)
    ref = [e.x.copy() for e in est]
    batch = BatchedEstimators(est)
    assert batch.ready()
    for _ in range(50):
        u, p, v = rng.normal(size=3).tolist(), rng.normal(size=3).tolist(), rng.normal(size=3).tolist()
        batch.update(u + p + v)
        ref = [e.update_matrix @ np.concatenate([x, [u[i], p[i], v[i]]])
               for i, (e, x) in enumerate(zip(est, ref, strict=True))]
        for e, x in zip(est, ref, strict=True):
            np.testing.assert_allclose(e.x, x, rtol=0, atol=1e-12)


def test_an_uninitialized_estimator_keeps_the_per_loop_reset():
    ap, _ = _autopilot()
    assert not ap._est_batch.ready()
    ap.estimate(VehicleState(0, (1.0, 2.0, 0.5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))  # resets each loop at the fix
    assert ap.estimators["pitch"].position == pytest.approx(1.0)
    assert ap.estimators["vertical"].position == pytest.approx(0.5)
    assert ap._est_batch.ready()


def test_batched_check_accepts_exactly_when_each_loops_own_check_does():
    ap, _ = _autopilot()
    mpcs = [ap.mpcs[lp] for lp in ("pitch", "roll", "vertical")]
    sc = BatchedShortcut(mpcs)
    rng = np.random.default_rng(11)
    seen = {True: 0, False: 0}
    for _ in range(400):
        states = [rng.normal(scale=rng.choice([0.01, 0.3, 2.0]), size=m.model.n) for m in mpcs]
        refs = [float(rng.uniform(-4, 4)) * rng.choice([0.0, 0.1, 1.0]) for _ in mpcs]
        uprev = [float(rng.uniform(-0.5, 0.5)) * m.u_max_m for m in mpcs]
        for m, u in zip(mpcs, uprev, strict=True):
            m.u_prev_m = u
        want = []
        for m, x, r in zip(mpcs, states, refs, strict=True):
            m._w[: m.model.n] = x
            m.reference_vector(r, m._w_ref)
            U = m._unconstrained_if_feasible()
            want.append(None if U is None else float(U[0]))
            if U is not None:
                assert m.clip(float(U[0])) == float(U[0])  # feasible: the final clip is the identity
        for m, u in zip(mpcs, uprev, strict=True):
            m.u_prev_m = u  # _unconstrained_if_feasible does not move it; step() below does
        got = sc.step(states, refs)
        for m, w, g, u in zip(mpcs, want, got, uprev, strict=True):
            assert (w is None) == (g is None)
            seen[g is not None] += 1
            if g is not None:
                assert g.u_raw == pytest.approx(w, abs=1e-9)
                assert m.u_prev_m == g.u_model == g.u_raw  # feasible: inside every bound, the clip is idle
            else:
                assert m.u_prev_m == u  # a refused loop is left to its own step()
    assert seen[True] > 50 and seen[False] > 50


def test_non_finite_state_sends_every_loop_to_its_own_step():
    ap, _ = _autopilot()
    mpcs = [ap.mpcs[lp] for lp in ("pitch", "roll", "vertical")]
    sc = BatchedShortcut(mpcs)
    states = [np.zeros(m.model.n) for m in mpcs]
    assert all(g is not None for g in sc.step(states, [0.0, 0.0, 0.0]))  # at rest on target: all settle
    states[1][0] = math.nan
    assert sc.step(states, [0.0, 0.0, 0.0]) == [None, None, None]  # nan spreads in the matvec: no verdict
    assert sc.batched_steps == 1 and all(m.unconstrained_steps == 1 for m in mpcs)
    # through the autopilot: the finite loops still take their own shortcut, the NaN loop falls back
    ap.estimators["roll"].x = states[1]
    ap.estimators["pitch"].x = states[0]
    ap.estimators["vertical"].x = states[2]
    res = ap.control(Setpoint(0, 0.0, 0.0, 0.0))
    st = {s.loop: s for s in res.loops}
    assert st["roll"].fallback and not st["pitch"].fallback and not st["vertical"].fallback
    assert math.isfinite(res.command.phi_in)


def test_replace_mpc_rebuilds_the_batch_for_the_new_horizon():
    ap, _ = _autopilot()
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ap.reset(vs)
    ap.estimate(vs)
    old = ap._shortcut
    m = ap.mpcs["pitch"]
    from dataclasses import replace

    ap.replace_mpc("pitch", LoopMPC(m.model, replace(m.cfg, N=17)))
    assert ap._shortcut is not old and ap._shortcut.mpcs[0].N == 17
    res = ap.control(Setpoint(0, 0.0, 0.0, 1.0))  # at rest on the set point: every loop settles at once
    assert all(s.status == "solved" for s in res.loops) and ap._shortcut.batched_steps == 1
    # swapping without replace_mpc() is caught at the next step
    ap.mpcs["roll"] = LoopMPC(ap.mpcs["roll"].model, replace(ap.mpcs["roll"].cfg, N=5))
    ap.control(Setpoint(0, 0.2, 0.0, 1.0))
    assert ap._shortcut.mpcs[1].N == 5


def test_check_unconstrained_off_means_no_batch_and_every_loop_solved():
    ap, _ = _autopilot({"mpc": {"check_unconstrained": False}})
    assert ap._shortcut is None
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ap.reset(vs)
    ap.estimate(vs)
    ap.control(Setpoint(0, 0.2, 0.0, 1.0))
    assert all(ap.mpcs[lp].unconstrained_steps == 0 for lp in ("pitch", "roll", "vertical"))


def test_a_non_finite_measurement_of_one_loop_does_not_spread_to_the_others():
    fast, _ = _autopilot()
    slow, _ = _autopilot()
    slow.batched = False
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for ap in (fast, slow):
        ap.reset(vs)
        ap.estimate(vs)
        ap.estimate(VehicleState(10_000, (0.0, 0.1, math.nan), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    for lp in ("pitch", "roll", "vertical"):
        np.testing.assert_array_equal(fast.estimators[lp].x, slow.estimators[lp].x)
    assert np.isfinite(fast.estimators["roll"].x).all() and not np.isfinite(fast.estimators["vertical"].x).all()
    a = fast.control(Setpoint(0, 0.0, 0.2, 1.0))
    b = slow.control(Setpoint(0, 0.0, 0.2, 1.0))
    assert [s.status for s in a.loops] == [s.status for s in b.loops]
    assert a.command.phi_in == pytest.approx(b.command.phi_in, abs=1e-12)
