"""The MAVLink mission microservice, sans-IO: upload, download, clear, set-current; missions and geofences.

:class:`MissionProtocol` holds the vehicle's mission (the MAVLink items as they came, and the
:class:`flightctl.runtime.plan.PlanStep` list they convert to) and its uploaded geofence (the items as
they came, and the :mod:`flightctl.geofence` zones they convert to), and runs the vehicle's side of
the protocol. Messages come in with :meth:`MissionProtocol.receive` (a decoded pymavlink message, the
time, its sender and address, the home and whether a mission is being flown); the timers run in
:meth:`MissionProtocol.tick`. Both return ``[(message, addr)]`` to send. What the runtime must do is
read with :meth:`MissionProtocol.take_events` (:class:`MissionUploaded`, :class:`MissionCleared`,
:class:`MissionSetCurrent`, :class:`FenceUploaded`, :class:`FenceCleared`). It holds no socket and
reads no clock.

Upload (GCS -> vehicle), mission types MISSION and FENCE alike: MISSION_COUNT -> MISSION_REQUEST_INT
0 .. n-1, each answered by a MISSION_ITEM_INT (or MISSION_ITEM) -> MISSION_ACK, every request and
the ACK carrying the upload's mission type.

- A request whose item does not come within ``retry_s`` (0.5 s) is sent again, up to ``retries``
  (5) times; then the upload is cancelled with MISSION_ACK OPERATION_CANCELLED and a STATUSTEXT.
- An item that is not the one requested (a duplicate, out of order, or of another mission type) is
  ignored.
- A new MISSION_COUNT from the same sender starts the upload over (of either type); one from another
  sender during an upload is answered MISSION_ACK DENIED. A MISSION_ACK of the upload's type from its
  sender cancels it (the ground station gave up).
- The last item once more after the ACK (the ground station lost the ACK) gets the ACK again.
- Every item is checked as it arrives; the first bad one ends the upload with its own result code
  and a STATUSTEXT naming the item and why ("Mission item 3: ...", "Fence item 2: ..."). The mission
  or fence in use changes only when every item has arrived and passed: nothing is half-loaded.
- Mission: while a mission is being flown (flight state MISSION) an upload and a MISSION_CLEAR_ALL
  are refused with MISSION_ACK DENIED (pause first: AUTO.LOITER). On the ground or hovering (also a
  paused mission) the new mission replaces the old one and starts from its first item
  (:class:`MissionUploaded`); an empty one clears it (:class:`MissionCleared`). Mission positions
  must be inside ``limits`` and inside the geofence (below).
- Fence: allowed at any time, also while a mission is being flown. The new fence replaces the old
  one (:class:`FenceUploaded`, STATUSTEXT "Fence uploaded: N zones"); an empty one clears it
  (:class:`FenceCleared`).
- RALLY: an upload of one or more items is refused with MISSION_ACK UNSUPPORTED and a STATUSTEXT
  (there are no rally points); an empty one is ACCEPTED.
- At most ``max_items`` (64) items per upload: more -> NO_SPACE.

Download (vehicle -> GCS): MISSION_REQUEST_LIST -> MISSION_COUNT (the mission's or the fence's items;
0 for RALLY), then each MISSION_REQUEST_INT -> MISSION_ITEM_INT (MISSION_REQUEST -> MISSION_ITEM),
the items exactly as they were uploaded, of the requested mission type; a request past the end ->
MISSION_ACK INVALID_SEQUENCE. The ground station's closing MISSION_ACK is taken silently.

MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED: MISSION clears the mission, FENCE the fence, ALL both
(ALL while a mission is flown: DENIED, nothing cleared); RALLY has nothing to clear.
MISSION_SET_CURRENT (and MAV_CMD_DO_SET_MISSION_CURRENT in the face) -> :class:`MissionSetCurrent`;
the face answers with MISSION_CURRENT.

Mission items (every other command: UNSUPPORTED; see :func:`item_step`), frames MAV_FRAME_LOCAL_NED,
MAV_FRAME_LOCAL_ENU, MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) and MAV_FRAME_GLOBAL(_INT) (altitude AMSL,
made relative to home). Global positions are made local around the home with a flat earth
(north = dlat * R, east = dlon * R * cos(lat_home), R = 6378137 m; paper frame x = north,
y = -east), which is exact to well under a millimetre over the few metres the vehicle may fly.
A waypoint, loiter or landing position, or a take-off height, outside :attr:`MissionProtocol.fence`
(when it is None: outside the uploaded zones; :meth:`flightctl.geofence.Geofence.breach`) is refused
with DENIED: "Mission item 3: outside the geofence (max_distance 10.0 m)".

Fence items (see :func:`fence_zones`), as QGroundControl's GeoFence editor sends them, x/y the
latitude/longitude in the global frames above (north/east metres in the local ones; z is not used):
NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION, param1 the polygon's vertex count, that many
consecutive vertices of the same command forming one polygon (at least 3; else INVALID_PARAM1);
NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION, param1 the radius [m] > 0 (else INVALID_PARAM1);
NAV_FENCE_RETURN_POINT, kept for download and otherwise not used. Any other command: UNSUPPORTED;
another frame: UNSUPPORTED_FRAME. When uploaded, the zones replace those of
:attr:`MissionProtocol.fence` (when it is set), and later mission uploads are checked against them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flightctl.geofence import CircleZone, Geofence, PolygonZone, Zone
from flightctl.mission import MissionReference, SineLeg, Waypoint
from flightctl.runtime.plan import DEFAULT_RADIUS, PlanStep, StepKind
from protocols.mavlink import EARTH_RADIUS_M, mavlink2

m = mavlink2
Addr = Any

MAX_ITEMS = 64
RETRY_S = 0.5  # [s] a request not answered in this time is sent again
RETRIES = 5  # then the upload is cancelled
REACK_S = 3.0  # [s] the last item again within this time after the ACK gets the ACK again
MAX_HOLD_S = 600.0

LOCAL_FRAMES = frozenset((m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_ENU))
GLOBAL_FRAMES = frozenset((m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
AMSL_FRAMES = frozenset((m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT))
POSITION_FRAMES = LOCAL_FRAMES | GLOBAL_FRAMES
NAV_COMMANDS = {
    m.MAV_CMD_NAV_WAYPOINT: StepKind.WAYPOINT,
    m.MAV_CMD_NAV_LOITER_TIME: StepKind.LOITER,
    m.MAV_CMD_NAV_TAKEOFF: StepKind.TAKEOFF,
    m.MAV_CMD_NAV_LAND: StepKind.LAND,
}
SUPPORTED_COMMANDS = frozenset(NAV_COMMANDS) | {m.MAV_CMD_NAV_RETURN_TO_LAUNCH, m.MAV_CMD_DO_CHANGE_SPEED,
                                               m.MAV_CMD_CONDITION_YAW}
FENCE_VERTEX_COMMANDS = {  # command -> inclusion
    m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
    m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
}
FENCE_CIRCLE_COMMANDS = {  # command -> inclusion
    m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
    m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False,
}
FENCE_COMMANDS = frozenset(FENCE_VERTEX_COMMANDS) | frozenset(FENCE_CIRCLE_COMMANDS) | {
    m.MAV_CMD_NAV_FENCE_RETURN_POINT}
UPLOAD_TYPES = frozenset((m.MAV_MISSION_TYPE_MISSION, m.MAV_MISSION_TYPE_FENCE))  # what can be uploaded
_TYPE_NAMES = {m.MAV_MISSION_TYPE_MISSION: "mission", m.MAV_MISSION_TYPE_FENCE: "fence",
               m.MAV_MISSION_TYPE_RALLY: "rally", m.MAV_MISSION_TYPE_ALL: "all"}


# ---------------------------------------------------------------------------------------------------
# values


@dataclass(frozen=True, slots=True)
class MissionItem:
    """A mission item as uploaded. ``x``, ``y`` in natural units: degrees in a global frame, metres
    in a local one, the raw value otherwise (MISSION_ITEM_INT's integers unscaled)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0

    @staticmethod
    def from_msg(msg: Any) -> MissionItem:
        """From a MISSION_ITEM_INT or MISSION_ITEM."""
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT":
            scale = _int_scale(msg.frame)
            x, y = x / scale, y / scale
        return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                           float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y,
                           float(msg.z))

    def encode_int(self, codec: Any, target: tuple[int, int], current: bool,
                   mission_type: int = m.MAV_MISSION_TYPE_MISSION) -> Any:
        """As a MISSION_ITEM_INT to ``target`` (system, component) of ``mission_type``."""
        scale = _int_scale(self.frame)
        return codec.mission_item_int_encode(
            target[0], target[1], self.seq, self.frame, self.command, int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, _i32(self.x * scale), _i32(self.y * scale), self.z,
            mission_type)

    def encode_float(self, codec: Any, target: tuple[int, int], current: bool,
                     mission_type: int = m.MAV_MISSION_TYPE_MISSION) -> Any:
        """As a MISSION_ITEM to ``target`` (system, component) of ``mission_type``."""
        return codec.mission_item_encode(
            target[0], target[1], self.seq, self.frame, self.command, int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, mission_type)


