"""Sans-IO codec of the lockstep SITL link (``sitl://``): MAVLink 2 HIL messages plus float64 companions.

Shared by both ends (client ``flightctl.links.sitl``, server ``sitl.lockstep``); no sockets, no clocks.
Every function takes the sender's or receiver's codec (:func:`protocols.mavlink.new_codec`); its
``fastpath`` option picks the struct fast path below or pymavlink for everything.
Every UDP datagram carries whole MAVLink 2 frames (several per datagram) and is decoded on its own.

Lockstep exchange (PX4's simulator interface turned around: here the *controller* drives time)::

    client -> sitl  setup     TUNNEL frames, payload_type PT_SETUP: [index u8, count u8, <=126 bytes of
                              UTF-8 JSON]; all chunks of a setup in one datagram. Resets the session.
    sitl -> client  state     the reply to a setup (the state at t0) and to every step (below)
    client -> sitl  step      HIL_ACTUATOR_CONTROLS + TUNNEL PT_CMD64
    sitl -> client  error     STATUSTEXT severity MAV_SEVERITY_ERROR (bad setup, no session)

HIL_ACTUATOR_CONTROLS (client -> sitl):

* ``time_usec`` = the controller's simulated time [us] at which the command starts to act, i.e. the
  ``t_us`` of the last state the client received. The SITL advances the plant by exactly one period
  from there; a repeat of the previous ``time_usec`` (a retry after a lost reply) is answered from the
  cache without stepping again, so retries are idempotent.
* ``controls[0..3]`` = theta_in [rad], phi_in [rad], v_z_in [m/s], yaw_rate [rad/s] (SI, paper frame:
  no NED here, they are the AR.Drone-style inner-loop references, not actuator outputs); the rest 0.
* ``mode`` = MAV_MODE_FLAG_SAFETY_ARMED when the client considers the vehicle armed (informational).
* ``flags``: bit 0 = ``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` (always set), bit 1 = take-off event,
  bit 2 = land event, bit 3 = emergency event (events are edge-triggered: sent once, applied once,
  before the step, in the order take-off, land, emergency).

State reply (sitl -> client), one datagram per step, in this order:

* HIL_STATE_QUATERNION: the plant's *truth* in PX4's conventions (NED, aerospace attitude quaternion,
  lat/lon/alt from a flat earth around a (0, 0, 0) home, cm/s velocities, body rates 0: the plants do
  not expose them) for stock MAVLink tools;
* LOCAL_POSITION_NED + ATTITUDE: the *measured* state (configured noise applied server-side), float32;
* EXTENDED_SYS_STATE: landed_state (ON_GROUND / IN_AIR / LANDING);
  (these three are left out when the setup says ``"standard": false``: an exact client reads PT_STATE64)
* TUNNEL PT_STATE64: the measured state in float64 (t, position, velocity, attitude, status byte);
* TUNNEL PT_TRUTH64: the truth in float64 (t, position, velocity, attitude, gamma, wind).

Precision: MAVLink's float fields are float32 (~7 significant digits: 1e-7 m on a 1 m position) and
HIL_STATE_QUATERNION quantizes to 1e-7 deg / mm / cm/s. The controller is fed by those numbers, so a
float32-only link perturbs every measurement and every command by ~6e-8 relative and the closed loop
drifts away from ``inproc://`` by ~1e-7..1e-6 relative in the metrics. The PT_CMD64 / PT_STATE64 /
PT_TRUTH64 companions carry the very same values as IEEE-754 float64 bytes (little endian), so with
them (the default, ``exact=True``) ``sitl://`` reproduces ``inproc://`` bit for bit. A peer that does
not know them just ignores the TUNNEL frames and reads the standard messages. TUNNEL payload types
0xF1C0..0xF1C3 are not registered in common.xml (flightctl-private).
"""

from __future__ import annotations

import binascii
import json
import math
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from protocols.codec import MavlinkCodec
from protocols.mavlink import (
    EARTH_RADIUS_M,
    mavlink2,
    ned_to_paper_attitude,
    ned_to_paper_vector,
    paper_to_ned_attitude,
    paper_to_ned_vector,
    parse_datagram,
)

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer

__all__ = [
    "EVT_EMERGENCY",
    "EVT_LAND",
    "EVT_TAKEOFF",
    "FLAG_LOCKSTEP",
    "PT_CMD64",
    "PT_SETUP",
    "PT_STATE64",
    "PT_TRUTH64",
    "STATUS_EMERGENCY",
    "STATUS_FLYING",
    "STATUS_LANDED",
    "STATUS_LANDING",
    "Decoded",
    "HilCommand",
    "HilState",
    "HilTruth",
    "decode",
    "decode_command_values",
    "decode_pymavlink",
    "decode_reply_values",
    "encode_command",
    "encode_error",
    "encode_setup",
    "encode_state",
    "encode_state_values",
]

PT_SETUP = 0xF1C0
PT_CMD64 = 0xF1C1
PT_STATE64 = 0xF1C2
PT_TRUTH64 = 0xF1C3

FLAG_LOCKSTEP = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1
EVT_TAKEOFF = 1 << 1
EVT_LAND = 1 << 2
EVT_EMERGENCY = 1 << 3

STATUS_FLYING = 1
STATUS_LANDED = 2
STATUS_EMERGENCY = 4
STATUS_LANDING = 8

_CHUNK = 126
_CMD64 = struct.Struct("<4d")
_STATE64 = struct.Struct("<10dB")  # t, pos3, vel3, att3, status
_TRUTH64 = struct.Struct("<14d")  # t, pos3, vel3, att3, gamma, wind3
_HOME = (0.0, 0.0, 0.0)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class HilCommand:
    time_usec: int
    controls: tuple[float, float, float, float]  # theta_in, phi_in, v_z_in, yaw_rate (SI)
    flags: int = FLAG_LOCKSTEP
    mode: int = 0
    exact: bool = False  # the controls came from the float64 companion


