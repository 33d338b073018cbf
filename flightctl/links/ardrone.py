"""``ardrone://``: a Parrot AR.Drone 1.0/2.0 over its Wi-Fi UDP protocol (AT commands + navdata).

URI format::

    ardrone://HOST[?at=5556&navdata=5554&local=0]
    ardrone://HOST?navdata=full          (or navdata=demo; navdata=5554,full sets both)

    HOST     the drone (192.168.1.1 on its own access point; 127.0.0.1 for the SITL)
    at       drone's AT command port (UDP, default 5556)
    navdata  drone's navdata port (UDP, default 5554) and/or the navdata mode: a number is the port,
             ``full`` (200 Hz, the default) or ``demo`` (15 Hz) the mode; comma-separated for both.
             Without a mode in the URI, ``navdata_demo`` of the vehicle config decides.
    local    local UDP port to receive navdata on (default 0 = ephemeral)
    video    the camera to stream: ``off``, ``front`` or ``bottom`` (default ``[video] camera`` of
             ardrone2.toml, ``off``; the ``video=`` option, ``fly --video``, overrides both)
    video_port  the drone's TCP video port (default ``[video] port``, 5555)

Video: with a camera on, the open also sends the stream's AT*CONFIGs (``video:video_codec``,
``video:codec_fps``, ``video:bitrate_ctrl_mode``, ``video:bitrate``, ``video:video_channel``) and then
starts the video thread (:mod:`flightctl.links.ardrone_video`): PaVE-framed H.264 from HOST:video_port as
:class:`~flightctl.video.frames.CameraFrame` values on :attr:`Transport.video`, not decoded, counted in
``health().video``; :meth:`ArdroneTransport.select_camera` switches the camera in flight. The close stops
the thread (bounded) and closes the feed.

Link delay (what :class:`~flightctl.messages.VehicleState` ``age`` and ``command_delay`` carry)
------------------------------------------------------------------------------------------------

Every navdata packet is timestamped at arrival (monotonic us). The one-way delay is estimated as
half the round trip from a navdata request (``01 00 00 00``, sent at open and after a lost link) to
the first packet it brings back, smoothed over those samples; vehicle key ``link_delay_ms`` fixes it
instead (a number) or turns it off (``"off"``: age 0). Between round trips, each packet's extra
queueing is seen from its own sequence number: the drone sends at a fixed period (5 ms full, 1/15 s
demo), so ``arrival - sequence * period`` only moves with the delay; its deviation from the mean
over the last 64 packets is added to the one-way delay. ``age`` = that sum (clipped at 0),
``command_delay`` = the one-way delay (the uplink is taken as symmetric). Limits: the round trip
includes the drone's reaction time (a packet is sent on request at once by the SITL and the
firmware); an asymmetric link is seen as symmetric; under loss a request may be matched to the
answer of a later one, which under-estimates; after an outage the drone streams on and the requests
sent in it were lost, so the first packet answers none: a sample taken after a lost link counts only up to
:data:`RTT_JUMP` times the estimate (``rtt_samples_dropped`` in the health); a drone clock running off its
nominal period is absorbed by the sliding window.

Datagrams: AT commands are ASCII (``AT*PCMD=seq,flag,roll,pitch,gaz,yaw\\r``...) sent from an
ephemeral local port to HOST:at; the drone streams navdata (little-endian binary: header 0x55667788,
state word, sequence, option blocks, checksum) from HOST:navdata to the port the navdata request
(``01 00 00 00``) came from. Codecs and the bootstrap/watchdog state machine are sans-IO in
:mod:`protocols.ardrone`; this module moves bytes and converts units.

Open: sockets, navdata request, bootstrap (``general:navdata_demo``, CONFIG ACK via state bit 6 and
``AT*CTRL=5``) bounded by ``connect_timeout`` (default 3 s, re-sending the request), then
``AT*CONFIG`` of ``control:euler_angle_max``, ``control:control_vz_max``, ``control:control_yaw``,
``control:altitude_max`` from the vehicle config (option ``vehicle=`` a dict like the ``[ardrone]``
table, else ``ardrone2.toml`` of the configs), then ``AT*FTRIM`` (vehicle key ``ftrim``, default true) if
the navdata shows the drone on the ground (not flying, control state landed): the flat trim tells the
drone it lies level, so it is valid on the ground only; a drone already flying when the link opens (a
reconnection) gets none, and a link event says so; :attr:`ArdroneTransport.flat_trim` is True once it
was sent. Close commands nothing new (the runtime lands before closing): a land or emergency REF not
yet confirmed goes out in ``CLOSE_REF_CYCLES`` more cycles (a land on the way out of a crash), then the
sockets close.

Take-off and limits: after the take-off REF the firmware climbs to about 1 m by itself (TRANS_TAKEOFF,
PCMD ignored), so the link declares ``autonomous_takeoff`` and the controller takes over once the drone is
airborne. :attr:`ArdroneTransport.vehicle_limits` are the configured ``euler_angle_max`` (pitch and roll),
``control_vz_max`` (climb and descent) and ``control_yaw``: every PCMD is a fraction of them, clipped to
[-1, 1], so they are the largest commands the drone follows, and ``fly`` bounds its MPCs by them.

Cycles: each ``send`` is one cycle of :meth:`ClientSession.cycle`: the PCMD, the REF being confirmed,
COMWDG and CONFIG steps in one datagram with consecutive sequence numbers. Cycles go out at most every
``at_period_s`` (vehicle config, 0.02 s like the SDK's loop; 0 = every ``send``); a PCMD sent sooner
waits for its slot (a newer one replaces it), so datagrams never overtake each other under up to
``at_period_s / 2`` of jitter. Take-off, land and emergency REFs are repeated every cycle until navdata
shows the state, bounded by ``ref_confirm_timeout_s`` (5 s); the outcome is a link event
(:meth:`Transport.drain_events`).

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
velocity (body velocity rotated by yaw) between navdata packets, timed by the drone's own clock: the
step between two packets is (sequence - previous sequence) * period, not the gap between their
arrivals, so delay jitter and a burst of packets queued during a stall of this process integrate
the time the drone flew, and a gap of lost packets (a Wi-Fi outage) is carried across with the
trapezoid of the velocities before and after it (exact under a constant acceleration). Gaps up to
``dr_max_gap_s`` (vehicle config, 5 s: ``failsafe.land_timeout``, after which the flight lands
anyway) are bridged; a longer one is not integrated (x, y hold) and is reported as a link event. A
packet older than the newest one used (overtaken or duplicated on the way, let through by the
session while it resynchronises) is dropped (``stale``), so the state never goes back in time; one
more than 1 s of sequence older means the drone counts from 1 again (a restart: nothing integrated).
Nothing is integrated on the ground or before the bootstrap completes (the drone sends at another
period then). Limits: the step assumes one sequence number per period, as the drone counts them; a
sender that skipped periods without counting them would make the step short by the time skipped
(the SITL, when its loop runs late, counts them). x, y drift without bound: a velocity bias of b m/s
gives an error of b * t (real optical-flow bias ~ 0.01-0.05 m/s, i.e. 0.6-3 m per minute). Yaw is
reported relative to the heading at the last moment the drone was on the ground (psi = 0 at take-off,
as flightctl.messages says).

Health: ``packets_rx`` counts states returned; ``malformed`` undecodable navdata; ``foreign``
datagrams from any address but HOST:navdata (dropped); ``stale`` navdata dropped as out of order
(by sequence); ``detail`` has ``navdata_datagrams``, ``at_datagrams``, ``navdata_timeouts``,
``link_lost`` (1 while no navdata for 1 s, the session's navdata timeout; as a verdict,
:attr:`ArdroneTransport.link_lost`), ``config_timeouts``, ``config_retries`` (CONFIG handshake steps
sent again), ``ref_sent``, ``ref_confirmed``, ``ref_timeouts``, ``bad_commands`` (non-finite commands,
rejected by :meth:`Transport.send`), ``dr_gaps_bridged`` (dead-reckoning steps over 0.2 s integrated),
``dr_gaps_not_bridged`` (gaps over ``dr_max_gap_s``), ``dr_longest_gap_ms`` (the longest step
integrated), ``dr_restarts`` (sequence restarts seen in flight).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import time
import tomllib
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from flightctl.config import ConfigError, Section, check_keys, config_file, load_toml
from flightctl.links.ardrone_video import (
    CAMERA_CHOICES,
    VIDEO_KEYS,
    VideoConfig,
    VideoReceiver,
    load_video_config,
)
from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, VehicleLimits, VehicleState
from flightctl.video.frames import VideoFeed
from protocols.ardrone.at import AtCommand, Ftrim, Pcmd, PcmdFlag, video_channel_config, video_config
from protocols.ardrone.client import ClientSession, RefGoal
from protocols.ardrone.events import (
    BootstrapComplete,
    ConfigAck,
    ConfigTimeout,
    NavdataReceived,
    NavdataTimeout,
    RefConfirmed,
    RefTimeout,
)
from protocols.ardrone.link import DEMO_PERIOD_US, FULL_PERIOD_US
from protocols.ardrone.navdata import CtrlState, DroneState, Navdata, NavdataDemo
from protocols.units import wrap_pi

__all__ = ["LINK_RANGES", "VEHICLE_DEFAULTS", "VEHICLE_RANGES", "ArdroneTransport", "Scaling", "command_to_pcmd",
           "demo_to_si", "load_vehicle", "navdata_to_state", "read_vehicle"]

SESSION_DEFAULTS: dict[str, int] = {"ack_timeout_us": 250_000, "config_retries": 12}
"""The link's CONFIG handshake: a step (CONFIG, CTRL ACK) not answered within 0.25 s is sent again,
up to 12 times (a repeated CONFIG or CTRL is harmless); ``session=`` options override them."""
CLOSE_REF_CYCLES = 3
RTT_JUMP = 3.0
"""A navdata round-trip sample taken after a lost link counts only up to this many times the estimate."""
"""Cycles a land or emergency REF still unconfirmed goes out in when the link is closed."""
def land_timeout() -> float:
    """``[failsafe] land_timeout`` of flight.toml [s]: a flight without vehicle state lands after it, so
    that is also the longest navdata gap the dead reckoning is carried across (the default of the vehicle
    key ``dr_max_gap_s``): one fact, in one file."""
    root = load_toml(config_file("flight.toml"))
    return root.sub("failsafe", required=False).number("land_timeout", 5.0, lo=0.1, hi=120.0)
DR_GAP_COUNT_S = 0.2
"""A dead-reckoning step longer than this [s] counts as a gap in ``dr_gaps_bridged`` (a few lost packets do not)."""
REORDER_WINDOW_S = 1.0
"""A packet at most this much [s] of sequence older than the newest one used was overtaken or duplicated on
the way (dropped); an older one means the drone restarted its count (the session's 1 s navdata timeout)."""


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
    "ardrone": ("euler_angle_max", "control_vz_max", "control_yaw", "altitude_max", "navdata_demo", "ftrim",
                "ref_confirm_timeout_s", "at_period_s", "link_delay_ms", "dr_max_gap_s"),
    # [link] documents the drone's defaults; the URI sets what is used. Failsafe thresholds are the
    # runtime's, in flight.toml only (a [failsafe] table here is refused: two thresholds would disagree)
    "link": ("host", "at_port", "navdata_port", "local_navdata_port", "connect_timeout_s", "config_timeout_s"),
    "video": VIDEO_KEYS,  # read (and range-checked) by flightctl.links.ardrone_video.read_video_config
}
"""The tables of ``ardrone2.toml`` and their keys; any other key is a ConfigError."""