@dataclass(frozen=True, slots=True)
class Rejected:
    """Why an item cannot be flown: the MAV_MISSION_RESULT and the STATUSTEXT."""

    result: int
    text: str


@dataclass(frozen=True, slots=True)
class Limits:
    """Where mission positions may be (paper frame, metres from home)."""

    xy: float = 3.0  # |x|, |y| <= xy
    z_min: float = 0.2  # waypoint, loiter and take-off heights in [z_min, z_max]
    z_max: float = 3.0


@dataclass(frozen=True, slots=True)
class MissionUploaded:
    """A whole mission arrived and passed its checks (``steps`` is what the runtime flies)."""

    items: tuple[MissionItem, ...]
    steps: tuple[PlanStep, ...]


@dataclass(frozen=True, slots=True)
class MissionCleared:
    pass


@dataclass(frozen=True, slots=True)
class MissionSetCurrent:
    """Make item ``seq`` the current one (fly it now when the mission is being flown)."""

    seq: int


@dataclass(frozen=True, slots=True)
class FenceUploaded:
    """A whole geofence arrived and passed its checks: ``items`` as uploaded (return point included),
    ``zones`` converted to the paper frame around home, in upload order (what the runtime enforces:
    ``Geofence.with_zones(zones)``)."""

    items: tuple[MissionItem, ...]
    zones: tuple[Zone, ...]


