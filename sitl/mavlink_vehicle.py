"""The SITL's third face: the linear plant as a MAVLink vehicle (``flightctl sitl --mavlink-vehicle CONNSTR``).

It answers exactly what ``flightctl.links.mavlink`` (``mavlink://CONNSTR``) uses, in real time:

* streams HEARTBEAT (1 Hz; sysid 1, compid 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC, base_mode
  CUSTOM_MODE_ENABLED | SAFETY_ARMED when armed, custom_mode in PX4's layout ``main << 16 | sub << 24``),
  ATTITUDE and LOCAL_POSITION_NED (``--rate``, default 50 Hz), EXTENDED_SYS_STATE (5 Hz; landed state
  ON_GROUND / TAKEOFF / IN_AIR / LANDING), SYS_STATUS and BATTERY_STATUS (2 Hz). Rates follow
  MAV_CMD_SET_MESSAGE_INTERVAL (param2 = interval [us], 0 = default, -1 = off).
* COMMAND_LONG, each answered by COMMAND_ACK to its sender (idempotent: a retry of a command already
  done is ACCEPTED again): COMPONENT_ARM_DISARM (400; disarm in the air only with param2 = 21196,
  which cuts the motors), NAV_TAKEOFF (22; param7 = altitude [m], NaN or <= 0 = 1 m), NAV_LAND (21),
  DO_SET_MODE (176; param2 = PX4 main mode, param3 = sub mode: OFFBOARD (6) needs a setpoint stream
  in the last 0.5 s, AUTO.LOITER (4, 3) holds), SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE (512) for
  the streamed messages, DO_FLIGHTTERMINATION (185; param1 > 0.5: motors off wherever the vehicle is,
  the plant put on the ground, disarmed, HEARTBEAT system_status MAV_STATE_FLIGHT_TERMINATION, latched
  like PX4's; param1 <= 0.5: MAV_RESULT_FAILED, as the command's definition says). Everything else:
  MAV_RESULT_UNSUPPORTED.
* SET_ATTITUDE_TARGET: quaternion (NED, w x y z) -> roll/pitch command; ``body_yaw_rate`` unless
  type_mask bit 2 (4) ignores it; ``thrust`` as a climb rate, ArduPilot's convention (GUID_OPTIONS = 0):
  0.5 = no climb, 1 = climb at ``climb_max`` (WPNAV_SPEED_UP, 2.5 m/s), 0 = descend at
  ``descent_max`` (WPNAV_SPEED_DN, 1.5 m/s), linear in between. Applied only in OFFBOARD; a stream gap
  longer than ``offboard_loss_s`` (1.0 s, PX4's COM_OF_LOSS_T) drops to AUTO.LOITER (hover: zero tilt,
  zero climb), never flying on the stale setpoint.

Frames: LOCAL_POSITION_NED / ATTITUDE are NED (``protocols.mavlink`` converts from the plant's paper
frame: x_ned = x, y_ned = -y, z_ned = -z; roll = -phi, pitch = -theta, yaw = -psi); the EKF origin is
the plant's start point.

Life cycle (:class:`sitl.vehicle_model.VehicleModel`, shared with :mod:`sitl.can_vehicle`)::

    LANDED --arm + takeoff--> TAKEOFF (climb to the altitude) --reached--> HOLD (AUTO.LOITER)
    HOLD/TAKEOFF --DO_SET_MODE OFFBOARD + fresh setpoints--> CONTROL (OFFBOARD)
    CONTROL --setpoint gap > offboard_loss_s--> HOLD
    airborne --land--> LANDING (0.7 m/s down) --z <= 2 cm--> LANDED, auto-disarm (like PX4)
    airborne --force disarm--> motors cut: the plant is put on the ground, LANDED, disarmed
    any --DO_FLIGHTTERMINATION--> EMERGENCY: motors cut, on the ground, disarmed, arming refused

Battery (SYS_STATUS / BATTERY_STATUS ``battery_remaining``): the emulated AR.Drone's model, from the
``[firmware]`` table of ``sitl.toml`` (``battery_start_pct``, ``battery_drain_pct_s`` while airborne;
``--sitl FILE`` or the user's config folder, as ``sitl --ardrone``).

Signing: ``--mavlink-key FILE`` signs everything sent and rejects unsigned / badly signed frames but
HEARTBEAT and RADIO_STATUS (:mod:`protocols.mavlink_signing`).

Impairment: ``--impair SPEC`` (:mod:`sitl.impair`, the spec of ``sitl --ardrone --impair``, e.g.
``loss=0.1,delay=20ms,jitter=10ms``) makes the socket a lossy telemetry radio link: every datagram in
(commands, setpoints) and out (telemetry, ACKs) goes through a seeded
:class:`~sitl.impair.LinkImpairment` (``up`` = ground -> vehicle, ``down`` = vehicle -> ground). What
it did is counted (:meth:`MavlinkVehicleServer.impairment_stats`) and printed at exit.

Command line (runs until SIGINT/SIGTERM)::

    python -m sitl.mavlink_vehicle udpin:127.0.0.1:14560 [--seed N] [--rate 50] [--mavlink-key F] [--impair SPEC]
    python -m sitl.mavlink_vehicle udpout:127.0.0.1:14560   # streams to a flightctl listening there

``udpin:HOST:PORT`` binds and answers whoever sent last; ``udpout:HOST:PORT`` sends to HOST:PORT
(from an ephemeral port) and takes commands from anyone answering. Only UDP is served (an empty
HOST: every interface for ``udpin``, 127.0.0.1 for ``udpout``; :mod:`protocols.connstr`).
"""

