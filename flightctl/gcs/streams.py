"""What the face sends unasked: one renderer a message, the default rates, the schedule; STATUSTEXT.

Streamed to the ground station (``addr=None``) at :data:`DEFAULT_RATES_HZ`, changed by
MAV_CMD_SET_MESSAGE_INTERVAL (:meth:`StreamSchedule.set_interval`; -1 off, 0 default) and sent once on
MAV_CMD_REQUEST_MESSAGE: HEARTBEAT (the mode of ``flightctl.gcs.modes``; MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_GENERIC; system_status EMERGENCY in EMERGENCY, else ACTIVE when armed, STANDBY when
disarmed), SYS_STATUS (:data:`SENSORS`, less ``Telemetry.unhealthy``; PREARM_CHECK healthy when
``can_arm`` and not in EMERGENCY), ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT (from ``Telemetry.home``), POSITION_TARGET_LOCAL_NED (while there is a setpoint),
EXTENDED_SYS_STATE, BATTERY_STATUS, HOME_POSITION, MISSION_CURRENT (state NO_MISSION, NOT_STARTED,
ACTIVE, PAUSED or COMPLETE) and, on request only, AUTOPILOT_VERSION (:data:`CAPABILITIES`).

Telemetry is first made :func:`representable` in float32 fields (a value beyond them or not finite is
sent as NaN, "unknown", and counted); a message that still cannot be packed is skipped (counted,
:data:`RENDER_ERRORS`), never stopping the others (:func:`pack_into`).

STATUSTEXT (:class:`StatusTexts`): with ``announce_states``, every change of armed and flight state is
told (:func:`announcements`); texts are queued for the next tick, at most 64 waiting (the oldest dropped,
counted) and 200 characters each; a text longer than 50 characters goes out in chunks sharing an id,
the last one NUL-terminated. A rate-limited warning (the face's, keyed) goes out at most once in its
period (5 s; 1 s for an unknown parameter's name).

The renderers are pure: ``(codec, telemetry, shown) -> message`` (None: nothing to send), where
:class:`Shown` is what they show besides the telemetry, taken from the face once a tick.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Any

from flightctl.gcs.modes import IGNORE_YAW, SP_MASK_POSITION_ONLY
from flightctl.gcs.values import FLOAT32_MAX, Addr, Telemetry
from flightctl.messages import FlightState, Severity
from protocols.mavlink import (
    encode_custom_mode,
    euler_to_quaternion,
    local_ned_to_global,
    mavlink2,
    paper_to_ned_attitude,
    paper_to_ned_vector,
)

m = mavlink2

CAPABILITIES = (
    m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | m.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)

# message id -> default rate [Hz]; 0 = only on request
DEFAULT_RATES_HZ: dict[int, float] = {
    m.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    m.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    m.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    m.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    m.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    m.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    m.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
}

SENSORS = (
    m.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | m.MAV_SYS_STATUS_SENSOR_3D_MAG
    | m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | m.MAV_SYS_STATUS_SENSOR_BATTERY
    | m.MAV_SYS_STATUS_PREARM_CHECK
    | m.MAV_SYS_STATUS_GEOFENCE  # the face enforces geofence_radius on setpoints
)

RENDER_ERRORS = (OverflowError, ValueError, struct.error)
"""What rendering or packing one message may raise for a value its field cannot hold."""


# ---------------------------------------------------------------------------------------------------
# values into fields


def _vec(v: tuple[float, ...]) -> tuple[tuple[float, ...], int]:
    """``v`` with every value a float32 cannot carry (beyond its range, inf, NaN) as NaN, and how many."""
    bad = sum(1 for x in v if not abs(x) <= FLOAT32_MAX)
    if not bad:
        return v, 0
    return tuple(x if abs(x) <= FLOAT32_MAX else math.nan for x in v), bad


def representable(tel: Telemetry) -> tuple[Telemetry, int]:
    """``tel`` with its vectors and scalars made representable in MAVLink's float32 fields (a value
    beyond them, or not finite, becomes NaN: "unknown"), and how many values were changed."""
    changes: dict[str, Any] = {}
    n = 0
    for name in ("position", "velocity", "attitude", "setpoint"):
        v = getattr(tel, name)
        if v is None:
            continue
        fixed, bad = _vec(v)
        if bad:
            changes[name] = fixed
            n += bad
    for name in ("battery_pct", "load_pct", "battery_v"):
        x = getattr(tel, name)
        if x is not None and not abs(x) <= FLOAT32_MAX:
            changes[name] = math.nan
            n += 1
    return (replace(tel, **changes) if changes else tel), n


def _clip_int(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return 0
    return int(max(lo, min(hi, round(x))))


def _lat_lon_alt(lat: float, lon: float, alt: float) -> tuple[int, int, int]:
    """degE7, degE7, mm: the fields of GLOBAL_POSITION_INT and HOME_POSITION."""
    return (_clip_int(lat * 1e7, -900_000_000, 900_000_000), _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
            _clip_int(alt * 1000.0, -(2**31), 2**31 - 1))


def _battery_pct(tel: Telemetry) -> int:
    return _clip_int(tel.battery_pct, 0, 100) if math.isfinite(tel.battery_pct) else -1


# ---------------------------------------------------------------------------------------------------
# renderers


@dataclass(frozen=True, slots=True)
class Shown:
    """What the streams show besides the telemetry, as the face stands at one tick."""

    now_us: int
    time_boot_ms: int
    mode: tuple[int, int]  # the PX4 (main, sub) of HEARTBEAT
    version: tuple[int, int, int]  # AUTOPILOT_VERSION's flight_sw_version (major, minor, patch)
    uid: int
    mission_count: int  # items in the mission the ground station can download
    mission_current: int  # the mission protocol's current item


def _heartbeat(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if tel.armed else 0)
    if tel.flight_state is FlightState.EMERGENCY:
        status = m.MAV_STATE_EMERGENCY
    else:
        status = m.MAV_STATE_ACTIVE if tel.armed else m.MAV_STATE_STANDBY
    custom = encode_custom_mode(*shown.mode)
    return tx.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, base, custom, status, 3)


def _sys_status(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    armable = tel.can_arm and tel.flight_state is not FlightState.EMERGENCY
    health = SENSORS & ~tel.unhealthy
    if not armable:
        health &= ~m.MAV_SYS_STATUS_PREARM_CHECK
    volt = _clip_int(tel.battery_v * 1000.0, 0, 65534) if tel.battery_v is not None else 65535
    load = _clip_int(tel.load_pct * 10.0, 0, 1000)
    return tx.sys_status_encode(SENSORS, SENSORS, health, load, volt, -1, _battery_pct(tel), 0, 0, 0, 0, 0, 0)


def _attitude(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    roll, pitch, yaw = paper_to_ned_attitude(tel.attitude)
    return tx.attitude_encode(shown.time_boot_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)


def _attitude_quaternion(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    q = euler_to_quaternion(*paper_to_ned_attitude(tel.attitude))
    return tx.attitude_quaternion_encode(shown.time_boot_ms, *q, 0.0, 0.0, 0.0)


def _local_position(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    x, y, z = paper_to_ned_vector(tel.position)
    vx, vy, vz = paper_to_ned_vector(tel.velocity)
    return tx.local_position_ned_encode(shown.time_boot_ms, x, y, z, vx, vy, vz)


def _global_position(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    ned = paper_to_ned_vector(tel.position)
    lat, lon, alt = _lat_lon_alt(*local_ned_to_global(ned, tel.home))
    vx, vy, vz = paper_to_ned_vector(tel.velocity)
    yaw = paper_to_ned_attitude(tel.attitude)[2]
    hdg = _clip_int(math.degrees(yaw) % 360.0 * 100.0, 0, 35999)
    return tx.global_position_int_encode(
        shown.time_boot_ms, lat, lon, alt, _clip_int(-ned[2] * 1000.0, -(2**31), 2**31 - 1),
        _clip_int(vx * 100, -32768, 32767), _clip_int(vy * 100, -32768, 32767), _clip_int(vz * 100, -32768, 32767),
        hdg,
    )


def _position_target(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    if tel.setpoint is None:
        return None
    x, y, z = paper_to_ned_vector(tel.setpoint)
    return tx.position_target_local_ned_encode(
        shown.time_boot_ms, m.MAV_FRAME_LOCAL_NED, SP_MASK_POSITION_ONLY | IGNORE_YAW,
        x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )


def _extended_sys_state(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    st = tel.flight_state
    if st is FlightState.TAKING_OFF:
        landed = m.MAV_LANDED_STATE_TAKEOFF
    elif st is FlightState.LANDING and not tel.landed:
        landed = m.MAV_LANDED_STATE_LANDING
    elif tel.landed:
        landed = m.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = m.MAV_LANDED_STATE_IN_AIR
    return tx.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, landed)


def _battery_status(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    volts = [65535] * 10
    if tel.battery_v is not None:
        volts[0] = _clip_int(tel.battery_v * 1000.0, 0, 65534)
    pct = _battery_pct(tel)
    if pct < 0:
        charge = m.MAV_BATTERY_CHARGE_STATE_UNDEFINED
    elif pct < 10:
        charge = m.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif pct < 20:
        charge = m.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        charge = m.MAV_BATTERY_CHARGE_STATE_OK
    return tx.battery_status_encode(
        0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 32767, volts, -1, -1, -1, pct, 0, charge
    )


def _home_position(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    lat, lon, alt = _lat_lon_alt(*tel.home)
    return tx.home_position_encode(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, shown.now_us)


def _autopilot_version(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    major, minor, patch = shown.version
    sw = (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | m.FIRMWARE_VERSION_TYPE_DEV
    return tx.autopilot_version_encode(
        CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, shown.uid & 0xFFFF_FFFF_FFFF_FFFF
    )


def _mission_current(tx: Any, tel: Telemetry, shown: Shown) -> Any:
    n = shown.mission_count
    seq = tel.mission_seq if tel.mission_seq is not None else shown.mission_current
    if n == 0:
        state = m.MISSION_STATE_NO_MISSION
    elif tel.mission_done:
        state = m.MISSION_STATE_COMPLETE
    elif tel.flight_state is FlightState.MISSION:
        state = m.MISSION_STATE_ACTIVE
    elif tel.mission_paused:
        state = m.MISSION_STATE_PAUSED
    else:
        state = m.MISSION_STATE_NOT_STARTED
    return tx.mission_current_encode(max(0, min(seq, 65535)), n if n else 65535, state, 0)


RENDERERS: dict[int, Callable[[Any, Telemetry, Shown], Any]] = {
    m.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    m.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    m.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    m.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target,
    m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    m.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    m.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    m.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
}


def render(msg_id: int, tx: Any, tel: Telemetry, shown: Shown) -> Any:
    """Message ``msg_id`` for ``tel``, or None (no renderer, or nothing to show); may raise
    :data:`RENDER_ERRORS` for a value its field cannot hold."""
    renderer = RENDERERS.get(msg_id)
    return None if renderer is None else renderer(tx, tel, shown)


def pack_into(out: list[tuple[bytes, Addr]], tx: Any, queued: Iterable[tuple[Any, Addr]], tel: Telemetry,
              shown: Shown) -> int:
    """Append each queued (message or message id to render, addr) to ``out`` packed: how many could not be
    (a value its field cannot hold: skipped, never raising)."""
    errors = 0
    for what, addr in queued:
        try:
            msg = render(what, tx, tel, shown) if isinstance(what, int) else what
            if msg is not None:
                out.append((msg.pack(tx), addr))
        except RENDER_ERRORS:  # one bad message must not stop the others
            errors += 1
    return errors


def announcements(shown: tuple[FlightState, bool] | None, tel: Telemetry) -> list[tuple[int, str]]:
    """The STATUSTEXTs (severity, text) that tell a change from ``shown`` (flight state, armed: what the last
    tick showed; None: nothing yet) to ``tel``: "Armed" / "Disarmed", then "Flight state A -> B" (CRITICAL
    into EMERGENCY, else INFO)."""
    if shown is None:
        return []
    old_state, old_armed = shown
    texts: list[tuple[int, str]] = []
    if tel.armed != old_armed:
        texts.append((Severity.INFO, "Armed" if tel.armed else "Disarmed"))
    if tel.flight_state != old_state:
        sev = Severity.CRITICAL if tel.flight_state is FlightState.EMERGENCY else Severity.INFO
        texts.append((sev, f"Flight state {old_state.value} -> {tel.flight_state.value}"))
    return texts


class StatusTexts:
    """The STATUSTEXTs waiting for the next tick (the oldest dropped past ``maxlen``), at most
    ``max_chars`` each, and the keys of rate-limited warnings with when each last went out."""

    def __init__(self, maxlen: int = 64, max_chars: int = 200) -> None:
        self._queue: deque[tuple[int, str]] = deque(maxlen=maxlen)
        self._max_chars = max_chars
        self._chunk_id = 0
        self._warned: dict[str, int] = {}

    def put(self, severity: int, text: str) -> bool:
        """Queue one; False when the queue was full and the oldest was dropped for it."""
        full = len(self._queue) == self._queue.maxlen
        self._queue.append((int(severity), str(text)[: self._max_chars]))
        return not full

    def due_warning(self, key: str, now_us: int, every_us: int) -> bool:
        """True (and noted) when the warning ``key`` has not gone out within ``every_us`` of ``now_us``."""
        if len(self._warned) > 256:
            self._warned.clear()
        last = self._warned.get(key)
        if last is None or now_us - last >= every_us:
            self._warned[key] = now_us
            return True
        return False

    def drain(self, tx: Any) -> Iterator[tuple[Any, Addr]]:
        """The queued texts as STATUSTEXT messages to everyone, oldest first, taken as they are read. A text
        longer than 50 characters goes out in chunks sharing an id; a NUL-terminated chunk marks the end."""
        while self._queue:
            severity, text = self._queue.popleft()
            raw = text.encode("ascii", errors="replace")
            if len(raw) <= 50:
                yield tx.statustext_encode(severity, raw, 0, 0), None
                continue
            self._chunk_id = self._chunk_id % 0xFFFF + 1
            chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
            if len(chunks[-1]) == 50:
                chunks.append(b"")
            for i, c in enumerate(chunks):
                yield tx.statustext_encode(severity, c, self._chunk_id, i), None


# ---------------------------------------------------------------------------------------------------
# schedule


def default_interval(msg_id: int) -> int:
    """[us] the default interval of stream ``msg_id``; 0: only on request."""
    hz = DEFAULT_RATES_HZ.get(msg_id, 0.0)
    return int(round(1e6 / hz)) if hz > 0 else 0


class StreamSchedule:
    """When each stream is due: its interval [us] (0: off) and next due time, on the caller's clock."""

    def __init__(self) -> None:
        self._interval_us: dict[int, int] = {k: default_interval(k) for k in DEFAULT_RATES_HZ}
        self._next_due: dict[int, int] = {}

    def set_interval(self, msg_id_f: float, interval_f: float, now_us: int) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (p1 id, p2 us: -1 off, 0 default), due at once: its MAV_RESULT."""
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_f)):
            return m.MAV_RESULT_DENIED
        msg_id = int(msg_id_f)
        if msg_id not in DEFAULT_RATES_HZ:
            return m.MAV_RESULT_UNSUPPORTED
        interval = int(interval_f)
        if interval == -1:
            self._interval_us[msg_id] = 0
        elif interval == 0:
            self._interval_us[msg_id] = default_interval(msg_id)
        elif interval > 0:
            self._interval_us[msg_id] = interval
        else:
            return m.MAV_RESULT_DENIED
        self._next_due[msg_id] = now_us
        return m.MAV_RESULT_ACCEPTED

    def reported_interval(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's interval_us for ``msg_id``: -1 off, 0 not a stream of ours."""
        interval = self._interval_us.get(msg_id)
        return 0 if interval is None else (interval if interval > 0 else -1)

    def due(self, now_us: int) -> Iterator[tuple[int, Addr]]:
        """The streams due at ``now_us`` (message id, to everyone), in the order of :data:`DEFAULT_RATES_HZ`;
        once read, each is due an interval later (from its due time, or from now when it fell behind)."""
        for msg_id, interval in self._interval_us.items():
            if interval <= 0:
                continue
            due = self._next_due.get(msg_id, now_us)
            if now_us < due:
                continue
            yield msg_id, None
            nxt = due + interval
            self._next_due[msg_id] = nxt if nxt > now_us else now_us + interval
