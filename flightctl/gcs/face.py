"""The ground-station face: a sans-IO MAVLink 2 vehicle state machine (h11 style).

:class:`GcsFace` touches no socket and no clock. Datagrams come in through :meth:`GcsFace.receive`
with the time and the sender's address; :meth:`GcsFace.tick` takes the current :class:`Telemetry`,
handles what arrived since the last tick (so every command is judged against fresh telemetry and
ACKed in that same tick), and returns ``[(datagram, addr)]`` to send: replies go to the address
their request came from, streams and STATUSTEXT to ``addr=None`` ("the ground station": the
transport's default peer). What the ground station asked for is read with
:meth:`GcsFace.next_request` (typed :data:`GcsRequest` values, paper frame). The transport is
``flightctl.gcs.server.GcsServer``; the runtime decides what a request does.

Identity: system 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC,
MAVLink 2. ``custom_mode`` in PX4's layout (``protocols.mavlink``), decoded by MAVSDK for generic
autopilots too. See ``docs/mavlink-vehicle.md`` for what MAVSDK, MAVProxy and QGC check.

Flight state -> mode shown in HEARTBEAT (PX4 names)::

    LANDED, HOVERING   AUTO.LOITER (POSCTL if the GCS selected POSCTL; OFFBOARD, below)
    TAKING_OFF         AUTO.TAKEOFF
    MISSION            AUTO.MISSION
    LANDING, EMERGENCY AUTO.LAND     (EMERGENCY also system_status MAV_STATE_EMERGENCY)
    OFFBOARD           when Telemetry.offboard, or when the GCS selected OFFBOARD (DO_SET_MODE 6,0 or
                       SET_MODE) and its setpoint stream is fresh, in LANDED / HOVERING / MISSION

system_status: EMERGENCY in EMERGENCY, else ACTIVE when armed, STANDBY when disarmed.

Commands (COMMAND_LONG and COMMAND_INT; every one is ACKed to its sender's sysid/compid in the tick
after it arrived; a retry -- the same command from the same sender within 1.0 s with no other
command in between -- gets the first answer again and is not executed twice). With a ``decide``
callable (the runtime's, :class:`flightctl.gcs.bridge.GcsBridge`) every request is judged as it is
made, so the ACK says what happened: ACCEPTED when the runtime did it (for a Kill: the link has been
told), DENIED when it refused (the runtime's pre-flight checks for Arm, Takeoff and the mission; its
STATUSTEXT says why). Without one, requests are queued (:meth:`GcsFace.next_request`) and ACKed on the
face's own checks below (``Telemetry.can_arm`` for an arm):

=====================================  =====================================================
MAV_CMD_COMPONENT_ARM_DISARM (400)     p1=1 -> Arm(True); p1=0 -> Arm(False) (on the ground; p2=21196:
                                       Arm(False, force=True)); p1=0, p2=21196 in the air -> Kill (the
                                       kill of QGroundControl and MAVSDK); p1=0 in the air otherwise
                                       DENIED; other p1 DENIED
MAV_CMD_DO_FLIGHTTERMINATION (185)     p1 > 0.5 -> Kill, in any state; otherwise FAILED (the command's
                                       definition: not activated)
MAV_CMD_NAV_TAKEOFF (22)               Takeoff(p7 or None for NaN; COMMAND_INT: z, AMSL when the
                                       frame is global); DENIED if disarmed, the altitude is outside
                                       (takeoff_min, takeoff_max] = (0.2, 3] m, or already flying
MAV_CMD_NAV_LAND (21)                  Land() always ACCEPTED (idempotent)
MAV_CMD_DO_SET_MODE (176)              p1 must have CUSTOM_MODE_ENABLED; (p2, p3) = PX4 (main, sub)
                                       among POSCTL, AUTO.LOITER, AUTO.TAKEOFF, AUTO.LAND,
                                       AUTO.MISSION (armed, and a mission loaded; AUTO without a sub-mode
                                       is AUTO.MISSION, as in PX4), OFFBOARD (needs a fresh setpoint
                                       stream) -> SetMode(main, sub); others DENIED
MAV_CMD_MISSION_START (300)            p1 first item (0: the current one) -> MissionSetCurrent, then as
                                       AUTO.MISSION
MAV_CMD_DO_SET_MISSION_CURRENT (224)   p1 item -> MissionSetCurrent; DENIED for an item not in the mission
MAV_CMD_SET_MESSAGE_INTERVAL (511)     p1 id, p2 us (-1 off, 0 default); UNSUPPORTED for ids we
                                       cannot produce
MAV_CMD_GET_MESSAGE_INTERVAL (510)     MESSAGE_INTERVAL reply
MAV_CMD_REQUEST_MESSAGE (512)          148 AUTOPILOT_VERSION, 242 HOME_POSITION and every streamed
                                       id are sent once; anything else UNSUPPORTED
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES AUTOPILOT_VERSION (MAVSDK's fallback)
MAV_CMD_GET_HOME_POSITION (410)        HOME_POSITION (MAVProxy polls it)
anything else                          MAV_RESULT_UNSUPPORTED
=====================================  =====================================================

Other messages: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (all params MAV_PARAM_TYPE_REAL32,
AUTOPILOT_VERSION advertises PARAM_FLOAT; an accepted set is echoed and becomes ParamSet, a refused
one is answered with the unchanged value and a STATUSTEXT), SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED
only, x/y/z must all be used; velocity/acceleration fields ignored; yaw used unless masked; z in
[0, max_altitude] (with a runtime ``geofence``: [0, 100] m, the runtime holds it at the fence) and
inside geofence_radius, else dropped with a STATUSTEXT), SET_MODE (like
DO_SET_MODE without an ACK), every mission message (upload, download, clear, set current) ->
:class:`flightctl.gcs.mission_protocol.MissionProtocol` (:attr:`GcsFace.mission`), whose events become
requests (MissionUploaded, MissionCleared, MissionSetCurrent); MISSION_CURRENT is streamed at 1 Hz and
:meth:`GcsFace.mission_reached` sends MISSION_ITEM_REACHED; TIMESYNC (tc1=0) and PING (target 0)
answered, FILE_TRANSFER_PROTOCOL NAKed at once (FTP is not advertised), HEARTBEAT recorded for
GCS-loss. Messages addressed to another system or component are ignored.

Signing (:meth:`GcsFace.enable_signing`, ``protocols.mavlink_signing``): with a key every frame sent is
signed and only correctly signed input passes (unsigned HEARTBEAT / RADIO_STATUS excepted); replays
(a timestamp not above the stream's last) are rejected, also across restarts when the runtime passes
the saved ``SigningState`` (:meth:`GcsFace.signing_state` to save it). Signatures are stamped by the
``signing_clock`` the face is given (``flightctl.signing.wall_timestamp`` for a live face; none: they
count up from the saved state or SETUP_SIGNING's initial timestamp). Without a key
:attr:`GcsFace.unauthenticated` is True and the first HEARTBEAT from a ground station (``gcs_sysid``,
MAV_TYPE_GCS) gets a STATUSTEXT
WARNING "Signing off: commands are unauthenticated". SETUP_SIGNING is refused (STATUSTEXT) while armed
and for the all-zero key; disarmed, the new key is applied at once and handed to the runtime to persist
(:meth:`GcsFace.take_new_key`), the way PX4 accepts it (PX4: USB only; here: whoever can reach the face,
which with signing on means the holder of the current key).

Link loss, on the caller's clock (simulated time in lockstep): :meth:`GcsFace.offboard_stale` (no
accepted SET_POSITION_TARGET_LOCAL_NED for COM_OF_LOSS_T seconds once the stream started) and
:meth:`GcsFace.gcs_lost` (no HEARTBEAT from ``gcs_sysid`` for COM_DL_LOSS_T seconds once one was
seen). The timeouts are read from the parameter table when it has those names, else the constructor
defaults. The face only reports; the runtime acts (hold, land) and may announce it with
:meth:`GcsFace.statustext`.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

from flightctl.gcs.mission_protocol import (
    FenceCleared,
    FenceUploaded,
    Limits,
    MissionCleared,
    MissionItem,
    MissionProtocol,
    MissionSetCurrent,
    MissionUploaded,
)
from flightctl.geofence import Geofence
from flightctl.messages import FlightState, Severity
from protocols.mavlink import (
    MODE_NAMES,
    Px4AutoSub,
    Px4Main,
    decode_custom_mode,
    encode_custom_mode,
    euler_to_quaternion,
    local_ned_to_global,
    mavlink2,
    mode_name,
    ned_to_paper_attitude,
    ned_to_paper_vector,
    new_codec,
    paper_to_ned_attitude,
    paper_to_ned_vector,
    parse_datagram,
)

m = mavlink2
Addr = Hashable | None

# ---------------------------------------------------------------------------------------------------
# values exchanged with the runtime


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What the face shows, paper frame (x fwd, y left, z up), SI units.

    flight_state: a ``flightctl.messages.FlightState`` (LANDED, TAKING_OFF, HOVERING, MISSION, LANDING,
        EMERGENCY; its string value is accepted and converted). position/velocity [m, m/s]; attitude
        (phi, theta, psi) [rad]; battery_pct [0..100]; battery_v [V] or None; load_pct: outer-loop
        budget use [%];
        setpoint (x, y, z) [m] or None; home (lat deg, lon deg, alt m AMSL) from config; landed: on
        the ground. can_arm: pre-arm checks pass (SYS_STATUS PREARM_CHECK bit; ARM DENIED when
        False, unless the runtime decides requests itself). unhealthy: the SYS_STATUS sensor bits
        (MAV_SYS_STATUS_*) the runtime knows to fail now (no vehicle state: the vehicle's sensors; a low
        battery; outside the geofence), cleared from ``onboard_control_sensors_health``. offboard: the
        runtime is following GCS setpoints. mission_loaded: AUTO.MISSION can be selected. mission_seq:
        the mission item being flown (None: the face's current item); mission_done: the mission ended
        (holding at its last item); mission_paused: it was left before its end and waits to be resumed.
    """

    t_us: int
    flight_state: FlightState = FlightState.LANDED
    armed: bool = False
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    battery_pct: float = 100.0
    battery_v: float | None = None
    load_pct: float = 0.0
    setpoint: tuple[float, float, float] | None = None
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    landed: bool = True
    can_arm: bool = True
    unhealthy: int = 0
    offboard: bool = False
    mission_loaded: bool = False
    mission_seq: int | None = None
    mission_done: bool = False
    mission_paused: bool = False

    def __post_init__(self) -> None:
        if type(self.flight_state) is not FlightState:  # a string at the edge (JSON, tests): convert it
            object.__setattr__(self, "flight_state", FlightState(self.flight_state))


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """A live parameter: current value and inclusive range; integer ones must be whole numbers."""

    value: float
    lo: float
    hi: float
    integer: bool = False


