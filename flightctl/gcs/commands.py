"""COMMAND_LONG and COMMAND_INT: what each command does and what its COMMAND_ACK says.

Every command is ACKed to its sender's sysid/compid in the tick after it arrived, the ACK before any
reply the command asked for (the way PX4 answers). A retry -- the same command from the same sender
within 1.0 s with no other command in between -- of a state-changing command (:data:`DEDUPED`) gets the
first answer again and is not executed twice (:class:`Retries`). With a ``decide`` callable (the
runtime's, :class:`flightctl.gcs.bridge.GcsBridge`) every request is judged as it is made, so the ACK
says what happened: ACCEPTED when the runtime did it (for a Kill: the link has been told), DENIED when
it refused (the runtime's pre-flight checks for Arm, Takeoff and the mission; its STATUSTEXT says why).
Without one, requests are queued (``GcsFace.next_request``) and ACKed on the face's own checks below
(``Telemetry.can_arm`` for an arm):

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

A command that needs a number it is not given (NaN) is DENIED. SET_MODE (the message) is selected as
DO_SET_MODE, without an ACK (:func:`set_mode`; what a mode needs: ``flightctl.gcs.modes``).

Every handler takes a :class:`CommandContext`: the parts of the face a command may read or change,
named and handed over explicitly (the face builds one per command from its current settings), so no
handler reaches into the face's other state.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flightctl.gcs.mission_protocol import MissionProtocol
from flightctl.gcs.modes import ModeState, mode_denial, selected_pair
from flightctl.gcs.streams import DEFAULT_RATES_HZ, StreamSchedule
from flightctl.gcs.values import Arm, GcsRequest, Kill, Land, SetMode, Takeoff, Telemetry, f32
from flightctl.messages import FlightState, Severity
from protocols.mavlink import Px4AutoSub, Px4Main, mavlink2

m = mavlink2

FORCE_DISARM_MAGIC = 21196
RETRY_WINDOW_US = 1_000_000
# state-changing commands whose retries are answered without executing them again
DEDUPED = {
    m.MAV_CMD_COMPONENT_ARM_DISARM,
    m.MAV_CMD_DO_FLIGHTTERMINATION,
    m.MAV_CMD_NAV_TAKEOFF,
    m.MAV_CMD_NAV_LAND,
    m.MAV_CMD_DO_SET_MODE,
}
AIRBORNE = frozenset((FlightState.TAKING_OFF, FlightState.HOVERING, FlightState.MISSION, FlightState.LANDING))

_OK, _DENIED, _UNSUPPORTED = m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_DENIED, m.MAV_RESULT_UNSUPPORTED


@dataclass(frozen=True, slots=True)
class CommandContext:
    """What one command may use: the telemetry and time it is judged against, and the face's parts."""

    tel: Telemetry
    now_us: int
    frame: int | None  # COMMAND_INT's frame; None for COMMAND_LONG
    request: Callable[[GcsRequest], str]  # hand a request to the runtime: "" done, else why not
    say: Callable[[int, str], None]  # queue a STATUSTEXT
    judged: bool  # the runtime decides requests (the face's own arm/disarm checks are skipped)
    modes: ModeState
    of_loss_t: float  # [s] COM_OF_LOSS_T: how long the setpoint stream stays fresh
    schedule: StreamSchedule
    mission: MissionProtocol
    mission_events: Callable[[], None]  # turn the mission protocol's events into requests
    tx: Any  # the face's sending codec
    takeoff_range: tuple[float, float]  # (takeoff_min, takeoff_max] [m]
    replies: list[Any]  # what the command asks to send after its ACK: a message or a message id


# ---------------------------------------------------------------------------------------------------
# retries


@dataclass
class _LastCmd:
    key: tuple[Any, ...]
    t_us: int
    result: int


def command_key(command: int, frame: int | None, p: tuple[float, ...]) -> tuple[Any, ...]:
    """What makes two commands the same (their params as the float32 they came in)."""
    return command, frame, struct.pack("<7f", *[float(v) for v in p])


