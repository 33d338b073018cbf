"""The events :class:`~.client.ClientSession` and :class:`~.drone.DroneSession` return from
``next_event()`` (see :mod:`.link`). Frozen values; don't subclass them.
"""

from __future__ import annotations

from dataclasses import dataclass

from .at import AtCommand, Pcmd, PcmdFlag, PcmdMag
from .navdata import Navdata

__all__ = [
    "BootstrapComplete",
    "Calibrate",
    "ClientEvent",
    "ComLost",
    "ComLostLanding",
    "ComRestored",
    "CommandReceived",
    "ConfigAck",
    "ConfigRequested",
    "ConfigSet",
    "ConfigTimeout",
    "CtrlAck",
    "DroneEvent",
    "Emergency",
    "FlatTrim",
    "Land",
    "Malformed",
    "Move",
    "NavdataReceived",
    "NavdataRequested",
    "NavdataTimeout",
    "RefConfirmed",
    "RefTimeout",
    "SequenceRejected",
    "Takeoff",
    "WatchdogReset",
    "WatchdogSet",
]


@dataclass(frozen=True, slots=True)
class Malformed:
    """The peer sent bytes we could not decode (either role). ``data`` is at most 64 bytes."""

    reason: str
    data: bytes = b""

    @classmethod
    def of(cls, reason: str, data: bytes) -> Malformed:
        """The event for ``data``, cut to its first 64 bytes."""
        return cls(reason, bytes(data[:64]))


@dataclass(frozen=True, slots=True)
class NavdataReceived:
    """Client: a valid, in-order navdata packet arrived at ``now_us``."""

    navdata: Navdata
    now_us: int


@dataclass(frozen=True, slots=True)
class BootstrapComplete:
    """Client: the navdata mode is set (``demo`` True = demo mode) and acknowledged."""

    demo: bool
    now_us: int


@dataclass(frozen=True, slots=True)
class ConfigAck:
    """Client: the drone acknowledged ``AT*CONFIG key=value`` (state bit 6 rose)."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class ConfigTimeout:
    """Client: no acknowledgement for ``key=value`` after all retries; it was dropped."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class WatchdogSet:
    """Client: navdata shows the communication watchdog bit (30); a COMWDG will go out on the
    next :meth:`ClientSession.tick`."""

    now_us: int


@dataclass(frozen=True, slots=True)
class NavdataTimeout:
    """Client: no valid navdata for ``silence_us`` microseconds; re-send :meth:`wakeup`."""

    silence_us: int


@dataclass(frozen=True, slots=True)
class RefConfirmed:
    """Client: navdata shows the state an AT*REF asked for (``goal``: ``"takeoff"``: flying,
    ``"land"``: landing or landed, ``"emergency"``: emergency, ``"reset"``: out of emergency) after
    the REF went out in ``cycles`` cycles over ``elapsed_us``."""

    goal: str
    cycles: int
    elapsed_us: int


@dataclass(frozen=True, slots=True)
class RefTimeout:
    """Client: navdata did not show the state asked for by ``goal`` within the timeout; the REF
    was sent in ``cycles`` cycles and is no longer repeated."""

    goal: str
    cycles: int
    elapsed_us: int


ClientEvent = (
    NavdataReceived
    | BootstrapComplete
    | ConfigAck
    | ConfigTimeout
    | WatchdogSet
    | NavdataTimeout
    | RefConfirmed
    | RefTimeout
    | Malformed
)
"""Everything :meth:`ClientSession.next_event` returns."""


