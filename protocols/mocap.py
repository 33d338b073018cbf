"""External position over MAVLink (motion capture, vision, a companion computer's odometry). Sans-IO.

Three messages carry a position, as PX4 and ArduPilot take them:

* ``ODOMETRY``: ``frame_id`` names the frame of x, y, z (below); ``pose_covariance`` (the upper triangle
  of the 6x6 pose covariance, row-major; x, y, z variances at indices 0, 6, 11; NaN first = unknown);
  ``quality`` (-1 = the odometry has failed: rejected; 0 = unknown; 1..100 scales the source's default
  std by 100 / quality when no covariance is sent); ``time_usec``.
* ``VISION_POSITION_ESTIMATE``: local NED, ``covariance`` as above, ``usec``.
* ``ATT_POS_MOCAP``: local NED, quaternion ``q``, ``covariance`` as above, ``time_usec``.

Frames (the paper frame is x forward, y left, z up; the source frame's north/forward axis is the paper's
x axis, so a mocap is set up with its x axis along the vehicle's forward at take-off)::

    LOCAL_NED (1), LOCAL_FRD (20), MOCAP_NED (14), VISION_NED (16), ESTIM_NED (18)  (x, -y, -z)
    LOCAL_ENU (4), MOCAP_ENU (15), VISION_ENU (17), ESTIM_ENU (19)                  (n, -e, u) of (e, n, u)
    LOCAL_FLU (21)                                                                  unchanged

(14-19 are the older frame ids that bridges still send; MAVLink now lists them as reserved.) Any other
frame is rejected (``frame``).

:func:`decode_position` turns one message into a :class:`PositionFix` (or None when the message carries no
position), raising :class:`MocapRejectError` for a message that must not be used. :class:`MocapStream`
takes the fixes with their local receive time and accepts or rejects them (non-finite, stale,
out-of-order, from the future), maps the message's own time onto the local clock and keeps the health
counts. :func:`encode_odometry` is the other direction (the SITL's mocap bridge).

Time sync (``clock``): the message's timestamp is mapped to the local monotonic clock so that its age
is the time since the pose was *measured*, not since it arrived:

* ``monotonic``: the sender stamps with this machine's monotonic clock (the SITL, a bridge on the same
  computer): local time = message time.
* ``wall``: the sender stamps with Unix time (a ROS bridge on a computer synchronised by NTP/PTP):
  local time = message time - (wall now - monotonic now).
* ``offset``: unrelated clocks: local time = message time + offset, the offset being the smallest
  (receive - message) time over the last :attr:`MocapConfig.offset_window` messages minus the
  configured one-way ``latency`` (the least delayed message is assumed to have taken ``latency``);
  a drift between the two clocks is followed by the sliding window.
* ``auto`` (default): decided at the first message: ``monotonic`` when its time is within 5 s of the
  local monotonic clock, else ``wall`` when within 5 s of Unix time, else ``offset``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from protocols.mavlink import mavlink2
from protocols.units import (
    enu_to_paper,
    enu_yaw_to_ned,
    ned_euler_to_paper,
    ned_to_paper,
    paper_euler_to_ned,
    paper_to_ned,
    unit_quaternion_to_euler,
)

__all__ = [
    "CLOCKS",
    "ENU_FRAMES",
    "FLU_FRAMES",
    "MESSAGES",
    "NED_FRAMES",
    "REJECT_REASONS",
    "AcceptedFix",
    "MocapConfig",
    "MocapRejectError",
    "MocapStream",
    "PositionFix",
    "decode_position",
    "encode_odometry",
]

MESSAGES = ("ODOMETRY", "VISION_POSITION_ESTIMATE", "ATT_POS_MOCAP")
NED_FRAMES = frozenset({1, 20, 14, 16, 18})
ENU_FRAMES = frozenset({4, 15, 17, 19})
FLU_FRAMES = frozenset({21})
CLOCKS = ("auto", "monotonic", "wall", "offset")
REJECT_REASONS = ("non_finite", "frame", "failed", "stale", "out_of_order", "future")
_AUTO_WINDOW_S = 5.0


class MocapRejectError(ValueError):
    """A position message that must not be used; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class PositionFix:
    """One decoded position, paper frame.

    t_source_us: the message's own timestamp [us, the sender's clock]; position [m];
    sigma: per-axis std [m] from the message's covariance, or None (not sent); quality: ODOMETRY's
    (0 = unknown, also for the other messages); yaw: [rad, paper sign] or None; frame: MAV_FRAME id.
    """

    kind: str
    t_source_us: int
    position: tuple[float, float, float]
    sigma: tuple[float, float, float] | None = None
    quality: int = 0
    yaw: float | None = None
    frame: int = 1
    reset_counter: int = 0


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def _sigma(cov: Sequence[float] | None, enu: bool) -> tuple[float, float, float] | None:
    """The x, y, z std of a 21-entry upper-triangle covariance (paper axes), or None when not sent."""
    if cov is None or len(cov) < 12:
        return None
    vx, vy, vz = float(cov[0]), float(cov[6]), float(cov[11])
    if not (_finite(vx, vy, vz) and vx > 0.0 and vy > 0.0 and vz > 0.0):
        return None
    if enu:  # paper x is ENU y (north)
        vx, vy = vy, vx
    return (math.sqrt(vx), math.sqrt(vy), math.sqrt(vz))


