"""Property-based tests of the fuzzy feedforward compensator (flightctl.control.fuzzy)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from flightctl.control.fuzzy import FuzzyCompensator, FuzzyConfig

FIS = FuzzyCompensator()
GAINED = FuzzyCompensator(FuzzyConfig(gain=0.85, output_scale=0.6))

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
wide = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
mag = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)

SETTINGS = settings(max_examples=150, deadline=None)


@SETTINGS
@given(p=unit, r=unit)
def test_lookup_close_to_exact(p: float, r: float) -> None:
    assert abs(FIS.lookup(p, r) - FIS.normalized(p, r)) < 1e-3


@SETTINGS
@given(p=unit, r=unit)
def test_symmetries_exact(p: float, r: float) -> None:
    z = FIS.normalized(p, r)
    assert math.isclose(FIS.normalized(-p, r), z, abs_tol=1e-12)
    assert math.isclose(FIS.normalized(p, -r), z, abs_tol=1e-12)
    assert math.isclose(FIS.normalized(r, p), z, abs_tol=1e-12)


@SETTINGS
@given(p=unit, r=unit)
def test_symmetries_lookup(p: float, r: float) -> None:
    z = FIS.lookup(p, r)
    assert FIS.lookup(-p, r) == z
    assert FIS.lookup(p, -r) == z
    assert math.isclose(FIS.lookup(r, p), z, abs_tol=1e-12)


@SETTINGS
@given(p=wide, r=wide)
def test_bounded_and_clipped(p: float, r: float) -> None:
    raw = FIS.raw(p, r)
    assert -1.0 <= raw <= 1.0
    z = FIS.normalized(p, r)
    assert -1e-12 <= z <= 1.0 + 1e-12
    assert -1e-12 <= FIS.lookup(p, r) <= 1.0 + 1e-12
    pc = min(max(p, -1.0), 1.0)
    rc = min(max(r, -1.0), 1.0)
    assert z == FIS.normalized(pc, rc)


@SETTINGS
@given(a=mag, b=mag, sign=st.sampled_from([-1.0, 1.0]))
def test_monotone_along_axes(a: float, b: float, sign: float) -> None:
    lo, hi = sorted((a, b))
    assert FIS.normalized(sign * lo, 0.0) <= FIS.normalized(sign * hi, 0.0) + 1e-12
    assert FIS.normalized(0.0, sign * lo) <= FIS.normalized(0.0, sign * hi) + 1e-12


@SETTINGS
@given(
    ang=st.floats(min_value=0.0, max_value=2.0 * math.pi, allow_nan=False),
    a=mag,
    b=mag,
)
def test_monotone_along_rays(ang: float, a: float, b: float) -> None:
    # the compensation never decreases as the tilt grows in a fixed direction
    dx, dy = math.cos(ang), math.sin(ang)
    s = max(abs(dx), abs(dy))
    dx, dy = dx / s, dy / s
    lo, hi = sorted((a, b))
    assert FIS.normalized(lo * dx, lo * dy) <= FIS.normalized(hi * dx, hi * dy) + 1e-12


@SETTINGS
@given(p=unit, r=unit)
def test_level_is_the_minimum(p: float, r: float) -> None:
    assert FIS.normalized(p, r) >= FIS.normalized(0.0, 0.0) - 1e-12


@SETTINGS
@given(p=unit, r=unit)
def test_compensation_is_scaled_surface(p: float, r: float) -> None:
    assert math.isclose(GAINED.compensate(p, r), 0.51 * GAINED.lookup(p, r), abs_tol=1e-12)
    assert math.isclose(
        GAINED.compensate_exact(p, r), 0.51 * GAINED.normalized(p, r), abs_tol=1e-12
    )
    assert GAINED.compensate(p, r) >= -1e-12