@dataclass(frozen=True, slots=True)
class HilState:
    """Measured state at ``t`` [s] (paper frame, SI); ``status`` = STATUS_* bits."""

    t: float
    position: Vec3
    velocity: Vec3
    attitude: Vec3
    status: int = STATUS_FLYING
    exact: bool = True

    @property
    def t_us(self) -> int:
        return round(self.t * 1e6)


@dataclass(frozen=True, slots=True)
class HilTruth:
    """The plant's noise-free state (same fields as ``sitl.plant.linear.PlantState``)."""

    t: float
    position: Vec3
    velocity: Vec3
    attitude: Vec3
    gamma: float = 0.0
    wind: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class Decoded:
    """What one datagram carried (None = absent). ``bad`` counts undecodable frames / garbage."""

    setup: dict[str, Any] | None = None
    command: HilCommand | None = None
    state: HilState | None = None
    truth: HilTruth | None = None
    error: str | None = None
    bad: int = 0
    ignored: int = 0
    other: list[Any] = field(default_factory=list)


# -- the fast path: struct + a C CRC for exactly the frames of this link --------------------------------
#
# pymavlink's generated classes build a message object per frame (and per decode an object with a
# list per array field): ~100 us per step on each side. The frames this link exchanges are few and
# fixed, so they are built and parsed here with one ``struct`` call each. Everything comes from the
# pymavlink classes at import time (msgid, CRC_EXTRA, wire order, formats); the bytes are MAVLink 2
# frames byte for byte identical to ``msg.pack(codec)`` (tests/unit/protocols/test_hil_fastpath.py).
# A datagram the fast parser does not fully recognise (another msgid, a signed or MAVLink 1 frame, a
# bad CRC, garbage, a truncated frame, an over-long payload, a codec that checks signatures) goes
# the pymavlink way as a whole, so every unusual input is judged and counted exactly as before. It is
# the codec's option (``MavlinkCodec.fastpath``, on by default): a codec built with ``fastpath=False``
# encodes and decodes everything with pymavlink.