def _quat_yaw_ned(q: Sequence[float]) -> float | None:
    w, x, y, z = (float(c) for c in q[:4])
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        return None
    return unit_quaternion_to_euler(w / n, x / n, y / n, z / n)[2]


def decode_position(msg: Any) -> PositionFix | None:
    """A pymavlink message -> :class:`PositionFix` (None: not one of :data:`MESSAGES`).

    Raises :class:`MocapRejectError` (``non_finite``, ``frame``, ``failed``) for a message that must not be used."""
    kind = msg.get_type()
    if kind not in MESSAGES:
        return None
    x, y, z = float(msg.x), float(msg.y), float(msg.z)
    if not _finite(x, y, z):
        raise MocapRejectError("non_finite", f"{kind} position ({x}, {y}, {z})")
    if kind == "ODOMETRY":
        frame = int(msg.frame_id)
        quality = int(getattr(msg, "quality", 0))
        if quality < 0:
            raise MocapRejectError("failed", f"ODOMETRY quality {quality} (odometry failed)")
        yaw_ned = _quat_yaw_ned(msg.q)
        if frame in NED_FRAMES:
            pos, enu = ned_to_paper((x, y, z)), False
        elif frame in ENU_FRAMES:
            # the quaternion of an ENU frame gives an ENU heading (counter-clockwise from east)
            pos, enu = enu_to_paper((x, y, z)), True
            yaw_ned = None if yaw_ned is None else enu_yaw_to_ned(yaw_ned)
        elif frame in FLU_FRAMES:
            pos, enu = (x, y, z), False
            yaw_ned = None if yaw_ned is None else -yaw_ned
        else:
            raise MocapRejectError("frame", f"ODOMETRY frame_id {frame} is not a local NED/ENU/FRD/FLU frame")
        yaw = None if yaw_ned is None else ned_euler_to_paper(0.0, 0.0, yaw_ned)[2]
        return PositionFix(kind, int(msg.time_usec), pos, _sigma(msg.pose_covariance, enu), quality, yaw, frame,
                           int(getattr(msg, "reset_counter", 0)))
    if kind == "VISION_POSITION_ESTIMATE":
        yaw_v = float(msg.yaw)
        cov = getattr(msg, "covariance", None)
        return PositionFix(kind, int(msg.usec), ned_to_paper((x, y, z)), _sigma(cov, False), 0,
                           -yaw_v if math.isfinite(yaw_v) else None, 1, int(getattr(msg, "reset_counter", 0)))
    yaw_m = _quat_yaw_ned(msg.q)
    cov = getattr(msg, "covariance", None)
    return PositionFix(kind, int(msg.time_usec), ned_to_paper((x, y, z)), _sigma(cov, False), 0,
                       None if yaw_m is None else -yaw_m, 1)