@dataclass(frozen=True, slots=True)
class Arm:
    arm: bool
    force: bool = False


@dataclass(frozen=True, slots=True)
class Kill:
    """Stop the motors now, wherever the vehicle is: ARM_DISARM(0, 21196) in the air, or
    DO_FLIGHTTERMINATION. ``who``: the command, in words, for the log."""

    who: str


@dataclass(frozen=True, slots=True)
class Takeoff:
    """altitude [m above take-off point]; None = the configured default (NAV_TAKEOFF p7 NaN)."""

    altitude: float | None


@dataclass(frozen=True, slots=True)
class Land:
    pass


@dataclass(frozen=True, slots=True)
class SetMode:
    """A PX4 (main, sub) mode the GCS selected; see ``protocols.mavlink.MODE_NAMES``."""

    main: int
    sub: int

    @property
    def name(self) -> str:
        return mode_name(self.main, self.sub)


@dataclass(frozen=True, slots=True)
class SetPosition:
    """Position setpoint [m] and yaw [rad] (None = keep), paper frame, from SET_POSITION_TARGET_LOCAL_NED."""

    x: float
    y: float
    z: float
    yaw: float | None = None


@dataclass(frozen=True, slots=True)
class ParamSet:
    name: str
    value: float


GcsRequest = (Arm | Kill | Takeoff | Land | SetMode | SetPosition | ParamSet | MissionUploaded | MissionCleared
              | MissionSetCurrent | FenceUploaded | FenceCleared)


# ---------------------------------------------------------------------------------------------------
# constants

SYSID = 1
COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
DEFAULT_GCS_SYSID = 255
FORCE_DISARM_MAGIC = 21196
RETRY_WINDOW_US = 1_000_000
MAX_STATUSTEXT = 200  # characters kept of one STATUSTEXT (4 chunks)
UNAUTHENTICATED_TEXT = "Signing off: commands are unauthenticated"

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

# modes a GCS may select, -> what must hold
_SELECTABLE = {
    (int(Px4Main.POSCTL), 0),
    (int(Px4Main.AUTO), int(Px4AutoSub.LOITER)),
    (int(Px4Main.AUTO), int(Px4AutoSub.TAKEOFF)),
    (int(Px4Main.AUTO), int(Px4AutoSub.LAND)),
    (int(Px4Main.AUTO), int(Px4AutoSub.MISSION)),
    (int(Px4Main.OFFBOARD), 0),
}
OFFBOARD = (int(Px4Main.OFFBOARD), 0)
POSCTL = (int(Px4Main.POSCTL), 0)
LOITER = (int(Px4Main.AUTO), int(Px4AutoSub.LOITER))
# state-changing commands whose retries are answered without executing them again
_DEDUPED = {
    m.MAV_CMD_COMPONENT_ARM_DISARM,
    m.MAV_CMD_DO_FLIGHTTERMINATION,
    m.MAV_CMD_NAV_TAKEOFF,
    m.MAV_CMD_NAV_LAND,
    m.MAV_CMD_DO_SET_MODE,
}
AIRBORNE = frozenset((FlightState.TAKING_OFF, FlightState.HOVERING, FlightState.MISSION, FlightState.LANDING))

# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK)
_IGNORE_XYZ = 0b111
_IGNORE_YAW = 1 << 10
_SP_MASK_POSITION_ONLY = 0b1001_1111_1000  # vel, acc, yaw rate ignored; x, y, z, yaw used


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


FLOAT32_MAX = 3.4028234663852886e38
SETPOINT_SANITY_M = 100.0
"""[m] with a runtime geofence (``geofence=``) a setpoint up to this high is passed on, and the runtime
holds it at the fence; above it (or below the ground) it is dropped as nonsense."""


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


# ---------------------------------------------------------------------------------------------------


class _To(Enum):
    """Whom an inbound message must be addressed to for the face to handle it."""

    COMPONENT = "component"  # target_system and target_component: ours or 0 (broadcast)
    SYSTEM = "system"  # target_system: ours or 0
    ANYONE = "anyone"  # no addressing check (the handler may have its own)


@dataclass
class _Inbound:
    msg: Any
    addr: Addr
    now_us: int


@dataclass
class _LastCmd:
    key: tuple[Any, ...]
    t_us: int
    result: int


@dataclass
class _Counters:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    commands: int = 0
    denied: int = 0
    unsupported: int = 0
    retries: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    tx_messages: int = 0
    statustext_dropped: int = 0
    unrepresentable: int = 0  # telemetry values beyond float32 or not finite, sent as NaN
    render_errors: int = 0  # messages that still could not be packed (skipped)
    extra: dict[str, int] = field(default_factory=dict)