_STX2 = 0xFD
_HDR9 = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid lo16, msgid hi8 (the
# MAVLink 2 header without its magic: the part the CRC covers)
_MAGIC = bytes((_STX2,))
_LE16 = struct.Struct("<H")
_FMT_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")


def _rev8(b: int) -> int:
    return int(f"{b:08b}"[::-1], 2)


_REV8 = bytes(_rev8(b) for b in range(256))


def _crc16_hqx(data: ReadableBuffer, initial: int | None = None) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``, continued from ``initial`` (default 0xFFFF):
    ``binascii.crc_hqx`` (the same polynomial, unreflected) on the bit-reversed bytes, from and to the
    bit-reversed register."""
    r = 0xFFFF if initial is None else _REV8[initial & 0xFF] << 8 | _REV8[initial >> 8]
    r = binascii.crc_hqx(bytes(data).translate(_REV8), r)
    return _REV8[r & 0xFF] << 8 | _REV8[r >> 8]


try:  # pymavlink's own CRC (a dependency of it): one C call, no bit reversal
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - pymavlink installs it
    _crc16 = _crc16_hqx


class _Spec:
    """One message's wire layout, from its pymavlink class. ``wire``: the payload struct, with every
    uint8[N] array as one ``Ns`` item (same bytes, one Python object); ``at[name]`` = (index of the
    field's first item in ``wire.unpack(...)``, item count)."""

    __slots__ = ("at", "crc_extra", "extra", "fields", "msgid", "msgid_hi", "msgid_lo", "name", "offset", "perm",
                 "plan", "size", "wire")

    def __init__(self, cls: Any) -> None:
        self.name: str = cls.msgname
        self.msgid: int = int(cls.id)
        self.msgid_lo, self.msgid_hi = self.msgid & 0xFFFF, self.msgid >> 16  # as the header packs them
        self.crc_extra: int = int(cls.crc_extra)
        self.extra = bytes((self.crc_extra,))
        fmt = cls.unpacker.format
        fmt = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
        if not fmt.startswith("<"):
            raise ValueError(f"{self.name}: unexpected format {fmt!r}")
        tokens = _FMT_TOKEN.findall(fmt[1:])
        names = list(cls.ordered_fieldnames)
        if len(tokens) != len(names) or "".join(n + c for n, c in tokens) != fmt[1:]:
            raise ValueError(f"{self.name}: format {fmt!r} does not match {names}")
        parts: list[str] = []
        self.at: dict[str, tuple[int, int]] = {}
        self.offset: dict[str, int] = {}  # byte offset of each field in the (full) payload
        self.fields: tuple[tuple[str, int, str], ...] = tuple(
            (n, int(c) if c else 1, code) for n, (c, code) in zip(names, tokens, strict=True))
        idx = 0
        for name, (count_s, code) in zip(names, tokens, strict=True):
            self.offset[name] = struct.calcsize("<" + "".join(parts))
            count = int(count_s) if count_s else 1
            if code == "B" and count > 1:
                code, items = "s", 1
            else:
                items = 1 if code == "s" else count
            parts.append(f"{count_s}{code}")
            self.at[name] = (idx, items)
            idx += items
        self.wire = struct.Struct("<" + "".join(parts))
        self.size: int = self.wire.size
        if self.size != cls.unpacker.size:
            raise ValueError(f"{self.name}: payload size {self.size} != {cls.unpacker.size}")
        # encode argument order (the <name>_encode signature) -> wire items: (argument index, is array)
        order = {n: i for i, n in enumerate(cls.fieldnames)}
        self.plan = tuple((order[n], self.at[n][1] > 1) for n in names)
        arrays = any(many for _, many in self.plan)
        self.perm: tuple[int, ...] | None = None if arrays else tuple(i for i, _ in self.plan)

    def payload(self, args: tuple[Any, ...]) -> bytes:
        """The full (untruncated) payload from the ``<name>_encode`` arguments (arrays as sequences)."""
        perm = self.perm
        if perm is not None:  # no arrays: one permutation
            return self.wire.pack(*[args[i] for i in perm])
        flat: list[Any] = []
        for i, many in self.plan:
            if many:
                flat.extend(args[i])
            else:
                flat.append(args[i])
        return self.wire.pack(*flat)


_TUN = _Spec(mavlink2.MAVLink_tunnel_message)
_HAC = _Spec(mavlink2.MAVLink_hil_actuator_controls_message)
_HSQ = _Spec(mavlink2.MAVLink_hil_state_quaternion_message)
_LPN = _Spec(mavlink2.MAVLink_local_position_ned_message)
_ATT = _Spec(mavlink2.MAVLink_attitude_message)
_ESS = _Spec(mavlink2.MAVLink_extended_sys_state_message)
_SPECS = {s.msgid: s for s in (_TUN, _HAC, _HSQ, _LPN, _ATT, _ESS)}

# the items decode() reads, by index into Spec.wire.unpack(payload)
_TUN_PT, _TUN_LEN, _TUN_DATA = _TUN.at["payload_type"][0], _TUN.at["payload_length"][0], _TUN.at["payload"][0]
_HAC_T, _HAC_FLAGS, _HAC_MODE = _HAC.at["time_usec"][0], _HAC.at["flags"][0], _HAC.at["mode"][0]
_HAC_CTL = _HAC.at["controls"][0]
_HSQ_T = _HSQ.at["time_usec"][0]
_LPN_IDX = tuple(_LPN.at[n][0] for n in ("x", "y", "z", "vx", "vy", "vz"))
_ATT_IDX = tuple(_ATT.at[n][0] for n in ("roll", "pitch", "yaw"))
_ESS_LANDED = _ESS.at["landed_state"][0]


def _live_struct(spec: _Spec, live: dict[str, int]) -> struct.Struct:
    """``spec``'s payload with only the fields in ``live`` packed (``live[name]`` = how many leading items of
    the field; the rest of it and every other field are pad bytes, i.e. zero) and cut after the last live
    field. For the per-step messages whose other fields are always 0 / 0.0 (all-zero bytes): the same
    bytes as the full payload up to that point, from one ``pack`` of just the values that change."""
    parts: list[str] = []
    pending = 0  # pad bytes not yet written (dropped when no live field follows)
    for name, count, code in spec.fields:
        item = struct.calcsize("<" + ("B" if code == "s" else code))
        if code == "s":  # a char[N] / uint8[N] field is one item of N bytes
            item, count = count, 1
        k = min(live.get(name, 0), count)
        if k:
            if pending:
                parts.append(f"{pending}x")
                pending = 0
            parts.append(f"{k}{code}" if k > 1 else code)
        pending += (count - k) * item
    unknown = set(live) - {n for n, _, _ in spec.fields}
    if unknown:
        raise ValueError(f"{spec.name}: no fields {sorted(unknown)}")
    return struct.Struct("<" + "".join(parts))


# the per-step messages packed and parsed by their live fields only (see _live_struct); the tests check
# the bytes against pymavlink's
_HAC_STEP = _live_struct(_HAC, {"time_usec": 1, "flags": 1, "controls": 4, "mode": 1})  # encode_command
_HAC_HEAD = _live_struct(_HAC, {"time_usec": 1, "flags": 1, "controls": 4})  # what decode reads, but mode
_HAC_MODE_AT = _HAC.offset["mode"]
_HSQ_STEP = _live_struct(_HSQ, {"time_usec": 1, "attitude_quaternion": 4, "lat": 1, "lon": 1, "alt": 1, "vx": 1,
                                "vy": 1, "vz": 1})
_TUN_HEAD = _live_struct(_TUN, {"payload_type": 1, "target_system": 1, "target_component": 1, "payload_length": 1})
_TUN_DATA_AT, _TUN_LEN_AT, _TUN_PT_AT = (_TUN.offset[n] for n in ("payload", "payload_length", "payload_type"))
_TUN_CODES = {n: code for n, _, code in _TUN.fields}
if _TUN_HEAD.size != _TUN_DATA_AT or _TUN_CODES["payload_type"] != "H" or _TUN_CODES["payload_length"] != "B":
    raise ValueError(f"TUNNEL layout {_TUN.wire.format} is not the one the fast path reads")
# the heads of the three float64 companions: payload_type, target 0/0, payload_length
_CMD64_HEAD = _TUN_HEAD.pack(PT_CMD64, 0, 0, _CMD64.size)
_STATE64_HEAD = _TUN_HEAD.pack(PT_STATE64, 0, 0, _STATE64.size)
_TRUTH64_HEAD = _TUN_HEAD.pack(PT_TRUTH64, 0, 0, _TRUTH64.size)
# a whole companion's TUNNEL payload (head, then the values) in one pack
_CMD64_TUN, _STATE64_TUN, _TRUTH64_TUN = (struct.Struct(_TUN_HEAD.format + v.format[1:])
                                          for v in (_CMD64, _STATE64, _TRUTH64))


def _frames(codec: MavlinkCodec, parts: list[tuple[_Spec, bytes]]) -> bytes:
    """Unsigned MAVLink 2 frames, numbered from the sender's seq on, as pymavlink's ``_pack`` builds each:
    the payload cut after its last non-zero byte (>= 1 byte), CRC-16/MCRF4XX over header (without the
    magic), payload and CRC_EXTRA."""
    seq = codec.seq
    sysid, compid = codec.srcSystem, codec.srcComponent
    crc, hdr, le16 = _crc16, _HDR9.pack, _LE16.pack
    out: list[bytes] = []
    for spec, payload in parts:
        p = payload.rstrip(b"\x00") or payload[:1]
        core = hdr(len(p), 0, 0, seq, sysid, compid, spec.msgid_lo, spec.msgid_hi) + p
        out += (_MAGIC, core, le16(crc(spec.extra, crc(core))))
        seq = (seq + 1) & 0xFF
    data = b"".join(out)
    codec.seq = seq
    codec.total_packets_sent += len(parts)
    codec.total_bytes_sent += len(data)
    return data


def _frame(codec: MavlinkCodec, spec: _Spec, payload: bytes) -> bytes:
    """A MAVLink 2 frame (unsigned) as pymavlink's ``_pack`` builds it, then the sender's seq advanced."""
    return _frames(codec, [(spec, payload)])


def _slow_frame(codec: MavlinkCodec, msg: Any) -> bytes:
    out = bytes(msg.pack(codec))
    codec.seq = (codec.seq + 1) & 0xFF  # pack() does not number frames (only MAVLink.send() does)
    return out


def _fast_tx(codec: MavlinkCodec) -> bool:
    return codec.fastpath and not codec.signing.sign_outgoing


def _encode(codec: MavlinkCodec, spec: _Spec, *args: Any) -> bytes:
    """``codec.<name>_encode(*args).pack(codec)``, on the fast path when the codec does not sign."""
    if _fast_tx(codec):
        return _frame(codec, spec, spec.payload(args))
    return _slow_frame(codec, getattr(codec, spec.name.lower() + "_encode")(*args))


def _tunnel(codec: MavlinkCodec, ptype: int, payload: bytes) -> bytes:
    n = len(payload)
    if _fast_tx(codec):  # target_system, target_component, payload_type, payload_length, payload
        return _frame(codec, _TUN, _TUN.payload((0, 0, ptype, n, payload)))
    return _slow_frame(codec, codec.tunnel_encode(0, 0, ptype, n, payload + bytes(128 - n)))


def scan(data: bytes) -> list[tuple[_Spec, bytes]] | None:
    """The frames of a datagram made only of well-formed, unsigned MAVLink 2 frames of this link's
    messages, back to back: ``[(spec, full payload)]`` (zero-extended to the message's size).
    None for anything else (the caller then asks pymavlink)."""
    n = len(data)
    if n == 0:
        return None
    crc = _crc16
    i = 0
    out: list[tuple[_Spec, bytes]] = []
    specs = _SPECS
    while i < n:
        if n - i < 12 or data[i] != _STX2 or data[i + 2] or data[i + 3]:  # short, not v2, signed, compat
            return None
        plen = data[i + 1]
        end = i + 12 + plen
        if end > n:
            return None
        spec = specs.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
        if spec is None or plen > spec.size:
            return None
        if crc(spec.extra, crc(data[i + 1:end - 2])) != data[end - 2] | data[end - 1] << 8:
            return None
        payload = data[i + 10:end - 2]
        if plen < spec.size:
            payload += bytes(spec.size - plen)
        out.append((spec, payload))
        i = end
    return out


# -- encoders --------------------------------------------------------------------------------------


def encode_setup(codec: MavlinkCodec, setup: dict[str, Any]) -> bytes:
    """The setup as JSON in TUNNEL PT_SETUP chunks, one datagram (<= 255 chunks of 126 bytes)."""
    raw = json.dumps(setup, separators=(",", ":"), sort_keys=True, allow_nan=False).encode()
    chunks = [raw[i:i + _CHUNK] for i in range(0, len(raw), _CHUNK)] or [b""]
    if len(chunks) > 255:
        raise ValueError(f"setup too large ({len(raw)} bytes)")
    return b"".join(_tunnel(codec, PT_SETUP, bytes((i, len(chunks))) + c) for i, c in enumerate(chunks))


_ZERO12 = (0.0,) * 12


def encode_command(codec: MavlinkCodec, time_usec: int, controls: tuple[float, float, float, float],
                   flags: int = FLAG_LOCKSTEP, mode: int = 0, exact: bool = True) -> bytes:
    """HIL_ACTUATOR_CONTROLS (+ the float64 companion when ``exact``); ``controls`` as in the module doc."""
    c0, c1, c2, c3 = controls
    c0, c1, c2, c3 = float(c0), float(c1), float(c2), float(c3)
    if codec.fastpath and not codec.signing.sign_outgoing:  # _fast_tx; the frames as _frames builds them
        seq, sysid, compid = codec.seq, codec.srcSystem, codec.srcComponent
        hdr, crc = _HDR9.pack, _crc16
        p = _HAC_STEP.pack(int(time_usec), flags | FLAG_LOCKSTEP, c0, c1, c2, c3, mode).rstrip(b"\x00") or b"\x00"
        f0 = hdr(len(p), 0, 0, seq, sysid, compid, _HAC.msgid_lo, _HAC.msgid_hi) + p
        if exact:
            p = _CMD64_TUN.pack(PT_CMD64, 0, 0, _CMD64.size, c0, c1, c2, c3).rstrip(b"\x00")
            f1 = hdr(len(p), 0, 0, (seq + 1) & 0xFF, sysid, compid, _TUN.msgid_lo, _TUN.msgid_hi) + p
            data = b"".join((_MAGIC, f0, _LE16.pack(crc(_HAC.extra, crc(f0))),
                             _MAGIC, f1, _LE16.pack(crc(_TUN.extra, crc(f1)))))
            codec.seq = (seq + 2) & 0xFF
            codec.total_packets_sent += 2
        else:
            data = b"".join((_MAGIC, f0, _LE16.pack(crc(_HAC.extra, crc(f0)))))
            codec.seq = (seq + 1) & 0xFF
            codec.total_packets_sent += 1
        codec.total_bytes_sent += len(data)
        return data
    out = _encode(codec, _HAC, int(time_usec), [c0, c1, c2, c3, *_ZERO12], mode, flags | FLAG_LOCKSTEP)
    if exact:
        out += _tunnel(codec, PT_CMD64, _CMD64.pack(c0, c1, c2, c3))
    return out


def _f32_safe(v: float) -> float:
    return v if math.isfinite(v) and abs(v) < 3.0e38 else float("nan")


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v))) if math.isfinite(v) else 0