VEHICLE_RANGES: dict[str, tuple[float, float]] = {
    "euler_angle_max": (0.0, 0.52),  # [rad] the SDK's control:euler_angle_max range; 0 excluded (PCMD divides by it)
    "control_vz_max": (200.0, 2000.0),  # [mm/s] control:control_vz_max
    "control_yaw": (0.7, 6.11),  # [rad/s] control:control_yaw
    "altitude_max": (500, 100_000),  # [mm] control:altitude_max
    "ref_confirm_timeout_s": (0.0, 60.0),  # [s], 0 excluded
    "at_period_s": (0.0, 0.1),  # [s], 0 = every send
    "dr_max_gap_s": (0.0, 60.0),  # [s], 0 excluded
    "link_delay_ms": (0.0, 2000.0),  # [ms] when a number
}
"""The allowed ranges of the ``[ardrone]`` keys of ardrone2.toml (closed, except at 0 for the keys of
:data:`OPEN_AT_ZERO`); the AT*CONFIG values' are the SDK's."""
LINK_RANGES: dict[str, tuple[float, float]] = {
    "at_port": (1, 65535), "navdata_port": (1, 65535), "local_navdata_port": (0, 65535),  # 0 = ephemeral
    "connect_timeout_s": (0.0, 60.0), "config_timeout_s": (0.0, 60.0),  # [s], 0 excluded
}
"""The allowed ranges of the ``[link]`` keys of ardrone2.toml."""
OPEN_AT_ZERO = frozenset({"euler_angle_max", "ref_confirm_timeout_s", "dr_max_gap_s", "connect_timeout_s",
                          "config_timeout_s"})