class Retries:
    """The last command of each sender, to answer a retry of it without executing it again."""

    def __init__(self) -> None:
        self._last: dict[tuple[int, int], _LastCmd] = {}

    def run(self, c: CommandContext, command: int, p: tuple[float, ...], src: tuple[int, int],
            confirmation: int | None = None) -> tuple[int, bool]:
        """Execute ``command`` (params ``p``) from ``src`` unless it is a retry of a :data:`DEDUPED` one
        (answered with the first result): (its MAV_RESULT, whether it was a retry). ``confirmation``: COMMAND_LONG's
        (0: a first transmission, judged afresh; 1-255: a resend); None for COMMAND_INT, which has none: the
        same command within :data:`RETRY_WINDOW_US` is its resend."""
        key = command_key(command, c.frame, p)
        last = self._last.get(src)
        retry = (command in DEDUPED and last is not None and last.key == key and c.now_us - last.t_us <= RETRY_WINDOW_US
                 and (confirmation is None or confirmation > 0))
        result = last.result if retry and last is not None else execute(c, command, p)
        self._last[src] = _LastCmd(key, c.now_us, result)
        return result, retry


# ---------------------------------------------------------------------------------------------------
# the commands: (context, params p1..p7) -> MAV_RESULT


def in_air(tel: Telemetry) -> bool:
    return tel.flight_state in AIRBORNE and not tel.landed


def _result(refusal: str) -> int:
    """The ACK of a request the runtime took ("") or refused."""
    return _DENIED if refusal else _OK


def _arm_disarm(c: CommandContext, p: tuple[float, ...]) -> int:
    tel = c.tel
    if p[0] == 1.0:
        if not c.judged and (not tel.can_arm or tel.flight_state is FlightState.EMERGENCY):
            c.say(Severity.WARNING, "Arming denied: pre-arm checks failed")
            return _DENIED
        return _result(c.request(Arm(True)))
    if p[0] == 0.0:
        force = p[1] == FORCE_DISARM_MAGIC
        if in_air(tel) and force:  # the kill (QGroundControl's and MAVSDK's)
            return _result(c.request(Kill("the ground station (force disarm)")))
        if in_air(tel) and not c.judged:
            c.say(Severity.WARNING, "Disarming denied: in the air (land first)")
            return _DENIED
        return _result(c.request(Arm(False, force=force)))
    return _DENIED


def _flight_termination(c: CommandContext, p: tuple[float, ...]) -> int:
    if not p[0] > 0.5:  # (NaN too) the command's definition: not activated, MAV_RESULT_FAILED
        return m.MAV_RESULT_FAILED
    return _result(c.request(Kill("the ground station (flight termination)")))


def _takeoff(c: CommandContext, p: tuple[float, ...]) -> int:
    tel = c.tel
    lo, hi = c.takeoff_range
    alt: float | None = p[6]
    if alt is not None and math.isnan(alt):
        alt = None
    if alt is not None and c.frame in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT):
        alt = alt - tel.home[2]  # AMSL -> above home
    if alt is not None and not (math.isfinite(alt) and f32(lo) < alt <= f32(hi)):
        c.say(Severity.WARNING, f"Takeoff denied: altitude {alt:.2f} m outside ({lo}, {hi}]")
        return _DENIED
    if not tel.armed:
        c.say(Severity.WARNING, "Takeoff denied: disarmed")
        return _DENIED
    if tel.flight_state not in (FlightState.LANDED, FlightState.TAKING_OFF):
        c.say(Severity.WARNING, f"Takeoff denied: {tel.flight_state.value}")
        return _DENIED
    c.modes.offboard_selected = False
    return _result(c.request(Takeoff(alt)))


def _land(c: CommandContext, p: tuple[float, ...]) -> int:
    c.modes.offboard_selected = False
    c.request(Land())
    return _OK