@dataclass(frozen=True, slots=True)
class NavdataRequested:
    """Drone: a packet arrived on the navdata port; stream navdata to its source."""

    payload: bytes


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Drone: REF bit 9 went 0 -> 1 (take off)."""


@dataclass(frozen=True, slots=True)
class Land:
    """Drone: REF bit 9 went 1 -> 0 (land)."""


@dataclass(frozen=True, slots=True)
class Emergency:
    """Drone: REF bit 8 went 0 -> 1: toggle emergency (cut motors if flying normally, reset if
    in emergency)."""


@dataclass(frozen=True, slots=True)
class Move:
    """Drone: a PCMD or PCMD_MAG, as the firmware should apply it.

    ``roll``, ``pitch``, ``gaz``, ``yaw`` are fractions clamped to [-1, 1] of
    ``control:euler_angle_max`` (rad), ``control_vz_max`` (mm/s) and ``control_yaw`` (rad/s);
    all zero when ``hover`` (flag bit 0 clear). ``psi`` and ``psi_accuracy`` (clamped fractions)
    are None for a plain PCMD. ``command`` is the command as received.
    """

    hover: bool
    roll: float
    pitch: float
    gaz: float
    yaw: float
    combined_yaw: bool
    absolute_control: bool
    psi: float | None
    psi_accuracy: float | None
    command: Pcmd

    @classmethod
    def from_command(cls, cmd: Pcmd) -> Move:
        """Interpret a received PCMD/PCMD_MAG."""
        hover = not cmd.progressive
        values = (cmd.roll, cmd.pitch, cmd.gaz, cmd.yaw)
        r, p, g, y = (0.0, 0.0, 0.0, 0.0) if hover else tuple(_clamp(v) for v in values)
        mag = cmd if isinstance(cmd, PcmdMag) else None
        return cls(
            hover=hover,
            roll=r,
            pitch=p,
            gaz=g,
            yaw=y,
            combined_yaw=bool(cmd.flags & PcmdFlag.COMBINED_YAW),
            absolute_control=bool(cmd.flags & PcmdFlag.ABSOLUTE_CONTROL),
            psi=None if mag is None else _clamp(mag.psi),
            psi_accuracy=None if mag is None else _clamp(mag.psi_accuracy),
            command=cmd,
        )


@dataclass(frozen=True, slots=True)
class FlatTrim:
    """Drone: AT*FTRIM (flat trim; only valid on the ground)."""


@dataclass(frozen=True, slots=True)
class Calibrate:
    """Drone: AT*CALIB for ``device`` (0 = magnetometer; only valid in flight)."""

    device: int


@dataclass(frozen=True, slots=True)
class ConfigSet:
    """Drone: AT*CONFIG ``key=value`` was processed (state bit 6 is now set)."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class CtrlAck:
    """Drone: AT*CTRL mode 5, the CONFIG acknowledgement (state bit 6 is now clear)."""


@dataclass(frozen=True, slots=True)
class ConfigRequested:
    """Drone: AT*CTRL mode 4 (send the config file on TCP 5559) or 6 (custom config IDs)."""

    mode: int


@dataclass(frozen=True, slots=True)
class WatchdogReset:
    """Drone: AT*COMWDG (state bit 30 is now clear)."""


@dataclass(frozen=True, slots=True)
class CommandReceived:
    """Drone: any other accepted command (LED, ANIM, CONFIG_IDS, other CTRL modes, unknown)."""

    command: AtCommand


@dataclass(frozen=True, slots=True)
class SequenceRejected:
    """Drone: ``command`` was dropped because its seq is not above ``last_seq``."""

    command: AtCommand
    last_seq: int | None


@dataclass(frozen=True, slots=True)
class ComLost:
    """Drone: no AT command for ``silence_us`` (>= 2 s): hover, state bit 13 set."""

    silence_us: int


@dataclass(frozen=True, slots=True)
class ComLostLanding:
    """Drone: the link stayed lost ``general:com_watchdog`` seconds more: land."""

    silence_us: int


@dataclass(frozen=True, slots=True)
class ComRestored:
    """Drone: AT commands arrive again after a :class:`ComLost` lasting ``silence_us``."""

    silence_us: int


DroneEvent = (
    NavdataRequested
    | Takeoff
    | Land
    | Emergency
    | Move
    | FlatTrim
    | Calibrate
    | ConfigSet
    | CtrlAck
    | ConfigRequested
    | WatchdogReset
    | CommandReceived
    | SequenceRejected
    | ComLost
    | ComLostLanding
    | ComRestored
    | Malformed
)
"""Everything :meth:`DroneSession.next_event` returns."""


def _clamp(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x
