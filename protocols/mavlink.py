"""Sans-IO helpers over pymavlink's generated MAVLink 2 dialect (``pymavlink.dialects.v20.common``).

No sockets, no clocks, nothing from ``flightctl`` or ``sitl``: bytes in, typed messages out.

What lives here
---------------

* The codec: :func:`new_codec` builds a ``MAVLink(file=None)`` instance (MAVLink 2, robust parsing);
  :func:`parse_datagram` decodes one UDP datagram into messages, never raising. Each UDP datagram
  carries whole frames, so the parser is reset at every datagram: a truncated or forged frame in one
  datagram cannot swallow the frames of the next (pymavlink would otherwise keep waiting for the
  ``len`` bytes a garbage header announced).
* PX4's ``custom_mode`` layout, which MAVSDK decodes for every non-ArduPilot autopilot, generic
  included (``MAVSDK:cpp/src/mavsdk/core/px4_custom_mode.hpp``): ``main << 16 | sub << 24``;
  :class:`Px4Main`, :class:`Px4AutoSub`, :func:`encode_custom_mode`, :func:`decode_custom_mode`,
  :data:`MODE_NAMES`.
* Frame conversions between flightctl's paper frame and NED. NED exists only at this boundary.
  (:func:`wrap_pi` and :func:`euler_to_quaternion` are :mod:`protocols.units`', re-exported here.)

Frames
------

Paper/world frame (``flightctl.messages``): x forward, y left, z up, origin at the take-off point,
yaw 0 at take-off. Attitude (phi, theta, psi): positive theta moves the vehicle to +x (nose down),
positive phi moves it to +y (left side down), psi counter-clockwise seen from above.

MAVLink local NED: x north = forward at take-off, y east = right, z down. Aerospace attitude:
roll > 0 right side down, pitch > 0 nose up, yaw > 0 clockwise seen from above. Hence::

    x_ned = x        y_ned = -y        z_ned = -z          (positions and velocities)
    roll  = -phi     pitch = -theta    yaw   = -psi        (attitude and rates)

Every map is its own inverse. The AR.Drone's own navdata uses the aerospace signs (see
``flightctl/links/ardrone.py``), so ATTITUDE shows the same signs as the drone's own app would.

Geodetic positions (GLOBAL_POSITION_INT, HOME_POSITION) come from a configured home (lat, lon, alt
AMSL) plus the local NED offset on a flat earth (WGS-84 equatorial radius), plenty for the tens of
metres an AR.Drone covers.
"""

from __future__ import annotations

import math
from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink2

from protocols.units import euler_to_quaternion, wrap_pi

__all__ = [
    "MODE_NAMES",
    "Px4AutoSub",
    "Px4Main",
    "decode_custom_mode",
    "encode_custom_mode",
    "euler_to_quaternion",
    "local_ned_to_global",
    "mavlink2",
    "mode_from_name",
    "mode_name",
    "ned_to_paper_attitude",
    "ned_to_paper_vector",
    "new_codec",
    "paper_to_ned_attitude",
    "paper_to_ned_vector",
    "parse_datagram",
    "wrap_pi",
]

EARTH_RADIUS_M = 6378137.0

# ---------------------------------------------------------------------------------------------------
# codec


def new_codec(src_system: int = 1, src_component: int = 1) -> mavlink2.MAVLink:
    """A MAVLink 2 encoder/decoder with no file attached and robust parsing on.

    Encode with ``msg.pack(codec)`` (``codec.<name>_encode(...)`` builds ``msg``).
    """
    codec = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    codec.robust_parsing = True
    return codec


def parse_datagram(codec: mavlink2.MAVLink, data: bytes) -> tuple[list[mavlink2.MAVLink_message], int]:
    """Decode every frame of one datagram. Returns (messages, number of bad frames/garbage runs).

    Never raises: undecodable input is counted, not propagated. The parser buffer is reset first and
    after, because a datagram never continues the previous one.
    """
    _reset(codec)
    good: list[mavlink2.MAVLink_message] = []
    bad = 0
    try:
        msgs = codec.parse_buffer(data) or []
    except Exception:  # a decoder bug must not take the vehicle down; the frame is just dropped
        msgs = []
        bad += 1
    for m in msgs:
        if isinstance(m, mavlink2.MAVLink_bad_data) or m.get_type() == "BAD_DATA":
            bad += 1
        else:
            good.append(m)
    if codec.buf_len() > 0:  # a truncated frame at the end of the datagram
        bad += 1
    _reset(codec)
    return good, bad


