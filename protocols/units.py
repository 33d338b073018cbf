"""Angle and unit conversions shared by the links, the codecs and the simulated vehicles. Pure math.

Each conversion and its inverse sit side by side, once:

* :func:`wrap_pi`: an angle [rad] into [-pi, pi).
* :func:`euler_to_quaternion` / :func:`quaternion_to_euler` (and :func:`unit_quaternion_to_euler`,
  without the normalization, for a state that keeps its quaternion unit): Z-Y-X (yaw, then pitch,
  then roll) Euler angles (roll, pitch, yaw) [rad] <-> the rotation quaternion (w, x, y, z). The
  convention is the frame's own: NED/aerospace angles give MAVLink's quaternion, the paper frame's
  (FLU body) angles give the 6-DOF plant's.
* :func:`climb_rate_to_thrust` / :func:`thrust_to_climb_rate`: a climb rate [m/s, up] <->
  SET_ATTITUDE_TARGET ``thrust`` in ArduPilot's climb-rate convention (GUID_OPTIONS = 0): 0.5 = hold
  the altitude, 1 = climb at ``climb_max`` (WPNAV_SPEED_UP), 0 = descend at ``descent_max``
  (WPNAV_SPEED_DN), linear in between, clamped to [0, 1]; not finite = 0.5 (hold).
* :func:`ned_to_paper` / :func:`paper_to_ned` and :func:`enu_to_paper` / :func:`paper_to_enu`: a
  vector (position, velocity) between the paper frame (x forward, y left, z up) and a local NED or ENU
  frame whose north is the paper's x axis: NED (n, e, d) = (x, -y, -z), ENU (e, n, u) = (-y, x, z).
  :func:`ned_euler_to_paper` / :func:`paper_euler_to_ned`: attitude (roll, pitch, yaw) between
  MAVLink's aerospace signs and the paper's (each angle negated, the map MAVLink telemetry uses);
  :func:`enu_yaw_to_ned`: an ENU heading (counter-clockwise from east) as a NED yaw (clockwise from
  north).

The arithmetic is the one the simulated plants and vehicles have always used, operation for
operation: a refactor must not change a single bit of a simulation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = [
    "climb_rate_to_thrust",
    "enu_to_paper",
    "enu_yaw_to_ned",
    "euler_to_quaternion",
    "ned_euler_to_paper",
    "ned_to_paper",
    "paper_euler_to_ned",
    "paper_to_enu",
    "paper_to_ned",
    "quaternion_to_euler",
    "thrust_to_climb_rate",
    "unit_quaternion_to_euler",
    "wrap_pi",
]


def wrap_pi(angle: float) -> float:
    """Angle [rad] wrapped into [-pi, pi) (pi itself maps to -pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Z-Y-X Euler angles [rad] -> unit quaternion (w, x, y, z), e.g. NED angles -> ATTITUDE_QUATERNION."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def unit_quaternion_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """A unit quaternion (w, x, y, z) -> Z-Y-X Euler (roll, pitch, yaw) [rad], from the rotation
    matrix entries R21, R22, R20, R10, R00; pitch is clamped into [-pi/2, pi/2]. Not normalized:
    see :func:`quaternion_to_euler`."""
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r10 = 2.0 * (x * y + w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    return math.atan2(r21, r22), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r10, r00)


def quaternion_to_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z) -> Z-Y-X Euler (roll, pitch, yaw) [rad]; the inverse of
    :func:`euler_to_quaternion`. A non-unit quaternion is normalized first; ValueError when it is
    not finite or (nearly) zero."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"not a rotation quaternion: {tuple(q)}")
    return unit_quaternion_to_euler(w / n, x / n, y / n, z / n)


def climb_rate_to_thrust(v_z: float, climb_max: float = 2.5, descent_max: float = 1.5) -> float:
    """Climb rate ``v_z`` [m/s, up] -> SET_ATTITUDE_TARGET thrust (climb-rate convention, 0.5 = hold)."""
    if not math.isfinite(v_z):
        return 0.5
    t = 0.5 + 0.5 * v_z / (climb_max if v_z >= 0 else descent_max)
    return min(1.0, max(0.0, t))


def thrust_to_climb_rate(thrust: float, climb_max: float = 2.5, descent_max: float = 1.5) -> float:
    """SET_ATTITUDE_TARGET thrust (climb-rate convention) -> climb rate [m/s, up]; the inverse of
    :func:`climb_rate_to_thrust` inside [-descent_max, climb_max]."""
    t = min(1.0, max(0.0, float(thrust))) if math.isfinite(thrust) else 0.5
    if t >= 0.5:
        return (t - 0.5) * 2.0 * climb_max
    return -(0.5 - t) * 2.0 * descent_max


Vec3 = tuple[float, float, float]


def ned_to_paper(v: Sequence[float]) -> Vec3:
    """Local NED (north, east, down) -> paper frame (x = north, y = west/left, z = up); its own inverse."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def paper_to_ned(v: Sequence[float]) -> Vec3:
    """Paper frame -> local NED; the inverse of :func:`ned_to_paper` (the same map)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def enu_to_paper(v: Sequence[float]) -> Vec3:
    """Local ENU (east, north, up) -> paper frame (x = north, y = west/left, z = up)."""
    return (float(v[1]), -float(v[0]), float(v[2]))


def paper_to_enu(v: Sequence[float]) -> Vec3:
    """Paper frame -> local ENU; the inverse of :func:`enu_to_paper`."""
    return (-float(v[1]), float(v[0]), float(v[2]))


def ned_euler_to_paper(roll: float, pitch: float, yaw: float) -> Vec3:
    """Aerospace (NED) Euler angles -> the paper's (phi, theta, psi): each one negated (own inverse)."""
    return (-roll, -pitch, -yaw)


def paper_euler_to_ned(phi: float, theta: float, psi: float) -> Vec3:
    """The paper's (phi, theta, psi) -> aerospace (roll, pitch, yaw); the inverse of :func:`ned_euler_to_paper`."""
    return (-phi, -theta, -psi)


def enu_yaw_to_ned(yaw_enu: float) -> float:
    """An ENU heading [rad, counter-clockwise from east] -> NED yaw [rad, clockwise from north], wrapped."""
    return wrap_pi(math.pi / 2 - yaw_enu)
