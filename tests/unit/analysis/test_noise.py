"""Noise-rejection study (Sec. VII): exact Lyapunov gains, simulation harnesses, study JSON."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from flightctl.analysis.noise import (
    ENTRIES,
    LYAPUNOV_TOL_DB,
    LoopSetup,
    exact_gains,
    fis_gain,
    fuzzy_from_config,
    make_controller,
    noise_study,
    observer_loop,
    pd_loop,
    position_only,
    read_setups,
    simulate,
    simulate_batch,
    state_feedback_loop,
)
from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.control.estimator import LoopEstimator
from flightctl.report import json_safe


@pytest.fixture(scope="module")
def setups() -> dict[str, LoopSetup]:
    return read_setups()


@pytest.fixture(scope="module")
def small_study() -> tuple[dict[str, Any], str]:
    return noise_study(powers=(1e-3, 1e-1), n_steps=1500, replicas=8, mpc_steps=600, burn_in=300,
                       mpc_burn_in=100, probe_powers=(10.0,), probe_steps=300, fis_samples=2000)


@pytest.mark.parametrize("entry", ENTRIES)
@pytest.mark.parametrize("loop", LOOPS)
def test_simulated_unconstrained_mpc_matches_lyapunov(setups: dict[str, LoopSetup], loop: str,
                                                      entry: str) -> None:
    st = setups[loop]
    if entry == "input":
        exact = state_feedback_loop(st.model, st.k_N).gain_db()
    else:
        exact = observer_loop(st.model, st.k_N, position_only(st.estimator), entry).gain_db()
    sim = simulate_batch(st, "mpc_unconstrained", entry, math.sqrt(1e-2), 6000, 1500, 11, 64)
    assert abs(sim.gn_db - exact) <= LYAPUNOV_TOL_DB, (loop, entry, sim.gn_db, exact)


@pytest.mark.parametrize("loop", LOOPS)
def test_simulated_pd_matches_lyapunov_when_unclipped(setups: dict[str, LoopSetup],
                                                       loop: str) -> None:
    st = setups[loop]
    exact = pd_loop(st.model, st.pd, "input").gain_db()
    # the paper's vertical PD has a pole at z = 0.999 (1000-step correlation): long runs
    sim = simulate_batch(st, "pd", "input", 0.01, 20000, 3000, 5, 64)
    assert sim.bound_active_frac == 0.0
    assert abs(sim.gn_db - exact) <= LYAPUNOV_TOL_DB, (loop, sim.gn_db, exact)


def test_gain_is_power_independent_for_linear_loops(setups: dict[str, LoopSetup]) -> None:
    """Same noise shape scaled: a linear loop's G_n is identical at any power."""
    st = setups["roll"]
    lo = simulate_batch(st, "mpc_unconstrained", "input", 1e-3, 800, 0, 3, 4)
    hi = simulate_batch(st, "mpc_unconstrained", "input", 1e2, 800, 0, 3, 4)
    assert hi.gn_db == pytest.approx(lo.gn_db, abs=1e-9)


def test_batch_and_scalar_harness_agree(setups: dict[str, LoopSetup]) -> None:
    """replicas=1 draws the scalar harness's noise; PDController and its state space agree."""
    for loop in LOOPS:
        st = setups[loop]
        for entry in ENTRIES:
            b = simulate_batch(st, "pd", entry, 0.05, 1500, 100, 7, 1)
            s = simulate(st.model, make_controller(st, "pd", entry), entry, 0.05, 1500, 100, 7)
            assert b.gn_db == pytest.approx(s.gn_db, abs=1e-6), (loop, entry)
            assert b.bound_active_frac == pytest.approx(s.bound_active_frac)
        b = simulate_batch(st, "mpc_unconstrained", "input", 0.05, 1500, 100, 7, 1)
        s = simulate(st.model, make_controller(st, "mpc_unconstrained", "input"), "input", 0.05,
                     1500, 100, 7)
        assert b.gn_db == pytest.approx(s.gn_db, abs=1e-6), loop


def test_observer_loop_obeys_separation_principle(setups: dict[str, LoopSetup]) -> None:
    for loop in LOOPS:
        st = setups[loop]
        m = st.model
        est = position_only(st.estimator)
        L = LoopEstimator(m, est).L
        Cm = np.vstack([m.C, m.Cv])
        ctrl = np.linalg.eigvals(m.A - m.B @ st.k_N[None, :])
        obs = np.linalg.eigvals((np.eye(m.n) - L @ Cm) @ m.A)
        got = np.sort_complex(np.linalg.eigvals(observer_loop(m, st.k_N, est, "measurement").A))
        want = np.sort_complex(np.concatenate([ctrl, obs]))
        np.testing.assert_allclose(got, want, atol=1e-7)