def _reset(codec: mavlink2.MAVLink) -> None:
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = mavlink2.HEADER_LEN_V1 + 2
    codec.have_prefix_error = False


# ---------------------------------------------------------------------------------------------------
# PX4 custom_mode layout


class Px4Main(IntEnum):
    """PX4 main modes (``px4_custom_mode.h`` PX4_CUSTOM_MAIN_MODE_*)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSub(IntEnum):
    """PX4 AUTO sub modes (PX4_CUSTOM_SUB_MODE_AUTO_*)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 layout: ``main << 16 | sub << 24`` (the low 16 bits are reserved and zero)."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"mode out of range: main={main} sub={sub}")
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`encode_custom_mode`: (main, sub)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


MODE_NAMES: dict[tuple[int, int], str] = {
    (Px4Main.MANUAL, 0): "MANUAL",
    (Px4Main.ALTCTL, 0): "ALTCTL",
    (Px4Main.POSCTL, 0): "POSCTL",
    (Px4Main.AUTO, Px4AutoSub.READY): "AUTO.READY",
    (Px4Main.AUTO, Px4AutoSub.TAKEOFF): "AUTO.TAKEOFF",
    (Px4Main.AUTO, Px4AutoSub.LOITER): "AUTO.LOITER",
    (Px4Main.AUTO, Px4AutoSub.MISSION): "AUTO.MISSION",
    (Px4Main.AUTO, Px4AutoSub.RTL): "AUTO.RTL",
    (Px4Main.AUTO, Px4AutoSub.LAND): "AUTO.LAND",
    (Px4Main.ACRO, 0): "ACRO",
    (Px4Main.OFFBOARD, 0): "OFFBOARD",
    (Px4Main.STABILIZED, 0): "STABILIZED",
}
_MODES_BY_NAME = {v: k for k, v in MODE_NAMES.items()}


def mode_name(main: int, sub: int = 0) -> str:
    """'AUTO.LOITER' etc.; unknown pairs as 'MODE(main,sub)'."""
    return MODE_NAMES.get((main, sub), f"MODE({main},{sub})")


def mode_from_name(name: str) -> tuple[int, int]:
    """(main, sub) for a PX4 mode name ('POSCTL', 'AUTO.LAND', ...); KeyError when unknown."""
    main, sub = _MODES_BY_NAME[name.upper()]
    return int(main), int(sub)


# ---------------------------------------------------------------------------------------------------
# frames


def paper_to_ned_vector(v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Position or velocity: paper (fwd, left, up) -> NED (north=fwd, east=right, down)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def ned_to_paper_vector(v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Inverse of :func:`paper_to_ned_vector` (the same map)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def paper_to_ned_attitude(att: tuple[float, float, float]) -> tuple[float, float, float]:
    """(phi, theta, psi) paper -> (roll, pitch, yaw) NED/aerospace, yaw wrapped into [-pi, pi)."""
    return (-float(att[0]), -float(att[1]), wrap_pi(-float(att[2])))


def ned_to_paper_attitude(att: tuple[float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) NED -> (phi, theta, psi) paper, psi wrapped into [-pi, pi)."""
    return (-float(att[0]), -float(att[1]), wrap_pi(-float(att[2])))


def local_ned_to_global(
    ned: tuple[float, float, float], home: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Local NED offset [m] from home (lat deg, lon deg, alt m AMSL) -> (lat deg, lon deg, alt m AMSL)."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(ned[0] / EARTH_RADIUS_M)
    coslat = max(math.cos(math.radians(lat0)), 1e-9)
    lon = lon0 + math.degrees(ned[1] / (EARTH_RADIUS_M * coslat))
    return lat, lon, alt0 - ned[2]
