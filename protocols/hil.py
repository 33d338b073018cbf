"""Sans-IO codec of the lockstep SITL link (``sitl://``): MAVLink 2 HIL messages plus float64 companions.

Shared by both ends (client ``flightctl.links.sitl``, server ``sitl.lockstep``); no sockets, no clocks.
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

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

from protocols.mavlink import (
    euler_to_quaternion,
    local_ned_to_global,
    mavlink2,
    ned_to_paper_attitude,
    ned_to_paper_vector,
    paper_to_ned_attitude,
    paper_to_ned_vector,
    parse_datagram,
)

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
    "encode_command",
    "encode_error",
    "encode_setup",
    "encode_state",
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


def _tunnel(codec: mavlink2.MAVLink, ptype: int, payload: bytes) -> bytes:
    n = len(payload)
    return bytes(codec.tunnel_encode(0, 0, ptype, n, payload + bytes(128 - n)).pack(codec))


# -- encoders --------------------------------------------------------------------------------------


def encode_setup(codec: mavlink2.MAVLink, setup: dict[str, Any]) -> bytes:
    """The setup as JSON in TUNNEL PT_SETUP chunks, one datagram (<= 255 chunks of 126 bytes)."""
    raw = json.dumps(setup, separators=(",", ":"), sort_keys=True, allow_nan=False).encode()
    chunks = [raw[i:i + _CHUNK] for i in range(0, len(raw), _CHUNK)] or [b""]
    if len(chunks) > 255:
        raise ValueError(f"setup too large ({len(raw)} bytes)")
    return b"".join(_tunnel(codec, PT_SETUP, bytes((i, len(chunks))) + c) for i, c in enumerate(chunks))


def encode_command(codec: mavlink2.MAVLink, time_usec: int, controls: tuple[float, float, float, float],
                   flags: int = FLAG_LOCKSTEP, mode: int = 0, exact: bool = True) -> bytes:
    """HIL_ACTUATOR_CONTROLS (+ the float64 companion when ``exact``)."""
    c = [float(v) for v in controls]
    out = bytes(codec.hil_actuator_controls_encode(int(time_usec), c + [0.0] * 12, mode,
                                                   flags | FLAG_LOCKSTEP).pack(codec))
    if exact:
        out += _tunnel(codec, PT_CMD64, _CMD64.pack(*c))
    return out


def _f32_safe(v: float) -> float:
    return v if math.isfinite(v) and abs(v) < 3.0e38 else float("nan")


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v))) if math.isfinite(v) else 0


def encode_state(codec: mavlink2.MAVLink, meas: HilState, truth: HilTruth, standard: bool = True) -> bytes:
    """The state reply: standard messages (truth, measured float32) + the float64 companions.

    ``standard=False`` (a setup's ``"standard": false``, what an exact client asks for) leaves out
    LOCAL_POSITION_NED, ATTITUDE and EXTENDED_SYS_STATE: half the encode/decode cost per step.
    """
    t_us = meas.t_us
    roll, pitch, yaw = paper_to_ned_attitude(truth.attitude)
    q = euler_to_quaternion(roll, pitch, yaw)
    pn = paper_to_ned_vector(truth.position)
    vn = paper_to_ned_vector(truth.velocity)
    lat, lon, alt = local_ned_to_global(pn, _HOME)
    out = [
        codec.hil_state_quaternion_encode(
            t_us, list(q), 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
            _i16(vn[0] * 100), _i16(vn[1] * 100), _i16(vn[2] * 100), 0, 0, 0, 0, 0).pack(codec),
    ]
    if not standard:
        out.append(_tunnel(codec, PT_STATE64, _STATE64.pack(meas.t, *meas.position, *meas.velocity, *meas.attitude,
                                                            meas.status & 0xFF)))
        out.append(_tunnel(codec, PT_TRUTH64, _TRUTH64.pack(truth.t, *truth.position, *truth.velocity,
                                                            *truth.attitude, truth.gamma, *truth.wind)))
        return b"".join(bytes(b) for b in out)
    mp = paper_to_ned_vector(meas.position)
    mv = paper_to_ned_vector(meas.velocity)
    ma = paper_to_ned_attitude(meas.attitude)
    t_ms = (t_us // 1000) & 0xFFFFFFFF
    out.append(codec.local_position_ned_encode(t_ms, *(_f32_safe(v) for v in mp + mv)).pack(codec))
    out.append(codec.attitude_encode(t_ms, *(_f32_safe(v) for v in ma), 0.0, 0.0, 0.0).pack(codec))
    if meas.status & STATUS_LANDING:
        landed = mavlink2.MAV_LANDED_STATE_LANDING
    elif meas.status & STATUS_LANDED:
        landed = mavlink2.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = mavlink2.MAV_LANDED_STATE_IN_AIR
    out.append(codec.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed).pack(codec))
    out.append(_tunnel(codec, PT_STATE64, _STATE64.pack(meas.t, *meas.position, *meas.velocity, *meas.attitude,
                                                        meas.status & 0xFF)))
    out.append(_tunnel(codec, PT_TRUTH64, _TRUTH64.pack(truth.t, *truth.position, *truth.velocity,
                                                        *truth.attitude, truth.gamma, *truth.wind)))
    return b"".join(bytes(b) for b in out)


def encode_error(codec: mavlink2.MAVLink, text: str) -> bytes:
    """STATUSTEXT, severity ERROR, text cut to the 50 characters the message holds."""
    return bytes(codec.statustext_encode(mavlink2.MAV_SEVERITY_ERROR, text.encode()[:50]).pack(codec))


# -- decoder ---------------------------------------------------------------------------------------


def _payload(m: Any) -> bytes:
    return bytes(m.payload[: m.payload_length])


def decode(codec: mavlink2.MAVLink, data: bytes, exact: bool = True) -> Decoded:
    """Decode one datagram of either direction. Never raises; garbage is counted in ``bad``.

    With ``exact`` the float64 companions win over the float32 standard fields; without, only the
    standard messages feed ``command`` / ``state`` (``truth`` always comes from PT_TRUTH64).
    """
    msgs, bad = parse_datagram(codec, data)
    out = Decoded(bad=bad)
    chunks: dict[int, bytes] = {}
    n_chunks = 0
    hac = cmd64 = None
    st64: HilState | None = None
    lpn = att = ess = hsq = None
    for m in msgs:
        kind = m.get_type()
        try:
            if kind == "TUNNEL":
                pt, pl = m.payload_type, _payload(m)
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
            elif kind == "HIL_ACTUATOR_CONTROLS":
                hac = m
            elif kind == "HIL_STATE_QUATERNION":
                hsq = m
            elif kind == "LOCAL_POSITION_NED":
                lpn = m
            elif kind == "ATTITUDE":
                att = m
            elif kind == "EXTENDED_SYS_STATE":
                ess = m
            elif kind == "STATUSTEXT":
                if m.severity <= mavlink2.MAV_SEVERITY_ERROR:
                    text = m.text
                    out.error = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
            else:
                out.ignored += 1
                out.other.append(m)
        except (AttributeError, TypeError, ValueError, struct.error):
            out.bad += 1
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
        c32 = tuple(float(v) for v in hac.controls[:4])
        use64 = exact and cmd64 is not None
        ctl = cmd64 if use64 and cmd64 is not None else c32
        out.command = HilCommand(int(hac.time_usec), (ctl[0], ctl[1], ctl[2], ctl[3]), int(hac.flags),
                                 int(hac.mode), use64)
    if exact and st64 is not None:
        out.state = st64
    elif hsq is not None and lpn is not None and att is not None:
        if ess is not None and ess.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            status = STATUS_LANDED
        else:
            status = STATUS_FLYING
            if ess is not None and ess.landed_state == mavlink2.MAV_LANDED_STATE_LANDING:
                status |= STATUS_LANDING
        out.state = HilState(
            hsq.time_usec * 1e-6,
            ned_to_paper_vector((lpn.x, lpn.y, lpn.z)),
            ned_to_paper_vector((lpn.vx, lpn.vy, lpn.vz)),
            ned_to_paper_attitude((att.roll, att.pitch, att.yaw)),
            status,
            exact=False,
        )
    return out
