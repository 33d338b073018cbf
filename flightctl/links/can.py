"""``can://``: a vehicle on a CAN bus speaking flightctl's frame map (:mod:`protocols.can`), via python-can.

URI format::

    can://INTERFACE/CHANNEL[?bitrate=500000&takeoff_alt=1.0&heartbeat=0.1&receive_own=0]

    INTERFACE  a python-can interface name: ``virtual`` (in-process, tests), ``socketcan`` (Linux,
               e.g. can0 / vcan0), ``pcan``, ``slcan``...
    CHANNEL    the interface's channel (``vcan0``, ``can0``, ``PCAN_USBBUS1``...)
    bitrate    passed to the bus when given (socketcan takes the rate from ``ip link`` instead)
    heartbeat  CONTROLLER_HEARTBEAT period [s] when no command is sent (every ``send`` also sends one)

Frames (all layouts, scales and ranges in :mod:`protocols.can`): ``send(Command)`` sends
CONTROLLER_HEARTBEAT (0x101, seq, HOVER flag, the latest action request) and then COMMAND (0x100,
theta_in / phi_in / v_z_in / yaw_rate as scaled int16; values are clipped to the frame's range; a
non-finite command is rejected by :meth:`Transport.send`, counted in ``detail["bad_commands"]``). The vehicle sends
POSITION / VELOCITY / ATTITUDE / STATUS (0x200..0x203) sharing one sequence number; a
:class:`VehicleState` is produced when all four of one sequence number are in. No unit or frame
conversion: the frame map is in the paper frame and SI already.

Flight actions (``arm``, ``takeoff``, ``land``, ``emergency``) are requests with a sequence number
in every heartbeat; the vehicle executes a request once and echoes its number in STATUS
``action_ack_seq`` (``detail["actions_acked"]``). ``takeoff`` arms too: the vehicle climbs to
``takeoff_alt`` by itself (``autonomous_takeoff``), then flies the commands.

Health: ``malformed`` frames with a wrong DLC, bad CRC-8 or invalid values (dropped); ``stale``
state frames whose sequence number is not newer than the last state's (dropped); ``foreign`` frames
with ids outside the map or controller frames from another node; ``detail``: frames_rx,
frames_tx, bad_commands, send_errors, actions_acked, incomplete (samples superseded before all four
frames arrived).
"""

from __future__ import annotations

import contextlib
import math
import time
from typing import Any
from urllib.parse import urlsplit

import can

from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, VehicleState
from protocols.can import (
    ALT_LSB,
    Action,
    CanFrameError,
    CanUnknownIdError,
    CommandFrame,
    ControllerHeartbeat,
    FrameId,
    HeartbeatFlags,
    Phase,
    StateFrame,
    StatusFlags,
    StatusFrame,
    decode,
    encode,
    seq_newer,
)

__all__ = ["CanTransport", "command_frame"]

_CMD_LIMITS = (3.2767, 3.2767, 32.767, 3.2767)


def command_frame(cmd: Command) -> tuple[CommandFrame, bool]:
    """A command -> (COMMAND frame, hover?) with values clipped to the frame's ranges; a hover or
    non-finite command gives zeros and hover = True."""
    vals = (cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate)
    if cmd.hover or not all(math.isfinite(v) for v in vals):
        return CommandFrame(0.0, 0.0, 0.0, 0.0), True
    c = [min(lim, max(-lim, v)) for v, lim in zip(vals, _CMD_LIMITS, strict=True)]
    return CommandFrame(c[0], c[1], c[2], c[3]), False


def _now_us() -> int:
    return time.monotonic_ns() // 1000