def encode_state(codec: MavlinkCodec, meas: HilState, truth: HilTruth, standard: bool = True) -> bytes:
    """The state reply: standard messages (truth, measured float32) + the float64 companions.

    ``standard=False`` (a setup's ``"standard": false``, what an exact client asks for) leaves out
    LOCAL_POSITION_NED, ATTITUDE and EXTENDED_SYS_STATE: half the encode/decode cost per step.
    """
    return encode_state_values(
        codec, (meas.t, *meas.position, *meas.velocity, *meas.attitude), meas.status,
        (truth.t, *truth.position, *truth.velocity, *truth.attitude, truth.gamma, *truth.wind), standard)


_TWO_PI = 2.0 * math.pi
_LON_RADIUS_M = EARTH_RADIUS_M * max(math.cos(math.radians(_HOME[0])), 1e-9)  # local_ned_to_global's, at _HOME


def _hsq_fields(truth: Sequence[float]) -> tuple[float, float, float, float, int, int, int, int, int, int]:
    """HIL_STATE_QUATERNION's non-zero fields but time, from the truth values (layout of PT_TRUTH64): the
    NED attitude quaternion (w, x, y, z), lat, lon [1e-7 deg], alt [mm] around :data:`_HOME`, NED velocity
    [cm/s] (clamped to int16, 0 when not finite).

    ``paper_to_ned_attitude`` -> ``euler_to_quaternion``, ``paper_to_ned_vector`` -> ``local_ned_to_global``
    and ``_i16`` inlined, operation for operation (the same floats: the tests compare with them), since
    their calls and tuples were a third of a state reply's encoding."""
    x, y, z, vx, vy, vz, roll, pitch, yaw = map(float, truth[1:10])
    vy, vz = -vy, -vz  # NED
    cos, sin = math.cos, math.sin
    roll, pitch = -roll, -pitch
    yaw = (-yaw + math.pi) % _TWO_PI - math.pi  # wrap_pi
    cr, sr = cos(roll / 2), sin(roll / 2)
    cp, sp = cos(pitch / 2), sin(pitch / 2)
    cy, sy = cos(yaw / 2), sin(yaw / 2)
    lat = _HOME[0] + math.degrees(x / EARTH_RADIUS_M)
    lon = _HOME[1] + math.degrees(-y / _LON_RADIUS_M)
    alt = _HOME[2] - (-z)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
            _cm_s(vx * 100), _cm_s(vy * 100), _cm_s(vz * 100))


