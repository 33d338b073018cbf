"""Autopilots of equal configuration values share what they derive from it (models, MPC matrices, FIS
arrays: read-only), each keeps its own state, and a flight is the same number for number either way."""

from dataclasses import replace

import numpy as np
import pytest

from flightctl.config import LOOPS
from flightctl.control import estimator, fuzzy, hybrid, mpc
from flightctl.control.hybrid import Autopilot
from flightctl.control.slots import SetupCache, value_key
from flightctl.messages import Setpoint
from flightctl.scenario import load_scenario
from flightctl.sim import build

SHARED_MPC = ("H", "Fx", "Fr", "k_N", "k_r", "c_phi", "c_gam", "Acon", "Hz", "_K_U", "_F_q", "_G2")
OWN_MPC = ("_l", "_u", "_qz", "_b2", "_w", "_z_unc", "_H_c", "_A_gen")


def config(controller: str = "hybrid"):
    cfg, plant, _ = build(load_scenario("setpoints"), controller)
    return cfg, plant


def test_value_key_tells_every_bit() -> None:
    assert value_key(0.0) != value_key(-0.0)
    assert value_key(float("nan")) == value_key(float("nan"))
    assert value_key(True) != value_key(1)
    assert value_key(np.array([1.0, 2.0])) != value_key(np.array([[1.0, 2.0]]))
    assert value_key({"a": 1.0, "b": (2, 3)}) == value_key({"b": (2, 3), "a": 1.0})
    with pytest.raises(TypeError):
        value_key(object())


def test_setup_cache_is_bounded_least_recently_used_out() -> None:
    c: SetupCache[int] = SetupCache(2)
    assert c.get("a", lambda: 1) == 1
    assert c.get("b", lambda: 2) == 2
    assert c.get("a", lambda: 10) == 1  # a hit, and "a" is the most recent now
    assert c.get("c", lambda: 3) == 3  # "b" goes
    assert len(c) == 2 and c.get("b", lambda: 20) == 20 and c.get("a", lambda: 30) == 30  # "b" took the place of "a"


def test_equal_configs_share_read_only_matrices_and_keep_their_own_state() -> None:
    cfg_a, _ = config()
    cfg_b, _ = config()  # read again: equal values, other objects
    assert cfg_a is not cfg_b
    a, b = Autopilot(cfg_a), Autopilot(cfg_b)
    for loop in LOOPS:
        ma, mb = a.mpcs[loop], b.mpcs[loop]
        assert a.models[loop] is b.models[loop]
        for name in ("A", "B", "C", "Cv"):
            assert not getattr(a.models[loop], name).flags.writeable
        for name in SHARED_MPC:
            arr = getattr(ma, name)
            assert arr is getattr(mb, name), name
            assert not arr.flags.writeable, name
        for name in OWN_MPC:
            x, y = getattr(ma, name), getattr(mb, name)
            assert x is not y and not np.shares_memory(x, y), name
            assert x.flags.writeable, name
        assert a.estimators[loop] is not b.estimators[loop]
        assert not np.shares_memory(a.estimators[loop].x, b.estimators[loop].x)
    assert a.models is not b.models  # each its own dict
    assert a.fis is not b.fis and a.fis._out_mf is b.fis._out_mf and not a.fis._out_mf.flags.writeable


def test_a_changed_value_builds_its_own_matrices() -> None:
    cfg, _ = config()
    other = replace(cfg, mpc={**cfg.mpc, "pitch": replace(cfg.mpc["pitch"], Q=cfg.mpc["pitch"].Q * 2.0)})
    a, b = Autopilot(cfg), Autopilot(other)
    assert a.mpcs["pitch"].H is not b.mpcs["pitch"].H
    assert not np.array_equal(a.mpcs["pitch"].k_N, b.mpcs["pitch"].k_N)
    assert a.mpcs["roll"].H is b.mpcs["roll"].H  # the loops left alone still share
    slower = replace(cfg, T=cfg.T * 2.0)
    assert Autopilot(slower).models["pitch"] is not a.models["pitch"]


def fly_record(fly_linear, ap: Autopilot, plant, steps: int = 300) -> list[tuple[float, ...]]:
    out: list[tuple[float, ...]] = []
    fly_linear(ap, plant, lambda k: Setpoint(k * 10_000, 1.0, -0.5, 1.3), steps, 0.4,
               lambda res, pl: out.append((res.command.theta_in, res.command.phi_in, res.command.v_z_in,
                                           *pl.truth().position)))
    return out


@pytest.mark.parametrize("controller", ["hybrid", "mpc"])
def test_a_flight_is_the_same_built_fresh_or_from_the_cache(fly_linear, controller) -> None:
    mpc._SETUPS.clear()
    hybrid._MODELS.clear()
    fuzzy._INFERENCE_CACHE.clear()
    estimator._DESIGNS.clear()
    cfg, plant = config(controller)
    fresh = fly_record(fly_linear, Autopilot(cfg), plant)
    first = Autopilot(cfg)  # cached now; a flight of another instance in between must not leak into it
    cfg2, plant2 = config(controller)
    other = Autopilot(cfg2)
    fly_record(fly_linear, other, plant2, 150)
    cfg3, plant3 = config(controller)
    assert fly_record(fly_linear, first, plant3) == fresh
    assert mpc._SETUPS.hits >= 3 and hybrid._MODELS.hits >= 2 and estimator._DESIGNS.hits >= 3