@dataclass(frozen=True, slots=True)
class FenceCleared:
    """The uploaded geofence is gone (MISSION_CLEAR_ALL FENCE or ALL, or an empty FENCE upload): no zones."""


MissionEvent = MissionUploaded | MissionCleared | MissionSetCurrent | FenceUploaded | FenceCleared


def _int_scale(frame: int) -> float:
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame in LOCAL_FRAMES:
        return 1e4
    return 1.0


def _i32(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return int(max(-(2**31), min(2**31 - 1, round(v))))


def _finite_or(v: float, default: float) -> float:
    return v if math.isfinite(v) else default


# ---------------------------------------------------------------------------------------------------
# checking and converting items


def to_paper(item: MissionItem, home: tuple[float, float, float]) -> tuple[float, float, float]:
    """The item's position in the paper frame (x fwd = north, y left = west, z up), metres from home."""
    f = item.frame
    if f == m.MAV_FRAME_LOCAL_NED:
        return item.x, -item.y, -item.z
    if f == m.MAV_FRAME_LOCAL_ENU:
        return item.y, -item.x, item.z
    lat0, lon0, alt0 = home
    north = math.radians(item.x - lat0) * EARTH_RADIUS_M
    east = math.radians(item.y - lon0) * EARTH_RADIUS_M * max(math.cos(math.radians(lat0)), 1e-9)
    up = item.z - alt0 if f in AMSL_FRAMES else item.z
    return north, -east, up


def _yaw_deg(v: float) -> float | None:
    """A MAVLink yaw [deg, NED: clockwise from north] -> paper yaw [rad]; NaN -> None (keep)."""
    if not math.isfinite(v):
        return None
    return (-math.radians(v) + math.pi) % (2 * math.pi) - math.pi


def item_step(item: MissionItem, home: tuple[float, float, float], lim: Limits = Limits(),
              fence: Geofence | None = None) -> PlanStep | Rejected:
    """Check one item and convert it (see the module docstring).

    NAV_WAYPOINT: p1 hold [s], p2 acceptance radius [m] (0/NaN: 0.1 m), p4 yaw [deg] (NaN: keep).
    NAV_LOITER_TIME: p1 time [s]. NAV_TAKEOFF: z height, p4 yaw; x, y are not used (it climbs where
    it is). NAV_LAND: x, y where (0, 0 in a global frame: here), p4 yaw; z is not used.
    NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED (p2 speed [m/s]; -1 no change; -2, 0 or NaN: back to the
    default, no cap) and CONDITION_YAW (p1 angle [deg], p3 direction -1/1, p4 1 = relative) in any
    frame. Parameters that are NaN take their
    default; a non-finite position, an unsupported command or frame, or a point out of ``lim`` is
    rejected with its MAV_MISSION_RESULT. A position outside ``fence`` (None: no fence) is rejected
    with DENIED: a waypoint's or a loiter's (x, y, z), a take-off's height (its x, y are not used),
    a landing's (x, y) on the ground (landing here: not checked).
    """
    where = f"Mission item {item.seq}"
    cmd = item.command
    if cmd not in SUPPORTED_COMMANDS:
        return Rejected(m.MAV_MISSION_UNSUPPORTED, f"{where}: command {cmd} not supported")
    if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
        speed = item.param2  # common.xml: -1 no change, -2 back to the default speed (here: no cap)
        if speed == -1.0:
            return PlanStep(item.seq, StepKind.SPEED, keep=True)
        if math.isnan(speed) or speed in (-2.0, 0.0) or (math.isinf(speed) and speed > 0):
            return PlanStep(item.seq, StepKind.SPEED, speed=None)
        if not math.isfinite(speed) or speed < 0:
            return Rejected(m.MAV_MISSION_INVALID_PARAM2, f"{where}: speed {speed:g} m/s invalid")
        return PlanStep(item.seq, StepKind.SPEED, speed=speed)
    if cmd == m.MAV_CMD_CONDITION_YAW:
        yaw = _yaw_deg(item.param1)
        if yaw is None:
            return Rejected(m.MAV_MISSION_INVALID_PARAM1, f"{where}: yaw angle not finite")
        relative = item.param4 == 1.0
        if relative:
            direction = -1.0 if item.param3 == -1.0 else 1.0
            yaw = -math.radians(item.param1) * direction
        return PlanStep(item.seq, StepKind.YAW, yaw=yaw, relative=relative)
    if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return PlanStep(item.seq, StepKind.RTL)
    kind = NAV_COMMANDS[cmd]
    if item.frame not in POSITION_FRAMES:
        return Rejected(m.MAV_MISSION_UNSUPPORTED_FRAME,
                        f"{where}: frame {item.frame} not supported (LOCAL_NED, LOCAL_ENU, GLOBAL_RELATIVE_ALT)")
    for value, code, name in ((item.x, m.MAV_MISSION_INVALID_PARAM5_X, "x"),
                              (item.y, m.MAV_MISSION_INVALID_PARAM6_Y, "y"),
                              (item.z, m.MAV_MISSION_INVALID_PARAM7, "z")):
        if not math.isfinite(value) and not (name == "z" and kind is StepKind.LAND):
            return Rejected(code, f"{where}: {name} not finite")
    x, y, z = to_paper(item, home)
    here_xy = item.frame in GLOBAL_FRAMES and item.x == 0.0 and item.y == 0.0
    use_xy = kind is not StepKind.TAKEOFF and not (kind is StepKind.LAND and here_xy)
    if use_xy:
        for v, code, name in ((x, m.MAV_MISSION_INVALID_PARAM5_X, "x"), (y, m.MAV_MISSION_INVALID_PARAM6_Y, "y")):
            if abs(v) > lim.xy:
                return Rejected(code, f"{where}: {name} {v:.2f} m outside [-{lim.xy:g}, {lim.xy:g}]")
    if kind is not StepKind.LAND and not lim.z_min <= z <= lim.z_max:
        return Rejected(m.MAV_MISSION_INVALID_PARAM7, f"{where}: z {z:.2f} m outside [{lim.z_min:g}, {lim.z_max:g}]")
    hold = 0.0
    if kind in (StepKind.WAYPOINT, StepKind.LOITER):
        hold = _finite_or(item.param1, 0.0)
        if not 0.0 <= hold <= MAX_HOLD_S or (kind is StepKind.LOITER and not math.isfinite(item.param1)):
            return Rejected(m.MAV_MISSION_INVALID_PARAM1, f"{where}: hold time {item.param1:g} s invalid")
    radius = DEFAULT_RADIUS
    if kind is StepKind.WAYPOINT and math.isfinite(item.param2) and item.param2 > 0:
        radius = item.param2
    if fence is not None:
        if kind is StepKind.TAKEOFF:
            why = fence.with_zones(()).breach((0.0, 0.0, z))
        elif kind is StepKind.LAND:
            why = fence.breach((x, y, 0.0)) if use_xy else None
        else:
            why = fence.breach((x, y, z))
        if why is not None:
            return Rejected(m.MAV_MISSION_DENIED, f"{where}: outside the geofence ({why})")
    yaw = _yaw_deg(item.param4) if kind is not StepKind.LOITER else None
    return PlanStep(item.seq, kind, x=x if use_xy else None, y=y if use_xy else None,
                    z=None if kind is StepKind.LAND else z, yaw=yaw, hold_s=hold, radius=radius)


def convert(items: tuple[MissionItem, ...] | list[MissionItem], home: tuple[float, float, float],
            lim: Limits = Limits(), fence: Geofence | None = None) -> tuple[PlanStep, ...] | Rejected:
    """Every item converted (:func:`item_step`), or the first rejection."""
    steps: list[PlanStep] = []
    for item in items:
        step = item_step(item, home, lim, fence)
        if isinstance(step, Rejected):
            return step
        steps.append(step)
    return tuple(steps)


@dataclass
class _Polygon:
    """A polygon being read: its first item, its command, its vertex count and the vertices so far."""

    first_seq: int
    command: int
    count: int
    vertices: list[tuple[float, float]]

    def short(self) -> str:
        return f"the polygon from item {self.first_seq} has {len(self.vertices)} of its {self.count} vertices (param1)"


class _FenceReader:
    """Fence items to zones, one item at a time (see :func:`fence_zones`)."""

    def __init__(self) -> None:
        self.zones: list[Zone] = []
        self._open: _Polygon | None = None

    def add(self, item: MissionItem, home: tuple[float, float, float]) -> Rejected | None:
        where = f"Fence item {item.seq}"
        cmd = item.command
        if cmd not in FENCE_COMMANDS:
            return Rejected(m.MAV_MISSION_UNSUPPORTED, f"{where}: command {cmd} not supported in a fence")
        poly = self._open
        if poly is not None and (cmd != poly.command or item.param1 != poly.count):
            return Rejected(m.MAV_MISSION_INVALID_PARAM1, f"{where}: {poly.short()}")
        if cmd == m.MAV_CMD_NAV_FENCE_RETURN_POINT:
            return None
        if item.frame not in POSITION_FRAMES:
            return Rejected(m.MAV_MISSION_UNSUPPORTED_FRAME,
                            f"{where}: frame {item.frame} not supported (GLOBAL, GLOBAL_RELATIVE_ALT, LOCAL_NED)")
        for value, code, name in ((item.x, m.MAV_MISSION_INVALID_PARAM5_X, "x"),
                                  (item.y, m.MAV_MISSION_INVALID_PARAM6_Y, "y")):
            if not math.isfinite(value):
                return Rejected(code, f"{where}: {name} not finite")
        x, y, _ = to_paper(item, home)
        if cmd in FENCE_CIRCLE_COMMANDS:
            r = item.param1
            if not (math.isfinite(r) and r > 0):
                return Rejected(m.MAV_MISSION_INVALID_PARAM1, f"{where}: circle radius {r:g} m (param1): must be > 0")
            self.zones.append(CircleZone(x, y, r, FENCE_CIRCLE_COMMANDS[cmd]))
            return None
        if poly is None:
            n = item.param1
            if not (math.isfinite(n) and n == int(n) and n >= 3):
                return Rejected(m.MAV_MISSION_INVALID_PARAM1,
                                f"{where}: polygon vertex count {n:g} (param1): a whole number, at least 3")
            poly = self._open = _Polygon(item.seq, cmd, int(n), [])
        poly.vertices.append((x, y))
        if len(poly.vertices) == poly.count:
            self.zones.append(PolygonZone(tuple(poly.vertices), FENCE_VERTEX_COMMANDS[cmd]))
            self._open = None
        return None

    def finish(self, last_seq: int) -> tuple[Zone, ...] | Rejected:
        if self._open is not None:
            return Rejected(m.MAV_MISSION_INVALID_PARAM1, f"Fence item {last_seq}: {self._open.short()}")
        return tuple(self.zones)


def fence_zones(items: tuple[MissionItem, ...] | list[MissionItem],
                home: tuple[float, float, float]) -> tuple[Zone, ...] | Rejected:
    """Fence items (a FENCE upload, see the module docstring) as zones in the paper frame around
    ``home`` (lat deg, lon deg, alt m AMSL), in order, or the first rejection.

    NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: param1 the vertex count n >= 3, the n consecutive
    items of that command and count form one :class:`~flightctl.geofence.PolygonZone` (a vertex of
    another count or command, or another command, before the n-th: INVALID_PARAM1).
    NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: param1 the radius [m] > 0, a
    :class:`~flightctl.geofence.CircleZone`. NAV_FENCE_RETURN_POINT: no zone. x, y as in
    :func:`to_paper`; z is not used.
    """
    reader = _FenceReader()
    for item in items:
        rej = reader.add(item, home)
        if rej is not None:
            return rej
    return reader.finish(items[-1].seq if items else 0)


def items_from_mission(mission: MissionReference, takeoff_alt: float) -> tuple[MissionItem, ...]:
    """A TOML mission as MAVLink items, so that a ground station can download it: a NAV_TAKEOFF to
    ``takeoff_alt``, its waypoints as NAV_WAYPOINT (LOCAL_NED, hold time, yaw), a sine leg as a
    NAV_LOITER_TIME at its centre for its duration, and the NAV_LAND it ends with."""
    raw: list[tuple[int, float, float, float, float, float, float]] = [
        (m.MAV_CMD_NAV_TAKEOFF, 0.0, math.nan, 0.0, 0.0, takeoff_alt, math.nan)]
    last = (0.0, 0.0)
    for leg in mission.legs:
        if isinstance(leg, Waypoint):
            raw.append((m.MAV_CMD_NAV_WAYPOINT, leg.hold_s, 0.0, leg.x, leg.y, leg.z, -math.degrees(leg.yaw)))
            last = (leg.x, leg.y)
        elif isinstance(leg, SineLeg):
            cx, cy, cz = leg.center
            raw.append((m.MAV_CMD_NAV_LOITER_TIME, leg.duration_s, 0.0, cx, cy, cz, 0.0))
            last = (cx, cy)
    raw.append((m.MAV_CMD_NAV_LAND, 0.0, 0.0, last[0], last[1], 0.0, math.nan))
    return tuple(
        MissionItem(seq, m.MAV_FRAME_LOCAL_NED, cmd, int(seq == 0), 1, p1, p2, 0.0, yaw + 0.0, x, -y + 0.0, -z + 0.0)
        for seq, (cmd, p1, p2, x, y, z, yaw) in enumerate(raw))


# ---------------------------------------------------------------------------------------------------
# the protocol


@dataclass
class _Upload:
    src: tuple[int, int]
    addr: Addr
    count: int
    mission_type: int
    sent_us: int
    next_seq: int = 0
    items: list[MissionItem] = field(default_factory=list)
    steps: list[PlanStep] = field(default_factory=list)  # a mission's
    fence: _FenceReader | None = None  # a fence's
    tries: int = 1

    @property
    def what(self) -> str:
        return _what(self.mission_type)


@dataclass
class MissionCounters:
    """What the protocol did. ``uploads`` / ``downloads``: missions, ``fence_uploads`` /
    ``fence_downloads``: geofences; the others count both."""

    uploads: int = 0
    uploads_rejected: int = 0
    uploads_cancelled: int = 0
    requests_resent: int = 0
    duplicates: int = 0
    downloads: int = 0
    fence_uploads: int = 0
    fence_downloads: int = 0


Out = list[tuple[Any, Addr]]


def _what(mission_type: int) -> str:
    """The STATUSTEXT word for a mission type: Mission, Fence, Rally."""
    return _TYPE_NAMES.get(mission_type, f"Mission type {mission_type}").capitalize()


class MissionProtocol:
    """The vehicle's side of the mission protocol (see the module docstring).

    ``fence``: the geofence mission items are checked against (None: only the uploaded zones, if
    any). The runtime sets it to the fence in use; a fence upload replaces its zones
    (``fence.with_zones(zones)``) and a fence clear empties them.

    ``decide``: the runtime's judge of each event before it takes effect ("" = taken, else why not).
    With one, what the ground station sees is what is flown: an upload, a clear or a set-current the
    runtime refuses is answered MISSION_ACK DENIED (a set-current: no MISSION_CURRENT) and changes
    nothing here, with a STATUSTEXT saying why. Without one, events queue for :meth:`take_events`.
    """

    def __init__(self, codec: Any, say: Callable[[int, str], None], *, max_items: int = MAX_ITEMS,
                 retry_s: float = RETRY_S, retries: int = RETRIES, limits: Limits = Limits(),
                 fence: Geofence | None = None, decide: Callable[[MissionEvent], str] | None = None) -> None:
        self._tx = codec
        self.decide = decide
        self._say = say
        self.max_items = max_items
        self.retry_us = round(retry_s * 1e6)
        self.retries = retries
        self.limits = limits
        self.fence = fence
        self.items: tuple[MissionItem, ...] = ()
        self.steps: tuple[PlanStep, ...] = ()
        self.current = 0
        self.current_set = False  # a set-current was taken (the face answers MISSION_CURRENT, then clears it)
        self.fence_items: tuple[MissionItem, ...] = ()  # the uploaded fence, as it came
        self.fence_zones: tuple[Zone, ...] = ()  # ... and as zones (paper frame around the home at upload)
        self.counters = MissionCounters()
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, int, int] | None = None  # (src, mission type, last seq, when)
        self._events: list[MissionEvent] = []

    # ---- public
    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def take_events(self) -> list[MissionEvent]:
        out, self._events = self._events, []
        return out

    def load(self, items: tuple[MissionItem, ...], home: tuple[float, float, float]) -> None:
        """The runtime's own mission (``--mission``): offered for download like an uploaded one."""
        steps = convert(items, home, self.limits)
        if isinstance(steps, Rejected):
            raise ValueError(steps.text)
        self.items, self.steps, self.current = tuple(items), steps, 0

    def set_current(self, seq: int) -> None:
        """The runtime moved to item ``seq`` (MISSION_CURRENT shows it)."""
        self.current = seq

    def receive(self, msg: Any, now_us: int, src: tuple[int, int], addr: Addr,
                home: tuple[float, float, float] = (0.0, 0.0, 0.0), flying_mission: bool = False) -> Out:
        """Handle one mission message; returns what to send."""
        out: Out = []
        t = msg.get_type()
        if t == "MISSION_COUNT":
            self._count(msg, now_us, src, addr, flying_mission, out)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(msg, now_us, src, addr, home, out)
        elif t == "MISSION_REQUEST_LIST":
            self._request_list(msg, src, addr, out)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._request(msg, src, addr, t == "MISSION_REQUEST_INT", out)
        elif t == "MISSION_ACK":
            up = self._upload
            if up is not None and up.src == src and int(msg.mission_type) == up.mission_type:
                self._upload = None  # the ground station gave up its upload
                self.counters.uploads_cancelled += 1
        elif t == "MISSION_CLEAR_ALL":
            self._clear_all(msg, src, addr, flying_mission, out)
        elif t == "MISSION_SET_CURRENT":
            self.request_set_current(int(msg.seq))
        return out

    def tick(self, now_us: int) -> Out:
        """Re-send a lost request; cancel a stalled upload."""
        out: Out = []
        up = self._upload
        if up is None or now_us - up.sent_us < self.retry_us:
            return out
        if up.tries > self.retries:
            self._upload = None
            self.counters.uploads_cancelled += 1
            self._say(4, f"{up.what} upload timed out waiting for item {up.next_seq}: cancelled")
            out.append((self._ack(up.src, m.MAV_MISSION_OPERATION_CANCELLED, up.mission_type), up.addr))
            return out
        up.tries += 1
        up.sent_us = now_us
        self.counters.requests_resent += 1
        out.append((self._tx.mission_request_int_encode(up.src[0], up.src[1], up.next_seq, up.mission_type),
                    up.addr))
        return out

    def request_set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: False (and a STATUSTEXT) for a seq not in the mission."""
        if not 0 <= seq < len(self.items):
            self._say(4, f"Set current item {seq} refused: mission has {len(self.items)} items")
            return False
        if self._judge(MissionSetCurrent(seq), f"Set current item {seq} refused"):
            return False
        self.current = seq
        self.current_set = True
        return True

    def _judge(self, ev: MissionEvent, refused: str) -> bool:
        """Hand ``ev`` to the runtime (or queue it): True when it was refused (told as ``refused: why``)."""
        if self.decide is None:
            self._events.append(ev)
            return False
        why = self.decide(ev)
        if why:
            self._say(4, f"{refused}: {why}")
        return bool(why)

    # ---- handlers
    def _ack(self, src: tuple[int, int], result: int, mission_type: int = m.MAV_MISSION_TYPE_MISSION) -> Any:
        return self._tx.mission_ack_encode(src[0], src[1], result, mission_type)

    def _mission_fence(self) -> Geofence | None:
        """What mission items are checked against: ``fence``, else the uploaded zones alone."""
        if self.fence is not None:
            return self.fence
        return Geofence(zones=self.fence_zones) if self.fence_zones else None

    def _count(self, msg: Any, now_us: int, src: tuple[int, int], addr: Addr, flying: bool, out: Out) -> None:
        mt, count = int(msg.mission_type), int(msg.count)
        what = _what(mt)
        if mt not in UPLOAD_TYPES:
            if count == 0:
                out.append((self._ack(src, m.MAV_MISSION_ACCEPTED, mt), addr))
            else:
                self._say(4, f"{what} upload refused: not supported (no rally points)")
                out.append((self._ack(src, m.MAV_MISSION_UNSUPPORTED, mt), addr))
            return
        up = self._upload
        if up is not None and up.src != src:
            self._say(4, f"{what} upload refused: another upload is in progress")
            out.append((self._ack(src, m.MAV_MISSION_DENIED, mt), addr))
            return
        self._upload = None  # the same sender starts over
        if flying and mt == m.MAV_MISSION_TYPE_MISSION:
            self.counters.uploads_rejected += 1
            self._say(4, "Mission upload refused: flying a mission (pause it first)")
            out.append((self._ack(src, m.MAV_MISSION_DENIED, mt), addr))
            return
        if count > self.max_items:
            self.counters.uploads_rejected += 1
            self._say(4, f"{what} upload refused: {count} items, at most {self.max_items}")
            out.append((self._ack(src, m.MAV_MISSION_NO_SPACE, mt), addr))
            return
        if count == 0:
            ok = self._clear_fence() if mt == m.MAV_MISSION_TYPE_FENCE else self._clear()
            out.append((self._ack(src, m.MAV_MISSION_ACCEPTED if ok else m.MAV_MISSION_DENIED, mt), addr))
            return
        fence = _FenceReader() if mt == m.MAV_MISSION_TYPE_FENCE else None
        self._upload = _Upload(src, addr, count, mt, now_us, fence=fence)
        out.append((self._tx.mission_request_int_encode(src[0], src[1], 0, mt), addr))

    def _item(self, msg: Any, now_us: int, src: tuple[int, int], addr: Addr, home: tuple[float, float, float],
              out: Out) -> None:
        mt = int(msg.mission_type)
        up = self._upload
        seq = int(msg.seq)
        if up is None or up.src != src or up.mission_type != mt:
            last = self._last_done
            if last is not None and last[:3] == (src, mt, seq) and now_us - last[3] <= REACK_S * 1e6:
                out.append((self._ack(src, m.MAV_MISSION_ACCEPTED, mt), addr))  # our ACK was lost
            return
        if seq != up.next_seq:
            self.counters.duplicates += 1
            return
        item = MissionItem.from_msg(msg)
        rej = self._take_item(up, item, home)
        if rej is not None:
            self._reject(up, rej, out)
            return
        up.items.append(item)
        up.next_seq += 1
        if up.next_seq < up.count:
            up.sent_us, up.tries = now_us, 1
            out.append((self._tx.mission_request_int_encode(src[0], src[1], up.next_seq, mt), addr))
            return
        zones: tuple[Zone, ...] = ()
        if up.fence is not None:
            done = up.fence.finish(seq)
            if isinstance(done, Rejected):
                self._reject(up, done, out)
                return
            zones = done
        self._upload = None
        items = tuple(up.items)
        if up.fence is not None:
            if self._judge(FenceUploaded(items, zones), "Fence upload refused"):
                self.counters.uploads_rejected += 1
                out.append((self._ack(src, m.MAV_MISSION_DENIED, mt), addr))
                return
            self._set_fence(items, zones)
        else:
            if self._judge(MissionUploaded(items, tuple(up.steps)), "Mission upload refused"):
                self.counters.uploads_rejected += 1
                out.append((self._ack(src, m.MAV_MISSION_DENIED, mt), addr))
                return
            self.items, self.steps, self.current = items, tuple(up.steps), 0
            self.counters.uploads += 1
            self._say(6, f"Mission uploaded: {len(self.items)} items")
        self._last_done = (src, mt, seq, now_us)
        out.append((self._ack(src, m.MAV_MISSION_ACCEPTED, mt), addr))

    def _take_item(self, up: _Upload, item: MissionItem, home: tuple[float, float, float]) -> Rejected | None:
        """Check (and for a mission convert) one item of an upload: None when it passed."""
        if up.fence is not None:
            return up.fence.add(item, home)
        step = item_step(item, home, self.limits, self._mission_fence())
        if isinstance(step, Rejected):
            return step
        up.steps.append(step)
        return None

    def _reject(self, up: _Upload, rej: Rejected, out: Out) -> None:
        self._upload = None
        self.counters.uploads_rejected += 1
        self._say(4, f"{rej.text}: upload rejected")
        out.append((self._ack(up.src, rej.result, up.mission_type), up.addr))

    def _set_fence(self, items: tuple[MissionItem, ...], zones: tuple[Zone, ...]) -> None:
        self.fence_items, self.fence_zones = items, zones
        if self.fence is not None:
            self.fence = self.fence.with_zones(zones)
        self.counters.fence_uploads += 1
        self._say(6, f"Fence uploaded: {len(zones)} zone{'' if len(zones) == 1 else 's'}")

    def _stored(self, mission_type: int) -> tuple[MissionItem, ...]:
        if mission_type == m.MAV_MISSION_TYPE_MISSION:
            return self.items
        if mission_type == m.MAV_MISSION_TYPE_FENCE:
            return self.fence_items
        return ()

    def _request_list(self, msg: Any, src: tuple[int, int], addr: Addr, out: Out) -> None:
        mt = int(msg.mission_type)
        if mt == m.MAV_MISSION_TYPE_MISSION:
            self.counters.downloads += 1
        elif mt == m.MAV_MISSION_TYPE_FENCE:
            self.counters.fence_downloads += 1
        out.append((self._tx.mission_count_encode(src[0], src[1], len(self._stored(mt)), mt), addr))

    def _request(self, msg: Any, src: tuple[int, int], addr: Addr, as_int: bool, out: Out) -> None:
        mt, seq = int(msg.mission_type), int(msg.seq)
        items = self._stored(mt)
        if not 0 <= seq < len(items):
            out.append((self._ack(src, m.MAV_MISSION_INVALID_SEQUENCE, mt), addr))
            return
        item = items[seq]
        current = mt == m.MAV_MISSION_TYPE_MISSION and seq == self.current
        encode = item.encode_int if as_int else item.encode_float
        out.append((encode(self._tx, src, current, mt), addr))

    def _clear_all(self, msg: Any, src: tuple[int, int], addr: Addr, flying: bool, out: Out) -> None:
        mt = int(msg.mission_type)
        everything = mt == m.MAV_MISSION_TYPE_ALL
        if everything or mt == m.MAV_MISSION_TYPE_MISSION:
            if flying:
                self._say(4, "Mission clear refused: flying a mission (pause it first)")
                out.append((self._ack(src, m.MAV_MISSION_DENIED, mt), addr))
                return
        up = self._upload
        if up is not None and (everything or up.mission_type == mt):
            self._upload = None
        ok = True
        if everything or mt == m.MAV_MISSION_TYPE_MISSION:
            ok = self._clear()
        if ok and (everything or mt == m.MAV_MISSION_TYPE_FENCE):
            ok = self._clear_fence()
        out.append((self._ack(src, m.MAV_MISSION_ACCEPTED if ok else m.MAV_MISSION_DENIED, mt), addr))

    def _clear(self) -> bool:
        """The mission gone (False: the runtime refused, nothing changed)."""
        if self._judge(MissionCleared(), "Mission clear refused"):
            return False
        had = bool(self.items)
        self.items, self.steps, self.current = (), (), 0
        if had:
            self._say(6, "Mission cleared")
        return True

    def _clear_fence(self) -> bool:
        """The uploaded fence gone (False: the runtime refused, nothing changed)."""
        if self._judge(FenceCleared(), "Fence clear refused"):
            return False
        had = bool(self.fence_items)
        self.fence_items, self.fence_zones = (), ()
        if self.fence is not None:
            self.fence = self.fence.with_zones(())
        if had:
            self._say(6, "Fence cleared")
        return True


__all__ = [
    "FenceCleared",
    "FenceUploaded",
    "Limits",
    "MissionCleared",
    "MissionEvent",
    "MissionItem",
    "MissionProtocol",
    "MissionSetCurrent",
    "MissionUploaded",
    "Rejected",
    "convert",
    "fence_zones",
    "item_step",
    "items_from_mission",
    "to_paper",
]
