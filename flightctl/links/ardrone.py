"""``ardrone://``: a Parrot AR.Drone 1.0/2.0 over its Wi-Fi UDP protocol (AT commands + navdata).

URI format::

    ardrone://HOST[?at=5556&navdata=5554&local=0]

    HOST     the drone (192.168.1.1 on its own access point; 127.0.0.1 for the SITL)
    at       drone's AT command port (UDP, default 5556)
    navdata  drone's navdata port (UDP, default 5554)
    local    local UDP port to receive navdata on (default 0 = ephemeral)

Datagrams: AT commands are ASCII (``AT*PCMD=seq,flag,roll,pitch,gaz,yaw\\r``...) sent from an
ephemeral local port to HOST:at; the drone streams navdata (little-endian binary: header 0x55667788,
state word, sequence, option blocks, checksum) from HOST:navdata to the port the navdata request
(``01 00 00 00``) came from. Codecs and the bootstrap/watchdog state machine are sans-IO in
:mod:`protocols.ardrone`; this module moves bytes and converts units.

Open: sockets, navdata request, bootstrap (``general:navdata_demo``, CONFIG ACK via state bit 6 and
``AT*CTRL=5``) bounded by ``connect_timeout`` (default 3 s, re-sending the request), then
``AT*CONFIG`` of ``control:euler_angle_max``, ``control:control_vz_max``, ``control:control_yaw``,
``control:altitude_max`` from the vehicle config (option ``vehicle=`` a dict like the ``[ardrone]``
table, else ``ardrone2.toml`` of the configs), then ``AT*FTRIM``. Close only closes the sockets: it commands
nothing (the runtime lands before closing).

Sign conventions and scaling (mirrors ``sitl/firmware.py``, which documents them in full)
--------------------------------------------------------------------------------------------

flightctl: x forward, y left, z up; positive theta moves +x (nose down), positive phi moves +y, psi
counter-clockwise. AR.Drone: body x forward, y right, z down; PCMD pitch < 0 = nose down, roll > 0
= tilt right, yaw > 0 = clockwise; navdata theta > 0 = nose up, phi > 0 = right side down, psi > 0
= clockwise, vy > 0 = right, vz > 0 = down. Hence (:func:`command_to_pcmd`)::

    pitch = -theta_in / euler_angle_max    roll = -phi_in / euler_angle_max
    gaz   = v_z_in * 1000 / control_vz_max yaw  = -yaw_rate / control_yaw      (each clipped to [-1, 1])

and (:func:`demo_to_si`): theta = -theta_mdeg, phi = -phi_mdeg, psi = -psi_mdeg (rad), body
velocity (vx, -vy, -vz) / 1000 m/s, altitude mm / 1000 m (taken as mm, see protocols.ardrone.navdata).

Position: z is the drone's altitude; x, y are **dead-reckoned** by integrating the world-frame
velocity (body velocity rotated by yaw) between navdata packets. They drift without bound: a velocity
bias of b m/s gives an error of b * t (real optical-flow bias ~ 0.01-0.05 m/s, i.e. 0.6-3 m per
minute), and packet gaps over 0.5 s are not integrated. Yaw is reported relative to the heading at
the last moment the drone was on the ground (psi = 0 at take-off, as flightctl.messages says).

Health: ``packets_rx`` counts states returned; ``malformed`` undecodable navdata; ``foreign``
datagrams from any address but HOST:navdata (dropped); ``stale`` navdata dropped as out of order
(by sequence); ``detail`` has ``navdata_datagrams``, ``at_datagrams``, ``navdata_timeouts``,
``link_lost`` (1 while no navdata for 1 s), ``config_timeouts``, ``bad_commands`` (non-finite
commands, rejected by :meth:`Transport.send`).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from flightctl.config import check_keys, config_file
from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, VehicleState
from protocols.ardrone.at import AtCommand, Ftrim, Pcmd, PcmdFlag, Ref
from protocols.ardrone.client import ClientSession
from protocols.ardrone.events import BootstrapComplete, ConfigAck, ConfigTimeout, NavdataReceived, NavdataTimeout
from protocols.ardrone.navdata import CtrlState, DroneState, Navdata, NavdataDemo
from protocols.units import wrap_pi

__all__ = ["ArdroneTransport", "Scaling", "command_to_pcmd", "demo_to_si", "load_vehicle", "navdata_to_state"]

REF_REPEATS = 3
"""AT*REF for take-off / land / emergency is sent this many times (separate datagrams, each with
its own seq): REF is latched by the drone, so repeats are harmless and survive a lost datagram
(node-ar-drone re-sends REF every 30 ms; the Python clients send it once)."""
MAX_DR_GAP_S = 0.5
"""Packet gaps longer than this [s] are not integrated by the dead reckoning."""


@dataclass(frozen=True, slots=True)
class Scaling:
    """The drone's configured maxima: euler_angle_max [rad], control_vz_max [mm/s], control_yaw [rad/s]."""

    euler_angle_max: float = 0.52
    control_vz_max: float = 1000.0
    control_yaw: float = 1.745

    def __post_init__(self) -> None:
        for name in ("euler_angle_max", "control_vz_max", "control_yaw"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


def _clip1(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def command_to_pcmd(cmd: Command, scaling: Scaling) -> Pcmd:
    """A flightctl :class:`Command` (SI, flightctl frame) -> AT*PCMD (seq 0; the session renumbers).

    ``cmd.hover`` or any non-finite value gives the hover PCMD (flag 0, zeros). Otherwise the
    progressive flag is set (even for all-zero values: zero tilt is a command, not "hover") and
    pitch = -theta_in/euler_max, roll = -phi_in/euler_max, gaz = v_z_in*1000/vz_max,
    yaw = -yaw_rate/control_yaw, each clipped to [-1, 1].
    """
    vals = (cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate)
    if cmd.hover or not all(math.isfinite(v) for v in vals):
        return Pcmd(0, PcmdFlag.NONE, 0.0, 0.0, 0.0, 0.0)
    return Pcmd(
        0,
        PcmdFlag.PROGRESSIVE,
        roll=_clip1(-cmd.phi_in / scaling.euler_angle_max),
        pitch=_clip1(-cmd.theta_in / scaling.euler_angle_max),
        gaz=_clip1(cmd.v_z_in * 1000.0 / scaling.control_vz_max),
        yaw=_clip1(-cmd.yaw_rate / scaling.control_yaw),
    )


@dataclass(frozen=True, slots=True)
class DemoSI:
    """NAVDATA_DEMO in SI and flightctl's frame.

    attitude (phi, theta, psi) [rad] (psi as the drone reports it, not yet relative to take-off);
    body_velocity (forward, left, up) [m/s] in the body-yaw frame; altitude [m]; battery_pct [%];
    major / minor control state.
    """

    attitude: tuple[float, float, float]
    body_velocity: tuple[float, float, float]
    altitude: float
    battery_pct: float
    major: int
    minor: int


def demo_to_si(demo: NavdataDemo) -> DemoSI:
    """Convert a demo option (drone FRD frame; mdeg, mm, mm/s) to SI in flightctl's frame."""
    k = math.pi / 180_000.0
    return DemoSI(
        attitude=(-demo.phi * k, -demo.theta * k, -demo.psi * k),
        body_velocity=(demo.vx / 1000.0, -demo.vy / 1000.0, -demo.vz / 1000.0),
        altitude=demo.altitude / 1000.0,
        battery_pct=float(demo.battery_percent),
        major=int(demo.major),
        minor=demo.minor,
    )


def navdata_to_state(
    nav: Navdata, t_us: int, position_xy: tuple[float, float] = (0.0, 0.0), psi0: float = 0.0
) -> VehicleState | None:
    """A navdata packet -> :class:`VehicleState` (None without a demo option, e.g. bootstrap).

    ``position_xy`` is the dead-reckoned (x, y) [m] to report; ``psi0`` [rad] the yaw to subtract
    (heading at take-off). Velocities are rotated by the relative yaw into the world frame.
    landed: major state LANDED/DEFAULT/INIT; flying: FLY bit and no emergency; emergency: bit 31.
    """
    demo = nav.demo
    if demo is None:
        return None
    si = demo_to_si(demo)
    phi, theta, psi = si.attitude
    psi = wrap_pi(psi - psi0)
    vxb, vyb, vz = si.body_velocity
    c, s = math.cos(psi), math.sin(psi)
    state = nav.state
    emergency = DroneState.EMERGENCY in state
    return VehicleState(
        t_us=t_us,
        position=(position_xy[0], position_xy[1], si.altitude),
        velocity=(c * vxb - s * vyb, s * vxb + c * vyb, vz),
        attitude=(phi, theta, psi),
        battery_pct=si.battery_pct,
        landed=si.major in (CtrlState.LANDED, CtrlState.DEFAULT, CtrlState.INIT),
        flags=int(state),
        flying=DroneState.FLY in state and not emergency,
        emergency=emergency,
        seq=nav.sequence,
    )


VEHICLE_KEYS: dict[str, tuple[str, ...]] = {
    "ardrone": ("euler_angle_max", "control_vz_max", "control_yaw", "altitude_max", "navdata_demo", "ftrim"),
    # [link] and [failsafe] document the drone's defaults; the URI and flight.toml set what is used
    "link": ("host", "at_port", "navdata_port", "local_navdata_port", "connect_timeout_s", "config_timeout_s"),
    "failsafe": ("navdata_timeout_s", "low_battery_pct"),
}
"""The tables of ``ardrone2.toml`` and their keys; any other key is a ConfigError."""


def load_vehicle(path: str | None = None) -> dict[str, Any]:
    """The ``[ardrone]`` table of ardrone2.toml (or ``path``); {} if the file is missing."""
    p = config_file("ardrone2.toml") if path is None else path
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        return {}
    check_keys(data, VEHICLE_KEYS, p)
    for table, keys in VEHICLE_KEYS.items():
        check_keys(data.get(table, {}), keys, p, table)
    return dict(data.get("ardrone", {}))


def _now_us() -> int:
    return time.monotonic_ns() // 1000


def _fmt(x: float) -> str:
    return repr(float(x))


class ArdroneTransport(Transport):
    """The AR.Drone link. Options: ``vehicle`` (dict, the ``[ardrone]`` table), ``vehicle_file``,
    ``connect_timeout`` [s] (3), ``config_timeout`` [s] (5), ``session`` (ClientSession kwargs)."""

    scheme = "ardrone"

    def __init__(self, uri: str = "ardrone://192.168.1.1", **options: Any) -> None:
        super().__init__(uri, **options)
        if not self.host:
            raise LinkError(f"{uri!r}: no host (ardrone://HOST[?at=5556&navdata=5554&local=0])")
        try:
            self.at_port = int(self.query.get("at", 5556))
            self.navdata_port = int(self.query.get("navdata", 5554))
            self.local_port = int(self.query.get("local", 0))
        except ValueError as exc:
            raise LinkError(f"{uri!r}: bad port: {exc}") from exc
        for name, p in (("at", self.at_port), ("navdata", self.navdata_port), ("local", self.local_port)):
            if not 0 <= p <= 65535 or (p == 0 and name != "local"):
                raise LinkError(f"{uri!r}: {name} port {p} out of range")
        vehicle = options.get("vehicle")
        self.vehicle: dict[str, Any] = (
            dict(vehicle) if isinstance(vehicle, Mapping) else load_vehicle(options.get("vehicle_file"))
        )
        try:
            self.scaling = Scaling(
                float(self.vehicle.get("euler_angle_max", 0.52)),
                float(self.vehicle.get("control_vz_max", 1000.0)),
                float(self.vehicle.get("control_yaw", 1.745)),
            )
        except (TypeError, ValueError) as exc:
            raise LinkError(f"{uri!r}: bad vehicle config: {exc}") from exc
        self.altitude_max = int(float(self.vehicle.get("altitude_max", 3000)))
        self.connect_timeout = float(options.get("connect_timeout", 3.0))
        self.config_timeout = float(options.get("config_timeout", 5.0))
        demo = bool(self.vehicle.get("navdata_demo", True))
        self.session = ClientSession(demo=demo, **dict(options.get("session", {})))
        self._at: socket.socket | None = None
        self._nav: socket.socket | None = None
        self._drone_nav: tuple[str, int] = ("", 0)
        self._drone_at: tuple[str, int] = ("", 0)
        self._newest: VehicleState | None = None
        self._last_nav: Navdata | None = None
        self._xy = (0.0, 0.0)
        self._psi0: float | None = None
        self._dr_t_us: int | None = None
        self._ready = False
        self._config_acked: set[str] = set()
        self._config_failed: set[str] = set()
        d = self._health.detail
        for k in ("navdata_datagrams", "at_datagrams", "navdata_timeouts", "link_lost", "config_timeouts"):
            d[k] = 0

    # ---- properties

    @property
    def local_navdata_address(self) -> tuple[str, int]:
        """(host, port) the navdata socket is bound to (after open)."""
        if self._nav is None:
            raise LinkError(f"{self.uri}: not open")
        h, p = self._nav.getsockname()[:2]
        return str(h), int(p)

    @property
    def last_navdata(self) -> Navdata | None:
        """The last accepted navdata packet (raw, drone units)."""
        return self._last_nav

    # ---- hooks

    def _open_link(self) -> None:
        try:
            infos = socket.getaddrinfo(self.host, None, socket.AF_INET, socket.SOCK_DGRAM)
            ip = str(infos[0][4][0])
        except (OSError, IndexError) as exc:
            raise LinkError(f"{self.uri}: cannot resolve {self.host!r}: {exc}") from exc
        self._drone_nav = (ip, self.navdata_port)
        self._drone_at = (ip, self.at_port)
        bind_host = "127.0.0.1" if ip.startswith("127.") else ""
        try:
            self._nav = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._nav.bind((bind_host, self.local_port))
            self._nav.setblocking(False)
            self._at = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._at.connect(self._drone_at)
        except OSError as exc:
            self._close_sockets()
            raise LinkError(f"{self.uri}: socket setup failed: {exc}") from exc
        try:
            self._bootstrap()
            self._configure()
            self._send_at([Ftrim(0)] if self.vehicle.get("ftrim", True) else [])
        except BaseException:
            self._close_sockets()
            raise

    def _close_link(self) -> None:
        self._close_sockets()

    def _read_state(self, timeout: float) -> VehicleState | None:
        deadline = time.monotonic() + timeout
        self._newest = None
        while True:
            self._pump(max(0.0, deadline - time.monotonic()) if self._newest is None else 0.0)
            if self._newest is not None or time.monotonic() >= deadline:
                return self._newest

    def _send(self, cmd: Command) -> None:
        self._send_at([command_to_pcmd(cmd, self.scaling)])
        self._tick()

    def _action(self, name: FlightAction) -> None:
        # "arm": nothing to send, the AR.Drone arms on take-off
        if name == "takeoff":
            self._send_at([Ref(0, takeoff=True)] * REF_REPEATS, separate=True)
        elif name == "land":
            self._send_at([Ref(0, takeoff=False)] * REF_REPEATS, separate=True)
        elif name == "emergency":
            nav = self._last_nav
            if nav is not None and DroneState.EMERGENCY in nav.state:
                return  # already cut: bit 8 would toggle the emergency *off*
            # bit 8 rising toggles emergency; the trailing REF without it re-arms the toggle (ardrone-sdk reset())
            self._send_at([Ref(0, emergency=True)] * REF_REPEATS + [Ref(0)], separate=True)

    def reset_emergency(self) -> None:
        """Leave the emergency state (REF bit 8 toggle), only if the drone reports emergency."""
        nav = self._last_nav
        if nav is not None and DroneState.EMERGENCY in nav.state:
            self._send_at([Ref(0, emergency=True)] * REF_REPEATS + [Ref(0)], separate=True)

    # ---- internals

    def _close_sockets(self) -> None:
        for s in (self._at, self._nav):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._at = self._nav = None

    def _send_at(self, cmds: Sequence[AtCommand], *, separate: bool = False) -> None:
        now = _now_us()
        if separate:
            for c in cmds:
                self._tx(self.session.send(c, now))
        elif cmds:
            self._tx(self.session.send_all(cmds, now))

    def _tx(self, datagrams: list[bytes]) -> None:
        at = self._at
        if at is None:
            return
        for d in datagrams:
            if self.raw_hook is not None:
                self.raw_hook("tx", d)
            try:
                at.send(d)
                self._health.detail["at_datagrams"] += 1
            except OSError:  # ECONNREFUSED from a previous ICMP error etc.: UDP, keep going
                self._health.detail["send_errors"] = self._health.detail.get("send_errors", 0) + 1

    def _tick(self) -> None:
        now = _now_us()
        self._tx(self.session.tick(now))
        nav = self._nav
        if nav is not None and self.session.wakeup_due(now):
            with contextlib.suppress(OSError):
                nav.sendto(self.session.wakeup(now), self._drone_nav)
        self._events()

    def _pump(self, wait: float) -> None:
        """Wait up to ``wait`` s for navdata, drain everything available, feed the session."""
        nav = self._nav
        if nav is None:
            raise LinkError(f"{self.uri}: link closed")
        end = time.monotonic() + wait
        while True:
            self._tick()
            remaining = end - time.monotonic()
            try:
                readable, _, _ = select.select([nav], [], [], max(0.0, min(remaining, 0.02)))
            except (OSError, ValueError) as exc:
                raise LinkError(f"{self.uri}: select failed: {exc}") from exc
            if readable:
                self._drain(nav)
                self._tick()
                return
            if remaining <= 0:
                return

    def _drain(self, nav: socket.socket) -> None:
        h = self._health
        for _ in range(512):
            try:
                data, addr = nav.recvfrom(8192)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if self.raw_hook is not None:
                self.raw_hook("rx", data)
            if (str(addr[0]), int(addr[1])) != self._drone_nav:
                h.foreign += 1
                continue
            h.detail["navdata_datagrams"] += 1
            m0, s0 = self.session.malformed, self.session.navdata_dropped
            self.session.receive_navdata(data, _now_us())
            h.malformed += self.session.malformed - m0
            h.stale += self.session.navdata_dropped - s0
            self._events()

    def _events(self) -> None:
        while (ev := self.session.next_event()) is not None:
            if isinstance(ev, NavdataReceived):
                self._on_navdata(ev.navdata, ev.now_us)
            elif isinstance(ev, BootstrapComplete):
                self._ready = True
            elif isinstance(ev, ConfigAck):
                self._config_acked.add(ev.key)
            elif isinstance(ev, ConfigTimeout):
                self._config_failed.add(ev.key)
                self._health.detail["config_timeouts"] += 1
            elif isinstance(ev, NavdataTimeout):
                self._health.detail["navdata_timeouts"] += 1
                self._health.detail["link_lost"] = 1

    def _on_navdata(self, nav: Navdata, t_us: int) -> None:
        self._last_nav = nav
        self._health.detail["link_lost"] = 0
        demo = nav.demo
        if demo is None:
            return
        si = demo_to_si(demo)
        if not all(math.isfinite(v) for v in (*si.attitude, *si.body_velocity, si.altitude)):
            # a CRC-valid packet with NaN/inf would poison the dead reckoning for good: drop it
            self._health.malformed += 1
            self._health.detail["non_finite"] = self._health.detail.get("non_finite", 0) + 1
            return
        on_ground = DroneState.FLY not in nav.state or DroneState.EMERGENCY in nav.state
        if on_ground or self._psi0 is None:
            self._psi0 = si.attitude[2]
        assert self._psi0 is not None
        st = navdata_to_state(nav, t_us, self._xy, self._psi0)
        if st is None:
            return
        if self._dr_t_us is not None and not on_ground:
            dt = (t_us - self._dr_t_us) / 1e6
            if 0.0 < dt <= MAX_DR_GAP_S:
                self._xy = (self._xy[0] + st.velocity[0] * dt, self._xy[1] + st.velocity[1] * dt)
                st = VehicleState(
                    t_us=st.t_us,
                    position=(self._xy[0], self._xy[1], st.position[2]),
                    velocity=st.velocity,
                    attitude=st.attitude,
                    battery_pct=st.battery_pct,
                    landed=st.landed,
                    flags=st.flags,
                    flying=st.flying,
                    emergency=st.emergency,
                    seq=st.seq,
                )
        self._dr_t_us = t_us
        self._newest = st

    def _bootstrap(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        nav = self._nav
        assert nav is not None
        last_wakeup = -(10**12)
        while not self._ready:
            if time.monotonic() >= deadline:
                raise LinkError(
                    f"{self.uri}: no AR.Drone navdata bootstrap from {self._drone_nav[0]}:{self.navdata_port} "
                    f"within {self.connect_timeout:g} s (drone off, wrong Wi-Fi/host/ports, or firewall?)"
                )
            now = _now_us()
            if now - last_wakeup > 250_000:  # re-send the request every 250 ms until bootstrap completes
                last_wakeup = now
                with contextlib.suppress(OSError):
                    nav.sendto(self.session.wakeup(now), self._drone_nav)
            self._pump(0.05)

    def _configure(self) -> None:
        items = [
            ("control:euler_angle_max", _fmt(self.scaling.euler_angle_max)),
            ("control:control_vz_max", _fmt(self.scaling.control_vz_max)),
            ("control:control_yaw", _fmt(self.scaling.control_yaw)),
            ("control:altitude_max", str(self.altitude_max)),
        ]
        now = _now_us()
        for key, value in items:
            self._tx(self.session.set_config(key, value, now))
        deadline = time.monotonic() + self.config_timeout
        keys = {k for k, _ in items}
        while self.session.configs_pending and time.monotonic() < deadline:
            self._pump(0.05)
        missing = keys - self._config_acked
        if missing or self.session.configs_pending:
            raise LinkError(
                f"{self.uri}: AR.Drone did not acknowledge AT*CONFIG {sorted(missing)} within "
                f"{self.config_timeout:g} s; PCMD scaling would be wrong"
            )
