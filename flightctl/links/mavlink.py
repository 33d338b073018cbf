"""``mavlink://``: fly any MAVLink 2 vehicle that accepts attitude setpoints (PX4, ArduPilot, the SITL's
MAVLink face ``flightctl sitl --mavlink-vehicle``).

URI format::

    mavlink://CONNSTR[?sysid=255&compid=191&target=1&rate=50&climb_max=2.5&descent_max=1.5
                      &takeoff_alt=1.0&prestream=1.0&heartbeat_timeout=3&key_file=F&link_id=1]

    CONNSTR  a pymavlink-style connection string:
             udpin:HOST:PORT    bind HOST:PORT, talk to whoever sends (e.g. a vehicle streaming to us)
             udpout:HOST:PORT   send to HOST:PORT from an ephemeral port (e.g. PX4's 14540 API port)
             tcp:HOST:PORT      TCP client (ArduPilot SITL's tcp:127.0.0.1:5760)
             serial:DEVICE:BAUD or DEVICE,BAUD (e.g. /dev/ttyACM0,57600; needs pyserial)
             (parsed by :mod:`protocols.connstr`: an empty HOST is 0.0.0.0 for udpin, else 127.0.0.1)
    sysid/compid  our identity (255 = the GCS id ArduPilot's FS_GCS watches, 191 =
             MAV_COMP_ID_ONBOARD_COMPUTER); target = the vehicle's sysid (default: the first
             autopilot heartbeat); rate = requested ATTITUDE / LOCAL_POSITION_NED rate [Hz].

The link moves bytes; frames are pymavlink's generated MAVLink 2 dialect through
:func:`protocols.mavlink.new_codec` (never ``mavutil``, whose dialect switch is process-global).

Sequence (``docs/mavlink-vehicle.md``, Commands: every COMMAND_LONG waits 0.5 s for its COMMAND_ACK and is
retried up to 3 times, so vehicle handlers are idempotent; ``MAV_RESULT_IN_PROGRESS`` extends the wait
to 3 s):

* open: wait (``connect_timeout``, 5 s) for a HEARTBEAT from an autopilot (autopilot != INVALID,
  type != GCS), sending our own 1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID)
  meanwhile; then SET_MESSAGE_INTERVAL for ATTITUDE, LOCAL_POSITION_NED (``rate``),
  EXTENDED_SYS_STATE (5 Hz), SYS_STATUS and BATTERY_STATUS (2 Hz).
* ``arm()``: ArduPilot (autopilot 3): DO_SET_MODE GUIDED (custom mode 4) first; then
  COMPONENT_ARM_DISARM(1). ``takeoff()``: NAV_TAKEOFF, param7 = ``takeoff_alt`` (the vehicle climbs
  by itself: ``autonomous_takeoff``). ``land()``: NAV_LAND (the vehicle descends, PX4 and the SITL
  disarm on touch-down). ``emergency()``: the kill, two commands sent back to back, so a vehicle that
  refuses one still gets the other (PX4 honours both): MAV_CMD_DO_FLIGHTTERMINATION (param1 = 1, the
  vehicle's own flight termination) and COMPONENT_ARM_DISARM(0, 21196) (force disarm = motors off); it
  then waits (retrying, at most ``ack_timeout * retries``) for both COMMAND_ACKs and reports what came
  back as one link event (``drain_events``: ``("link", "emergency: DO_FLIGHTTERMINATION ACCEPTED, force
  disarm ACCEPTED")``; a missing ACK reads ``no COMMAND_ACK``). ``close()``
  disarms a vehicle still armed on the ground. A DENIED/FAILED/unanswered action is counted
  (``detail["command_failures"]``, ``last_command_error``), never raised: the flight supervisor's
  timeouts handle a vehicle that did not obey.
* ``send(Command)``: SET_ATTITUDE_TARGET at the loop rate (the stream is the offboard keep-alive; a
  vehicle falls back to hold after its own timeout, PX4 COM_OF_LOSS_T 1 s, ArduPilot GUID_TIMEOUT 3 s,
  when the loop stops). Not sent while the vehicle runs its own take-off with a hover command, nor
  after ``land()``. For non-ArduPilot autopilots the link switches the vehicle to OFFBOARD
  (DO_SET_MODE, PX4 layout: param2 = 6) after ``prestream`` s of stream ("stream first, then
  switch", PX4's proof of life), and again whenever the heartbeat shows it left OFFBOARD while
  flying commands (retried at most once a second).

SET_ATTITUDE_TARGET mapping (the paper's command -> MAVLink)
------------------------------------------------------------

* ``q``: the NED attitude (roll, pitch, yaw) = (-phi_in, -theta_in, yaw_now) as a quaternion
  (w, x, y, z), :func:`protocols.units.euler_to_quaternion`; ``yaw_now`` is the last ATTITUDE yaw,
  so a vehicle that ignores ``body_yaw_rate`` holds its heading.
* ``body_yaw_rate`` = -yaw_rate (NED yaw is clockwise); roll and pitch rates ignored:
  ``type_mask = 0b011`` (BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE).
* ``thrust`` carries **v_z_in as a climb rate**, ArduPilot Copter's documented convention for
  SET_ATTITUDE_TARGET with GUID_OPTIONS = 0 (``ArduPilot/ardupilot_wiki:dev/source/docs/
  copter-commands-in-guided-mode.rst``: "climb rate where 0.5 = no climb, 0 = descend at WPNAV_SPEED_DN,
  1 = climb at WPNAV_SPEED_UP"), linear on each side of 0.5::

      thrust = 0.5 + 0.5 * v_z_in / climb_max     (v_z_in >= 0)
      thrust = 0.5 + 0.5 * v_z_in / descent_max   (v_z_in <  0),  clipped to [0, 1]

  with ``climb_max`` = WPNAV_SPEED_UP (2.5 m/s default) and ``descent_max`` = WPNAV_SPEED_DN (1.5 m/s);
  set both to the vehicle's values (they are the link's ``vehicle_limits``, so ``fly`` bounds its
  vertical MPC by the smaller of them). PX4 has no climb-rate thrust: its offboard attitude mode takes
  real normalized thrust, so flying PX4 with this link needs a vehicle-side thrust controller (not
  provided). ``cmd.hover`` sends level attitude, thrust 0.5, zero yaw rate.

State: LOCAL_POSITION_NED (position, velocity) and ATTITUDE are converted from NED to the paper frame
here and only here (:func:`protocols.mavlink.ned_to_paper_vector` / ``ned_to_paper_attitude``), then
made relative to the pose on the ground before take-off (origin and yaw 0 at take-off, as
``flightctl.messages`` says). A state is produced per LOCAL_POSITION_NED with the newest attitude.
landed = EXTENDED_SYS_STATE ON_GROUND (or, before one arrives, disarmed); flying = armed and not landed;
emergency = ``emergency()`` called since the last ``arm()``, or the HEARTBEAT's system_status
MAV_STATE_FLIGHT_TERMINATION (the vehicle says it is terminated); battery from BATTERY_STATUS
``battery_remaining`` (else SYS_STATUS); ``flags`` = base_mode | landed_state << 8. Time stamps are this
host's monotonic clock at reception. ``link_lost``: no HEARTBEAT from the vehicle for ``heartbeat_timeout``
(3 s).

Signing: option ``key`` (32 bytes) or ``key_file`` (:func:`flightctl.signing.load_key`):
outgoing frames are signed; unsigned or wrongly signed frames but HEARTBEAT / RADIO_STATUS are
rejected and counted (``detail["signing_rejected"]``, ``["signing_badsig"]``), not "malformed".

Health: ``malformed`` undecodable frames; ``foreign`` frames from systems other than the vehicle
(and not our own echo); ``detail``: heartbeats, acks, command_retries, command_failures,
command_denied, mode_requests, setpoints, signing_rejected, signing_badsig, send_errors.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import time
from dataclasses import dataclass
from typing import Any

from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, VehicleLimits, VehicleState
from flightctl.signing import load_key
from protocols.connstr import ConnStrError, parse_connstr
from protocols.mavlink import (
    Px4Main,
    decode_custom_mode,
    mavlink2,
    ned_to_paper_attitude,
    ned_to_paper_vector,
    new_codec,
    parse_datagram,
)
from protocols.mavlink_signing import enable_signing, signing_timestamp
from protocols.units import climb_rate_to_thrust, euler_to_quaternion, wrap_pi

__all__ = ["MavlinkTransport", "command_to_attitude_target"]

M = mavlink2
FORCE_DISARM = 21196.0
ARDUPILOT_GUIDED = 4
TYPEMASK_RATES_IGNORED = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                          | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                 5: "IN_PROGRESS", 6: "CANCELLED"}


@dataclass(frozen=True, slots=True)
class AttitudeTargetFields:
    """The SET_ATTITUDE_TARGET fields for one command (NED quaternion w, x, y, z)."""

    q: tuple[float, float, float, float]
    body_yaw_rate: float
    thrust: float
    type_mask: int


def command_to_attitude_target(cmd: Command, yaw_ned: float, climb_max: float = 2.5,
                               descent_max: float = 1.5) -> AttitudeTargetFields:
    """A flightctl command (paper frame) -> SET_ATTITUDE_TARGET fields (see the module docstring)."""
    vals = (cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate)
    if cmd.hover or not all(math.isfinite(v) for v in vals):
        return AttitudeTargetFields(euler_to_quaternion(0.0, 0.0, yaw_ned), 0.0, 0.5, TYPEMASK_RATES_IGNORED)
    q = euler_to_quaternion(-cmd.phi_in, -cmd.theta_in, yaw_ned)
    return AttitudeTargetFields(q, -cmd.yaw_rate, climb_rate_to_thrust(cmd.v_z_in, climb_max, descent_max),
                                TYPEMASK_RATES_IGNORED)


def _now_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass
class _Pending:
    command: int
    frame_args: tuple[float, ...]
    sent_at: float
    tries: int
    deadline: float
    wait: bool
    result: int | None = None


class MavlinkTransport(Transport):
    """The MAVLink vehicle link. Options (also as URI query keys): ``sysid``, ``compid``, ``target``,
    ``rate``, ``climb_max``, ``descent_max``, ``takeoff_alt``, ``prestream`` [s], ``connect_timeout`` [s]
    (5), ``ack_timeout`` [s] (0.5), ``retries`` (3), ``heartbeat_timeout`` [s] (3: no vehicle HEARTBEAT for
    longer is :attr:`link_lost`), ``key`` (bytes) / ``key_file``, ``link_id``."""

    scheme = "mavlink"
    autonomous_takeoff = True

    def __init__(self, uri: str, **options: Any) -> None:
        if not uri.startswith("mavlink://"):
            raise LinkError(f"MavlinkTransport takes mavlink:// URIs, got {uri!r}")
        query = uri.split("?", 1)[1] if "?" in uri else ""
        # the base class parses HOST:PORT, which a connection string is not: give it the query only
        super().__init__("mavlink://" + (f"?{query}" if query else ""), **options)
        self.uri = uri
        self.connstr = uri[len("mavlink://"):].split("?", 1)[0]
        try:
            conn = parse_connstr(self.connstr)
        except ConnStrError as exc:
            raise LinkError(f"{uri!r}: {exc}") from exc
        self.kind, self.addr_host, self.addr_port = conn.kind, conn.host, conn.port

        def opt(name: str, default: float) -> float:
            v = options.get(name, self.query.get(name, default))
            try:
                x = float(v)
            except (TypeError, ValueError) as exc:
                raise LinkError(f"{uri!r}: bad {name}={v!r}") from exc
            if not math.isfinite(x):
                raise LinkError(f"{uri!r}: {name} must be finite")
            return x

        self.sysid = int(opt("sysid", 255))
        self.compid = int(opt("compid", M.MAV_COMP_ID_ONBOARD_COMPUTER))
        tgt = options.get("target", self.query.get("target"))
        self.target: int | None = int(opt("target", 0)) if tgt is not None else None
        self.rate = opt("rate", 50.0)
        self.climb_max = opt("climb_max", 2.5)
        self.descent_max = opt("descent_max", 1.5)
        self.takeoff_alt = opt("takeoff_alt", 1.0)
        self.prestream = opt("prestream", 1.0)
        self.connect_timeout = opt("connect_timeout", 5.0)
        self.ack_timeout = opt("ack_timeout", 0.5)
        self.retries = int(opt("retries", 3))
        self.heartbeat_timeout = opt("heartbeat_timeout", 3.0)
        if not (1 <= self.sysid <= 255 and 0 <= self.compid <= 255 and 0 < self.rate <= 500
                and self.climb_max > 0 and self.descent_max > 0 and self.retries >= 1
                and self.heartbeat_timeout > 0):
            raise LinkError(f"{uri!r}: option out of range")
        self.codec = new_codec(self.sysid, self.compid)
        key = options.get("key")
        key_file = options.get("key_file", self.query.get("key_file"))
        if key is None and key_file:
            key = load_key(str(key_file))
        self.signed = key is not None
        if key is not None:
            enable_signing(self.codec, bytes(key), link_id=int(opt("link_id", 1)),
                           timestamp_fn=lambda: signing_timestamp(time.time()))
        self._sock: socket.socket | None = None
        self._serial: Any = None
        self._peer: tuple[str, int] | None = None
        self._stream = False
        self._pending: dict[int, _Pending] = {}
        self._newest: VehicleState | None = None
        self._att = (0.0, 0.0, 0.0)  # NED roll, pitch, yaw
        self._landed_state = M.MAV_LANDED_STATE_UNDEFINED
        self._armed = False
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = M.MAV_STATE_UNINIT
        self.autopilot: int | None = None
        self._battery: float | None = None
        self._sys_battery: float | None = None
        self._origin = (0.0, 0.0, 0.0)
        self._psi0 = 0.0
        self._phase = "idle"  # idle, takeoff, flying, landing
        self._stream_since: float | None = None
        self._last_mode_req = -1e9
        self._last_hb = -1e9
        self._vehicle_hb: float | None = None  # monotonic time of the vehicle's last HEARTBEAT
        self._emergency = False
        self.last_command_error = ""
        d = self._health.detail
        for k in ("heartbeats", "acks", "command_retries", "command_failures", "command_denied", "mode_requests",
                  "setpoints", "signing_rejected", "signing_badsig", "send_errors"):
            d[k] = 0

    # ---- hooks
    def _open_link(self) -> None:
        try:
            if self.kind in ("udpin", "udpout"):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.kind == "udpin":
                    s.bind((self.addr_host, self.addr_port))
                else:
                    bind = "127.0.0.1" if self.addr_host.startswith("127.") else ""
                    s.bind((bind, 0))
                    self._peer = (socket.gethostbyname(self.addr_host), self.addr_port)
                s.setblocking(False)
                self._sock = s
            elif self.kind == "tcp":
                s = socket.create_connection((self.addr_host, self.addr_port), timeout=self.connect_timeout)
                s.setblocking(False)
                self._sock, self._stream = s, True
            else:
                try:
                    import serial  # type: ignore[import-untyped]
                except ImportError as exc:
                    raise LinkError(f"{self.uri}: serial links need pyserial") from exc
                self._serial = serial.Serial(self.addr_host, self.addr_port, timeout=0)
                self._stream = True
        except OSError as exc:
            self._close_io()
            raise LinkError(f"{self.uri}: cannot open {self.connstr}: {exc}") from exc
        try:
            self._wait_heartbeat()
            for mid, hz in ((M.MAVLINK_MSG_ID_ATTITUDE, self.rate), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.rate),
                            (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0), (M.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
                            (M.MAVLINK_MSG_ID_BATTERY_STATUS, 2.0)):
                self._start_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, float(mid), 1e6 / hz)
        except BaseException:
            self._close_io()
            raise

    def _close_link(self) -> None:
        try:
            if self._armed and self._landed_state in (M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_UNDEFINED):
                self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        except LinkError:
            pass
        finally:
            self._close_io()

    def _read_state(self, timeout: float) -> VehicleState | None:
        deadline = time.monotonic() + timeout
        self._newest = None
        while True:
            self._pump(0.0 if self._newest is not None else max(0.0, deadline - time.monotonic()))
            if self._newest is not None or time.monotonic() >= deadline:
                return self._newest

    def _send(self, cmd: Command) -> None:
        self._service()
        if self._phase in ("idle", "landing"):
            return
        if self._phase == "takeoff":
            if cmd.hover and self._landed_state in (M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_ON_GROUND):
                return  # the vehicle's own take-off: don't override it
            self._phase = "flying"
        f = command_to_attitude_target(cmd, self._att[2], self.climb_max, self.descent_max)
        tgt = self.target or 1
        msg = self.codec.set_attitude_target_encode(self._boot_ms(), tgt, 1, f.type_mask, list(f.q), 0.0, 0.0,
                                                    f.body_yaw_rate, f.thrust)
        self._tx(msg)
        self._health.detail["setpoints"] += 1
        now = time.monotonic()
        if self._stream_since is None:
            self._stream_since = now
        if self.autopilot != M.MAV_AUTOPILOT_ARDUPILOTMEGA and not self._in_offboard():
            if now - self._stream_since >= self.prestream and now - self._last_mode_req >= 1.0 \
                    and M.MAV_CMD_DO_SET_MODE not in self._pending:
                self._last_mode_req = now
                self._health.detail["mode_requests"] += 1
                self._start_command(M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                    float(Px4Main.OFFBOARD), 0.0)

    def _action(self, name: FlightAction) -> None:
        if name == "arm":
            self._emergency = False
            if self.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
                self._command(M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                              float(ARDUPILOT_GUIDED))
            self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        elif name == "takeoff":
            self._stream_since = None
            if self._command(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                             self.takeoff_alt) == M.MAV_RESULT_ACCEPTED:
                self._phase = "takeoff"
        elif name == "land":
            # in the air: never block the loop on the ACK (the pending command is retried by _service
            # at every send); arm/take-off still wait, but only on the ground before the flight
            self._phase = "landing"
            self._start_command(M.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
        elif name == "emergency":
            self._phase = "idle"
            self._emergency = True
            self._kill()

    def _kill(self) -> None:
        """Flight termination and force disarm, sent back to back (neither waits for the other's ACK),
        then both ACKs awaited (each retried as any command); the answers become one link event."""
        kills = ((M.MAV_CMD_DO_FLIGHTTERMINATION, (1.0,), "DO_FLIGHTTERMINATION"),
                 (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM), "force disarm"))
        for command, params, _ in kills:
            self._start_command(command, *params, wait=True)
        results: dict[int, int | None] = {}
        while True:
            for command, _, _ in kills:
                if command in results:
                    continue
                pend = self._pending.get(command)
                if pend is None:
                    results[command] = None  # given up (counted in command_failures)
                elif pend.result is not None and pend.result != M.MAV_RESULT_IN_PROGRESS:
                    results[command] = self._pending.pop(command).result
            if len(results) == len(kills):
                break
            self._pump(0.02)
        answers = []
        for command, _, name in kills:
            r = results[command]
            answers.append(f"{name} " + ("no COMMAND_ACK" if r is None else _RESULT_NAMES.get(r, str(r))))
        self._event("link", "emergency: " + ", ".join(answers))

    # ---- commands (COMMAND_LONG with ACK, retry, idempotent on the vehicle side)
    def _start_command(self, command: int, *params: float, wait: bool = False) -> None:
        p = (tuple(params) + (0.0,) * 7)[:7]
        now = time.monotonic()
        self._pending[command] = _Pending(command, p, now, 1, now + self.ack_timeout * self.retries, wait)
        self._tx_command(command, p, 0)

    def _tx_command(self, command: int, p: tuple[float, ...], confirmation: int) -> None:
        msg = self.codec.command_long_encode(self.target or 1, 1, command, min(confirmation, 255), *p)
        self._tx(msg)

    def _command(self, command: int, *params: float) -> int | None:
        """Send a COMMAND_LONG and wait for its ACK (retrying); the MAV_RESULT or None (no answer)."""
        self._start_command(command, *params, wait=True)
        while True:
            pend = self._pending.get(command)
            if pend is None:
                return None  # given up (counted in command_failures)
            if pend.result is not None and pend.result != M.MAV_RESULT_IN_PROGRESS:
                self._pending.pop(command, None)
                return pend.result
            self._pump(0.02)

    def _service(self) -> None:
        """Retry unanswered commands after ack_timeout; give up after ``retries`` sends; heartbeat 1 Hz."""
        now = time.monotonic()
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self._tx(self.codec.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 M.MAV_STATE_ACTIVE))
        for cmd, pend in list(self._pending.items()):
            if pend.result is not None and pend.result != M.MAV_RESULT_IN_PROGRESS:
                continue
            if pend.result == M.MAV_RESULT_IN_PROGRESS:
                if now > pend.deadline + 3.0:
                    self._fail(pend, "IN_PROGRESS for too long")
                continue
            if now - pend.sent_at >= self.ack_timeout:
                if pend.tries >= self.retries:
                    self._fail(pend, f"no COMMAND_ACK after {pend.tries} tries")
                    continue
                pend.tries += 1
                pend.sent_at = now
                self._health.detail["command_retries"] += 1
                self._tx_command(cmd, pend.frame_args, pend.tries - 1)

    def _fail(self, pend: _Pending, why: str) -> None:
        self._health.detail["command_failures"] += 1
        self.last_command_error = f"command {pend.command}: {why}"
        self._pending.pop(pend.command, None)

    # ---- I/O
    def _close_io(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        if self._serial is not None:
            with contextlib.suppress(Exception):
                self._serial.close()
        self._sock = self._serial = None

    def _boot_ms(self) -> int:
        return (time.monotonic_ns() // 1_000_000) & 0xFFFFFFFF

    def _tx(self, msg: Any) -> None:
        data = bytes(msg.pack(self.codec))
        try:
            if self._serial is not None:
                self._serial.write(data)
            elif self._sock is not None:
                if self._stream:
                    self._sock.sendall(data)
                elif self._peer is not None:
                    self._sock.sendto(data, self._peer)
        except OSError:
            self._health.detail["send_errors"] += 1

    def _wait_heartbeat(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        while self.autopilot is None:
            if time.monotonic() >= deadline:
                raise LinkError(f"{self.uri}: no autopilot HEARTBEAT within {self.connect_timeout:g} s "
                                "(vehicle off, wrong connection string, or signing key mismatch?)")
            now = time.monotonic()
            if now - self._last_hb >= 0.25:  # a udpin vehicle learns us from our heartbeat
                self._last_hb = now - 0.75
                self._tx(self.codec.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     M.MAV_STATE_ACTIVE))
            self._pump(0.05)

    def _pump(self, wait: float) -> None:
        end = time.monotonic() + wait
        while True:
            self._service()
            remaining = end - time.monotonic()
            fd: Any = self._sock if self._sock is not None else self._serial
            if fd is None:
                raise LinkError(f"{self.uri}: link closed")
            try:
                readable, _, _ = select.select([fd], [], [], max(0.0, min(remaining, 0.02)))
            except (OSError, ValueError) as exc:
                raise LinkError(f"{self.uri}: select failed: {exc}") from exc
            if readable:
                self._drain()
                return
            if remaining <= 0:
                return

    def _drain(self) -> None:
        for _ in range(512):
            try:
                if self._serial is not None:
                    data = bytes(self._serial.read(4096))
                    if not data:
                        return
                    self._feed(data, stream=True)
                    continue
                assert self._sock is not None
                if self._stream:
                    data = self._sock.recv(65536)
                    if not data:
                        raise LinkError(f"{self.uri}: TCP connection closed by the vehicle")
                    self._feed(data, stream=True)
                else:
                    data, addr = self._sock.recvfrom(65535)
                    if self.kind == "udpin":
                        self._peer = (str(addr[0]), int(addr[1]))
                    self._feed(data, stream=False)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue

    def _feed(self, data: bytes, *, stream: bool) -> None:
        s = self.codec.signing
        rej0, bad0 = s.reject_count, s.badsig_count
        if stream:
            try:
                raw = self.codec.parse_buffer(data) or []
            except Exception:
                raw = []
                self._health.malformed += 1
            msgs = []
            bad = 0
            for m in raw:
                if m.get_type() == "BAD_DATA":
                    bad += 1
                else:
                    msgs.append(m)
        else:
            msgs, bad = parse_datagram(self.codec, data)
        rejected = s.reject_count - rej0
        d = self._health.detail
        d["signing_rejected"] += rejected
        d["signing_badsig"] += s.badsig_count - bad0
        self._health.malformed += max(0, bad - rejected)
        for m in msgs:
            self._handle(m)

    def _handle(self, m: Any) -> None:
        src = m.get_srcSystem()
        t = m.get_type()
        if self.target is None:
            if t == "HEARTBEAT" and m.autopilot != M.MAV_AUTOPILOT_INVALID and m.type != M.MAV_TYPE_GCS:
                self.target = src
            else:
                return
        if src != self.target:
            if src != self.sysid:
                self._health.foreign += 1
            return
        if t == "HEARTBEAT":
            if m.autopilot == M.MAV_AUTOPILOT_INVALID or m.get_srcComponent() != 1:
                return
            self.autopilot = int(m.autopilot)
            self._vehicle_hb = time.monotonic()
            self._health.detail["heartbeats"] += 1
            self._base_mode = int(m.base_mode)
            self._custom_mode = int(m.custom_mode)
            self._armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self._system_status = int(m.system_status)
        elif t == "ATTITUDE":
            self._att = (float(m.roll), float(m.pitch), float(m.yaw))
        elif t == "EXTENDED_SYS_STATE":
            self._landed_state = int(m.landed_state)
        elif t == "BATTERY_STATUS":
            if m.battery_remaining >= 0:
                self._battery = float(m.battery_remaining)
        elif t == "SYS_STATUS":
            if m.battery_remaining >= 0:
                self._sys_battery = float(m.battery_remaining)
        elif t == "COMMAND_ACK":
            if m.target_system not in (0, self.sysid):
                return
            self._health.detail["acks"] += 1
            pend = self._pending.get(int(m.command))
            if pend is not None:
                pend.result = int(m.result)
                if m.result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
                    self._health.detail["command_denied"] += 1
                    self.last_command_error = f"command {m.command}: {_RESULT_NAMES.get(int(m.result), m.result)}"
                if not pend.wait and pend.result != M.MAV_RESULT_IN_PROGRESS:
                    self._pending.pop(int(m.command), None)  # nobody waits on this one
        elif t == "LOCAL_POSITION_NED":
            self._on_position(m)

    def _on_position(self, m: Any) -> None:
        pos = ned_to_paper_vector((m.x, m.y, m.z))
        vel = ned_to_paper_vector((m.vx, m.vy, m.vz))
        phi, theta, psi = ned_to_paper_attitude(self._att)
        ls = self._landed_state
        landed = ls == M.MAV_LANDED_STATE_ON_GROUND or (ls == M.MAV_LANDED_STATE_UNDEFINED and not self._armed)
        if landed and self._phase in ("idle", "landing"):
            self._origin, self._psi0 = pos, psi  # the take-off pose is the world origin
        c, s = math.cos(self._psi0), math.sin(self._psi0)
        dx, dy, dz = (pos[0] - self._origin[0], pos[1] - self._origin[1], pos[2] - self._origin[2])
        rel = (c * dx + s * dy, -s * dx + c * dy, dz)
        vrel = (c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], vel[2])
        psi_rel = wrap_pi(psi - self._psi0)
        battery = self._battery if self._battery is not None else self._sys_battery
        self._newest = VehicleState(
            t_us=_now_us(), position=rel, velocity=vrel, attitude=(phi, theta, psi_rel),
            battery_pct=100.0 if battery is None else battery, landed=landed,
            flags=(self._base_mode & 0xFF) | (ls << 8),
            flying=self._armed and not landed, emergency=self.terminated,
        )

    def _in_offboard(self) -> bool:
        main, _ = decode_custom_mode(self._custom_mode)
        return bool(self._base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and main == Px4Main.OFFBOARD

    @property
    def system_status(self) -> int:
        """The vehicle's last HEARTBEAT ``system_status`` (MAV_STATE_*; UNINIT before one came)."""
        return self._system_status

    @property
    def terminated(self) -> bool:
        """True after ``emergency()`` (until ``arm()``) or while the vehicle reports flight termination."""
        return self._emergency or self._system_status == M.MAV_STATE_FLIGHT_TERMINATION

    @property
    def vehicle_limits(self) -> VehicleLimits:
        """The climb and descent maxima of the thrust mapping (``climb_max``, ``descent_max``: the vehicle's
        WPNAV_SPEED_UP / WPNAV_SPEED_DN): a larger v_z_in is clipped to them. The vehicle's angle and rate
        limits are not known to the link (None)."""
        return VehicleLimits(climb=self.climb_max, descent=self.descent_max)

    @property
    def link_lost(self) -> bool:
        """True while the vehicle's last HEARTBEAT is older than ``heartbeat_timeout`` (3 s: three missed
        1 Hz heartbeats), as of the datagrams read so far; False on a link not open."""
        hb = self._vehicle_hb
        return self._open and hb is not None and time.monotonic() - hb > self.heartbeat_timeout

    @property
    def landed_state(self) -> int:
        return self._landed_state

    @property
    def armed(self) -> bool:
        return self._armed