def test_osqp_instances_have_their_own_solver() -> None:
    cfg, _ = config("mpc")
    cfg = replace(cfg, mpc={loop: replace(m, solver="osqp") for loop, m in cfg.mpc.items()})
    a, b = Autopilot(cfg), Autopilot(cfg)
    for loop in LOOPS:
        assert a.mpcs[loop]._solver is not b.mpcs[loop]._solver
        assert a.mpcs[loop].H is b.mpcs[loop].H


@pytest.mark.parametrize("disturbance", [False, True])
def test_equal_estimator_configs_share_the_filter_and_a_changed_one_does_not(disturbance: bool) -> None:
    cfg, _ = config()
    models = Autopilot(cfg).models
    estimator._DESIGNS.clear()
    for loop in LOOPS:
        m = models[loop]
        fresh = estimator._FilterDesign(m, cfg.estimator, disturbance)  # built without the cache
        a = estimator.LoopEstimator(m, cfg.estimator, disturbance)
        b = estimator.LoopEstimator(m, replace(cfg.estimator), disturbance)  # equal values, another object
        for name, want in (("L", fresh.L), ("A", fresh.A), ("b", fresh.b), ("Cm", fresh.Cm), ("Qn", fresh.Qn),
                           ("Rn", fresh.Rn), ("update_matrix", fresh.F)):
            x, y = getattr(a, name), getattr(b, name)
            assert x is y, name
            assert np.array_equal(x, want) and x.tobytes() == want.tobytes(), name
            assert not x.flags.writeable, name
        assert a.x is not b.x and not np.shares_memory(a.x, b.x) and a.x.flags.writeable
        a.reset(1.0, 0.5)
        assert b.x.tolist() == [0.0] * b.nx  # the state is each one's own
        # the delay settings are no part of the filter: still shared
        c = estimator.LoopEstimator(m, replace(cfg.estimator, delay_compensation=True, max_delay=0.3), disturbance)
        assert c.L is a.L
        # a changed noise value builds its own filter
        d = estimator.LoopEstimator(m, replace(cfg.estimator, sigma_p=cfg.estimator.sigma_p * 2.0), disturbance)
        assert d.L is not a.L and not np.array_equal(d.L, a.L)
        if disturbance:
            e = estimator.LoopEstimator(m, replace(cfg.estimator, sigma_d=cfg.estimator.sigma_d * 2.0), True)
            assert e.L is not a.L and not np.array_equal(e.L, a.L)
        else:  # sigma_d drives only the disturbance state: without it, the same filter
            assert estimator.LoopEstimator(m, replace(cfg.estimator, sigma_d=1.0), False).L is a.L
    assert estimator._DESIGNS.hits >= 2 * len(LOOPS) and estimator._DESIGNS.misses >= 2 * len(LOOPS)
    # the other flag is another filter
    assert estimator.LoopEstimator(models["pitch"], cfg.estimator, not disturbance).nx != \
        estimator.LoopEstimator(models["pitch"], cfg.estimator, disturbance).nx


def test_equal_configs_share_the_stacked_check_and_a_changed_one_does_not() -> None:
    from flightctl.control import batched

    batched._STACKED.clear()
    cfg, _ = config()
    a, b = Autopilot(cfg), Autopilot(config()[0])
    sa, sb = a._shortcut, b._shortcut
    assert sa is not None and sb is not None and sa is not sb
    fresh = batched._StackedCheck(sa.mpcs)  # built without the cache: the same values
    for name, want in (("_G", fresh.G), ("_b", fresh.b), ("_segments", fresh.segments), ("_r_lo", fresh.r_lo),
                       ("_r_hi", fresh.r_hi)):
        x = getattr(sa, name)
        assert x is getattr(sb, name), name
        assert x.tobytes() == want.tobytes() and not x.flags.writeable, name
    assert sa._W is not sb._W and not np.shares_memory(sa._W, sb._W)  # each its own vector
    assert batched._STACKED.hits >= 1
    other = replace(cfg, mpc={**cfg.mpc, "roll": replace(cfg.mpc["roll"], p_max=cfg.mpc["roll"].p_max - 0.5)})
    c = Autopilot(other)
    assert c._shortcut is not None and c._shortcut._G is not sa._G and c._shortcut._r_hi.tolist() != sa._r_hi.tolist()


def test_a_remembered_key_is_the_value_key_and_only_for_that_object() -> None:
    from flightctl.control.slots import known_key, remember_key

    cfg, _ = config()
    m = Autopilot(cfg).models["pitch"]  # remembered when the loop models were built
    assert known_key(m) == value_key(m) and known_key(m) is known_key(m)
    twin = replace(m)  # an equal value, another object: worked out, the same key
    assert known_key(twin) == value_key(m)
    other = replace(m, T=m.T * 2.0)
    assert remember_key(other) == value_key(other) != value_key(m) and known_key(other) == value_key(other)
