"""flightctl's CAN frame map: sans-IO encode/decode of python-can ``Message`` objects.

No bus, no clock: :mod:`flightctl.links.can` (controller) and :mod:`sitl.can_vehicle` (vehicle) move
the frames. Classic CAN 2.0A: 11-bit standard identifiers, 8 data bytes (DLC 8) in every frame,
little-endian. All physical values are scaled signed int16 in flightctl's paper frame (x forward,
y left, z up; SI units before scaling; see ``flightctl.messages``).

Frame map
---------

======  ======================  ==========  ===============================================================
ID      name                    direction   bytes
======  ======================  ==========  ===============================================================
0x100   COMMAND                 ctl -> veh  int16 theta_in, int16 phi_in, int16 v_z_in, int16 yaw_rate
0x101   CONTROLLER_HEARTBEAT    ctl -> veh  u8 seq, u8 flags, u8 action, u8 action_seq, u8 takeoff_alt,
                                            u8 reserved, u8 reserved, u8 crc8
0x200   POSITION                veh -> ctl  int16 x, int16 y, int16 z, u8 seq, u8 crc8
0x201   VELOCITY                veh -> ctl  int16 v_x, int16 v_y, int16 v_z, u8 seq, u8 crc8
0x202   ATTITUDE                veh -> ctl  int16 phi, int16 theta, int16 psi, u8 seq, u8 crc8
0x203   STATUS                  veh -> ctl  u8 seq, u8 phase, u8 flags, u8 battery_pct, u8 action_ack_seq,
                                            u8 reserved, u8 reserved, u8 crc8
======  ======================  ==========  ===============================================================

Scales and ranges (encode raises :class:`CanRangeError` outside them; callers clip first)

==========================  =================  ======================  ===========
quantity                    LSB                range                   frames
==========================  =================  ======================  ===========
theta_in, phi_in            1e-4 rad           +-3.2767 rad            0x100
v_z_in                      1e-3 m/s           +-32.767 m/s            0x100
yaw_rate                    1e-4 rad/s         +-3.2767 rad/s          0x100
position x, y, z            1e-3 m             +-32.767 m              0x200
velocity                    1e-3 m/s           +-32.767 m/s            0x201
attitude phi, theta, psi    1e-4 rad           +-3.2767 rad (psi wrapped to [-pi, pi))  0x202
takeoff_alt                 0.05 m             0 .. 12.75 m (0 = vehicle default)       0x101
battery_pct                 1 %                0 .. 100                0x203
==========================  =================  ======================  ===========

Integrity. CAN already protects every frame with its hardware CRC-15, so what software adds is
against *software* faults and replays: every frame but COMMAND ends in a CRC-8 (SAE J1850: poly
0x1D, init 0xFF, final xor 0xFF) over the 11-bit id (two bytes, big-endian) and data bytes 0..6,
and carries a sequence counter (u8, wrapping). The COMMAND frame has no room for either (four
int16 fill its 8 bytes), so its freshness is tied to the CONTROLLER_HEARTBEAT: the link sends a
heartbeat with every command and the vehicle drops commands when no heartbeat came for 0.5 s.
The four state frames of one sample share one ``seq``; a receiver assembles a state when
position, velocity, attitude and status with the same seq are in, and drops frames whose seq is
not newer than the last assembled one (serial-number arithmetic mod 256, a window of 127).

Wrong DLC, a bad CRC and a non-finite or out-of-range value raise :class:`CanFrameError` subclasses
on decode; the receiver counts and drops them. Ids outside this map raise :class:`CanUnknownIdError`.

Flight actions are *requests with a sequence number* (CONTROLLER_HEARTBEAT ``action`` /
``action_seq``): the vehicle executes an action when ``action_seq`` changes and echoes the number
in STATUS ``action_ack_seq``; the controller repeats the latest request in every heartbeat until the
echo shows it, so a lost frame costs nothing and a repeat is idempotent.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import can

from protocols.units import wrap_pi

__all__ = [
    "Action",
    "CanChecksumError",
    "CanDlcError",
    "CanFrameError",
    "CanRangeError",
    "CanUnknownIdError",
    "CommandFrame",
    "ControllerHeartbeat",
    "Frame",
    "FrameId",
    "HeartbeatFlags",
    "Phase",
    "StateFrame",
    "StatusFlags",
    "StatusFrame",
    "crc8",
    "decode",
    "encode",
    "seq_newer",
]


class FrameId(IntEnum):
    COMMAND = 0x100
    CONTROLLER_HEARTBEAT = 0x101
    POSITION = 0x200
    VELOCITY = 0x201
    ATTITUDE = 0x202
    STATUS = 0x203


class Action(IntEnum):
    NONE = 0
    ARM = 1
    DISARM = 2
    TAKEOFF = 3
    LAND = 4
    EMERGENCY = 5


class HeartbeatFlags(IntFlag):
    NONE = 0
    HOVER = 1  # the command is "hover" (the vehicle holds level, zero climb)


class Phase(IntEnum):
    """Vehicle phase in STATUS (same life cycle as the SITL vehicles)."""

    LANDED = 0
    TAKEOFF = 1
    HOLD = 2
    CONTROL = 3  # flying the controller's commands
    LANDING = 4
    EMERGENCY = 5


class StatusFlags(IntFlag):
    NONE = 0
    ARMED = 1
    LANDED = 2
    COMMAND_FRESH = 4  # the vehicle is applying commands (not timed out)
    SATURATED = 8  # a state value was clipped to its frame range


class CanFrameError(ValueError):
    """A frame that cannot be decoded (counted as malformed by receivers)."""


class CanDlcError(CanFrameError):
    """Wrong data length code."""


class CanChecksumError(CanFrameError):
    """CRC-8 mismatch."""


class CanRangeError(CanFrameError):
    """A value outside the frame's range (encode) or not finite."""