class CanTransport(Transport):
    """The CAN link. Options (or URI query keys): ``bitrate``, ``takeoff_alt`` [m] (1.0),
    ``heartbeat`` [s] (0.1), ``receive_own`` (python-can ``receive_own_messages``), ``bus`` (an
    already-open python-can bus to use instead of opening one; it is not shut down on close)."""

    scheme = "can"
    autonomous_takeoff = True

    def __init__(self, uri: str, **options: Any) -> None:
        super().__init__(uri, **options)
        parts = urlsplit(uri)
        self.interface = parts.netloc.split("?")[0]
        self.channel = parts.path.lstrip("/")
        if not self.interface or not self.channel:
            raise LinkError(f"{uri!r}: want can://INTERFACE/CHANNEL (can://virtual/vcan0, can://socketcan/can0)")

        def opt(name: str, default: float) -> float:
            v = options.get(name, self.query.get(name, default))
            try:
                x = float(v)
            except (TypeError, ValueError) as exc:
                raise LinkError(f"{uri!r}: bad {name}={v!r}") from exc
            if not math.isfinite(x) or x < 0:
                raise LinkError(f"{uri!r}: {name} must be finite and >= 0")
            return x

        self.bitrate = int(opt("bitrate", 0)) or None
        self.takeoff_alt = opt("takeoff_alt", 1.0)
        if not 0.0 < self.takeoff_alt <= 255 * ALT_LSB:
            raise LinkError(f"{uri!r}: takeoff_alt outside (0, {255 * ALT_LSB:g}] m")
        self.heartbeat_s = opt("heartbeat", 0.1) or 0.1
        self.receive_own = bool(int(opt("receive_own", 0)))
        self._external_bus: can.BusABC | None = options.get("bus")
        self.bus: can.BusABC | None = None
        self._seq = 0
        self._req_action = Action.NONE
        self._action_seq = 0
        self._acked_seq = 0
        self._hover = True
        self._last_hb = -1e9
        self._last_state_seq: int | None = None
        self._parts: dict[int, dict[FrameId, StateFrame | StatusFrame]] = {}
        self._newest: VehicleState | None = None
        self._emergency = False
        self.last_status: StatusFrame | None = None
        d = self._health.detail
        for k in ("frames_rx", "frames_tx", "bad_commands", "send_errors", "actions_acked", "incomplete"):
            d[k] = 0

    # ---- hooks
    def _open_link(self) -> None:
        if self._external_bus is not None:
            self.bus = self._external_bus
            return
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel,
                              "receive_own_messages": self.receive_own}
        if self.bitrate:
            kw["bitrate"] = self.bitrate
        try:
            self.bus = can.Bus(**kw)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise LinkError(f"{self.uri}: cannot open CAN bus {self.interface}/{self.channel}: {exc}") from exc

    def _close_link(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None and bus is not self._external_bus:
            with contextlib.suppress(Exception):
                bus.shutdown()

    def _read_state(self, timeout: float) -> VehicleState | None:
        deadline = time.monotonic() + timeout
        self._newest = None
        bus = self.bus
        if bus is None:
            raise LinkError(f"{self.uri}: link closed")
        while True:
            self._maybe_heartbeat()
            remaining = deadline - time.monotonic()
            try:
                msg = bus.recv(timeout=0.0 if self._newest is not None else max(0.0, min(remaining, 0.02)))
            except can.CanError as exc:
                raise LinkError(f"{self.uri}: receive failed: {exc}") from exc
            if msg is not None:
                self._on_frame(msg)
                continue
            if self._newest is not None or time.monotonic() >= deadline:
                return self._newest

    def _send(self, cmd: Command) -> None:
        frame, hover = command_frame(cmd)
        self._hover = hover
        self._heartbeat()
        self._tx(encode(frame))

    def _action(self, name: FlightAction) -> None:
        action = {"arm": Action.ARM, "takeoff": Action.TAKEOFF, "land": Action.LAND,
                  "emergency": Action.EMERGENCY}[name]
        if name == "arm":
            self._emergency = False
        elif name == "emergency":
            self._emergency = True
        self._request(action)

    # ---- internals
    def _request(self, action: Action) -> None:
        self._req_action = action
        self._action_seq = (self._action_seq % 255) + 1  # 1..255; 0 = nothing requested yet
        self._heartbeat()

    def _maybe_heartbeat(self) -> None:
        if time.monotonic() - self._last_hb >= self.heartbeat_s:
            self._heartbeat()

    def _heartbeat(self) -> None:
        self._last_hb = time.monotonic()
        self._seq = (self._seq + 1) & 0xFF
        flags = HeartbeatFlags.HOVER if self._hover else HeartbeatFlags.NONE
        self._tx(encode(ControllerHeartbeat(self._seq, flags, self._req_action, self._action_seq, self.takeoff_alt)))

    def _tx(self, msg: can.Message) -> None:
        bus = self.bus
        if bus is None:
            raise LinkError(f"{self.uri}: link closed")
        try:
            bus.send(msg)
            self._health.detail["frames_tx"] += 1
        except can.CanError:
            self._health.detail["send_errors"] += 1

    def _on_frame(self, msg: can.Message) -> None:
        h = self._health
        h.detail["frames_rx"] += 1
        try:
            f = decode(msg)
        except CanUnknownIdError:
            h.foreign += 1
            return
        except CanFrameError:
            h.malformed += 1
            return
        if isinstance(f, (CommandFrame, ControllerHeartbeat)):
            h.foreign += 1  # another controller on the bus (or our own echo)
            return
        seq = f.seq
        if not seq_newer(seq, self._last_state_seq):
            h.stale += 1
            return
        fid = f.frame_id if isinstance(f, StateFrame) else FrameId.STATUS
        parts = self._parts.setdefault(seq, {})
        parts[fid] = f
        if len(parts) == 4:
            self._assemble(seq, parts)
        elif len(self._parts) > 4:  # keep the newest few samples only
            for old in sorted(self._parts, key=lambda s: (s - seq) & 0xFF)[:-4]:
                del self._parts[old]
                h.detail["incomplete"] += 1

    def _assemble(self, seq: int, parts: dict[FrameId, StateFrame | StatusFrame]) -> None:
        pos, vel, att, st = (parts[FrameId.POSITION], parts[FrameId.VELOCITY], parts[FrameId.ATTITUDE],
                             parts[FrameId.STATUS])
        assert isinstance(pos, StateFrame) and isinstance(vel, StateFrame) and isinstance(att, StateFrame)
        assert isinstance(st, StatusFrame)
        for s in list(self._parts):
            if not seq_newer(s, seq):
                if s != seq:
                    self._health.detail["incomplete"] += 1
                del self._parts[s]
        self._last_state_seq = seq
        self.last_status = st
        if st.action_ack_seq == self._action_seq and self._acked_seq != self._action_seq:
            self._acked_seq = self._action_seq
            self._health.detail["actions_acked"] += 1
        landed = bool(st.flags & StatusFlags.LANDED)
        armed = bool(st.flags & StatusFlags.ARMED)
        self._newest = VehicleState(
            t_us=_now_us(), position=pos.values, velocity=vel.values, attitude=att.values,
            battery_pct=float(st.battery_pct), landed=landed, flags=int(st.flags) | (int(st.phase) << 8),
            flying=armed and not landed, emergency=self._emergency or st.phase == Phase.EMERGENCY,
        )

    @property
    def action_acked(self) -> bool:
        """True when the vehicle echoed the latest action request."""
        return self._acked_seq == self._action_seq