def encode_odometry(codec: mavlink2.MAVLink, t_us: int, position: Sequence[float],
                    attitude: Sequence[float] = (0.0, 0.0, 0.0), velocity: Sequence[float] | None = None,
                    sigma: float | None = None) -> bytes:
    """ODOMETRY in MAV_FRAME_LOCAL_NED (child MAV_FRAME_BODY_FRD) from a paper-frame pose, as a mocap
    bridge sends it: ``t_us`` the time the pose was measured, ``attitude`` (phi, theta, psi) [rad, paper
    signs], ``velocity`` [m/s, paper frame] or None (unknown: NaN), ``sigma`` the position std [m] (its
    square on the covariance diagonal) or None (unknown: NaN first entry)."""
    n = paper_to_ned(position)
    roll, pitch, yaw = paper_euler_to_ned(*attitude)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy]
    v = paper_to_ned(velocity) if velocity is not None else (math.nan,) * 3
    cov = [math.nan] * 21
    if sigma is not None:
        cov = [0.0] * 21
        var = float(sigma) ** 2
        for i in (0, 6, 11):
            cov[i] = var
        for i in (15, 18, 20):  # attitude: unknown (a large variance)
            cov[i] = 1.0
    vcov = [math.nan] * 21
    msg = codec.odometry_encode(int(t_us), 1, 12, n[0], n[1], n[2], q, v[0], v[1], v[2],
                                math.nan, math.nan, math.nan, cov, vcov, 0, 0, 100)
    return bytes(msg.pack(codec))


@dataclass(frozen=True, slots=True)
class MocapConfig:
    """How a stream is judged: ``sigma`` [m] the std used when a message sends none; ``max_age`` [s] older
    fixes are stale; ``max_future`` [s] a fix from further ahead than this is rejected; ``clock`` one of
    :data:`CLOCKS`; ``latency`` [s] the one-way delay assumed for the least delayed message (``offset``);
    ``gap`` [s] a pause between accepted fixes longer than this counts as a gap; ``yaw``: the accepted fixes
    carry the message's yaw (the heading it corrects); False: they carry none (a source whose heading is
    not to be trusted)."""

    sigma: float = 0.01
    max_age: float = 0.25
    max_future: float = 0.05
    clock: str = "auto"
    latency: float = 0.0
    offset_window: int = 200
    gap: float = 0.1
    yaw: bool = True

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"clock {self.clock!r} not one of {CLOCKS}")
        if not (self.sigma > 0.0 and math.isfinite(self.sigma)):
            raise ValueError(f"sigma {self.sigma} must be a positive number [m]")
        if not (self.max_age > 0.0 and self.latency >= 0.0 and self.gap > 0.0 and self.offset_window >= 1):
            raise ValueError("max_age and gap must be > 0, latency >= 0, offset_window >= 1")


@dataclass(frozen=True, slots=True)
class AcceptedFix:
    """A fix the stream accepted: paper-frame ``position`` [m], per-axis ``sigma`` [m] (resolved),
    ``t_local`` the local monotonic time [s] the pose was measured at, ``age`` [s] at its arrival, ``yaw``
    [rad, paper sign] the heading, or None (not sent, or the stream's ``yaw`` option is off)."""

    kind: str
    position: tuple[float, float, float]
    sigma: tuple[float, float, float]
    t_local: float
    age: float
    yaw: float | None = None


