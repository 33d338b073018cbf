"""The values the ground-station face exchanges with the runtime, and how MAVLink's float32 carries one.

In: :class:`Telemetry` (what the face shows, fed to :meth:`flightctl.gcs.face.GcsFace.tick`) and
:class:`ParamSpec` (the live parameter table). Out: the :data:`GcsRequest` values, what the ground
station asked for (:meth:`flightctl.gcs.face.GcsFace.next_request`, or the runtime's ``decide``); and
:class:`Counters`, what the face counted.
All in the paper frame (x fwd, y left, z up), SI units. :class:`Telemetry`, :class:`ParamSpec` and the
request types are also importable from ``flightctl.gcs.face`` and ``flightctl.gcs``.
"""

from __future__ import annotations

import struct
from collections.abc import Hashable
from dataclasses import dataclass, field

from flightctl.gcs.mission_protocol import (
    FenceCleared,
    FenceUploaded,
    MissionCleared,
    MissionSetCurrent,
    MissionUploaded,
)
from flightctl.messages import FlightState
from protocols.mavlink import mode_name

Addr = Hashable | None
"""A datagram's peer, as the transport names it; None: the ground station (its default peer)."""

FLOAT32_MAX = 3.4028234663852886e38


def f32(x: float) -> float:
    """``x`` as a MAVLink float32 field carries it."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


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


@dataclass
class Counters:
    """What the face counted (``GcsFace.counters``); ``extra``: counters by name (handler errors, ...)."""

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


GcsRequest = (Arm | Kill | Takeoff | Land | SetMode | SetPosition | ParamSet | MissionUploaded | MissionCleared
              | MissionSetCurrent | FenceUploaded | FenceCleared)
