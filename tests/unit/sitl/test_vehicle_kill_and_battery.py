"""The MAVLink and CAN vehicles' shared flight logic (:class:`sitl.vehicle_model.VehicleModel`), pure: flight
termination (the kill) and the battery model of the emulated AR.Drone; and how each face carries them
(HEARTBEAT system_status, COMMAND_ACK, SYS_STATUS / BATTERY_STATUS; CAN STATUS)."""

from __future__ import annotations

import can
import pytest

from protocols.can import Action, ControllerHeartbeat, HeartbeatFlags, StatusFrame, decode, encode
from protocols.can import Phase as CanPhase
from protocols.mavlink import mavlink2, new_codec, parse_datagram
from sitl.can_vehicle import CanVehicle
from sitl.config import linear_plant_params
from sitl.mavlink_vehicle import FORCE_DISARM, MavlinkVehicle
from sitl.plant.linear import LinearPlant
from sitl.vehicle_model import VehicleModel, VehiclePhase

M = mavlink2
S = 1_000_000  # [us]


def model(**kw: float) -> VehicleModel:
    plant = LinearPlant(linear_plant_params(options={}), seed=1)
    plant.reset((0.3, -0.2, 0.0))
    return VehicleModel(plant, **kw)  # type: ignore[arg-type]


def in_the_air(md: VehicleModel, t: int = 0) -> int:
    """Arm, take off, climb to the hold; the time reached [us]."""
    assert md.arm(t) == "" and md.takeoff(t) == ""
    while md.phase != VehiclePhase.HOLD:
        t += 20_000
        md.advance(t)
        assert t < 10 * S
    assert md.plant.position[2] > 0.9
    return t


# ---- VehicleModel ----------------------------------------------------------------------------------


def test_terminate_in_the_air_cuts_the_motors_puts_the_plant_down_and_latches() -> None:
    md = model()
    t = in_the_air(md)
    x, y = float(md.plant.position[0]), float(md.plant.position[1])
    assert md.terminate(t) == ""
    assert md.phase == VehiclePhase.EMERGENCY and not md.armed and not md.airborne and md.target is None
    assert md.plant.position[2] == 0.0 and (md.plant.position[0], md.plant.position[1]) == pytest.approx((x, y))
    assert md.events[-2:] == ["motors cut", "flight termination (HOLD)"]
    md.advance(t + S)
    assert md.plant.position[2] == 0.0  # it lies there
    assert md.arm(t + S) == "emergency" and md.takeoff(t + S) == "busy (EMERGENCY)"
    assert md.land(t + S) == "" and md.disarm(t + S, force=True) == "" and md.phase == VehiclePhase.EMERGENCY
    n = len(md.events)
    assert md.terminate(t + 2 * S) == "" and len(md.events) == n  # idempotent: a retried command


def test_terminate_on_the_ground_latches_without_cutting_anything() -> None:
    md = model()
    assert md.terminate(0) == ""
    assert md.phase == VehiclePhase.EMERGENCY and md.events == ["flight termination (LANDED)"]
    assert md.arm(1) == "emergency"


def test_the_battery_starts_where_told_and_drains_only_in_the_air() -> None:
    md = model(battery_start_pct=10.0, battery_drain_pct_s=2.0)
    assert md.battery_pct == 10.0
    md.advance(0)
    md.advance(3 * S)
    assert md.battery_pct == 10.0  # on the ground: no drain
    t = in_the_air(md, 3 * S)
    b0, t0 = md.battery_pct, t
    md.advance(t + 2 * S)
    assert b0 - md.battery_pct == pytest.approx(2.0 * 2.0)
    assert 10.0 - b0 == pytest.approx(2.0 * (t0 - 3 * S) / S, abs=2.0 * 0.02)  # the climb drained it too
    md.advance(t + 60 * S)
    assert md.battery_pct == 0.0  # never below 0


def test_an_empty_battery_refuses_the_take_off() -> None:
    md = model(battery_start_pct=0.0)
    assert md.arm(0) == "" and md.takeoff(0) == "battery empty" and md.phase == VehiclePhase.LANDED