class GcsFace:
    """Sans-IO MAVLink vehicle face toward ground stations. See the module docstring."""

    def __init__(
        self,
        params: Mapping[str, ParamSpec] | None = None,
        *,
        sysid: int = SYSID,
        compid: int = COMPID,
        gcs_sysid: int | Iterable[int] = (DEFAULT_GCS_SYSID, 245),
        takeoff_min: float = 0.2,
        takeoff_max: float = 3.0,
        max_altitude: float = 3.0,
        geofence_radius: float = 100.0,
        com_of_loss_t: float = 1.0,
        com_dl_loss_t: float = 10.0,
        announce_states: bool = True,
        version: tuple[int, int, int] = (0, 1, 0),
        uid: int = 0x464C_4354_4C00_0001,
        signing_clock: Callable[[], int] | None = None,
        mission_retry_s: float = 0.5,
        mission_retries: int = 5,
        decide: Callable[[GcsRequest], str] | None = None,
        geofence: Geofence | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.decide = decide
        """The runtime's judge of a request, called as it is made (within :meth:`tick`): "" = done, else
        why not (a command is then ACKed DENIED; the runtime tells the pilot why). None: requests are
        queued for :meth:`next_request` and the commands ACKed on the face's own checks."""
        self.accepted_messages = 0
        # heartbeats from any of these system ids feed COM_DL_LOSS_T (QGC/MAVProxy 255, MAVSDK 245)
        self.gcs_sysids = frozenset((gcs_sysid,) if isinstance(gcs_sysid, int) else gcs_sysid)
        self.takeoff_min = takeoff_min
        self.takeoff_max = takeoff_max
        self.max_altitude = max_altitude
        self.geofence_radius = geofence_radius
        self.announce_states = announce_states
        self.version = version
        self.uid = uid
        self._default_of_loss_t = com_of_loss_t
        self._default_dl_loss_t = com_dl_loss_t

        self._params: dict[str, ParamSpec] = {}
        for name, spec in (params or {}).items():
            if not 0 < len(name) <= 16:
                raise ValueError(f"parameter name must be 1..16 characters: {name!r}")
            if not spec.lo <= spec.value <= spec.hi:
                raise ValueError(f"parameter {name} = {spec.value} outside [{spec.lo}, {spec.hi}]")
            self._params[name] = spec
        self._param_names = list(self._params)

        self._tx = new_codec(sysid, compid)
        self._rx = new_codec(sysid, compid)
        self._inbound: deque[_Inbound] = deque(maxlen=1024)
        self._requests: deque[GcsRequest] = deque()
        self._out: list[tuple[Any, Addr]] = []  # a MAVLink message or a message id to render
        self._statustext: deque[tuple[int, str]] = deque(maxlen=64)
        self._statustext_id = 0
        self._last_cmd: dict[tuple[int, int], _LastCmd] = {}
        self._warned: dict[str, int] = {}

        self._interval_us: dict[int, int] = {k: self._default_interval(k) for k in DEFAULT_RATES_HZ}
        self._next_due: dict[int, int] = {}
        self._boot_us: int | None = None
        self._tel: Telemetry | None = None
        self._shown_state: tuple[FlightState, bool] | None = None

        self._sp_last_us: int | None = None
        self._gcs_last_us: int | None = None
        self._gcs_addr: Addr = None
        self._offboard_selected = False
        self._hold_mode = LOITER
        self._signing_key: bytes | None = None
        self._signing_link_id = 0
        self._signing_fn: Callable[[], int] | None = None
        # the signing timestamp source (10 us units since 2015-01-01 UTC), the only clock the face reads;
        # None: no clock, timestamps count signed frames up from a saved state or SETUP_SIGNING's
        self._signing_clock = signing_clock
        self._new_key: bytes | None = None
        self._contact = False  # a foreign system has spoken (the unsigned warning goes out once then)
        self.counters = _Counters()
        self.mission = MissionProtocol(self._tx, self.statustext, retry_s=mission_retry_s, retries=mission_retries,
                                       limits=Limits(3.0, takeoff_min, max_altitude), fence=geofence,
                                       decide=decide)

    # --------------------------------------------------------------------------------- public API

    def enable_signing(self, key: bytes, link_id: int = 0, state: Any = None,
                       timestamp_fn: Callable[[], int] | None = None) -> None:
        """MAVLink 2 signing: sign everything sent, reject unsigned/badly signed input (counted).

        Unsigned HEARTBEAT and RADIO_STATUS are still accepted, as the MAVLink signing spec allows.
        ``state``: a ``protocols.mavlink_signing.SigningState`` saved by the last run (timestamps start
        above it, its streams reject replays); ``timestamp_fn``: the signing clock (default: the
        face's ``signing_clock``).
        """
        from protocols.mavlink_signing import enable_signing, restore_state

        fn = timestamp_fn if timestamp_fn is not None else self._signing_clock
        for codec in (self._tx, self._rx):
            enable_signing(codec, key, link_id=link_id, timestamp_fn=fn)
            if state is not None:
                restore_state(codec, state)
        self._signing_key = bytes(key)
        self._signing_link_id = link_id
        self._signing_fn = fn

    @property
    def signing(self) -> bool:
        """True when MAVLink signing is on."""
        return self._signing_key is not None

    @property
    def unauthenticated(self) -> bool:
        """True when signing is off: anyone who can reach the socket may command the vehicle."""
        return self._signing_key is None

    def signing_rejected(self) -> int:
        from protocols.mavlink_signing import signing_counters

        return int(signing_counters(self._rx)["rejected"])

    def signing_state(self) -> Any:
        """The ``SigningState`` to persist (highest timestamp sent/accepted, per-stream timestamps)."""
        from protocols.mavlink_signing import codec_state

        return codec_state(self._tx, self._rx)

    def take_new_key(self) -> bytes | None:
        """A key installed by an accepted SETUP_SIGNING since the last call (to persist), or None."""
        key, self._new_key = self._new_key, None
        return key

    def receive(self, data: bytes, now_us: int, addr: Addr = None) -> None:
        """Take one datagram from ``addr``. Handling happens in the next :meth:`tick`; never raises."""
        self._boot(now_us)
        self.counters.rx_datagrams += 1
        msgs, bad = parse_datagram(self._rx, bytes(data))
        self.counters.rx_bad += bad
        for msg in msgs:
            self.counters.rx_messages += 1
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                continue  # our own echo
            if not self.signing or msg.get_signed():
                self.accepted_messages += 1  # what may move a udpin server's stream to its sender
            if isinstance(msg, m.MAVLink_heartbeat_message):
                # bookkeeping at arrival time: loss timers must not depend on tick timing
                if msg.get_srcSystem() in self.gcs_sysids and msg.type == m.MAV_TYPE_GCS:
                    self._gcs_last_us = now_us
                    self._gcs_addr = addr
                    if not self._contact:  # first contact with a ground station
                        self._contact = True
                        if self._signing_key is None:
                            self.statustext(Severity.WARNING, UNAUTHENTICATED_TEXT)
                continue
            self._inbound.append(_Inbound(msg, addr, now_us))

    def _request(self, req: GcsRequest) -> str:
        """Hand ``req`` to the runtime: decided now (``decide``) or queued; "" or why it was refused."""
        if self.decide is None:
            self._requests.append(req)
            return ""
        return self.decide(req)

    def next_request(self) -> GcsRequest | None:
        """The next thing the ground station asked for, or None."""
        return self._requests.popleft() if self._requests else None

    def named_value(self, name: str, value: float, now_us: int) -> None:
        """Queue a NAMED_VALUE_FLOAT (``name`` at most 10 characters) for every ground station (sent at
        the next tick): telemetry without a message of its own, e.g. the position source's health."""
        self._out.append((self._tx.named_value_float_encode(now_us // 1000 & 0xFFFFFFFF,
                                                            name.encode("ascii")[:10], float(value)), None))

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for every ground station (sent at the next tick, chunked past 50 chars)."""
        if len(self._statustext) == self._statustext.maxlen:
            self.counters.statustext_dropped += 1
        self._statustext.append((int(severity), str(text)[:MAX_STATUSTEXT]))

    def tick(self, now_us: int, telemetry: Telemetry | None = None) -> list[tuple[bytes, Addr]]:
        """Handle what arrived, then emit replies, STATUSTEXT and due streams: ``[(datagram, addr)]``.

        ``addr`` None means the ground station (the transport's default peer).
        """
        self._boot(now_us)
        if telemetry is not None:
            self._tel = telemetry
        tel = self._tel if self._tel is not None else Telemetry(t_us=now_us)
        tel, bad = representable(tel)  # a diverging estimate must not stop the face (nor the loop)
        if bad:
            self.counters.unrepresentable += bad
            self._warn_limited("unrepresentable", "Telemetry out of range: sent as unknown (NaN)", now_us)
        self._announce(tel)
        if self._offboard_selected and self.offboard_stale(now_us):
            self._offboard_selected = False
        while self._inbound:
            item = self._inbound.popleft()
            try:
                self._handle(item, tel)
            except Exception as exc:  # one bad message must not stop the face
                self._bump(f"handler_error:{type(item.msg).__name__}")
                self._warn_limited("handler", f"gcs: error handling {item.msg.get_type()}: {exc}", now_us)

        self._out.extend(self.mission.tick(now_us))
        out: list[tuple[bytes, Addr]] = []
        for what, addr in self._out:
            msg = self._render(what, tel, now_us) if isinstance(what, int) else what
            if msg is not None:
                self._pack(msg, addr, out)
        self._out.clear()
        while self._statustext:
            sev, text = self._statustext.popleft()
            for msg in self._statustext_msgs(sev, text):
                self._pack(msg, None, out)
        for msg_id, interval in self._interval_us.items():
            if interval <= 0:
                continue
            due = self._next_due.get(msg_id, now_us)
            if now_us < due:
                continue
            msg = self._render(msg_id, tel, now_us)
            if msg is not None:
                self._pack(msg, None, out)
            nxt = due + interval
            self._next_due[msg_id] = nxt if nxt > now_us else now_us + interval
        self.counters.tx_messages += len(out)
        return out

    # missions ---------------------------------------------------------------------------------------

    def load_mission(self, items: tuple[MissionItem, ...], home: tuple[float, float, float]) -> None:
        """Offer the runtime's own mission (``--mission``) for download, as if it had been uploaded."""
        self.mission.load(items, home)

    def mission_reached(self, seq: int) -> None:
        """The vehicle arrived at item ``seq``: MISSION_ITEM_REACHED, then MISSION_CURRENT, to everyone."""
        self._out.append((self._tx.mission_item_reached_encode(seq), None))
        self._out.append((m.MAVLINK_MSG_ID_MISSION_CURRENT, None))

    # link-loss bookkeeping -------------------------------------------------------------------------

    @property
    def com_of_loss_t(self) -> float:
        return self._param_or("COM_OF_LOSS_T", self._default_of_loss_t)

    @property
    def com_dl_loss_t(self) -> float:
        return self._param_or("COM_DL_LOSS_T", self._default_dl_loss_t)

    def offboard_stale(self, now_us: int) -> bool:
        """True when a setpoint stream started and nothing arrived for COM_OF_LOSS_T seconds."""
        return self._sp_last_us is not None and now_us - self._sp_last_us > self.com_of_loss_t * 1e6

    def offboard_active(self, now_us: int) -> bool:
        """True when the setpoint stream started and is fresh."""
        return self._sp_last_us is not None and not self.offboard_stale(now_us)

    def reset_offboard(self) -> None:
        """Forget the setpoint stream (e.g. after the runtime landed on a stale stream)."""
        self._sp_last_us = None
        self._offboard_selected = False

    def gcs_lost(self, now_us: int) -> bool:
        """True when a HEARTBEAT from ``gcs_sysid`` was seen once and none for COM_DL_LOSS_T seconds."""
        return self._gcs_last_us is not None and now_us - self._gcs_last_us > self.com_dl_loss_t * 1e6

    @property
    def gcs_seen(self) -> bool:
        return self._gcs_last_us is not None

    @property
    def offboard_selected(self) -> bool:
        return self._offboard_selected

    # parameters -------------------------------------------------------------------------------------

    @property
    def params(self) -> dict[str, ParamSpec]:
        return dict(self._params)

    def param(self, name: str) -> float:
        return self._params[name].value

    def update_param(self, name: str, value: float) -> None:
        """The runtime changed a parameter itself: store it and announce PARAM_VALUE to the GCS."""
        spec = self._params[name]
        self._params[name] = ParamSpec(float(value), spec.lo, spec.hi, spec.integer)
        self._out.append((self._param_value(name), None))

    # ------------------------------------------------------------------------------------ internals

    def _boot(self, now_us: int) -> None:
        if self._boot_us is None:
            self._boot_us = now_us

    def _time_boot_ms(self, now_us: int) -> int:
        return ((now_us - (self._boot_us or 0)) // 1000) & 0xFFFFFFFF

    def _param_or(self, name: str, default: float) -> float:
        spec = self._params.get(name)
        return float(spec.value) if spec is not None else float(default)

    @staticmethod
    def _default_interval(msg_id: int) -> int:
        hz = DEFAULT_RATES_HZ.get(msg_id, 0.0)
        return int(round(1e6 / hz)) if hz > 0 else 0

    def _bump(self, key: str) -> None:
        self.counters.extra[key] = self.counters.extra.get(key, 0) + 1

    def _warn_limited(self, key: str, text: str, now_us: int, every_us: int = 5_000_000) -> None:
        if len(self._warned) > 256:
            self._warned.clear()
        last = self._warned.get(key)
        if last is None or now_us - last >= every_us:
            self._warned[key] = now_us
            self.statustext(Severity.WARNING, text)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    def _announce(self, tel: Telemetry) -> None:
        shown = (tel.flight_state, tel.armed)
        if self._shown_state is not None and self.announce_states:
            old_state, old_armed = self._shown_state
            if tel.armed != old_armed:
                self.statustext(Severity.INFO, "Armed" if tel.armed else "Disarmed")
            if tel.flight_state != old_state:
                sev = Severity.CRITICAL if tel.flight_state is FlightState.EMERGENCY else Severity.INFO
                self.statustext(sev, f"Flight state {old_state.value} -> {tel.flight_state.value}")
        self._shown_state = shown

    # mode shown -------------------------------------------------------------------------------------

    def current_mode(self, tel: Telemetry, now_us: int) -> tuple[int, int]:
        """The PX4 (main, sub) the HEARTBEAT shows for ``tel`` (see the module docstring)."""
        st = tel.flight_state
        if st is FlightState.TAKING_OFF:
            return int(Px4Main.AUTO), int(Px4AutoSub.TAKEOFF)
        if st in (FlightState.LANDING, FlightState.EMERGENCY):
            return int(Px4Main.AUTO), int(Px4AutoSub.LAND)
        offboard = tel.offboard or (self._offboard_selected and self.offboard_active(now_us))
        if offboard:
            return OFFBOARD
        if st is FlightState.MISSION:
            return int(Px4Main.AUTO), int(Px4AutoSub.MISSION)
        return self._hold_mode

    # handling ---------------------------------------------------------------------------------------

    def _handle(self, item: _Inbound, tel: Telemetry) -> None:
        """Hand one message to its handler in :attr:`_inbound_handlers` (others are ignored)."""
        msg = item.msg
        entry = self._inbound_handlers.get(type(msg))  # pymavlink message classes have no subclasses
        if entry is None:
            return
        to, handler = entry
        if to is _To.COMPONENT and not self._for_us(msg.target_system, msg.target_component):
            return
        if to is _To.SYSTEM and not self._for_us(msg.target_system):
            return
        handler(self, msg, (msg.get_srcSystem(), msg.get_srcComponent()), item.addr, tel, item.now_us)

    # inbound handlers: (message, its sender's (sysid, compid), its address, telemetry, now) ------------

    def _on_command_long(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, None, msg.confirmation, src, addr, tel, now_us)

    def _on_command_int(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg.command, p, msg.frame, 0, src, addr, tel, now_us)

    def _on_set_position_target(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry,
                                now_us: int) -> None:
        self._setpoint(msg, tel, now_us)

    def _on_param_request_list(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry,
                               now_us: int) -> None:
        for name in self._param_names:
            self._out.append((self._param_value(name), addr))

    def _on_param_request_read(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry,
                               now_us: int) -> None:
        self._param_read(msg, addr, now_us)

    def _on_param_set(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        self._param_set(msg, addr, now_us)

    def _on_set_mode(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        if msg.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = decode_custom_mode(msg.custom_mode)
            self._set_mode(main, sub, tel, now_us)
        else:
            self._warn_limited("set_mode", "SET_MODE needs a custom mode", now_us)

    def _on_mission(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        """Every mission message goes to :class:`MissionProtocol`; its events become requests."""
        flying = tel.flight_state is FlightState.MISSION and tel.armed
        self._out.extend(self.mission.receive(msg, now_us, src, addr, tel.home, flying_mission=flying))
        self._mission_events()

    def _mission_events(self) -> None:
        for ev in self.mission.take_events():
            self._request(ev)
        if self.mission.current_set:  # a set-current taken (decided or queued): MISSION_CURRENT shows it
            self.mission.current_set = False
            self._out.append((m.MAVLINK_MSG_ID_MISSION_CURRENT, None))

    def _on_timesync(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        if msg.tc1 == 0:
            self._out.append((self._tx.timesync_encode(now_us * 1000, msg.ts1), addr))

    def _on_ping(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        if msg.target_system == 0:
            self._out.append((self._tx.ping_encode(msg.time_usec, msg.seq, src[0], src[1]), addr))

    def _on_file_transfer(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        self._ftp_nak(msg, src, addr)

    def _on_setup_signing(self, msg: Any, src: tuple[int, int], addr: Addr, tel: Telemetry, now_us: int) -> None:
        self._setup_signing(msg, tel)

    # message type -> (whom it must be addressed to, handler); HEARTBEAT is handled on arrival
    _inbound_handlers: dict[type, tuple[_To, Callable[..., None]]] = {
        m.MAVLink_command_long_message: (_To.COMPONENT, _on_command_long),
        m.MAVLink_command_int_message: (_To.COMPONENT, _on_command_int),
        m.MAVLink_set_position_target_local_ned_message: (_To.COMPONENT, _on_set_position_target),
        m.MAVLink_param_request_list_message: (_To.COMPONENT, _on_param_request_list),
        m.MAVLink_param_request_read_message: (_To.COMPONENT, _on_param_request_read),
        m.MAVLink_param_set_message: (_To.COMPONENT, _on_param_set),
        m.MAVLink_set_mode_message: (_To.SYSTEM, _on_set_mode),
        m.MAVLink_mission_request_list_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_count_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_clear_all_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_item_int_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_item_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_request_int_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_request_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_ack_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_mission_set_current_message: (_To.COMPONENT, _on_mission),
        m.MAVLink_timesync_message: (_To.ANYONE, _on_timesync),
        m.MAVLink_ping_message: (_To.ANYONE, _on_ping),  # answered when target_system is 0 (a broadcast)
        m.MAVLink_file_transfer_protocol_message: (_To.COMPONENT, _on_file_transfer),
        m.MAVLink_setup_signing_message: (_To.COMPONENT, _on_setup_signing),
    }

    def _setup_signing(self, msg: Any, tel: Telemetry) -> None:
        """SETUP_SIGNING: refused while armed or for the all-zero key; else the key is applied to both
        directions at once (timestamps start at max(ours, initial_timestamp)) and handed to the runtime
        to persist (:meth:`take_new_key`). With signing on, only a correctly signed SETUP_SIGNING gets
        here (the codec rejects unsigned ones), so only the key holder can rotate the key."""
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if tel.armed:
            self._bump("setup_signing_refused")
            self.statustext(Severity.WARNING, "SETUP_SIGNING refused: armed (disarm first)")
            return
        if len(key) != 32 or key == bytes(32):
            self._bump("setup_signing_refused")
            self.statustext(Severity.WARNING, "SETUP_SIGNING refused: a zero key would turn signing off")
            return
        from protocols.mavlink_signing import SigningState, codec_state

        state = codec_state(self._tx, self._rx).merge(SigningState(int(msg.initial_timestamp)))
        self.enable_signing(key, self._signing_link_id, state=state, timestamp_fn=self._signing_fn)
        self._new_key = key
        self._bump("setup_signing_accepted")
        self.statustext(Severity.NOTICE, "Signing key updated")

    # commands ---------------------------------------------------------------------------------------

    def _command(
        self,
        command: int,
        p: tuple[float, ...],
        frame: int | None,
        confirmation: int,
        src: tuple[int, int],
        addr: Addr,
        tel: Telemetry,
        now_us: int,
    ) -> None:
        self.counters.commands += 1
        key = (command, frame, struct.pack("<7f", *[float(v) for v in p]))
        last = self._last_cmd.get(src)
        replies: list[tuple[Any, Addr]] = []
        if (
            command in _DEDUPED
            and last is not None
            and last.key == key
            and now_us - last.t_us <= RETRY_WINDOW_US
        ):
            self.counters.retries += 1
            result = last.result  # a retry: answer again, do not execute twice
        else:
            result = self._execute(command, p, frame, src, replies, tel, now_us)
            if result == m.MAV_RESULT_DENIED:
                self.counters.denied += 1
            elif result == m.MAV_RESULT_UNSUPPORTED:
                self.counters.unsupported += 1
        self._last_cmd[src] = _LastCmd(key, now_us, result)
        ack = self._tx.command_ack_encode(command, result, 0, 0, src[0], src[1])
        # the ACK goes before any reply the command asked for, the way PX4 answers
        self._out.append((ack, addr))
        self._out.extend((what, addr) for what, _unused in replies)

    def _execute(
        self,
        command: int,
        p: tuple[float, ...],
        frame: int | None,
        src: tuple[int, int],
        replies: list[tuple[Any, Addr]],
        tel: Telemetry,
        now_us: int,
    ) -> int:
        ok, denied, unsupported = m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_DENIED, m.MAV_RESULT_UNSUPPORTED
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                if self.decide is None and (not tel.can_arm or tel.flight_state is FlightState.EMERGENCY):
                    self.statustext(Severity.WARNING, "Arming denied: pre-arm checks failed")
                    return denied
                return denied if self._request(Arm(True)) else ok
            if p[0] == 0.0:
                force = p[1] == FORCE_DISARM_MAGIC
                if self._in_air(tel) and force:  # the kill (QGroundControl's and MAVSDK's)
                    return denied if self._request(Kill("the ground station (force disarm)")) else ok
                if self._in_air(tel) and self.decide is None:
                    self.statustext(Severity.WARNING, "Disarming denied: in the air (land first)")
                    return denied
                return denied if self._request(Arm(False, force=force)) else ok
            return denied
        if command == m.MAV_CMD_DO_FLIGHTTERMINATION:
            if not p[0] > 0.5:  # (NaN too) the command's definition: not activated, MAV_RESULT_FAILED
                return m.MAV_RESULT_FAILED
            return denied if self._request(Kill("the ground station (flight termination)")) else ok
        if command == m.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p, frame, tel)
        if command == m.MAV_CMD_NAV_LAND:
            self._offboard_selected = False
            self._request(Land())
            return ok
        if command == m.MAV_CMD_DO_SET_MODE:
            base = p[0]
            if not math.isfinite(base) or not int(base) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self.statustext(Severity.WARNING, "Mode change denied: custom mode flag not set")
                return denied
            if not (math.isfinite(p[1]) and math.isfinite(p[2])):
                return denied
            return self._set_mode(int(p[1]), int(p[2]), tel, now_us)
        if command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1], now_us)
        if command == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]):
                return denied
            msg_id = int(p[0])
            interval = self._interval_us.get(msg_id)
            value = 0 if interval is None else (interval if interval > 0 else -1)
            replies.append((self._tx.message_interval_encode(msg_id, value), None))
            return ok
        if command == m.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return denied
            msg_id = int(p[0])
            if msg_id not in DEFAULT_RATES_HZ:
                return unsupported
            replies.append((msg_id, None))
            return ok
        if command == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append((m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, None))
            return ok
        if command == m.MAV_CMD_GET_HOME_POSITION:
            replies.append((m.MAVLINK_MSG_ID_HOME_POSITION, None))
            return ok
        if command == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]) or not self.mission.request_set_current(int(p[0])):
                return denied
            self._mission_events()
            return ok
        if command == m.MAV_CMD_MISSION_START:
            first = p[0]
            if not (tel.mission_loaded or self.mission.items):
                self.statustext(Severity.WARNING, "Mission denied: no mission loaded")
                return denied
            if math.isfinite(first) and first > 0 and not self.mission.request_set_current(int(first)):
                return denied
            self._mission_events()
            return self._set_mode(int(Px4Main.AUTO), int(Px4AutoSub.MISSION), tel, now_us)
        return unsupported

    @staticmethod
    def _in_air(tel: Telemetry) -> bool:
        return tel.flight_state in AIRBORNE and not tel.landed

    def _takeoff(self, p: tuple[float, ...], frame: int | None, tel: Telemetry) -> int:
        alt: float | None = p[6]
        if alt is not None and math.isnan(alt):
            alt = None
        if alt is not None and frame in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT):
            alt = alt - tel.home[2]  # AMSL -> above home
        if alt is not None and not (math.isfinite(alt) and _f32(self.takeoff_min) < alt <= _f32(self.takeoff_max)):
            limits = f"({self.takeoff_min}, {self.takeoff_max}]"
            self.statustext(Severity.WARNING, f"Takeoff denied: altitude {alt:.2f} m outside {limits}")
            return m.MAV_RESULT_DENIED
        if not tel.armed:
            self.statustext(Severity.WARNING, "Takeoff denied: disarmed")
            return m.MAV_RESULT_DENIED
        if tel.flight_state not in (FlightState.LANDED, FlightState.TAKING_OFF):
            self.statustext(Severity.WARNING, f"Takeoff denied: {tel.flight_state.value}")
            return m.MAV_RESULT_DENIED
        self._offboard_selected = False
        return m.MAV_RESULT_DENIED if self._request(Takeoff(alt)) else m.MAV_RESULT_ACCEPTED

    def _set_mode(self, main: int, sub: int, tel: Telemetry, now_us: int) -> int:
        if main == Px4Main.AUTO and sub == 0:
            sub = int(Px4AutoSub.MISSION)  # PX4 reads the AUTO main mode without a sub-mode as AUTO.MISSION
        pair = (main, sub if main == Px4Main.AUTO else 0)
        name = mode_name(*pair)
        if pair not in _SELECTABLE:
            self.statustext(Severity.WARNING, f"Mode {name} not supported")
            return m.MAV_RESULT_DENIED
        if pair == OFFBOARD and not self.offboard_active(now_us):
            self.statustext(Severity.WARNING, "Offboard denied: stream setpoints first")
            return m.MAV_RESULT_DENIED
        in_mission = tel.flight_state is FlightState.MISSION
        if pair == (Px4Main.AUTO, Px4AutoSub.MISSION) and not (tel.mission_loaded or in_mission):
            self.statustext(Severity.WARNING, "Mission denied: no mission loaded")
            return m.MAV_RESULT_DENIED
        if pair == (Px4Main.AUTO, Px4AutoSub.MISSION) and not tel.armed:
            self.statustext(Severity.WARNING, "Mission denied: disarmed (arm first)")
            return m.MAV_RESULT_DENIED
        if pair == (Px4Main.AUTO, Px4AutoSub.TAKEOFF) and not tel.armed:
            self.statustext(Severity.WARNING, "Takeoff denied: disarmed")
            return m.MAV_RESULT_DENIED
        if self._request(SetMode(*pair)):
            return m.MAV_RESULT_DENIED
        self._offboard_selected = pair == OFFBOARD
        if pair in (POSCTL, LOITER):
            self._hold_mode = pair
        return m.MAV_RESULT_ACCEPTED

    def _set_interval(self, msg_id_f: float, interval_f: float, now_us: int) -> int:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_f)):
            return m.MAV_RESULT_DENIED
        msg_id = int(msg_id_f)
        if msg_id not in DEFAULT_RATES_HZ:
            return m.MAV_RESULT_UNSUPPORTED
        interval = int(interval_f)
        if interval == -1:
            self._interval_us[msg_id] = 0
        elif interval == 0:
            self._interval_us[msg_id] = self._default_interval(msg_id)
        elif interval > 0:
            self._interval_us[msg_id] = interval
        else:
            return m.MAV_RESULT_DENIED
        self._next_due[msg_id] = now_us
        return m.MAV_RESULT_ACCEPTED

    # setpoints --------------------------------------------------------------------------------------

    def _setpoint(self, msg: Any, tel: Telemetry, now_us: int) -> None:
        self.counters.setpoints += 1

        def reject(key: str, text: str) -> None:
            self.counters.setpoints_rejected += 1
            self._warn_limited(key, text, now_us)

        if msg.coordinate_frame != m.MAV_FRAME_LOCAL_NED:
            return reject("sp_frame", f"Setpoint ignored: frame {msg.coordinate_frame} (use LOCAL_NED)")
        if msg.type_mask & _IGNORE_XYZ:
            return reject("sp_mask", "Setpoint ignored: only position setpoints are supported")
        ned = (msg.x, msg.y, msg.z)
        if not all(math.isfinite(v) for v in ned):
            return reject("sp_nan", "Setpoint ignored: not finite")
        x, y, z = ned_to_paper_vector(ned)
        ceiling = self.max_altitude if self.mission.fence is None else SETPOINT_SANITY_M  # a fence holds it
        if not 0.0 <= z <= ceiling or math.hypot(x, y) > self.geofence_radius:
            return reject("sp_range", f"Setpoint ignored: outside limits ({x:.1f}, {y:.1f}, {z:.1f})")
        yaw: float | None = None
        if not msg.type_mask & _IGNORE_YAW and math.isfinite(msg.yaw):
            yaw = ned_to_paper_attitude((0.0, 0.0, msg.yaw))[2]
        self._sp_last_us = now_us
        self._request(SetPosition(x, y, z, yaw))

    # parameters -------------------------------------------------------------------------------------

    def _param_value(self, name: str) -> Any:
        spec = self._params[name]
        return self._tx.param_value_encode(
            name.encode("ascii"), spec.value, m.MAV_PARAM_TYPE_REAL32, len(self._param_names),
            self._param_names.index(name),
        )

    def _param_read(self, msg: Any, addr: Addr, now_us: int) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._out.append((self._param_value(self._param_names[msg.param_index]), addr))
            return
        name = msg.param_id
        if name in self._params:
            self._out.append((self._param_value(name), addr))
        else:
            self._warn_limited("param:" + name, f"Unknown parameter {name}", now_us, every_us=1_000_000)

    def _param_set(self, msg: Any, addr: Addr, now_us: int) -> None:
        name = msg.param_id
        spec = self._params.get(name)
        if spec is None:
            self._warn_limited("param:" + name, f"Unknown parameter {name}", now_us, every_us=1_000_000)
            return
        value = float(msg.param_value)
        ok = math.isfinite(value) and _f32(spec.lo) <= value <= _f32(spec.hi)
        if ok and spec.integer and value != round(value):
            ok = False
        if not ok:
            self.statustext(Severity.WARNING, f"{name}: {value:g} rejected, range [{spec.lo:g}, {spec.hi:g}]")
        elif _f32(value) != _f32(spec.value):
            if spec.integer:
                value = float(round(value))
            self._params[name] = ParamSpec(value, spec.lo, spec.hi, spec.integer)
            self._request(ParamSet(name, value))
            self.statustext(Severity.INFO, f"{name} = {value:g}")
        self._out.append((self._param_value(name), addr))

    # FTP --------------------------------------------------------------------------------------------

    def _ftp_nak(self, msg: Any, src: tuple[int, int], addr: Addr) -> None:
        req = bytes(msg.payload)
        seq = int.from_bytes(req[0:2], "little") if len(req) >= 2 else 0
        session = req[2] if len(req) > 2 else 0
        opcode = req[3] if len(req) > 3 else 0
        if opcode in (128, 129):  # an ACK/NAK: never answer those
            return
        # header: seq(2) session opcode=NAK size req_opcode burst_complete padding offset(4), then data
        err = 10 if opcode in (4, 6, 9) else 9  # FileNotFound for open/create, UnknownCommand otherwise
        payload = (
            ((seq + 1) & 0xFFFF).to_bytes(2, "little")
            + bytes([session, 129, 1, opcode, 0, 0])
            + (0).to_bytes(4, "little")
            + bytes([err])
        )
        payload = payload + bytes(251 - len(payload))
        self._out.append((self._tx.file_transfer_protocol_encode(0, src[0], src[1], list(payload)), addr))

    # rendering --------------------------------------------------------------------------------------

    def _render(self, msg_id: int, tel: Telemetry, now_us: int) -> Any:
        render = self._renderers.get(msg_id)
        if render is None:
            return None
        try:
            return render(self, tel, now_us)
        except (OverflowError, ValueError, struct.error):  # one bad message must not stop the others
            self.counters.render_errors += 1
            return None

    def _pack(self, msg: Any, addr: Addr, out: list[tuple[bytes, Addr]]) -> None:
        """Pack ``msg`` onto ``out``; a value its field cannot hold skips it (counted), never raises."""
        try:
            out.append((msg.pack(self._tx), addr))
        except (OverflowError, ValueError, struct.error):
            self.counters.render_errors += 1

    def _heartbeat(self, tel: Telemetry, now_us: int) -> Any:
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if tel.armed else 0)
        if tel.flight_state is FlightState.EMERGENCY:
            status = m.MAV_STATE_EMERGENCY
        else:
            status = m.MAV_STATE_ACTIVE if tel.armed else m.MAV_STATE_STANDBY
        custom = encode_custom_mode(*self.current_mode(tel, now_us))
        return self._tx.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, base, custom, status, 3)

    def _sys_status(self, tel: Telemetry, now_us: int) -> Any:
        armable = tel.can_arm and tel.flight_state is not FlightState.EMERGENCY
        health = SENSORS & ~tel.unhealthy
        if not armable:
            health &= ~m.MAV_SYS_STATUS_PREARM_CHECK
        volt = _clip_int(tel.battery_v * 1000.0, 0, 65534) if tel.battery_v is not None else 65535
        pct = _clip_int(tel.battery_pct, 0, 100) if math.isfinite(tel.battery_pct) else -1
        load = _clip_int(tel.load_pct * 10.0, 0, 1000)
        return self._tx.sys_status_encode(SENSORS, SENSORS, health, load, volt, -1, pct, 0, 0, 0, 0, 0, 0)

    def _attitude(self, tel: Telemetry, now_us: int) -> Any:
        roll, pitch, yaw = paper_to_ned_attitude(tel.attitude)
        return self._tx.attitude_encode(self._time_boot_ms(now_us), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _attitude_quaternion(self, tel: Telemetry, now_us: int) -> Any:
        q = euler_to_quaternion(*paper_to_ned_attitude(tel.attitude))
        return self._tx.attitude_quaternion_encode(self._time_boot_ms(now_us), *q, 0.0, 0.0, 0.0)

    def _local_position(self, tel: Telemetry, now_us: int) -> Any:
        x, y, z = paper_to_ned_vector(tel.position)
        vx, vy, vz = paper_to_ned_vector(tel.velocity)
        return self._tx.local_position_ned_encode(self._time_boot_ms(now_us), x, y, z, vx, vy, vz)

    def _global_position(self, tel: Telemetry, now_us: int) -> Any:
        ned = paper_to_ned_vector(tel.position)
        lat, lon, alt = local_ned_to_global(ned, tel.home)
        vx, vy, vz = paper_to_ned_vector(tel.velocity)
        yaw = paper_to_ned_attitude(tel.attitude)[2]
        hdg = _clip_int(math.degrees(yaw) % 360.0 * 100.0, 0, 35999)
        return self._tx.global_position_int_encode(
            self._time_boot_ms(now_us), _clip_int(lat * 1e7, -900_000_000, 900_000_000),
            _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000), _clip_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clip_int(-ned[2] * 1000.0, -(2**31), 2**31 - 1), _clip_int(vx * 100, -32768, 32767),
            _clip_int(vy * 100, -32768, 32767), _clip_int(vz * 100, -32768, 32767), hdg,
        )

    def _position_target(self, tel: Telemetry, now_us: int) -> Any:
        if tel.setpoint is None:
            return None
        x, y, z = paper_to_ned_vector(tel.setpoint)
        return self._tx.position_target_local_ned_encode(
            self._time_boot_ms(now_us), m.MAV_FRAME_LOCAL_NED, _SP_MASK_POSITION_ONLY | _IGNORE_YAW,
            x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )

    def _extended_sys_state(self, tel: Telemetry, now_us: int) -> Any:
        st = tel.flight_state
        if st is FlightState.TAKING_OFF:
            landed = m.MAV_LANDED_STATE_TAKEOFF
        elif st is FlightState.LANDING and not tel.landed:
            landed = m.MAV_LANDED_STATE_LANDING
        elif tel.landed:
            landed = m.MAV_LANDED_STATE_ON_GROUND
        else:
            landed = m.MAV_LANDED_STATE_IN_AIR
        return self._tx.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, landed)

    def _battery_status(self, tel: Telemetry, now_us: int) -> Any:
        volts = [65535] * 10
        if tel.battery_v is not None:
            volts[0] = _clip_int(tel.battery_v * 1000.0, 0, 65534)
        pct = _clip_int(tel.battery_pct, 0, 100) if math.isfinite(tel.battery_pct) else -1
        if pct < 0:
            charge = m.MAV_BATTERY_CHARGE_STATE_UNDEFINED
        elif pct < 10:
            charge = m.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif pct < 20:
            charge = m.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            charge = m.MAV_BATTERY_CHARGE_STATE_OK
        return self._tx.battery_status_encode(
            0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 32767, volts, -1, -1, -1, pct, 0, charge
        )

    def _home_position(self, tel: Telemetry, now_us: int) -> Any:
        lat, lon, alt = tel.home
        return self._tx.home_position_encode(
            _clip_int(lat * 1e7, -900_000_000, 900_000_000), _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
            _clip_int(alt * 1000.0, -(2**31), 2**31 - 1), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, now_us,
        )

    def _autopilot_version(self, tel: Telemetry, now_us: int) -> Any:
        major, minor, patch = self.version
        sw = (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | m.FIRMWARE_VERSION_TYPE_DEV
        return self._tx.autopilot_version_encode(
            CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.uid & 0xFFFF_FFFF_FFFF_FFFF
        )

    def _mission_current(self, tel: Telemetry, now_us: int) -> Any:
        n = len(self.mission.items)
        seq = tel.mission_seq if tel.mission_seq is not None else self.mission.current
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
        return self._tx.mission_current_encode(max(0, min(seq, 65535)), n if n else 65535, state, 0)

    _renderers: dict[int, Callable[[GcsFace, Telemetry, int], Any]] = {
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

    def _statustext_msgs(self, severity: int, text: str) -> list[Any]:
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= 50:
            return [self._tx.statustext_encode(severity, raw, 0, 0)]
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a NUL-terminated chunk marks the end
        return [self._tx.statustext_encode(severity, c, self._statustext_id, i) for i, c in enumerate(chunks)]


__all__ = [
    "MODE_NAMES",
    "Arm",
    "GcsFace",
    "GcsRequest",
    "Kill",
    "Land",
    "MissionCleared",
    "MissionSetCurrent",
    "MissionUploaded",
    "ParamSet",
    "ParamSpec",
    "SetMode",
    "SetPosition",
    "Severity",
    "Takeoff",
    "Telemetry",
]
