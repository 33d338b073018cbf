"""The SITL on a CAN bus: the linear plant answering flightctl's CAN frame map (:mod:`protocols.can`).

``python -m sitl.can_vehicle --can virtual/vcan0`` (python-can's in-process ``virtual`` interface;
``socketcan/can0`` or ``socketcan/vcan0`` on Linux). The flight logic is
:class:`sitl.vehicle_model.VehicleModel` (same life cycle as the MAVLink vehicle):

* CONTROLLER_HEARTBEAT (0x101): executes ``action`` when ``action_seq`` differs from the last one
  executed (ARM, DISARM, TAKEOFF to ``takeoff_alt`` or 1 m, LAND, EMERGENCY = flight termination: motors
  cut wherever the vehicle is, the plant put on the ground, STATUS phase EMERGENCY, latched) and echoes
  it in STATUS ``action_ack_seq`` (a denied action is echoed too; STATUS shows the outcome). Any
  heartbeat keeps the command stream alive.
* COMMAND (0x100): held as the attitude/climb target; the vehicle flies it (phase CONTROL) once
  airborne after take-off, as long as commands keep coming (gap > 1.0 s: HOLD) and a heartbeat came
  in the last 0.5 s. A heartbeat with the HOVER flag makes the next commands hover.
* Every ``period`` (1 / ``--rate``, default 100 Hz) it sends POSITION, VELOCITY, ATTITUDE and STATUS
  (0x200..0x203) with one shared sequence number. Values beyond a frame's range are clipped (STATUS
  flag SATURATED).

Battery (STATUS ``battery_pct``): the emulated AR.Drone's model, from the ``[firmware]`` table of
``sitl.toml`` (``battery_start_pct``, ``battery_drain_pct_s`` while airborne; ``--sitl FILE`` or the user's
config folder).

Bad frames (wrong DLC, CRC) are counted in :attr:`CanVehicle.stats` and dropped.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from types import FrameType

import can

from protocols.can import (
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
)
from sitl.args import SitlArgumentParser
from sitl.config import firmware_options, linear_plant_params
from sitl.firmware import FirmwareConfig
from sitl.plant.linear import LinearPlant, LinearPlantParams, PlantState
from sitl.threaded import ThreadedServer
from sitl.vehicle_model import VehicleModel, VehiclePhase

__all__ = ["CanVehicle", "CanVehicleServer", "main", "parse_can_spec"]

HEARTBEAT_TIMEOUT_US = 500_000
_LIMIT = 32.767


def parse_can_spec(spec: str) -> tuple[str, str]:
    """'INTERFACE/CHANNEL' -> (interface, channel), e.g. 'virtual/vcan0', 'socketcan/can0'."""
    interface, sep, channel = spec.partition("/")
    if not sep or not interface or not channel:
        raise ValueError(f"{spec!r}: want INTERFACE/CHANNEL (virtual/vcan0, socketcan/can0)")
    return interface, channel


def _clip(v: float, lim: float) -> tuple[float, bool]:
    if not math.isfinite(v):
        return 0.0, True
    if v > lim:
        return lim, True
    if v < -lim:
        return -lim, True
    return v, False


class CanVehicle:
    """Sans-IO CAN vehicle: ``receive(msg, now_us)`` and ``frames(now_us) -> [Message]`` (one state set)."""

    def __init__(self, model: VehicleModel) -> None:
        self.model = model
        self.seq = 0
        self.action_ack_seq = 0
        self._last_action_seq: int | None = None
        self._last_hb_us: int | None = None
        self._hover = False
        self.stats = {"frames": 0, "malformed": 0, "foreign": 0, "commands": 0, "heartbeats": 0, "actions": 0,
                      "stale_commands": 0}

    def receive(self, msg: can.Message, now_us: int) -> None:
        self.stats["frames"] += 1
        try:
            f = decode(msg)
        except CanUnknownIdError:
            self.stats["foreign"] += 1
            return
        except CanFrameError:
            self.stats["malformed"] += 1
            return
        md = self.model
        if isinstance(f, ControllerHeartbeat):
            self.stats["heartbeats"] += 1
            self._last_hb_us = now_us
            self._hover = bool(f.flags & HeartbeatFlags.HOVER)
            if f.action != Action.NONE and f.action_seq != self._last_action_seq:
                self._last_action_seq = f.action_seq
                self.stats["actions"] += 1
                self._act(f.action, f.takeoff_alt, now_us)
                self.action_ack_seq = f.action_seq
        elif isinstance(f, CommandFrame):
            self.stats["commands"] += 1
            if self._last_hb_us is None or now_us - self._last_hb_us > HEARTBEAT_TIMEOUT_US:
                self.stats["stale_commands"] += 1
                return
            if self._hover:
                md.setpoint(now_us, 0.0, 0.0, 0.0, 0.0)
            else:
                md.setpoint(now_us, f.theta_in, f.phi_in, f.v_z_in, f.yaw_rate)
            if md.phase == VehiclePhase.HOLD and not self._hover:
                md.set_control(now_us)
        else:
            self.stats["foreign"] += 1  # vehicle-to-controller frames from another vehicle

    def _act(self, action: Action, alt: float, now_us: int) -> None:
        md = self.model
        if action == Action.ARM:
            md.arm(now_us)
        elif action == Action.DISARM:
            md.disarm(now_us)
        elif action == Action.TAKEOFF:
            md.arm(now_us)
            md.takeoff(now_us, alt if alt > 0 else None)
        elif action == Action.LAND:
            md.land(now_us)
        elif action == Action.EMERGENCY:
            md.terminate(now_us)

    def frames(self, now_us: int) -> list[can.Message]:
        """Advance the plant to ``now_us``; the state frames of one sample."""
        md = self.model
        md.advance(now_us)
        s = md.measure()
        self.seq = (self.seq + 1) & 0xFF
        sat = False
        out: list[can.Message] = []
        for fid, vals, lim in ((FrameId.POSITION, s.position, _LIMIT), (FrameId.VELOCITY, s.velocity, _LIMIT),
                               (FrameId.ATTITUDE, s.attitude, 3.2767)):
            clipped = []
            for v in vals:
                c, was = _clip(v, lim)
                clipped.append(c)
                sat = sat or was
            out.append(encode(StateFrame(fid, (clipped[0], clipped[1], clipped[2]), self.seq)))
        flags = StatusFlags.NONE
        if md.armed:
            flags |= StatusFlags.ARMED
        if not md.airborne:
            flags |= StatusFlags.LANDED
        if md.phase == VehiclePhase.CONTROL:
            flags |= StatusFlags.COMMAND_FRESH
        if sat:
            flags |= StatusFlags.SATURATED
        out.append(encode(StatusFrame(self.seq, Phase(int(md.phase)), flags,
                                      max(0, min(100, round(md.battery_pct))), self.action_ack_seq)))
        return out

    def truth(self) -> PlantState:
        return self.model.truth()


class CanVehicleServer(ThreadedServer):
    """:class:`CanVehicle` on a python-can bus in a daemon thread, in real time.

    ``spec`` 'INTERFACE/CHANNEL'. Use from other threads under :attr:`lock`; ``stop()`` is idempotent.
    ``firmware``: the battery model (default the ``[firmware]`` table of ``sitl.toml``).
    """

    def __init__(self, spec: str, *, seed: int = 0, plant_params: LinearPlantParams | None = None,
                 rate_hz: float = 100.0, firmware: FirmwareConfig | None = None) -> None:
        self.interface, self.channel = parse_can_spec(spec)
        plant = LinearPlant(plant_params or linear_plant_params(), seed=seed)
        plant.reset((0.0, 0.0, 0.0))
        fw = firmware or FirmwareConfig.from_table(firmware_options())
        self.vehicle = CanVehicle(VehicleModel(plant, battery_start_pct=fw.battery_start_pct,
                                               battery_drain_pct_s=fw.battery_drain_pct_s))
        self.period_us = int(1e6 / rate_hz)
        self.lock = threading.Lock()
        self.bus: can.BusABC | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.send_enabled = True

    def start(self) -> CanVehicleServer:
        self.bus = can.Bus(interface=self.interface, channel=self.channel)
        self._thread = threading.Thread(target=self._run, name="can-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None

    def truth(self) -> PlantState:
        with self.lock:
            return self.vehicle.truth()

    def _run(self) -> None:
        bus = self.bus
        assert bus is not None
        next_us = time.monotonic_ns() // 1000
        while not self._stop.is_set():
            now = time.monotonic_ns() // 1000
            wait = max(0.0, (next_us - now) / 1e6)
            try:
                msg = bus.recv(timeout=min(wait, 0.01))
            except can.CanError:
                msg = None
            now = time.monotonic_ns() // 1000
            if msg is not None:
                with self.lock:
                    self.vehicle.receive(msg, now)
                continue
            if now >= next_us:
                with self.lock:
                    frames = self.vehicle.frames(now)
                if self.send_enabled:
                    for f in frames:
                        with contextlib.suppress(can.CanError):
                            bus.send(f)
                next_us += self.period_us
                if next_us < now:
                    next_us = now + self.period_us


def main(argv: Sequence[str] | None = None) -> int:
    ap = SitlArgumentParser(prog="python -m sitl.can_vehicle", description=__doc__.split("\n")[0])
    ap.add_argument("--can", required=True, help="INTERFACE/CHANNEL, e.g. virtual/vcan0 or socketcan/can0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=100.0, help="state frame rate [Hz]")
    ap.add_argument("--paper", default=None)
    ap.add_argument("--sitl", default=None)
    args = ap.parse_args(argv)
    try:
        params = linear_plant_params(args.paper, args.sitl)
        fw = FirmwareConfig.from_table(firmware_options(args.sitl))
        parse_can_spec(args.can)
    except (ValueError, OSError) as exc:  # a bad config file or --can: one line, not a traceback
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    srv = CanVehicleServer(args.can, seed=args.seed, plant_params=params, rate_hz=args.rate, firmware=fw)
    done = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    try:
        srv.start()
    except (can.CanError, OSError, ValueError) as exc:  # no such interface or channel: one line
        print(f"sitl: cannot open CAN {args.can}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(f"CAN vehicle on {args.can} at {args.rate:g} Hz", file=sys.stderr, flush=True)
    try:
        while not done.wait(0.2):
            pass
    finally:
        srv.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