def test_constrained_mpc_equals_unconstrained_when_bounds_inactive(
        setups: dict[str, LoopSetup]) -> None:
    st = setups["pitch"]
    for entry in ENTRIES:
        mpc = simulate(st.model, make_controller(st, "mpc", entry), entry, 0.01, 800, 100, 4)
        unc = simulate(st.model, make_controller(st, "mpc_unconstrained", entry), entry, 0.01,
                       800, 100, 4)
        assert mpc.bound_active_frac == 0.0
        assert mpc.fallbacks == 0
        assert mpc.gn_db == pytest.approx(unc.gn_db, abs=0.01), entry


def test_constrained_mpc_bounds_bite_at_huge_input_noise(setups: dict[str, LoopSetup]) -> None:
    """At power 10 rad^2 the pitch rate bound is active most of the time and G_n rises."""
    st = setups["pitch"]
    mpc = simulate(st.model, make_controller(st, "mpc", "input"), "input", math.sqrt(10.0),
                   1500, 300, 8)
    unc = simulate(st.model, make_controller(st, "mpc_unconstrained", "input"), "input",
                   math.sqrt(10.0), 1500, 300, 8)
    assert mpc.bound_active_frac > 0.5
    assert mpc.gn_db > unc.gn_db + 0.5


def test_fis_gain_follows_local_slope_when_tilted() -> None:
    fis, _ = fuzzy_from_config(load_toml(configs_dir() / "paper.toml"))
    h = 1e-3
    slope = (fis.normalized(0.5 + h, 0.0) - fis.normalized(0.5 - h, 0.0)) / (2 * h)
    g = fis_gain(fis, 1e-7, "pitch", (0.5, 0.0), 4000, 1)
    assert g["gn_db"] == pytest.approx(20 * math.log10(abs(slope)), abs=0.3)
    # at level attitude the surface is flat: the gain grows with the noise power
    lv = [fis_gain(fis, pw, "pitch", (0.0, 0.0), 4000, 1)["gn_db"] for pw in (1e-4, 1e-2, 1e-1)]
    assert lv[0] < lv[1] < lv[2]
    assert lv[0] < -30.0


def test_exact_gains_have_every_controller(setups: dict[str, LoopSetup]) -> None:
    st = setups["vertical"]
    ex = exact_gains(st, st.pd, st.pd)
    for entry in ENTRIES:
        assert ex[entry]["pd"] == pytest.approx(ex[entry]["pd_similar_settling"])
        assert math.isfinite(ex[entry]["mpc_unconstrained"])


def test_study_json_shape(small_study: tuple[dict[str, Any], str]) -> None:
    doc, text = small_study
    json.dumps(json_safe(doc))
    assert "G_n" in text
    assert set(doc["loops"]) == set(LOOPS)
    for loop in LOOPS:
        rows = doc["loops"][loop]
        assert [r["power"] for r in rows] == [1e-3, 1e-1]
        for r in rows:
            assert set(r["gn_db"]) == {"mpc", "pd", "fis"}
            assert math.isfinite(r["gn_db"]["mpc"]) and math.isfinite(r["gn_db"]["pd"])
            assert (r["gn_db"]["fis"] is None) == (loop == "vertical")
        for entry in ENTRIES:
            assert len(doc[entry]["loops"][loop]) == 2
            assert set(doc[entry]["exact_db"][loop]) >= {"mpc_unconstrained", "pd",
                                                          "pd_similar_settling"}
            assert doc["lyapunov_check"][entry][loop]["exact_db"] == pytest.approx(
                doc[entry]["exact_db"][loop]["mpc_unconstrained"])
            assert len(doc[entry]["mpc_high_power_probe"][loop]) == 1
    assert set(doc["fis"]["rows"]) >= {"pitch_level", "roll_level", "both_level"}


def test_study_pd_of_similar_settling_time(small_study: tuple[dict[str, Any], str]) -> None:
    doc, _ = small_study
    for key in ("pd_similar_settling", "pd_similar_settling_low_noise"):
        for loop in LOOPS:
            s = doc[key][loop]
            assert s["matched"], (key, loop)
            assert abs(s["ts_pd_s"] - s["ts_target_s"]) <= 0.05 * s["ts_target_s"] + 1e-9
            assert s["overshoot_pct"] <= s["overshoot_cap_pct"]
    # the least noise-amplifying matched PD is never noisier than the rescaled paper PD
    for loop in LOOPS:
        assert (doc["pd_similar_settling_low_noise"][loop]["nyquist_gain"]
                <= doc["pd_similar_settling"][loop]["nyquist_gain"] + 1e-9)


def test_study_mpc_equals_exact_when_bounds_inactive(
        small_study: tuple[dict[str, Any], str]) -> None:
    """The control-variate estimate is exact when no MPC bound is active."""
    doc, _ = small_study
    for entry in ENTRIES:
        for loop in LOOPS:
            for r in doc[entry]["loops"][loop]:
                if r["bound_active_frac"]["mpc"] == 0.0:
                    assert r["gn_db"]["mpc"] == pytest.approx(
                        doc[entry]["exact_db"][loop]["mpc_unconstrained"], abs=0.01)