LINK_DELAY_WORDS = ("auto", "off")
"""``link_delay_ms`` as a word: ``auto`` (measured), ``off`` (0); else a number of milliseconds."""
VEHICLE_DEFAULTS: dict[str, Any] = {
    "euler_angle_max": 0.52, "control_vz_max": 1000.0, "control_yaw": 1.745, "altitude_max": 3000,
    "navdata_demo": False, "ftrim": True, "ref_confirm_timeout_s": 5.0, "at_period_s": 0.02, "link_delay_ms": "auto",
    "host": "192.168.1.1", "at_port": 5556, "navdata_port": 5554, "local_navdata_port": 0,
    "connect_timeout_s": 3.0, "config_timeout_s": 5.0,
}
"""What a key of ``[ardrone]`` / ``[link]`` left out of ardrone2.toml means (``dr_max_gap_s``: flight.toml's
``[failsafe] land_timeout``, :func:`land_timeout`)."""


def read_vehicle(root: Section) -> dict[str, Any]:
    """Check the ``[ardrone]`` and ``[link]`` tables of an ardrone2.toml against :data:`VEHICLE_RANGES` and
    :data:`LINK_RANGES`: a value outside, or of the wrong type, is a ConfigError naming the file, the key and
    the allowed range. Returns the ``[ardrone]`` table as written."""
    a = root.sub("ardrone", required=False).check_keys(*VEHICLE_KEYS["ardrone"])
    d = VEHICLE_DEFAULTS
    for name in ("euler_angle_max", "control_vz_max", "control_yaw", "ref_confirm_timeout_s", "at_period_s"):
        lo, hi = VEHICLE_RANGES[name]
        a.number(name, d[name], lo, hi, lo_open=name in OPEN_AT_ZERO)
    if a.has("dr_max_gap_s"):  # its default is flight.toml's, read where it is used
        lo, hi = VEHICLE_RANGES["dr_max_gap_s"]
        a.number("dr_max_gap_s", None, lo, hi, lo_open=True)
    lo_i, hi_i = (int(x) for x in VEHICLE_RANGES["altitude_max"])
    a.integer("altitude_max", d["altitude_max"], lo_i, hi_i)
    a.boolean("navdata_demo", d["navdata_demo"])
    a.boolean("ftrim", d["ftrim"])
    delay = a.raw().get("link_delay_ms", d["link_delay_ms"])
    lo, hi = VEHICLE_RANGES["link_delay_ms"]
    if isinstance(delay, str) and delay not in LINK_DELAY_WORDS:
        raise ConfigError(root.file, "ardrone.link_delay_ms",
                          f'{delay!r}: want "auto", "off" or a number in [{lo:g}, {hi:g}] ms')
    if isinstance(delay, str):
        a.string("link_delay_ms", d["link_delay_ms"], LINK_DELAY_WORDS)
    else:
        a.number("link_delay_ms", None, lo, hi)
    link = root.sub("link", required=False).check_keys(*VEHICLE_KEYS["link"])
    link.string("host", d["host"])
    for name in ("at_port", "navdata_port", "local_navdata_port"):
        lo_i, hi_i = (int(x) for x in LINK_RANGES[name])
        link.integer(name, d[name], lo_i, hi_i)
    for name in ("connect_timeout_s", "config_timeout_s"):
        lo, hi = LINK_RANGES[name]
        link.number(name, d[name], lo, hi, lo_open=True)
    return a.raw()


