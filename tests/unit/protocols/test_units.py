"""protocols.units: wrap-to-pi, quaternion <-> Euler, climb rate <-> thrust (known values and round trips)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.units import (
    climb_rate_to_thrust,
    euler_to_quaternion,
    quaternion_to_euler,
    thrust_to_climb_rate,
    unit_quaternion_to_euler,
    wrap_pi,
)

ANGLE = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@pytest.mark.parametrize(
    ("a", "want"),
    [(0.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (math.pi, -math.pi), (-math.pi, -math.pi),
     (3 * math.pi / 2, -math.pi / 2), (-3 * math.pi / 2, math.pi / 2), (2 * math.pi + 0.5, 0.5),
     (-7 * math.pi + 0.25, -math.pi + 0.25)],
)
def test_wrap_pi_known_values(a: float, want: float) -> None:
    assert wrap_pi(a) == pytest.approx(want, abs=1e-12)


@given(ANGLE)
def test_wrap_pi_range_and_same_angle(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9) and math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_wrap_pi_is_the_expression_the_plants_used() -> None:
    for a in (0.1, -3.3, 7.9, 1e3, -2.5e3, math.pi, -math.pi):
        assert wrap_pi(a) == (a + math.pi) % (2 * math.pi) - math.pi  # bit for bit


@pytest.mark.parametrize(
    ("rpy", "q"),
    [
        ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        ((0.0, 0.0, math.pi / 2), (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))),  # yaw 90 deg about z
        ((math.pi / 2, 0.0, 0.0), (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)),  # roll about x
        ((0.0, math.pi / 2, 0.0), (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)),  # pitch about y
        ((0.0, 0.0, math.pi), (0.0, 0.0, 0.0, 1.0)),
    ],
)
def test_euler_quaternion_known_values(rpy: tuple[float, float, float], q: tuple[float, ...]) -> None:
    assert euler_to_quaternion(*rpy) == pytest.approx(q, abs=1e-12)
    if abs(rpy[1]) < math.pi / 2:  # away from gimbal lock the angles come back
        assert quaternion_to_euler(q) == pytest.approx(rpy, abs=1e-12)


def test_zyx_order() -> None:
    """Yaw first, then pitch, then roll: the body x axis of (roll, 30 deg pitch, 90 deg yaw) points east
    and down whatever the roll."""
    w, x, y, z = euler_to_quaternion(0.7, math.radians(30), math.pi / 2)
    body_x = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))  # first column of R
    assert body_x == pytest.approx((0.0, math.cos(math.radians(30)), -math.sin(math.radians(30))), abs=1e-12)


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_euler_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = euler_to_quaternion(roll, pitch, yaw)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0, abs=1e-12)
    r, p, y = quaternion_to_euler(q)
    assert p == pytest.approx(pitch, abs=1e-9)
    assert wrap_pi(r - roll) == pytest.approx(0.0, abs=1e-9)
    assert wrap_pi(y - yaw) == pytest.approx(0.0, abs=1e-9)


@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.01, 100.0))
def test_quaternion_to_euler_normalizes(w: float, x: float, y: float, z: float, k: float) -> None:
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-3:
        return
    a = quaternion_to_euler((w, x, y, z))
    b = quaternion_to_euler((k * w, k * x, k * y, k * z))
    # the same rotation (at pitch +-pi/2 roll and yaw are not unique, so compare rotations, not angles)
    qa, qb = euler_to_quaternion(*a), euler_to_quaternion(*b)
    assert abs(sum(i * j for i, j in zip(qa, qb, strict=True))) == pytest.approx(1.0, abs=1e-9)
    assert unit_quaternion_to_euler(w / n, x / n, y / n, z / n) == a


def test_unit_quaternion_to_euler_is_the_6dof_plants_arithmetic() -> None:
    """The 6-DOF plant's truth attitude comes from here: pitch = asin(-R20), R20 = 2 (xz - wy), so a
    level attitude with x = y = 0 gives -0.0 (the plant's bits, kept)."""
    assert math.copysign(1.0, unit_quaternion_to_euler(1.0, 0.0, 0.0, 0.0)[1]) == -1.0
    w, x, y, z = 0.9, 0.1, -0.3, 0.2
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    r20 = 2.0 * (x * z - w * y)
    want = (math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)), math.asin(max(-1.0, min(1.0, -r20))),
            math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))
    assert unit_quaternion_to_euler(w, x, y, z) == want


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0)])
def test_quaternion_to_euler_rejects_non_rotations(q: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="not a rotation quaternion"):
        quaternion_to_euler(q)


@pytest.mark.parametrize(
    ("v_z", "thrust"),
    [(0.0, 0.5), (2.5, 1.0), (1.25, 0.75), (-1.5, 0.0), (-0.75, 0.25), (9.0, 1.0), (-9.0, 0.0),
     (math.nan, 0.5), (math.inf, 0.5), (-math.inf, 0.5)],
)
def test_climb_rate_to_thrust_known_values(v_z: float, thrust: float) -> None:
    assert climb_rate_to_thrust(v_z) == thrust


@pytest.mark.parametrize(
    ("thrust", "v_z"),
    [(0.5, 0.0), (1.0, 2.5), (0.75, 1.25), (0.0, -1.5), (0.25, -0.75), (2.0, 2.5), (-1.0, -1.5), (math.nan, 0.0)],
)
def test_thrust_to_climb_rate_known_values(thrust: float, v_z: float) -> None:
    assert thrust_to_climb_rate(thrust) == v_z


@given(st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(-1.0, 1.0))
def test_climb_rate_thrust_round_trip(climb_max: float, descent_max: float, frac: float) -> None:
    v_z = frac * (climb_max if frac >= 0 else descent_max)
    t = climb_rate_to_thrust(v_z, climb_max, descent_max)
    assert 0.0 <= t <= 1.0
    assert thrust_to_climb_rate(t, climb_max, descent_max) == pytest.approx(v_z, abs=1e-12)
    assert climb_rate_to_thrust(thrust_to_climb_rate(t, climb_max, descent_max), climb_max, descent_max) == (
        pytest.approx(t, abs=1e-12))