def _cm_s(v: float) -> int:
    """``_i16(v)`` with one call on the usual path: ``round`` inside the int16 range, the clamp outside it,
    0 for a non-finite ``v`` (NaN fails every comparison)."""
    if -32768.0 <= v <= 32767.0:
        return round(v)  # stays in range: the bounds are integers
    if v > 32767.0:
        return 32767 if v != math.inf else 0
    if v < -32768.0:
        return -32768 if v != -math.inf else 0
    return 0


def _standard_args(meas: Sequence[float], t_us: int, status: int) -> list[tuple[_Spec, tuple[Any, ...]]]:
    """LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE (their ``_encode`` arguments) of the measurement."""
    mp = paper_to_ned_vector((meas[1], meas[2], meas[3]))
    mv = paper_to_ned_vector((meas[4], meas[5], meas[6]))
    ma = paper_to_ned_attitude((meas[7], meas[8], meas[9]))
    t_ms = (t_us // 1000) & 0xFFFFFFFF
    if status & STATUS_LANDING:
        landed = mavlink2.MAV_LANDED_STATE_LANDING
    elif status & STATUS_LANDED:
        landed = mavlink2.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = mavlink2.MAV_LANDED_STATE_IN_AIR
    return [(_LPN, (t_ms, *(_f32_safe(v) for v in mp + mv))),
            (_ATT, (t_ms, *(_f32_safe(v) for v in ma), 0.0, 0.0, 0.0)),
            (_ESS, (mavlink2.MAV_VTOL_STATE_UNDEFINED, landed))]


def encode_state_values(codec: MavlinkCodec, meas: Sequence[float], status: int, truth: Sequence[float],
                        standard: bool = True) -> bytes:
    """:func:`encode_state` from flat values, as the SITL has them (no HilState / HilTruth built).

    ``meas`` = (t [s], x, y, z [m], vx, vy, vz [m/s], phi, theta, psi [rad]): the measured state, paper
    frame (:class:`HilState`'s fields in order, as in PT_STATE64); ``status`` = STATUS_* bits; ``truth`` =
    the same 10 truth values then gamma [m/s] and the wind x, y, z [m/s] (:class:`HilTruth`, PT_TRUTH64).
    """
    t_us = round(meas[0] * 1e6)
    if not standard and codec.fastpath and not codec.signing.sign_outgoing:  # _fast_tx: a step's reply to an
        # exact client, the three frames as _frames builds them, each payload from one pack
        seq, sysid, compid = codec.seq, codec.srcSystem, codec.srcComponent
        hdr, crc, le16 = _HDR9.pack, _crc16, _LE16.pack
        p = _HSQ_STEP.pack(t_us, *_hsq_fields(truth)).rstrip(b"\x00") or b"\x00"
        f0 = hdr(len(p), 0, 0, seq, sysid, compid, _HSQ.msgid_lo, _HSQ.msgid_hi) + p
        p = _STATE64_TUN.pack(PT_STATE64, 0, 0, _STATE64.size, *meas, status & 0xFF).rstrip(b"\x00")
        f1 = hdr(len(p), 0, 0, (seq + 1) & 0xFF, sysid, compid, _TUN.msgid_lo, _TUN.msgid_hi) + p
        p = _TRUTH64_TUN.pack(PT_TRUTH64, 0, 0, _TRUTH64.size, *truth).rstrip(b"\x00")
        f2 = hdr(len(p), 0, 0, (seq + 2) & 0xFF, sysid, compid, _TUN.msgid_lo, _TUN.msgid_hi) + p
        x = _TUN.extra
        data = b"".join((_MAGIC, f0, le16(crc(_HSQ.extra, crc(f0))), _MAGIC, f1, le16(crc(x, crc(f1))),
                         _MAGIC, f2, le16(crc(x, crc(f2)))))
        codec.seq = (seq + 3) & 0xFF
        codec.total_packets_sent += 3
        codec.total_bytes_sent += len(data)
        return data
    q0, q1, q2, q3, lat, lon, alt, vx, vy, vz = _hsq_fields(truth)
    st64 = _STATE64.pack(*meas, status & 0xFF)
    tr64 = _TRUTH64.pack(*truth)
    if _fast_tx(codec):  # every frame from its live fields in one _frames call
        parts = [(_HSQ, _HSQ_STEP.pack(t_us, q0, q1, q2, q3, lat, lon, alt, vx, vy, vz))]
        if standard:
            parts.extend((spec, spec.payload(args)) for spec, args in _standard_args(meas, t_us, status))
        parts.append((_TUN, _STATE64_HEAD + st64))
        parts.append((_TUN, _TRUTH64_HEAD + tr64))
        return _frames(codec, parts)
    out = [_encode(codec, _HSQ, t_us, [q0, q1, q2, q3], 0.0, 0.0, 0.0, lat, lon, alt, vx, vy, vz, 0, 0, 0, 0, 0)]
    if standard:
        out.extend(_encode(codec, spec, *args) for spec, args in _standard_args(meas, t_us, status))
    out.append(_tunnel(codec, PT_STATE64, st64))
    out.append(_tunnel(codec, PT_TRUTH64, tr64))
    return b"".join(out)


def encode_error(codec: MavlinkCodec, text: str) -> bytes:
    """STATUSTEXT, severity ERROR, text cut to the 50 characters the message holds."""
    return _slow_frame(codec, codec.statustext_encode(mavlink2.MAV_SEVERITY_ERROR, text.encode()[:50]))


# -- decoder ---------------------------------------------------------------------------------------
#
# Both parsers reduce the frames to the same records, (kind, values), which _assemble() turns into
# a Decoded: so the fast and the pymavlink path cannot disagree on what a datagram means.

_K_TUNNEL, _K_HAC, _K_HSQ, _K_LPN, _K_ATT, _K_ESS = range(6)
_KIND = {_TUN.name: _K_TUNNEL, _HAC.name: _K_HAC, _HSQ.name: _K_HSQ, _LPN.name: _K_LPN, _ATT.name: _K_ATT,
         _ESS.name: _K_ESS}
Record = tuple[int, Any]


def _payload(m: Any) -> bytes:
    return bytes(m.payload[: m.payload_length])


def _records_fast(frames: list[tuple[_Spec, bytes]]) -> list[Record]:
    recs: list[Record] = []
    for spec, payload in frames:
        v = spec.wire.unpack(payload)
        if spec is _TUN:
            recs.append((_K_TUNNEL, (v[_TUN_PT], v[_TUN_DATA][: v[_TUN_LEN]])))
        elif spec is _HAC:
            recs.append((_K_HAC, (v[_HAC_T], v[_HAC_CTL:_HAC_CTL + 4], v[_HAC_FLAGS], v[_HAC_MODE])))
        elif spec is _HSQ:
            recs.append((_K_HSQ, v[_HSQ_T]))
        elif spec is _LPN:
            recs.append((_K_LPN, tuple(v[i] for i in _LPN_IDX)))
        elif spec is _ATT:
            recs.append((_K_ATT, tuple(v[i] for i in _ATT_IDX)))
        else:
            recs.append((_K_ESS, v[_ESS_LANDED]))
    return recs


def _record_slow(kind: int, m: Any) -> Record:
    if kind == _K_TUNNEL:
        return kind, (m.payload_type, _payload(m))
    if kind == _K_HAC:
        return kind, (int(m.time_usec), tuple(float(v) for v in m.controls[:4]), int(m.flags), int(m.mode))
    if kind == _K_HSQ:
        return kind, m.time_usec
    if kind == _K_LPN:
        return kind, (m.x, m.y, m.z, m.vx, m.vy, m.vz)
    if kind == _K_ATT:
        return kind, (m.roll, m.pitch, m.yaw)
    return kind, m.landed_state


def decode(codec: MavlinkCodec, data: bytes, exact: bool = True) -> Decoded:
    """Decode one datagram of either direction. Never raises; garbage is counted in ``bad``.

    With ``exact`` the float64 companions win over the float32 standard fields; without, only the
    standard messages feed ``command`` / ``state`` (``truth`` always comes from PT_TRUTH64).
    """
    if codec.fastpath and codec.signing.secret_key is None:
        frames = scan(bytes(data))
        if frames is not None:
            out = _decode_step(frames, exact)
            if out is None:
                out = Decoded()
                _assemble(out, _records_fast(frames), exact)
            return out
    return decode_pymavlink(codec, data, exact)


def _decode_step(frames: list[tuple[_Spec, bytes]], exact: bool) -> Decoded | None:
    """The two datagrams of every lockstep step, exactly as :func:`encode_command` (exact) and
    :func:`encode_state` (``standard=False``) build them, read straight from the payloads: what
    :func:`_assemble` makes of them, without the records. None for any other sequence of frames (or
    companions of another type / length), which then take the general way."""
    if len(frames) == 2:
        (s0, p0), (s1, p1) = frames
        if (s0 is _HAC and s1 is _TUN and p1[_TUN_LEN_AT] == _CMD64.size
                and p1[_TUN_PT_AT] | p1[_TUN_PT_AT + 1] << 8 == PT_CMD64):
            t_usec, flags, c0, c1, c2, c3 = _HAC_HEAD.unpack_from(p0)
            ctl = _CMD64.unpack_from(p1, _TUN_DATA_AT) if exact else (c0, c1, c2, c3)
            return Decoded(command=HilCommand(t_usec, ctl, flags, p0[_HAC_MODE_AT], exact))
    elif len(frames) == 3:
        (s0, _), (s1, p1), (s2, p2) = frames
        if (s0 is _HSQ and s1 is _TUN and s2 is _TUN
                and p1[_TUN_LEN_AT] == _STATE64.size and p1[_TUN_PT_AT] | p1[_TUN_PT_AT + 1] << 8 == PT_STATE64
                and p2[_TUN_LEN_AT] == _TRUTH64.size and p2[_TUN_PT_AT] | p2[_TUN_PT_AT + 1] << 8 == PT_TRUTH64):
            v = _TRUTH64.unpack_from(p2, _TUN_DATA_AT)
            truth = HilTruth(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), v[10],
                             (v[11], v[12], v[13]))
            if not exact:  # the float32 state needs LOCAL_POSITION_NED + ATTITUDE: none here
                return Decoded(truth=truth)
            v = _STATE64.unpack_from(p1, _TUN_DATA_AT)
            state = HilState(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), v[10])
            return Decoded(state=state, truth=truth)
    return None


