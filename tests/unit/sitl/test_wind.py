"""Steady wind (``plant.wind``, m/s, paper frame) on both plants: direction, size, options, both 6-DOF paths."""

import math

import numpy as np
import pytest

from flightctl.config import configs_dir
from sitl.config import check_sitl_toml
from sitl.plant.linear import PLANT_OPTIONS, LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params

PHYS = configs_dir() / "ardrone2_physics.toml"
PAPER = configs_dir() / "paper.toml"
WIND = [0.8, -0.5, 0.0]


def _drift(plant, seconds: float, psi: float = 0.0) -> np.ndarray:
    """World velocity after ``seconds`` of level hover commands (nothing holds the vehicle in place)."""
    plant.reset((0.0, 0.0, 1.0))
    plant.psi = psi
    for _ in range(int(seconds / 0.01)):
        plant.step(0.0, 0.0, 0.0, 0.0, 0.01)
    return np.array(plant.truth().velocity)


@pytest.mark.parametrize("psi", [0.0, 1.1])
def test_linear_plant_drifts_with_the_wind_whatever_the_heading(psi):
    v = _drift(LinearPlant(load_params(PAPER, {"wind": WIND})), 20.0, psi)
    assert v == pytest.approx(WIND, abs=1e-3)  # the steady wind is the steady speed it adds
    calm = _drift(LinearPlant(load_params(PAPER)), 20.0, psi)
    assert np.allclose(calm, 0.0, atol=1e-12)


def test_linear_plant_vertical_wind_and_truth():
    pl = LinearPlant(load_params(PAPER, {"wind": [0.0, 0.0, -0.3], "crosscoupling": False}))
    v = _drift(pl, 20.0)
    assert v[2] == pytest.approx(-0.3, abs=1e-3)
    assert pl.truth().wind == pytest.approx((0.0, 0.0, -0.3))


def test_nonlinear_plant_wind_is_airspeed_in_drag_and_inflow():
    pl = NonlinearPlant(load_nonlinear_params(PHYS, PAPER, {"wind": WIND}), 0)
    v = _drift(pl, 20.0)
    # with the rotor H-force and the body drag on the airspeed, a level vehicle drifts at the wind
    assert v[:2] == pytest.approx(WIND[:2], abs=0.05)
    assert np.dot(v[:2], WIND[:2]) > 0.95 * np.dot(WIND[:2], WIND[:2])
    assert pl.truth().wind == pytest.approx(tuple(WIND))
    # the airspeed changes the rotors' inflow: the thrusts differ from calm hover at the same state
    calm = NonlinearPlant(load_nonlinear_params(PHYS, PAPER), 0)
    calm.reset((0.0, 0.0, 1.0))
    windy = NonlinearPlant(load_nonlinear_params(PHYS, PAPER, {"wind": [3.0, 0.0, 0.0]}), 0)
    windy.reset((0.0, 0.0, 1.0))
    calm.step(0.0, 0.0, 0.0, 0.0, 0.01)
    windy.step(0.0, 0.0, 0.0, 0.0, 0.01)
    assert windy.thrusts != calm.thrusts


def test_wind_on_both_nonlinear_paths_is_bit_identical(monkeypatch):
    from sitl.plant import nonlinear_kernel as nk

    pytest.importorskip("numba")
    opts = {"wind": [1.2, -0.7, 0.2], "turbulence_std": [0.2, 0.1, 0.05]}
    monkeypatch.delenv("SITL_NUMBA", raising=False)
    fast = NonlinearPlant(load_nonlinear_params(PHYS, PAPER, opts), 3)
    assert fast._kernel is not None and nk.compiled_advance() is not None
    monkeypatch.setenv("SITL_NUMBA", "0")
    plain = NonlinearPlant(load_nonlinear_params(PHYS, PAPER, opts), 3)
    assert plain._kernel is None

    def fly(pl):
        pl.reset((0.0, 0.0, 1.0))
        out = []
        for k in range(300):
            pl.step(0.2 * math.sin(0.05 * k), 0.2 * math.cos(0.04 * k), 0.3 * math.sin(0.03 * k), 0.1, 0.01)
            out.append((list(pl.s), pl.lam[:], pl.thrusts[:], pl.measure()))
        return out

    assert fly(fast) == fly(plain)


def test_wind_is_a_plant_option_checked_everywhere():
    assert "wind" in PLANT_OPTIONS
    check_sitl_toml({"plant": {"wind": WIND}}, "sitl.toml")  # no error
    for bad in ([1.0, 2.0], "east", [1.0, float("nan"), 0.0], [50.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="plant.wind"):
            load_params(PAPER, {"wind": bad})
        with pytest.raises(ValueError, match="plant.wind"):
            load_nonlinear_params(PHYS, PAPER, {"wind": bad})
    assert load_params(PAPER).wind == (0.0, 0.0, 0.0)