# ---- the MAVLink face ------------------------------------------------------------------------------


def _command(gcs, command: int, *params: float) -> bytes:
    p = (list(params) + [0.0] * 7)[:7]
    return bytes(gcs.command_long_encode(1, 1, command, 0, *p).pack(gcs))


def _replies(gcs, data: list[bytes]) -> list:
    out = []
    for d in data:
        msgs, bad = parse_datagram(gcs, d)
        assert bad == 0
        out.extend(msgs)
    return out


def test_mavlink_flight_termination_acks_and_reports_it_in_the_heartbeat() -> None:
    md = model(battery_start_pct=10.0)
    veh = MavlinkVehicle(md)
    gcs = new_codec(255, 191)
    t = in_the_air(md)
    (ack,) = _replies(gcs, veh.receive(_command(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, 0.0), t))
    assert (ack.command, ack.result) == (M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_RESULT_FAILED)  # param1 0: not activated
    assert md.airborne
    (ack,) = _replies(gcs, veh.receive(_command(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, 1.0), t))
    assert ack.result == M.MAV_RESULT_ACCEPTED and md.phase == VehiclePhase.EMERGENCY
    (ack,) = _replies(gcs, veh.receive(_command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM), t))
    assert ack.result == M.MAV_RESULT_ACCEPTED  # the link's second kill command: nothing left to do
    (ack,) = _replies(gcs, veh.receive(_command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), t))
    assert ack.result == M.MAV_RESULT_DENIED
    msgs = {m.get_type(): m for m in _replies(gcs, veh.tick(t + 1))}
    hb = msgs["HEARTBEAT"]
    assert hb.system_status == M.MAV_STATE_FLIGHT_TERMINATION and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert msgs["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert msgs["LOCAL_POSITION_NED"].z == 0.0
    assert msgs["SYS_STATUS"].battery_remaining == 10 and msgs["BATTERY_STATUS"].battery_remaining == 10


def test_mavlink_heartbeat_status_before_the_kill() -> None:
    md = model()
    veh = MavlinkVehicle(md)
    gcs = new_codec(255, 191)
    (hb,) = [m for m in _replies(gcs, veh.tick(0)) if m.get_type() == "HEARTBEAT"]
    assert hb.system_status == M.MAV_STATE_STANDBY
    md.arm(1)
    veh.intervals = {M.MAVLINK_MSG_ID_HEARTBEAT: 1_000_000}
    (hb,) = _replies(gcs, veh.tick(2_000_000))
    assert hb.system_status == M.MAV_STATE_ACTIVE


# ---- the CAN face ----------------------------------------------------------------------------------


def _heartbeat(seq: int, action: Action, action_seq: int) -> can.Message:
    return encode(ControllerHeartbeat(seq, HeartbeatFlags.HOVER, action, action_seq, 1.0))


def _status(veh: CanVehicle, t: int) -> StatusFrame:
    frames = [decode(m) for m in veh.frames(t)]
    (st,) = [f for f in frames if isinstance(f, StatusFrame)]
    return st


def test_can_emergency_is_flight_termination_and_status_carries_it_and_the_battery() -> None:
    md = model(battery_start_pct=10.0)
    veh = CanVehicle(md)
    assert _status(veh, 0).battery_pct == 10
    veh.receive(_heartbeat(1, Action.TAKEOFF, 1), 0)
    t = 0
    while md.phase != VehiclePhase.HOLD:
        t += 20_000
        veh.frames(t)
        assert t < 10 * S
    veh.receive(_heartbeat(2, Action.EMERGENCY, 2), t)
    st = _status(veh, t + 10_000)
    assert st.phase == CanPhase.EMERGENCY and st.action_ack_seq == 2 and md.plant.position[2] == 0.0
    veh.receive(_heartbeat(3, Action.TAKEOFF, 3), t + 20_000)  # latched: echoed, not done
    st = _status(veh, t + 30_000)
    assert st.phase == CanPhase.EMERGENCY and st.action_ack_seq == 3 and not md.airborne
    assert st.battery_pct == round(md.battery_pct) and md.battery_pct < 10.0