from __future__ import annotations

import contextlib
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

from protocols.connstr import parse_connstr
from protocols.mavlink import (
    Px4AutoSub,
    Px4Main,
    decode_custom_mode,
    encode_custom_mode,
    mavlink2,
    new_codec,
    paper_to_ned_attitude,
    paper_to_ned_vector,
    parse_datagram,
)
from protocols.mavlink_signing import SigningKeyError, enable_signing, parse_key, signing_counters, signing_timestamp
from protocols.units import quaternion_to_euler, thrust_to_climb_rate
from sitl.args import SitlArgumentParser
from sitl.config import firmware_options, linear_plant_params
from sitl.firmware import FirmwareConfig
from sitl.impair import ImpairSpec, LinkImpairment
from sitl.plant.linear import LinearPlant, LinearPlantParams, PlantState
from sitl.threaded import ThreadedServer
from sitl.vehicle_model import VehicleModel, VehiclePhase

__all__ = ["MavlinkVehicle", "MavlinkVehicleServer", "SERVED_KINDS", "main"]

SERVED_KINDS = ("udpin", "udpout")
"""The connection strings :class:`MavlinkVehicleServer` serves (:mod:`protocols.connstr`)."""
M = mavlink2
FORCE_DISARM = 21196.0
DEFAULT_INTERVALS_US = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1_000_000,
    M.MAVLINK_MSG_ID_ATTITUDE: 20_000,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20_000,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 200_000,
    M.MAVLINK_MSG_ID_SYS_STATUS: 500_000,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 500_000,
}


_PHASE_MODE = {
    VehiclePhase.LANDED: (Px4Main.AUTO, Px4AutoSub.READY),
    VehiclePhase.TAKEOFF: (Px4Main.AUTO, Px4AutoSub.TAKEOFF),
    VehiclePhase.HOLD: (Px4Main.AUTO, Px4AutoSub.LOITER),
    VehiclePhase.CONTROL: (Px4Main.OFFBOARD, 0),
    VehiclePhase.LANDING: (Px4Main.AUTO, Px4AutoSub.LAND),
    VehiclePhase.EMERGENCY: (Px4Main.AUTO, Px4AutoSub.READY),
}
_LANDED_STATE = {
    VehiclePhase.LANDED: M.MAV_LANDED_STATE_ON_GROUND,
    VehiclePhase.TAKEOFF: M.MAV_LANDED_STATE_TAKEOFF,
    VehiclePhase.HOLD: M.MAV_LANDED_STATE_IN_AIR,
    VehiclePhase.CONTROL: M.MAV_LANDED_STATE_IN_AIR,
    VehiclePhase.LANDING: M.MAV_LANDED_STATE_LANDING,
    VehiclePhase.EMERGENCY: M.MAV_LANDED_STATE_ON_GROUND,
}