def set_mode(c: CommandContext, main: int, sub: int) -> int:
    """Select PX4 mode (``main``, ``sub``) (DO_SET_MODE, SET_MODE, MISSION_START): its MAV_RESULT."""
    pair = selected_pair(main, sub)
    denial = mode_denial(pair, c.tel, c.modes.active(c.now_us, c.of_loss_t))
    if denial is not None:
        c.say(Severity.WARNING, denial)
        return _DENIED
    if c.request(SetMode(*pair)):
        return _DENIED
    c.modes.select(pair)
    return _OK


def _do_set_mode(c: CommandContext, p: tuple[float, ...]) -> int:
    base = p[0]
    if not math.isfinite(base) or not int(base) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        c.say(Severity.WARNING, "Mode change denied: custom mode flag not set")
        return _DENIED
    if not (math.isfinite(p[1]) and math.isfinite(p[2])):
        return _DENIED
    return set_mode(c, int(p[1]), int(p[2]))


def _set_message_interval(c: CommandContext, p: tuple[float, ...]) -> int:
    return c.schedule.set_interval(p[0], p[1], c.now_us)


def _get_message_interval(c: CommandContext, p: tuple[float, ...]) -> int:
    if not math.isfinite(p[0]):
        return _DENIED
    msg_id = int(p[0])
    c.replies.append(c.tx.message_interval_encode(msg_id, c.schedule.reported_interval(msg_id)))
    return _OK


def _request_message(c: CommandContext, p: tuple[float, ...]) -> int:
    if not math.isfinite(p[0]):
        return _DENIED
    msg_id = int(p[0])
    if msg_id not in DEFAULT_RATES_HZ:
        return _UNSUPPORTED
    c.replies.append(msg_id)
    return _OK


def _reply_with(msg_id: int) -> Callable[[CommandContext, tuple[float, ...]], int]:
    """A command answered with message ``msg_id`` (rendered when sent)."""

    def handler(c: CommandContext, p: tuple[float, ...]) -> int:
        c.replies.append(msg_id)
        return _OK

    return handler


def _set_mission_current(c: CommandContext, p: tuple[float, ...]) -> int:
    if not math.isfinite(p[0]) or not c.mission.request_set_current(int(p[0])):
        return _DENIED
    c.mission_events()
    return _OK


def _mission_start(c: CommandContext, p: tuple[float, ...]) -> int:
    first = p[0]
    if not (c.tel.mission_loaded or c.mission.items):
        c.say(Severity.WARNING, "Mission denied: no mission loaded")
        return _DENIED
    if math.isfinite(first) and first > 0 and not c.mission.request_set_current(int(first)):
        return _DENIED
    c.mission_events()
    return set_mode(c, int(Px4Main.AUTO), int(Px4AutoSub.MISSION))


COMMANDS: dict[int, Callable[[CommandContext, tuple[float, ...]], int]] = {
    m.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    m.MAV_CMD_DO_FLIGHTTERMINATION: _flight_termination,
    m.MAV_CMD_NAV_TAKEOFF: _takeoff,
    m.MAV_CMD_NAV_LAND: _land,
    m.MAV_CMD_DO_SET_MODE: _do_set_mode,
    m.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    m.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    m.MAV_CMD_REQUEST_MESSAGE: _request_message,
    m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _reply_with(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    m.MAV_CMD_GET_HOME_POSITION: _reply_with(m.MAVLINK_MSG_ID_HOME_POSITION),
    m.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    m.MAV_CMD_MISSION_START: _mission_start,
}
"""command id -> handler (the module docstring's table); any other command is UNSUPPORTED."""


def execute(c: CommandContext, command: int, p: tuple[float, ...]) -> int:
    """Carry out ``command`` with params ``p`` (p1..p7): its MAV_RESULT."""
    handler = COMMANDS.get(command)
    return _UNSUPPORTED if handler is None else handler(c, p)