# the two step datagrams' frames, checked byte by byte where their fields sit (see decode_reply_values)
_NO_FLAGS = b"\x00\x00"  # incompat_flags (no signature), compat_flags
_ID_HAC, _ID_HSQ, _ID_TUN = (spec.msgid.to_bytes(3, "little") for spec in (_HAC, _HSQ, _TUN))
_PT_CMD64_LE, _PT_STATE64_LE, _PT_TRUTH64_LE = (pt.to_bytes(2, "little") for pt in (PT_CMD64, PT_STATE64, PT_TRUTH64))
_TUN_HEAD_SIZE = _TUN_DATA_AT  # payload_type, target_system, target_component, payload_length
_QQ = struct.Struct("<QQ")  # HIL_ACTUATOR_CONTROLS' time_usec, flags (its first fields)
_PAD = bytes(_TUN.size)  # zeros to extend a truncated payload with (>= every payload read here)


def decode_reply_values(codec: MavlinkCodec, data: bytes) -> tuple[tuple[Any, ...], tuple[float, ...]] | None:
    """A lockstep state reply as :func:`encode_state_values` builds it with ``standard=False`` (what an exact
    client asks for), read straight into flat values: ``(state, truth)`` with ``state`` = PT_STATE64's (t,
    x, y, z, vx, vy, vz, phi, theta, psi, status) and ``truth`` = PT_TRUTH64's 14 values, the very numbers
    ``decode(codec, data, exact=True)`` puts into its :class:`HilState` and :class:`HilTruth`. None for any
    other datagram (or a codec off the fast path): :func:`decode` then judges it.

    The datagram must be exactly three unsigned MAVLink 2 frames with good CRCs, HIL_STATE_QUATERNION then
    TUNNEL PT_STATE64 then TUNNEL PT_TRUTH64 (each companion's declared length its struct's), as :func:`scan`
    would accept them; the checks read the bytes where the fields sit, with no per-frame objects."""
    if not codec.fastpath or codec.signing.secret_key is not None:
        return None
    if type(data) is not bytes:
        data = bytes(data)
    n = len(data)
    if n < 36:
        return None
    e0 = data[1] + 12  # where the second frame starts
    if n < e0 + 24:
        return None
    l1 = data[e0 + 1]
    e1 = e0 + 12 + l1  # the third
    if n < e1 + 12:
        return None
    l2 = data[e1 + 1]
    crc = _crc16
    if (e1 + 12 + l2 != n or data[1] > _HSQ.size or not _TUN_HEAD_SIZE <= l1 <= _TUN.size
            or not _TUN_HEAD_SIZE <= l2 <= _TUN.size
            or data[0] != _STX2 or data[e0] != _STX2 or data[e1] != _STX2
            or data[2:4] != _NO_FLAGS or data[e0 + 2:e0 + 4] != _NO_FLAGS or data[e1 + 2:e1 + 4] != _NO_FLAGS
            or data[7:10] != _ID_HSQ or data[e0 + 7:e0 + 10] != _ID_TUN or data[e1 + 7:e1 + 10] != _ID_TUN
            or data[e0 + 10:e0 + 12] != _PT_STATE64_LE or data[e0 + 14] != _STATE64.size
            or data[e1 + 10:e1 + 12] != _PT_TRUTH64_LE or data[e1 + 14] != _TRUTH64.size
            or crc(_HSQ.extra, crc(data[1:e0 - 2])) != data[e0 - 2] | data[e0 - 1] << 8
            or crc(_TUN.extra, crc(data[e0 + 1:e1 - 2])) != data[e1 - 2] | data[e1 - 1] << 8
            or crc(_TUN.extra, crc(data[e1 + 1:n - 2])) != data[n - 2] | data[n - 1] << 8):
        return None
    at = _TUN_HEAD_SIZE + 10  # a companion's values, from its frame's start
    # a payload cut after its last non-zero byte reads as if zero-extended (as scan() extends it)
    st = (_STATE64.unpack_from(data, e0 + at) if l1 >= _TUN_HEAD_SIZE + _STATE64.size
          else _STATE64.unpack_from(data[e0 + at:e1 - 2] + _PAD))
    tr = (_TRUTH64.unpack_from(data, e1 + at) if l2 >= _TUN_HEAD_SIZE + _TRUTH64.size
          else _TRUTH64.unpack_from(data[e1 + at:n - 2] + _PAD))
    return st, tr