class MavlinkVehicle:
    """Sans-IO MAVLink vehicle: ``receive(datagram, now_us) -> replies``, ``tick(now_us) -> telemetry``.

    Options: ``key`` (32-byte signing key, None = no signing), ``rate_hz`` (ATTITUDE and
    LOCAL_POSITION_NED), ``climb_max`` / ``descent_max`` [m/s] (thrust mapping), ``timestamp_fn``
    (signing clock). ``stats``: datagrams, messages, malformed, rejected (signing), commands, acks,
    setpoints.
    """

    def __init__(self, model: VehicleModel, *, key: bytes | None = None, rate_hz: float = 50.0,
                 climb_max: float = 2.5, descent_max: float = 1.5, sysid: int = 1, compid: int = 1,
                 timestamp_fn: Callable[[], int] | None = None) -> None:
        self.model = model
        self.codec = new_codec(sysid, compid)
        if key is not None:
            enable_signing(self.codec, key, link_id=0,
                           timestamp_fn=timestamp_fn or (lambda: signing_timestamp(time.time())))
        self.climb_max = climb_max
        self.descent_max = descent_max
        self.intervals: dict[int, int] = dict(DEFAULT_INTERVALS_US)
        period = max(1, int(1e6 / rate_hz)) if rate_hz > 0 else -1
        self.intervals[M.MAVLINK_MSG_ID_ATTITUDE] = period
        self.intervals[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = period
        self._next: dict[int, int] = {}
        self._boot_us: int | None = None
        self.stats: dict[str, int] = {k: 0 for k in ("datagrams", "messages", "malformed", "rejected", "commands",
                                                     "acks", "setpoints", "unsupported")}

    # ---- input
    def receive(self, data: bytes, now_us: int) -> list[bytes]:
        """One datagram in; the replies (COMMAND_ACKs, requested messages) out. Never raises."""
        self._boot(now_us)
        self.stats["datagrams"] += 1
        rej0 = self.codec.signing.reject_count
        msgs, bad = parse_datagram(self.codec, data)
        rejected = self.codec.signing.reject_count - rej0
        self.stats["rejected"] += rejected
        self.stats["malformed"] += max(0, bad - rejected)
        out: list[bytes] = []
        for m in msgs:
            self.stats["messages"] += 1
            try:
                out.extend(self._handle(m, now_us))
            except Exception:  # a bad field must not stop the vehicle
                self.stats["malformed"] += 1
        return out

    def _handle(self, m: Any, now_us: int) -> list[bytes]:
        t = m.get_type()
        if t == "SET_ATTITUDE_TARGET":
            if m.target_system not in (0, self.codec.srcSystem):
                return []
            self.stats["setpoints"] += 1
            try:
                roll, pitch, _yaw = quaternion_to_euler(m.q)
            except ValueError:
                self.stats["malformed"] += 1
                return []
            yaw_rate_ned = 0.0 if m.type_mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else m.body_yaw_rate
            vz = thrust_to_climb_rate(m.thrust, self.climb_max, self.descent_max)
            self.model.setpoint(now_us, -pitch, -roll, vz, -float(yaw_rate_ned))
            return []
        if t == "COMMAND_LONG":
            if m.target_system not in (0, self.codec.srcSystem):
                return []
            self.stats["commands"] += 1
            result = self._command(m, now_us)
            self.stats["acks"] += 1
            ack = self.codec.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
            return [ack.pack(self.codec), *self._requested(m, now_us, result)]
        return []

    def _command(self, m: Any, now_us: int) -> int:
        c = int(m.command)
        md = self.model
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            why = md.arm(now_us) if m.param1 >= 0.5 else md.disarm(now_us, force=m.param2 == FORCE_DISARM)
        elif c == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if not m.param1 > 0.5:  # (NaN too) "otherwise not activated and ACK with MAV_RESULT_FAILED"
                return int(M.MAV_RESULT_FAILED)
            why = md.terminate(now_us)
        elif c == M.MAV_CMD_NAV_TAKEOFF:
            why = md.takeoff(now_us, float(m.param7))
        elif c == M.MAV_CMD_NAV_LAND:
            why = md.land(now_us)
        elif c == M.MAV_CMD_DO_SET_MODE:
            main, sub = int(m.param2), int(m.param3)
            if main == Px4Main.OFFBOARD:
                why = md.set_control(now_us)
            elif (main, sub) == (Px4Main.AUTO, Px4AutoSub.LOITER):
                why = md.set_hold(now_us)
            elif (main, sub) == (Px4Main.AUTO, Px4AutoSub.LAND):
                why = md.land(now_us)
            else:
                return int(M.MAV_RESULT_UNSUPPORTED)
        elif c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval = int(m.param1), float(m.param2)
            if mid not in DEFAULT_INTERVALS_US:
                return int(M.MAV_RESULT_UNSUPPORTED)
            if interval == 0:
                self.intervals[mid] = DEFAULT_INTERVALS_US[mid]
            elif interval < 0:
                self.intervals[mid] = -1
            else:
                self.intervals[mid] = max(5_000, int(interval))
            self._next.pop(mid, None)
            why = ""
        elif c == M.MAV_CMD_REQUEST_MESSAGE:
            why = "" if int(m.param1) in DEFAULT_INTERVALS_US else "unsupported"
            if why:
                return int(M.MAV_RESULT_UNSUPPORTED)
        else:
            self.stats["unsupported"] += 1
            return int(M.MAV_RESULT_UNSUPPORTED)
        return int(M.MAV_RESULT_ACCEPTED) if not why else int(M.MAV_RESULT_DENIED)

    def _requested(self, m: Any, now_us: int, result: int) -> list[bytes]:
        if int(m.command) == M.MAV_CMD_REQUEST_MESSAGE and result == M.MAV_RESULT_ACCEPTED:
            return [self._message(int(m.param1), now_us)]
        return []

    # ---- output
    def tick(self, now_us: int) -> list[bytes]:
        """Advance the plant to ``now_us``; the telemetry messages due, packed."""
        self._boot(now_us)
        self.model.advance(now_us)
        out = []
        for mid, interval in self.intervals.items():
            if interval <= 0:
                continue
            nxt = self._next.get(mid, now_us)
            if now_us >= nxt:
                out.append(self._message(mid, now_us))
                nxt += interval
                self._next[mid] = nxt if nxt > now_us else now_us + interval
        return out

    def next_due_us(self) -> int | None:
        due = [self._next[m] for m, iv in self.intervals.items() if iv > 0 and m in self._next]
        return min(due) if due else None

    def _boot(self, now_us: int) -> None:
        if self._boot_us is None:
            self._boot_us = now_us

    def _message(self, mid: int, now_us: int) -> bytes:
        c = self.codec
        md = self.model
        boot_ms = ((now_us - (self._boot_us or now_us)) // 1000) & 0xFFFFFFFF
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if md.armed else 0)
            main, sub = _PHASE_MODE[md.phase]
            if md.phase == VehiclePhase.EMERGENCY:
                status = M.MAV_STATE_FLIGHT_TERMINATION
            else:
                status = M.MAV_STATE_ACTIVE if md.armed else M.MAV_STATE_STANDBY
            msg = c.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base,
                                     encode_custom_mode(int(main), int(sub)), status)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            s = md.measure()
            r, p, y = paper_to_ned_attitude(s.attitude)
            yaw_rate = -md.plant.yaw_rate
            msg = c.attitude_encode(boot_ms, r, p, y, 0.0, 0.0, yaw_rate)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            s = md.measure()
            x, y, z = paper_to_ned_vector(s.position)
            vx, vy, vz = paper_to_ned_vector(s.velocity)
            msg = c.local_position_ned_encode(boot_ms, x, y, z, vx, vy, vz)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            msg = c.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, _LANDED_STATE[md.phase])
        elif mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | M.MAV_SYS_STATUS_PREARM_CHECK)
            msg = c.sys_status_encode(sensors, sensors, sensors, 0, 12000, -1, round(md.battery_pct),
                                      0, 0, 0, 0, 0, 0)
        else:  # BATTERY_STATUS
            cells = [4000, 4000, 4000] + [65535] * 7
            msg = c.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                                          -1, -1, -1, round(md.battery_pct))
        return bytes(msg.pack(c))

    @property
    def mode(self) -> tuple[int, int]:
        main, sub = _PHASE_MODE[self.model.phase]
        return decode_custom_mode(encode_custom_mode(int(main), int(sub)))

    def signing(self) -> dict[str, int]:
        return signing_counters(self.codec)