class CanUnknownIdError(CanFrameError):
    """An arbitration id outside the frame map (receivers count it as foreign)."""


# ---- scales
ANGLE_LSB = 1e-4  # rad, rad/s
VZ_LSB = 1e-3  # m/s
POS_LSB = 1e-3  # m
VEL_LSB = 1e-3  # m/s
ALT_LSB = 0.05  # m (takeoff_alt)

_I16 = struct.Struct("<hhhh")
_STATE = struct.Struct("<hhhBB")
_BYTES8 = struct.Struct("<8B")


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """0x100: the outer-loop command [rad, rad, m/s, rad/s] (flightctl frame)."""

    theta_in: float
    phi_in: float
    v_z_in: float
    yaw_rate: float


@dataclass(frozen=True, slots=True)
class ControllerHeartbeat:
    """0x101: seq, flags, the latest action request and its sequence number, take-off altitude [m]."""

    seq: int
    flags: HeartbeatFlags = HeartbeatFlags.NONE
    action: Action = Action.NONE
    action_seq: int = 0
    takeoff_alt: float = 0.0


@dataclass(frozen=True, slots=True)
class StateFrame:
    """0x200 / 0x201 / 0x202: three values (position [m], velocity [m/s] or attitude [rad]) + seq."""

    frame_id: FrameId
    values: tuple[float, float, float]
    seq: int


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """0x203: seq, phase, flags, battery [%], the last action sequence number executed."""

    seq: int
    phase: Phase
    flags: StatusFlags
    battery_pct: int
    action_ack_seq: int


Frame = CommandFrame | ControllerHeartbeat | StateFrame | StatusFrame

_CRC_TABLE: list[int] = []
for _i in range(256):
    _c = _i
    for _ in range(8):
        _c = ((_c << 1) ^ 0x1D) & 0xFF if _c & 0x80 else (_c << 1) & 0xFF
    _CRC_TABLE.append(_c)