def decode_command_values(codec: MavlinkCodec, data: bytes) -> tuple[int, tuple[float, ...], int, int] | None:
    """A lockstep step as :func:`encode_command` builds it with ``exact=True``, read straight into
    ``(time_usec, controls, flags, mode)``: the fields of the :class:`HilCommand` that ``decode(codec,
    data)`` returns for it (the float64 controls). None for any other datagram (or a codec off the fast
    path): :func:`decode` then judges it. Exactly two unsigned MAVLink 2 frames with good CRCs,
    HIL_ACTUATOR_CONTROLS then TUNNEL PT_CMD64 (declared length 32), checked as
    :func:`decode_reply_values` checks its three."""
    if not codec.fastpath or codec.signing.secret_key is not None:
        return None
    if type(data) is not bytes:
        data = bytes(data)
    n = len(data)
    if n < 24:
        return None
    l0 = data[1]
    e0 = l0 + 12
    if n < e0 + 12:
        return None
    l1 = data[e0 + 1]
    crc = _crc16
    if (e0 + 12 + l1 != n or l0 > _HAC.size or not _TUN_HEAD_SIZE <= l1 <= _TUN.size
            or data[0] != _STX2 or data[e0] != _STX2 or data[2:4] != _NO_FLAGS or data[e0 + 2:e0 + 4] != _NO_FLAGS
            or data[7:10] != _ID_HAC or data[e0 + 7:e0 + 10] != _ID_TUN
            or data[e0 + 10:e0 + 12] != _PT_CMD64_LE or data[e0 + 14] != _CMD64.size
            or crc(_HAC.extra, crc(data[1:e0 - 2])) != data[e0 - 2] | data[e0 - 1] << 8
            or crc(_TUN.extra, crc(data[e0 + 1:n - 2])) != data[n - 2] | data[n - 1] << 8):
        return None
    t_usec, flags = _QQ.unpack_from(data, 10) if l0 >= _QQ.size else _QQ.unpack_from(data[10:e0 - 2] + _PAD)
    mode = data[10 + _HAC_MODE_AT] if l0 > _HAC_MODE_AT else 0
    at = e0 + 10 + _TUN_HEAD_SIZE
    ctl = _CMD64.unpack_from(data, at) if l1 >= _TUN_HEAD_SIZE + _CMD64.size else _CMD64.unpack_from(
        data[at:n - 2] + _PAD)
    return t_usec, ctl, flags, mode