def _monotonic_us() -> int:
    return time.monotonic_ns() // 1000


class MavlinkVehicleServer(ThreadedServer):
    """:class:`MavlinkVehicle` on a UDP socket in a daemon thread, in real time.

    ``connstr``: ``udpin:HOST:PORT`` (bind; port 0 = ephemeral, read :attr:`address`) or
    ``udpout:HOST:PORT``. Access the vehicle from other threads under :attr:`lock`. ``stop()`` is idempotent
    and bounded. ``firmware``: the battery model (``battery_start_pct``, ``battery_drain_pct_s`` of
    :class:`~sitl.firmware.FirmwareConfig`; default the ``[firmware]`` table of ``sitl.toml``, found as
    :func:`sitl.config.config_path` finds it). ``impair`` (a spec string or
    :class:`~sitl.impair.ImpairSpec`) sends both directions through a :class:`~sitl.impair.LinkImpairment`
    seeded by ``impair_seed`` (default ``seed``).
    """

    def __init__(self, connstr: str, *, seed: int = 0, plant_params: LinearPlantParams | None = None,
                 key: bytes | None = None, rate_hz: float = 50.0, climb_max: float = 2.5,
                 descent_max: float = 1.5, impair: ImpairSpec | str | None = None,
                 impair_seed: int | None = None, firmware: FirmwareConfig | None = None) -> None:
        conn = parse_connstr(connstr, SERVED_KINDS)
        self.kind, self.host, self.port = conn.kind, conn.host, conn.port
        plant = LinearPlant(plant_params or linear_plant_params(), seed=seed)
        plant.reset((0.0, 0.0, 0.0))
        fw = firmware or FirmwareConfig.from_table(firmware_options())
        model = VehicleModel(plant, battery_start_pct=fw.battery_start_pct, battery_drain_pct_s=fw.battery_drain_pct_s)
        self.vehicle = MavlinkVehicle(model, key=key, rate_hz=rate_hz, climb_max=climb_max,
                                      descent_max=descent_max)
        self.lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.send_enabled = True
        """False: telemetry is not sent (tests cut the stream)."""
        spec = ImpairSpec.parse(impair) if isinstance(impair, str) else impair
        self.impairment: LinkImpairment | None = (
            LinkImpairment(spec, seed if impair_seed is None else impair_seed)
            if spec is not None and not spec.clean else None)

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("not started")
        h, p = self._sock.getsockname()[:2]
        return str(h), int(p)

    def start(self) -> MavlinkVehicleServer:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.kind == "udpin":
                s.bind((self.host, self.port))
            else:
                s.bind(("127.0.0.1" if self.host.startswith("127.") else "", 0))
                self._peer = (self.host, self.port)
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self._sock = s
        self._thread = threading.Thread(target=self._run, name="mavlink-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        th = self._thread
        if th is not None:
            th.join(timeout)
        self._thread = None
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None

    def truth(self) -> PlantState:
        with self.lock:
            return self.vehicle.model.truth()

    def impairment_stats(self) -> dict[str, object] | None:
        """What the impairment did (``up`` = ground -> vehicle, ``down`` = vehicle -> ground), or None."""
        with self.lock:
            return None if self.impairment is None else self.impairment.stats()

    def _send(self, datagrams: list[bytes], now_us: int | None = None) -> None:
        s, peer = self._sock, self._peer
        if s is None or peer is None or not self.send_enabled:
            return
        imp = self.impairment
        if imp is not None:
            now = _monotonic_us() if now_us is None else now_us
            with self.lock:
                for d in datagrams:
                    imp.down.submit((d, peer), now)
            return
        for d in datagrams:
            with contextlib.suppress(OSError):
                s.sendto(d, peer)

    def _deliver(self, s: socket.socket, now_us: int) -> None:
        """Impaired link: hand the datagrams due by ``now_us`` to the vehicle and to the ground."""
        imp = self.impairment
        if imp is None:
            return
        with self.lock:
            arrived = imp.up.due(now_us)
            sent = imp.down.due(now_us)
        for data, addr in arrived:
            self._hear(data, addr, now_us)
        for d, peer in sent:
            with contextlib.suppress(OSError):
                s.sendto(d, peer)

    def _hear(self, data: bytes, addr: tuple[str, int], now_us: int) -> None:
        """A datagram that reached the vehicle (after the impairment, if any)."""
        if self.kind == "udpin":
            self._peer = addr
        with self.lock:
            replies = self.vehicle.receive(data, now_us)
        self._send(replies, now_us)

    def _run(self) -> None:
        s = self._sock
        assert s is not None
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([s], [], [], 0.002)
            except (OSError, ValueError):
                return
            now = _monotonic_us()
            if readable:
                for _ in range(256):
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    a = (str(addr[0]), int(addr[1]))
                    if self.impairment is None:
                        self._hear(data, a, now)
                    else:
                        with self.lock:
                            self.impairment.up.submit((data, a), now)
            now = _monotonic_us()
            with self.lock:
                out = self.vehicle.tick(now)
            self._send(out, now)
            self._deliver(s, now)


def read_key_file(path: str) -> bytes:
    """The 32-byte signing key in the file ``path`` (64 hex digits or 32 raw bytes,
    :func:`protocols.mavlink_signing.parse_key`); :class:`SigningKeyError` naming the file otherwise."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise SigningKeyError(f"cannot read MAVLink key file {path!r}: {exc}") from exc
    return parse_key(data, path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = SitlArgumentParser(prog="python -m sitl.mavlink_vehicle", description=__doc__.split("\n")[0])
    ap.add_argument("connstr", help="udpin:HOST:PORT or udpout:HOST:PORT")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=50.0, help="ATTITUDE / LOCAL_POSITION_NED rate [Hz]")
    ap.add_argument("--mavlink-key", default=None, help="32-byte signing key file (hex or raw)")
    ap.add_argument("--climb-max", type=float, default=2.5, help="thrust 1.0 climb rate [m/s] (WPNAV_SPEED_UP)")
    ap.add_argument("--descent-max", type=float, default=1.5, help="thrust 0.0 descent rate [m/s] (WPNAV_SPEED_DN)")
    ap.add_argument("--paper", default=None)
    ap.add_argument("--sitl", default=None)
    ap.add_argument("--impair", metavar="SPEC", default=None,
                    help="seeded link impairments in both directions (a telemetry radio link), e.g. "
                         "loss=0.1,delay=20ms,jitter=10ms,dup=0.01,burst=4,outage=0.3s/5s (see sitl/impair.py)")
    args = ap.parse_args(argv)
    key = read_key_file(args.mavlink_key) if args.mavlink_key else None
    try:
        impair = ImpairSpec.parse(args.impair) if args.impair else None
        params = linear_plant_params(args.paper, args.sitl)
        fw = FirmwareConfig.from_table(firmware_options(args.sitl))
        srv = MavlinkVehicleServer(args.connstr, seed=args.seed, plant_params=params, key=key, rate_hz=args.rate,
                                   climb_max=args.climb_max, descent_max=args.descent_max, impair=impair,
                                   firmware=fw)
    except (ValueError, OSError) as exc:  # a bad spec, config file or address: one line, not a traceback
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    try:
        srv.start()
    except (OSError, OverflowError) as exc:  # the address in use, or out of range
        print(f"sitl: cannot open {args.connstr}: {exc}", file=sys.stderr)
        return 2
    h, p = srv.address
    print(f"MAVLink vehicle ({srv.kind}) on {h}:{p}" + (f" -> {srv.host}:{srv.port}" if srv.kind == "udpout" else "")
          + (", signed" if key else "") + (f", link impaired: {impair}" if srv.impairment is not None else ""),
          file=sys.stderr, flush=True)
    try:
        while not done.wait(0.2):
            pass
    finally:
        srv.stop()
        if srv.impairment is not None:
            print(f"sitl: impairment {srv.impairment_stats()}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