def crc8(data: bytes, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF); ``crc8(b"123456789") == 0x4B``."""
    c = init
    for b in data:
        c = _CRC_TABLE[c ^ b]
    return c ^ 0xFF


def _frame_crc(arb_id: int, body7: bytes) -> int:
    return crc8(bytes(((arb_id >> 8) & 0x07, arb_id & 0xFF)) + body7)


def _scale(value: float, lsb: float, name: str) -> int:
    if not math.isfinite(value):
        raise CanRangeError(f"{name} is not finite: {value}")
    n = round(value / lsb)
    if not -32767 <= n <= 32767:
        raise CanRangeError(f"{name} = {value} outside +-{32767 * lsb:g}")
    return int(n)


def _u8(value: int, name: str) -> int:
    if not 0 <= int(value) <= 255:
        raise CanRangeError(f"{name} = {value} outside 0..255")
    return int(value)


_STATE_LSB = {FrameId.POSITION: POS_LSB, FrameId.VELOCITY: VEL_LSB, FrameId.ATTITUDE: ANGLE_LSB}


def encode(frame: Frame) -> can.Message:
    """A typed frame -> a python-can ``Message`` (standard id, DLC 8). Raises CanRangeError."""
    if isinstance(frame, CommandFrame):
        data = _I16.pack(
            _scale(frame.theta_in, ANGLE_LSB, "theta_in"),
            _scale(frame.phi_in, ANGLE_LSB, "phi_in"),
            _scale(frame.v_z_in, VZ_LSB, "v_z_in"),
            _scale(frame.yaw_rate, ANGLE_LSB, "yaw_rate"),
        )
        arb = FrameId.COMMAND
    elif isinstance(frame, ControllerHeartbeat):
        if not (math.isfinite(frame.takeoff_alt) and 0.0 <= frame.takeoff_alt <= 255 * ALT_LSB):
            raise CanRangeError(f"takeoff_alt = {frame.takeoff_alt} outside 0..{255 * ALT_LSB:g} m")
        body = bytes(
            (
                _u8(frame.seq, "seq"),
                _u8(int(frame.flags), "flags"),
                _u8(int(frame.action), "action"),
                _u8(frame.action_seq, "action_seq"),
                round(frame.takeoff_alt / ALT_LSB),
                0,
                0,
            )
        )
        arb = FrameId.CONTROLLER_HEARTBEAT
        data = body + bytes((_frame_crc(arb, body),))
    elif isinstance(frame, StateFrame):
        lsb = _STATE_LSB.get(frame.frame_id)
        if lsb is None:
            raise CanUnknownIdError(f"{frame.frame_id!r} is not a state frame")
        vals = list(frame.values)
        if frame.frame_id == FrameId.ATTITUDE:
            vals[2] = wrap_pi(vals[2])
        names = ("a", "b", "c")
        body = _STATE.pack(*(_scale(v, lsb, f"{frame.frame_id.name}.{n}") for v, n in zip(vals, names, strict=True)),
                           _u8(frame.seq, "seq"), 0)[:7]
        arb = frame.frame_id
        data = body + bytes((_frame_crc(arb, body),))
    elif isinstance(frame, StatusFrame):
        if not 0 <= frame.battery_pct <= 100:
            raise CanRangeError(f"battery_pct = {frame.battery_pct} outside 0..100")
        body = bytes(
            (
                _u8(frame.seq, "seq"),
                _u8(int(frame.phase), "phase"),
                _u8(int(frame.flags), "flags"),
                int(frame.battery_pct),
                _u8(frame.action_ack_seq, "action_ack_seq"),
                0,
                0,
            )
        )
        arb = FrameId.STATUS
        data = body + bytes((_frame_crc(arb, body),))
    else:  # pragma: no cover - typing guards this
        raise TypeError(f"not a CAN frame: {frame!r}")
    return can.Message(arbitration_id=int(arb), data=data, is_extended_id=False, dlc=8)


def decode(msg: can.Message) -> Frame:
    """A python-can ``Message`` -> a typed frame. Raises a :class:`CanFrameError` subclass."""
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        raise CanUnknownIdError(f"not a flightctl frame (extended/remote/error), id 0x{msg.arbitration_id:x}")
    try:
        fid = FrameId(msg.arbitration_id)
    except ValueError:
        raise CanUnknownIdError(f"unknown id 0x{msg.arbitration_id:03x}") from None
    data = bytes(msg.data)
    if msg.dlc != 8 or len(data) != 8:
        raise CanDlcError(f"{fid.name}: DLC {msg.dlc} (len {len(data)}), want 8")
    if fid == FrameId.COMMAND:
        t, p, vz, yr = _I16.unpack(data)
        if -32768 in (t, p, vz, yr):
            raise CanRangeError("COMMAND: -32768 is not a valid value")
        return CommandFrame(t * ANGLE_LSB, p * ANGLE_LSB, vz * VZ_LSB, yr * ANGLE_LSB)
    if data[7] != _frame_crc(fid, data[:7]):
        raise CanChecksumError(f"{fid.name}: CRC-8 0x{data[7]:02x} != 0x{_frame_crc(fid, data[:7]):02x}")
    if fid == FrameId.CONTROLLER_HEARTBEAT:
        try:
            action = Action(data[2])
        except ValueError:
            raise CanRangeError(f"CONTROLLER_HEARTBEAT: unknown action {data[2]}") from None
        return ControllerHeartbeat(data[0], HeartbeatFlags(data[1] & int(HeartbeatFlags.HOVER)), action, data[3],
                                   data[4] * ALT_LSB)
    if fid == FrameId.STATUS:
        try:
            phase = Phase(data[1])
        except ValueError:
            raise CanRangeError(f"STATUS: unknown phase {data[1]}") from None
        if data[3] > 100:
            raise CanRangeError(f"STATUS: battery {data[3]} % > 100")
        return StatusFrame(data[0], phase, StatusFlags(data[2] & 0x0F), data[3], data[4])
    a, b, c, seq, _ = _STATE.unpack(data)
    if -32768 in (a, b, c):
        raise CanRangeError(f"{fid.name}: -32768 is not a valid value")
    lsb = _STATE_LSB[fid]
    return StateFrame(fid, (a * lsb, b * lsb, c * lsb), seq)


def seq_newer(seq: int, last: int | None) -> bool:
    """True if ``seq`` is newer than ``last`` (mod 256, window 127); any seq is newer than None."""
    if last is None:
        return True
    d = (seq - last) & 0xFF
    return 0 < d < 128