def decode_pymavlink(codec: MavlinkCodec, data: bytes, exact: bool = True) -> Decoded:
    """:func:`decode` through pymavlink's parser only (what :func:`decode` falls back to)."""
    msgs, bad = parse_datagram(codec, data)
    out = Decoded(bad=bad)
    recs: list[Record] = []
    for m in msgs:
        kind = m.get_type()
        try:
            k = _KIND.get(kind)
            if k is not None:
                recs.append(_record_slow(k, m))
            elif kind == "STATUSTEXT":
                if m.severity <= mavlink2.MAV_SEVERITY_ERROR:
                    text = m.text
                    out.error = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
            else:
                out.ignored += 1
                out.other.append(m)
        except (AttributeError, TypeError, ValueError, struct.error):
            out.bad += 1
    _assemble(out, recs, exact)
    return out


def _assemble(out: Decoded, recs: list[Record], exact: bool) -> None:
    chunks: dict[int, bytes] = {}
    n_chunks = 0
    hac: tuple[int, tuple[float, ...], int, int] | None = None
    cmd64: tuple[float, ...] | None = None
    st64: HilState | None = None
    hsq_t: int | None = None
    lpn: tuple[float, ...] | None = None
    att: tuple[float, ...] | None = None
    ess: int | None = None
    for kind, val in recs:
        if kind == _K_TUNNEL:
            pt, pl = val
            if pt == PT_SETUP and len(pl) >= 2 and pl[1] > 0 and pl[0] < pl[1]:
                chunks[pl[0]] = pl[2:]
                n_chunks = pl[1]
            elif pt == PT_CMD64 and len(pl) == _CMD64.size:
                cmd64 = _CMD64.unpack(pl)
            elif pt == PT_STATE64 and len(pl) == _STATE64.size:
                v = _STATE64.unpack(pl)
                st64 = HilState(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), int(v[10]))
            elif pt == PT_TRUTH64 and len(pl) == _TRUTH64.size:
                v = _TRUTH64.unpack(pl)
                out.truth = HilTruth(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), v[10],
                                     (v[11], v[12], v[13]))
            else:
                out.bad += 1
        elif kind == _K_HAC:
            hac = val
        elif kind == _K_HSQ:
            hsq_t = val
        elif kind == _K_LPN:
            lpn = val
        elif kind == _K_ATT:
            att = val
        else:
            ess = val
    if n_chunks:
        if len(chunks) == n_chunks and all(i in chunks for i in range(n_chunks)):
            try:
                doc = json.loads(b"".join(chunks[i] for i in range(n_chunks)).decode())
                if isinstance(doc, dict):
                    out.setup = doc
                else:
                    out.bad += 1
            except (UnicodeDecodeError, ValueError):
                out.bad += 1
        else:
            out.bad += 1
    if hac is not None:
        t_usec, c32, flags, mode = hac
        use64 = exact and cmd64 is not None
        ctl = cmd64 if use64 and cmd64 is not None else c32
        out.command = HilCommand(t_usec, (ctl[0], ctl[1], ctl[2], ctl[3]), flags, mode, use64)
    if exact and st64 is not None:
        out.state = st64
    elif hsq_t is not None and lpn is not None and att is not None:
        if ess is not None and ess == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            status = STATUS_LANDED
        else:
            status = STATUS_FLYING
            if ess is not None and ess == mavlink2.MAV_LANDED_STATE_LANDING:
                status |= STATUS_LANDING
        out.state = HilState(
            hsq_t * 1e-6,
            ned_to_paper_vector((lpn[0], lpn[1], lpn[2])),
            ned_to_paper_vector((lpn[3], lpn[4], lpn[5])),
            ned_to_paper_attitude((att[0], att[1], att[2])),
            status,
            exact=False,
        )