def load_vehicle(path: str | None = None) -> dict[str, Any]:
    """The ``[ardrone]`` table of ardrone2.toml (or ``path``); {} if the file is missing. Every table is
    checked (:func:`read_vehicle`, :func:`~flightctl.links.ardrone_video.read_video_config`): a bad value
    is a ConfigError naming the file, the key and the allowed range."""
    p = config_file("ardrone2.toml") if path is None else path
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        return {}
    check_keys(data, VEHICLE_KEYS, p)
    for table, keys in VEHICLE_KEYS.items():
        check_keys(data.get(table, {}), keys, p, table)
    vehicle = read_vehicle(Section(data, p))
    load_video_config(p)  # the [video] table's ranges: refused here too (config show), not only at open
    return dict(vehicle)


_ON_GROUND = frozenset({CtrlState.LANDED, CtrlState.DEFAULT, CtrlState.INIT})


def _reports_landed(nav: Navdata) -> bool:
    """The packet shows the drone on the ground: FLY bit clear and (with a demo option) a landed
    control state (the ``landed`` of :func:`navdata_to_state`)."""
    if DroneState.FLY in nav.state:
        return False
    return nav.demo is None or int(nav.demo.major) in _ON_GROUND


def _navdata_query(value: str) -> tuple[int, str | None]:
    """The ``navdata=`` query value -> (port, mode or None): ``5554``, ``full``, ``demo``, ``5554,full``."""
    port, mode = 5554, None
    for part in (p.strip().lower() for p in value.split(",") if p.strip()):
        if part in ("full", "demo"):
            mode = part
        else:
            port = int(part)  # ValueError: reported as a bad port
    return port, mode


def _now_us() -> int:
    return time.monotonic_ns() // 1000


def _fmt(x: float) -> str:
    return repr(float(x))