@dataclass
class MocapStream:
    """Accepts or rejects decoded fixes and keeps the stream's health. Pure: times come in as arguments
    (``recv`` the local monotonic receive time [s], ``wall`` the Unix time at that moment)."""

    cfg: MocapConfig = field(default_factory=MocapConfig)
    received: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r: 0 for r in REJECT_REASONS})
    gaps: int = 0
    max_gap_s: float = 0.0
    clock: str = ""
    last_age: float = math.nan
    last_recv: float = math.nan
    _last_src_us: int | None = None
    _offsets: deque[float] = field(default_factory=deque)
    _recent: deque[float] = field(default_factory=deque)
    _ages: deque[float] = field(default_factory=lambda: deque(maxlen=100))

    def reject(self, reason: str) -> None:
        """Count a message rejected before it became a fix (a :class:`MocapRejectError` from decoding)."""
        self.received += 1
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _to_local(self, t_src: float, recv: float, wall: float) -> float:
        if not self.clock:
            c = self.cfg.clock
            if c == "auto":
                c = ("monotonic" if abs(t_src - recv) < _AUTO_WINDOW_S
                     else "wall" if abs(t_src - wall) < _AUTO_WINDOW_S else "offset")
            self.clock = c
        if self.clock == "monotonic":
            return t_src
        if self.clock == "wall":
            return t_src - (wall - recv)
        off = self._offsets
        off.append(recv - t_src)
        while len(off) > self.cfg.offset_window:
            off.popleft()
        return t_src + min(off) - self.cfg.latency

    def offer(self, fix: PositionFix, recv: float, wall: float) -> AcceptedFix | None:
        """Accept ``fix`` received at local monotonic ``recv`` [s] (Unix ``wall``), or count why not."""
        self.received += 1
        p = fix.position
        s = fix.sigma
        if not _finite(p[0], p[1], p[2], float(fix.t_source_us)) or (s is not None and not _finite(*s)):
            self.rejected["non_finite"] += 1
            return None
        if self._last_src_us is not None and fix.t_source_us <= self._last_src_us:
            self.rejected["out_of_order"] += 1
            return None
        t_local = self._to_local(fix.t_source_us * 1e-6, recv, wall)
        age = recv - t_local
        if age > self.cfg.max_age:
            self.rejected["stale"] += 1
            return None
        if age < -self.cfg.max_future:
            self.rejected["future"] += 1
            return None
        self._last_src_us = fix.t_source_us
        if s is None:
            d = self.cfg.sigma * (100.0 / fix.quality if 0 < fix.quality <= 100 else 1.0)
            s = (d, d, d)
        if not math.isnan(self.last_recv):
            gap = recv - self.last_recv
            if gap > self.cfg.gap:
                self.gaps += 1
            self.max_gap_s = max(self.max_gap_s, gap)
        self.accepted += 1
        self.last_recv = recv
        self.last_age = max(0.0, age)
        self._ages.append(self.last_age)
        r = self._recent
        r.append(recv)
        while r and r[0] < recv - 1.0:
            r.popleft()
        return AcceptedFix(fix.kind, p, s, t_local, self.last_age, fix.yaw if self.cfg.yaw else None)

    def health(self, now: float) -> dict[str, Any]:
        """Rate [Hz, last second], age [s] of the last fix at arrival (and the median over the last
        100), time since the last fix [s], gaps, received/accepted/rejected counts, the clock used."""
        r = self._recent
        while r and r[0] < now - 1.0:
            r.popleft()
        ages = sorted(self._ages)
        return {
            "received": self.received,
            "accepted": self.accepted,
            "rejected": dict(self.rejected),
            "rate_hz": float(len(r)),
            "age_s": None if math.isnan(self.last_age) else round(self.last_age, 4),
            "age_p50_s": round(ages[len(ages) // 2], 4) if ages else None,
            "since_last_s": None if math.isnan(self.last_recv) else round(now - self.last_recv, 4),
            "gaps": self.gaps,
            "max_gap_s": round(self.max_gap_s, 4),
            "clock": self.clock or self.cfg.clock,
        }
