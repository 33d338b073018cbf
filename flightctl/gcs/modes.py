"""The mode the face shows, the modes a ground station may select, and its offboard setpoint stream.

Flight state -> mode shown in HEARTBEAT (PX4 names, ``custom_mode`` in ``protocols.mavlink``'s layout)::

    LANDED, HOVERING   AUTO.LOITER (POSCTL if the GCS selected POSCTL; OFFBOARD, below)
    TAKING_OFF         AUTO.TAKEOFF
    MISSION            AUTO.MISSION
    LANDING, EMERGENCY AUTO.LAND     (EMERGENCY also system_status MAV_STATE_EMERGENCY)
    OFFBOARD           when Telemetry.offboard, or when the GCS selected OFFBOARD (DO_SET_MODE 6,0 or
                       SET_MODE) and its setpoint stream is fresh, in HOVERING / MISSION (the states
                       whose setpoints the runtime flies)

Selectable (DO_SET_MODE, SET_MODE; PX4 (main, sub), AUTO without a sub-mode is AUTO.MISSION, as in PX4):
POSCTL, AUTO.LOITER, AUTO.TAKEOFF (armed), AUTO.LAND, AUTO.MISSION (armed, and a mission loaded or being
flown), OFFBOARD (needs a fresh setpoint stream, and the vehicle hovering or flying a mission: setpoints are
flown from the air, there is no offboard take-off); any other is refused with a STATUSTEXT (:func:`mode_denial`).
NAV_TAKEOFF (once its checks pass) and NAV_LAND deselect OFFBOARD; so do a stale stream (at the next
tick) and ``GcsFace.reset_offboard``.

SET_POSITION_TARGET_LOCAL_NED (:func:`parse_setpoint`): MAV_FRAME_LOCAL_NED only, x/y/z must all be used;
velocity/acceleration fields ignored; yaw used unless masked; z in [0, max_altitude] (with a runtime
``geofence``: [0, :data:`SETPOINT_SANITY_M`] m, the runtime holds it at the fence) and inside
geofence_radius, else dropped with a STATUSTEXT (one every 5 s for each reason). An accepted one
becomes ``SetPosition`` and keeps the stream fresh.

:class:`ModeState` holds what the ground station selected and when its last setpoint came; the loss
timeout (COM_OF_LOSS_T) is passed in, as it lives in the parameter table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flightctl.gcs.values import SetPosition, Telemetry
from flightctl.messages import FlightState
from protocols.mavlink import Px4AutoSub, Px4Main, mavlink2, mode_name, ned_to_paper_attitude, ned_to_paper_vector

m = mavlink2

OFFBOARD = (int(Px4Main.OFFBOARD), 0)
POSCTL = (int(Px4Main.POSCTL), 0)
LOITER = (int(Px4Main.AUTO), int(Px4AutoSub.LOITER))
MISSION = (int(Px4Main.AUTO), int(Px4AutoSub.MISSION))
TAKEOFF = (int(Px4Main.AUTO), int(Px4AutoSub.TAKEOFF))
LAND = (int(Px4Main.AUTO), int(Px4AutoSub.LAND))
FOLLOWS_SETPOINTS = frozenset((FlightState.HOVERING, FlightState.MISSION))
"""The flight states in which the runtime flies a ground station's setpoints (``FlightSupervisor.gcs_setpoint``)."""
SELECTABLE = {POSCTL, LOITER, TAKEOFF, LAND, MISSION, OFFBOARD}
"""The modes a GCS may select (what each needs: :func:`mode_denial`)."""

# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK)
IGNORE_XYZ = 0b111
IGNORE_YAW = 1 << 10
SP_MASK_POSITION_ONLY = 0b1001_1111_1000  # vel, acc, yaw rate ignored; x, y, z, yaw used

SETPOINT_SANITY_M = 100.0
"""[m] with a runtime geofence (``geofence=``) a setpoint up to this high is passed on, and the runtime
holds it at the fence; above it (or below the ground) it is dropped as nonsense."""