class ArdroneTransport(Transport):
    """The AR.Drone link. Options: ``vehicle`` (dict, the ``[ardrone]`` table), ``vehicle_file``,
    ``connect_timeout`` [s] (3), ``config_timeout`` [s] (5), ``session`` (ClientSession kwargs)."""

    scheme = "ardrone"
    autonomous_takeoff = True
    """The take-off REF makes the firmware climb to about 1 m by itself (TRANS_TAKEOFF), ignoring PCMD
    until it hovers: the controller takes over from there."""

    def __init__(self, uri: str = "ardrone://192.168.1.1", **options: Any) -> None:
        super().__init__(uri, **options)
        if not self.host:
            raise LinkError(f"{uri!r}: no host (ardrone://HOST[?at=5556&navdata=5554&local=0])")
        try:
            self.at_port = int(self.query.get("at", 5556))
            navdata_port, mode = _navdata_query(self.query.get("navdata", ""))
            self.navdata_port = navdata_port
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
        self.video_config = self._video_config(options)
        """The camera stream asked for (``camera`` ``off``: none; see :mod:`flightctl.links.ardrone_video`)."""
        self._video_rx: VideoReceiver | None = None
        self._pending_channel: str | None = None  # a camera switch sent, not yet acknowledged
        self.connect_timeout = float(options.get("connect_timeout", 3.0))
        self.config_timeout = float(options.get("config_timeout", 5.0))
        try:
            self.ref_confirm_timeout = float(self.vehicle.get("ref_confirm_timeout_s", 5.0))
            self.kill_confirm_s = self.ref_confirm_timeout  # the emergency REF is repeated until navdata shows it
            self.at_period = float(self.vehicle.get("at_period_s", 0.02))
            self.dr_max_gap = float(self.vehicle.get("dr_max_gap_s", land_timeout()))
        except (TypeError, ValueError) as exc:
            raise LinkError(f"{uri!r}: bad vehicle config: {exc}") from exc
        if not (math.isfinite(self.dr_max_gap) and 0 < self.dr_max_gap <= 60.0):
            raise LinkError(f"{uri!r}: dr_max_gap_s must be within (0, 60] s, got {self.dr_max_gap}")
        if not (math.isfinite(self.ref_confirm_timeout) and 0 < self.ref_confirm_timeout <= 60.0):
            raise LinkError(f"{uri!r}: ref_confirm_timeout_s must be within (0, 60] s, got {self.ref_confirm_timeout}")
        if not (math.isfinite(self.at_period) and 0 <= self.at_period <= 0.1):
            raise LinkError(f"{uri!r}: at_period_s must be within [0, 0.1] s, got {self.at_period}")
        demo = bool(self.vehicle.get("navdata_demo", False)) if mode is None else mode == "demo"
        self.navdata_demo = demo
        """True: demo navdata (15 Hz); False: full navdata (200 Hz)."""
        self._nav_period_us = DEMO_PERIOD_US if demo else FULL_PERIOD_US
        delay = self.vehicle.get("link_delay_ms", "auto")
        if delay in ("auto", "off"):
            self._fixed_delay_s: float | None = 0.0 if delay == "off" else None
        else:
            try:
                self._fixed_delay_s = float(delay) / 1000.0
            except (TypeError, ValueError) as exc:
                raise LinkError(f"{uri!r}: link_delay_ms must be 'auto', 'off' or a number, got {delay!r}") from exc
            if not (math.isfinite(self._fixed_delay_s) and 0.0 <= self._fixed_delay_s <= 2.0):
                raise LinkError(f"{uri!r}: link_delay_ms {delay!r} outside [0, 2000]")
        self._rtt_s: float | None = None
        self._rtt_wakeup_us: int | None = None  # the request a round-trip sample waits on
        self._offsets: deque[int] = deque(maxlen=64)  # arrival - sequence * period [us]
        self._offset_sum = 0
        self._last_seq: int | None = None
        period_us = round(self.at_period * 1e6)
        session_kw: dict[str, Any] = {**SESSION_DEFAULTS, "ref_timeout_us": round(self.ref_confirm_timeout * 1e6),
                                      "hold_us": max(25_000, period_us)}
        session_kw.update(dict(options.get("session", {})))
        self.session = ClientSession(demo=demo, **session_kw)
        self._at_period_us = period_us
        self._last_cycle_us: int | None = None
        self._held: Pcmd | None = None
        self._cycle_owed = False
        self._at: socket.socket | None = None
        self._nav: socket.socket | None = None
        self._drone_nav: tuple[str, int] = ("", 0)
        self._drone_at: tuple[str, int] = ("", 0)
        self._newest: VehicleState | None = None
        self._last_nav: Navdata | None = None
        self._xy = (0.0, 0.0)
        self._psi0: float | None = None
        self._dr_seq: int | None = None  # the sequence of the newest packet used (the dead reckoning's reference)
        self._dr_v = (0.0, 0.0)  # its world-frame velocity (x, y) [m/s]
        self._reorder_window = max(2, round(REORDER_WINDOW_S * 1e6 / self._nav_period_us))  # [packets]
        self._ready = False
        self._flat_trim = False
        self._config_acked: set[str] = set()
        self._config_failed: set[str] = set()
        d = self._health.detail
        for k in ("navdata_datagrams", "at_datagrams", "navdata_timeouts", "link_lost", "config_timeouts",
                  "config_retries", "ref_sent", "ref_confirmed", "ref_timeouts", "dr_gaps_bridged",
                  "dr_gaps_not_bridged", "dr_longest_gap_ms", "dr_restarts"):
            d[k] = 0

    def _video_config(self, options: Mapping[str, Any]) -> VideoConfig:
        """``[video]`` of the vehicle file (or the shipped ardrone2.toml), then the URI's ``video=`` and
        ``video_port=``, then the ``video=`` option (``fly --video``): the last one given decides."""
        # a bad [video] value is a ConfigError naming the file and the key, as for the [ardrone] table
        cfg = load_video_config(options.get("vehicle_file") or config_file("ardrone2.toml"))
        uri, query = self.uri, self.query
        camera = cfg.camera
        for where, value in (("URI video=", query.get("video")), ("option video=", options.get("video"))):
            if value is None:
                continue
            if value not in CAMERA_CHOICES:
                raise LinkError(f"{uri!r}: {where}{value!r}: want one of {', '.join(CAMERA_CHOICES)}")
            camera = str(value)
        port = cfg.port
        if "video_port" in query:
            try:
                port = int(query["video_port"])
            except ValueError as exc:
                raise LinkError(f"{uri!r}: bad port: video_port={query['video_port']!r}") from exc
            if not 1 <= port <= 65535:
                raise LinkError(f"{uri!r}: video_port {port} out of range")
        return replace(cfg, camera=camera, port=port)

    # ---- properties

    @property
    def local_navdata_address(self) -> tuple[str, int]:
        """(host, port) the navdata socket is bound to (after open)."""
        if self._nav is None:
            raise LinkError(f"{self.uri}: not open")
        h, p = self._nav.getsockname()[:2]
        return str(h), int(p)

    @property
    def link_delay(self) -> float:
        """The estimated one-way delay [s] (fixed by ``link_delay_ms``, else half the measured round
        trip; 0 before the first sample)."""
        if self._fixed_delay_s is not None:
            return self._fixed_delay_s
        return 0.0 if self._rtt_s is None else 0.5 * self._rtt_s

    @property
    def last_navdata(self) -> Navdata | None:
        """The last accepted navdata packet (raw, drone units)."""
        return self._last_nav

    @property
    def flat_trim(self) -> bool:
        """True once ``AT*FTRIM`` was sent while the navdata showed the drone on the ground (at open,
        unless vehicle key ``ftrim`` is false); False before, and when the drone was flying at open."""
        return self._flat_trim

    @property
    def vehicle_limits(self) -> VehicleLimits:
        """The drone's configured maxima (the vehicle config's ``euler_angle_max``, ``control_vz_max``,
        ``control_yaw``, sent as AT*CONFIG at open): the PCMD is a fraction of them, clipped to [-1, 1], so
        no larger command reaches the drone. Its firmware knows no rate limits."""
        sc = self.scaling
        vz = sc.control_vz_max / 1000.0
        return VehicleLimits(theta=sc.euler_angle_max, phi=sc.euler_angle_max, climb=vz, descent=vz,
                             yaw_rate=sc.control_yaw)

    @property
    def link_lost(self) -> bool:
        """True while no navdata came for the session's navdata timeout (1 s; ``detail["link_lost"]``),
        as of the last ``read_state`` / ``send``; False again with the next packet, and on a closed link."""
        return self._open and bool(self._health.detail["link_lost"])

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
            if self.vehicle.get("ftrim", True):
                self._flat_trim_on_ground()
        except BaseException:
            self._close_sockets()
            raise
        if self.video_config.enabled:
            self._start_video(ip)

    def _start_video(self, ip: str) -> None:
        """The video thread, once the drone acknowledged the stream's AT*CONFIGs: it connects (and
        reconnects) by itself; no frame is waited for here (a drone that does not stream yet is counted in
        ``health().video``, not an error)."""
        feed = VideoFeed()
        rx = VideoReceiver(ip, self.video_config.port, self.video_config.camera, feed)
        self.video, self._video_rx = feed, rx
        rx.start()

    @property
    def helper_thread_ids(self) -> list[int]:
        """The native ids of the link's own threads (the video thread), for the loop's helper scheduling:
        never above the loop."""
        rx = self._video_rx
        return [rx.native_thread_id] if rx is not None and rx.native_thread_id is not None else []

    def select_camera(self, camera: str) -> None:
        """Switch the stream to ``camera`` (``front``/``bottom``): ``AT*CONFIG video:video_channel`` through
        the acknowledged handshake (call it from the loop's thread, as ``send``); frames take the new
        camera's name once the drone acknowledged it, from its next keyframe on. LinkError without video."""
        if not self._open or self._video_rx is None:
            raise LinkError(f"{self.uri}: no video stream to switch (open the link with video=front|bottom)")
        key, value = video_channel_config(camera)  # ValueError for a name that is no camera
        self._pending_channel = camera
        self._tx(self.session.set_config(key, value, _now_us()))

    def _flat_trim_on_ground(self) -> None:
        """AT*FTRIM when the newest navdata shows the drone on the ground; a link event otherwise."""
        nav = self.session.last_navdata
        if nav is not None and _reports_landed(nav):
            self._send_at([Ftrim(0)])
            self._flat_trim = True
        else:
            self._event("link", "AT*FTRIM not sent: the drone does not report itself on the ground")

    def _close_link(self) -> None:
        if self.session.ref_pending in ("land", "emergency"):
            # a land or emergency asked for and not yet confirmed (a land on the way out of a crash):
            # a few more cycles, so that one lost datagram does not lose it; a take-off is not sent
            self._held = None
            for i in range(CLOSE_REF_CYCLES):
                if i:
                    time.sleep(max(self.at_period, 0.01))
                self._cycle(_now_us())
        self._close_sockets()
        self._stop_video()

    def _stop_video(self) -> None:
        """The video thread ends (bounded by STOP_TIMEOUT_S; a link event if it did not) and the feed is
        closed: its subscribers' waits return."""
        rx, feed = self._video_rx, self.video
        if rx is not None and not rx.stop():
            self._event("link", "the video thread did not end within its stop timeout")
        if feed is not None:
            feed.close()

    def _video_health(self) -> dict[str, Any] | None:
        rx = self._video_rx
        return rx.counts() if rx is not None else None

    def _read_state(self, timeout: float) -> VehicleState | None:
        deadline = time.monotonic() + timeout
        self._newest = None
        while True:
            self._pump(max(0.0, deadline - time.monotonic()) if self._newest is None else 0.0)
            if self._newest is not None or time.monotonic() >= deadline:
                return self._newest

    def _send(self, cmd: Command) -> None:
        self._held = command_to_pcmd(cmd, self.scaling)
        if self._slot_free(_now_us()):
            self._cycle(_now_us())
        self._tick()

    def _action(self, name: FlightAction) -> None:
        # "arm": nothing to send, the AR.Drone arms on take-off
        if name != "arm":
            self._request_ref(name)

    def reset_emergency(self) -> None:
        """Leave the emergency state (REF bit 8 toggle, confirmed by navdata), only if the drone
        reports emergency."""
        self._request_ref("reset")

    def _request_ref(self, goal: RefGoal) -> None:
        # the emergency bit is a toggle on its rising edge: the session refuses to send it while navdata
        # already shows emergency (it would switch it off), and holds it down after each toggle
        if self.session.request_ref(goal, _now_us()):
            self._cycle_owed = True
            if self._slot_free(_now_us()):
                self._cycle(_now_us())

    # ---- internals

    def _close_sockets(self) -> None:
        for s in (self._at, self._nav):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._at = self._nav = None

    def _send_at(self, cmds: Sequence[AtCommand]) -> None:
        if cmds:
            now = _now_us()
            self._tx(self.session.cycle(cmds, now))
            self._last_cycle_us = now

    def _slot_free(self, now: int) -> bool:
        return self._last_cycle_us is None or now - self._last_cycle_us >= self._at_period_us

    def _cycle(self, now: int) -> None:
        """One cycle: the held PCMD (if any) with everything the session owes the drone, one datagram."""
        held, self._held, self._cycle_owed = self._held, None, False
        self._tx(self.session.cycle([held] if held is not None else [], now))
        self._last_cycle_us = now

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
        if (self._held is not None or self._cycle_owed) and self._slot_free(now):
            self._cycle(now)  # the PCMD or REF that waited for its slot
        else:
            out = self.session.poll(now)  # sends by itself only when no cycles come (bootstrap, configuration)
            if out:
                self._last_cycle_us = now
            self._tx(out)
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
            now = _now_us()  # the packet's arrival time: the state's t_us and the delay samples
            wk = self.session.last_wakeup_us
            first = self.session.last_navdata_us is None or self._health.detail["link_lost"]
            if wk is not None and wk != self._rtt_wakeup_us and first:
                # the first packet after a navdata request (at open, or after a lost link): a round trip. After
                # an outage the drone streams on and the requests sent in it were lost: its first packet then
                # answers none, and came up to a request interval after the last one; a sample far above the
                # estimate (RTT_JUMP times) is taken for that, not for a slower link
                self._rtt_wakeup_us = wk
                rtt = (now - wk) / 1e6
                if 0.0 <= rtt < 1.0 and (self._rtt_s is None or rtt <= RTT_JUMP * self._rtt_s):
                    self._rtt_s = rtt if self._rtt_s is None else 0.5 * (self._rtt_s + rtt)
                elif self._rtt_s is not None:
                    h.detail["rtt_samples_dropped"] = h.detail.get("rtt_samples_dropped", 0) + 1
            self.session.receive_navdata(data, now)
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
                if ev.key == "video:video_channel" and self._video_rx is not None and self._pending_channel:
                    self._video_rx.switch_camera(self._pending_channel)  # one attribute: the thread takes it
                    self._event("video", f"camera switched to {self._pending_channel} (AT*CONFIG acknowledged)")
                    self._pending_channel = None
            elif isinstance(ev, ConfigTimeout):
                self._config_failed.add(ev.key)
                self._health.detail["config_timeouts"] += 1
                self._event("link", f"AT*CONFIG {ev.key}={ev.value} not acknowledged after all retries")
            elif isinstance(ev, RefConfirmed):
                self._health.detail["ref_confirmed"] += 1
                self._event("link", f"{ev.goal} REF confirmed by navdata after {ev.cycles} cycles "
                                    f"({ev.elapsed_us / 1e6:.2f} s)")
            elif isinstance(ev, RefTimeout):
                self._health.detail["ref_timeouts"] += 1
                self._event("link", f"{ev.goal} REF not confirmed by navdata within {ev.elapsed_us / 1e6:.2f} s "
                                    f"({ev.cycles} cycles)")
            elif isinstance(ev, NavdataTimeout):
                self._health.detail["navdata_timeouts"] += 1
                self._health.detail["link_lost"] = 1
        d = self._health.detail
        d["config_retries"] = self.session.config_retries
        d["ref_sent"] = self.session.ref_sent

    def _on_navdata(self, nav: Navdata, t_us: int) -> None:
        self._health.detail["link_lost"] = 0
        seq = nav.sequence
        ready = self.session.ready
        if not ready:  # the bootstrap (at open, or after a reboot): the drone sends at another period
            self._dr_seq = None
        ref = self._dr_seq
        if ref is not None and ref - self._reorder_window < seq <= ref:
            # overtaken or duplicated on the way (the session lets older packets through while it
            # resynchronises, e.g. with the watchdog bit set after an outage): the newest state and
            # the dead reckoning never go back in time
            self._health.stale += 1
            return
        self._last_nav = nav
        age = self._packet_age(seq, t_us)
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
        if age or self.link_delay:
            st = replace(st, age=age, command_delay=self.link_delay)
        v = (st.velocity[0], st.velocity[1])
        if ref is not None and not on_ground:
            if seq > ref:
                self._dead_reckon(v, (seq - ref) * self._nav_period_us / 1e6)
                st = replace(st, position=(self._xy[0], self._xy[1], st.position[2]))
            else:  # far older than the reference: the drone counts from 1 again; nothing to integrate
                self._health.detail["dr_restarts"] += 1
        self._dr_seq = seq if ready else None
        self._dr_v = v
        self._newest = st

    def _dead_reckon(self, v: tuple[float, float], dt: float) -> None:
        """Carry x, y over ``dt`` [s] of the drone's clock (navdata sequence x period) to a packet of
        world velocity ``v``: the trapezoid of the velocities at both ends (exact under a constant
        acceleration, so across a gap of lost packets too), up to ``dr_max_gap_s``."""
        d = self._health.detail
        if dt > self.dr_max_gap:
            d["dr_gaps_not_bridged"] += 1
            self._event("link", f"dead reckoning not carried across a navdata gap of {dt:.2f} s "
                                f"(over dr_max_gap_s = {self.dr_max_gap:g} s): x, y held")
            return
        if dt > DR_GAP_COUNT_S:
            d["dr_gaps_bridged"] += 1
        d["dr_longest_gap_ms"] = max(d["dr_longest_gap_ms"], round(dt * 1000.0))
        (vx0, vy0), (vx1, vy1) = self._dr_v, v
        self._xy = (self._xy[0] + 0.5 * (vx0 + vx1) * dt, self._xy[1] + 0.5 * (vy0 + vy1) * dt)

    def _packet_age(self, seq: int, t_us: int) -> float:
        """The estimated age [s] of the packet ``seq`` that arrived at ``t_us`` (see the module doc)."""
        base = self.link_delay
        if self._fixed_delay_s is not None and base == 0.0:
            return 0.0
        offs = self._offsets
        if not self.session.ready:  # bootstrap packets come at another period: start the window after it
            offs.clear()
            self._offset_sum = 0
            self._last_seq = None
            return base
        if self._last_seq is not None and seq <= self._last_seq:  # the drone restarted its count
            offs.clear()
            self._offset_sum = 0
        self._last_seq = seq
        o = t_us - seq * self._nav_period_us
        if len(offs) == offs.maxlen:
            self._offset_sum -= offs[0]
        offs.append(o)
        self._offset_sum += o
        if len(offs) < 8:
            return base
        return max(0.0, base + (o - self._offset_sum / len(offs)) / 1e6)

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
        v = self.video_config
        if v.enabled:  # as the SDK does: codec, frame rate, manual bitrate, then the camera
            items += video_config(v.camera, v.codec, v.fps, v.bitrate)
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
                f"{self.config_timeout:g} s; PCMD scaling (or the video stream) would be wrong"
            )
