"""ARX identification of the FIS (Sec. V-A): the estimator itself and the study."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from scipy import signal

from flightctl.analysis.fis_arx import ArxModel, arx_fit, fis_arx_study, fit_percent, multistep
from flightctl.report import json_safe


@pytest.fixture(scope="module")
def study() -> tuple[dict[str, Any], str]:
    return fis_arx_study(n_id=3000, n_val=3000)


def _simulate_true(a: list[float], bs: list[list[float]], nk: int, u: np.ndarray) -> np.ndarray:
    den = np.array([1.0, *a])
    y = np.zeros(u.shape[0])
    for j, b in enumerate(bs):
        num = np.concatenate((np.zeros(nk), b))
        L = max(num.size, den.size)
        y += signal.lfilter(np.pad(num, (0, L - num.size)), np.pad(den, (0, L - den.size)),
                            u[:, j])
    return y


def test_arx_recovers_a_known_mimo_system_exactly() -> None:
    rng = np.random.default_rng(0)
    u = rng.standard_normal((800, 2))
    a = [-1.5, 0.7]
    bs = [[0.5, 0.2], [-0.3, 0.1]]
    y = _simulate_true(a, bs, 1, u)
    mdl = arx_fit(y, u, 2, 2, 1)
    np.testing.assert_allclose(mdl.a, a, atol=1e-10)
    np.testing.assert_allclose(mdl.b, bs, atol=1e-10)
    assert mdl.stable
    np.testing.assert_allclose(np.sort(np.abs(mdl.poles)), np.sqrt(0.7) * np.ones(2), atol=1e-9)
    assert mdl.dc_gain(0) == pytest.approx(0.7 / 0.2)
    np.testing.assert_allclose(mdl.simulate(u), y, atol=1e-9)
    yp = mdl.predict(y, u)
    np.testing.assert_allclose(yp[2:], y[2:], atol=1e-9)
    assert fit_percent(y, mdl.simulate(u)) == pytest.approx(100.0)


@pytest.mark.parametrize("nk", (0, 1, 3))
def test_arx_recovers_siso_with_any_delay(nk: int) -> None:
    rng = np.random.default_rng(nk)
    u = rng.uniform(-1, 1, (500, 1))
    y = _simulate_true([-0.9], [[0.4]], nk, u)
    mdl = arx_fit(y, u[:, 0], 1, 1, nk)
    np.testing.assert_allclose(mdl.a, [-0.9], atol=1e-10)
    np.testing.assert_allclose(mdl.b, [[0.4]], atol=1e-10)


def test_arx_flags_an_unstable_model() -> None:
    assert not ArxModel(np.array([-2.1, 1.1]), np.array([[1.0]]), 1).stable


def test_fit_percent_extremes() -> None:
    y = np.sin(np.linspace(0, 10, 200))
    assert fit_percent(y, y) == pytest.approx(100.0)
    assert fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0)


def test_multistep_is_seeded_and_bounded() -> None:
    a = multistep(2000, np.random.default_rng(3))
    b = multistep(2000, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(a) <= 1.0)


def test_study_json_shape_and_stability(study: tuple[dict[str, Any], str]) -> None:
    doc, text = study
    json.dumps(json_safe(doc))
    assert "ARX" in text
    assert doc["all_identified_stable"]
    for variant, models in doc["models"].items():
        assert set(models) == {"G1_pitch_only", "G2_roll_only", "mimo"}, variant
        for name, e in models.items():
            md = e["model"]
            assert md["stable"] and max(md["pole_radius"]) < 1.0, (variant, name)
            assert len(md["poles"]) == 2
            assert {"identification_simulated", "validation_simulated",
                    "validation_noisy_simulated", "validation_one_step"} <= set(e["fit_pct"])
    assert doc["models"]["signed"]["mimo"]["structure"] == {"na": 2, "nb": 2, "nk": 1}
    assert doc["models"]["signed"]["G1_pitch_only"]["structure"] == {"na": 2, "nb": 1, "nk": 1}
    for g in ("G1", "G2"):
        assert doc["paper_models"][g]["stable"]


def test_study_signed_linear_model_cannot_fit_an_even_map(
        study: tuple[dict[str, Any], str]) -> None:
    """The FIS is even in each input: a linear model of the signed inputs explains ~nothing,
    the one-signed magnitudes do much better."""
    doc, _ = study
    m = doc["models"]
    names = ("G1_pitch_only", "G2_roll_only", "mimo")
    signed = [m["signed_detrended"][n]["fit_pct"]["validation_simulated"] for n in names]
    magn = [m["abs_detrended"][n]["fit_pct"]["validation_simulated"] for n in names]
    assert max(signed) < 20.0
    assert np.mean(magn) > np.mean(signed) + 10.0
    for name in names:
        assert m["signed"][name]["fit_pct"]["validation_simulated"] < 20.0
        # the one-step fit is high through the autoregressive part alone
        assert m["signed"][name]["fit_pct"]["validation_one_step"] > 80.0