@dataclass
class ModeState:
    """What the ground station selected and when its setpoint stream last spoke (caller's clock, us)."""

    hold_mode: tuple[int, int] = LOITER  # shown while holding: AUTO.LOITER, or POSCTL once selected
    offboard_selected: bool = False
    sp_last_us: int | None = None  # the last accepted setpoint; None: no stream (yet, or forgotten)

    def stale(self, now_us: int, loss_t: float) -> bool:
        """True when a setpoint stream started and nothing arrived for ``loss_t`` seconds."""
        return self.sp_last_us is not None and now_us - self.sp_last_us > loss_t * 1e6

    def active(self, now_us: int, loss_t: float) -> bool:
        """True when the setpoint stream started and is fresh."""
        return self.sp_last_us is not None and not self.stale(now_us, loss_t)

    def select(self, pair: tuple[int, int]) -> None:
        """The runtime took the selected mode ``pair``."""
        self.offboard_selected = pair == OFFBOARD
        if pair in (POSCTL, LOITER):
            self.hold_mode = pair

    def shown(self, tel: Telemetry, now_us: int, loss_t: float) -> tuple[int, int]:
        """The PX4 (main, sub) the HEARTBEAT shows for ``tel`` (the module docstring's table)."""
        st = tel.flight_state
        if st is FlightState.TAKING_OFF:
            return TAKEOFF
        if st in (FlightState.LANDING, FlightState.EMERGENCY):
            return LAND
        if st in FOLLOWS_SETPOINTS and (tel.offboard or (self.offboard_selected and self.active(now_us, loss_t))):
            return OFFBOARD
        if st is FlightState.MISSION:
            return MISSION
        return self.hold_mode


def selected_pair(main: int, sub: int) -> tuple[int, int]:
    """The (main, sub) a request for PX4 mode ``main``, ``sub`` selects (AUTO alone: AUTO.MISSION)."""
    if main == Px4Main.AUTO and sub == 0:
        sub = int(Px4AutoSub.MISSION)  # PX4 reads the AUTO main mode without a sub-mode as AUTO.MISSION
    return main, sub if main == Px4Main.AUTO else 0


def mode_denial(pair: tuple[int, int], tel: Telemetry, offboard_active: bool) -> str | None:
    """Why mode ``pair`` may not be selected now (the STATUSTEXT), or None."""
    if pair not in SELECTABLE:
        return f"Mode {mode_name(*pair)} not supported"
    if pair == OFFBOARD and not offboard_active:
        return "Offboard denied: stream setpoints first"
    if pair == OFFBOARD and tel.flight_state not in FOLLOWS_SETPOINTS:
        return "Offboard denied: take off first"
    in_mission = tel.flight_state is FlightState.MISSION
    if pair == MISSION and not (tel.mission_loaded or in_mission):
        return "Mission denied: no mission loaded"
    if pair == MISSION and not tel.armed:
        return "Mission denied: disarmed (arm first)"
    if pair == TAKEOFF and not tel.armed:
        return "Takeoff denied: disarmed"
    return None


def parse_setpoint(msg: Any, max_altitude: float, radius: float, fenced: bool) -> SetPosition | tuple[str, str]:
    """A SET_POSITION_TARGET_LOCAL_NED as a paper-frame :class:`SetPosition`, or why it is dropped:
    (a key to rate-limit the warning by, the warning). ``fenced``: the runtime holds a geofence."""
    if msg.coordinate_frame != m.MAV_FRAME_LOCAL_NED:
        return "sp_frame", f"Setpoint ignored: frame {msg.coordinate_frame} (use LOCAL_NED)"
    if msg.type_mask & IGNORE_XYZ:
        return "sp_mask", "Setpoint ignored: only position setpoints are supported"
    ned = (msg.x, msg.y, msg.z)
    if not all(math.isfinite(v) for v in ned):
        return "sp_nan", "Setpoint ignored: not finite"
    x, y, z = ned_to_paper_vector(ned)
    ceiling = SETPOINT_SANITY_M if fenced else max_altitude  # a fence holds it
    if not 0.0 <= z <= ceiling or math.hypot(x, y) > radius:
        return "sp_range", f"Setpoint ignored: outside limits ({x:.1f}, {y:.1f}, {z:.1f})"
    yaw: float | None = None
    if not msg.type_mask & IGNORE_YAW and math.isfinite(msg.yaw):
        yaw = ned_to_paper_attitude((0.0, 0.0, msg.yaw))[2]
    return SetPosition(x, y, z, yaw)
