"""UDP front door of the SITL: an emulated AR.Drone 2.0 on real sockets, in real time.

Ports and datagrams (as the real drone at 192.168.1.1; the SITL binds 127.0.0.1 by default)::

    AT port       UDP, default 5556   client -> drone   ASCII AT commands, ``AT*NAME=seq,args\\r``,
                                                        several per datagram, <= 1024 bytes
    navdata port  UDP, default 5554   client -> drone   any payload <= 64 bytes = a navdata request
                                                        (SDK ``01 00 00 00``, node-ar-drone ``01``)
                                      drone -> client   navdata packets (header 0x55667788, options,
                                                        checksum), 15 Hz demo / 200 Hz full mode,
                                                        sent *from* the navdata port

Navdata goes to the source (host, port) of every navdata request: the SITL keeps up to
:data:`MAX_SUBSCRIBERS` requesters (the newest evicts the oldest), a liberty over the real drone
(which serves one client) so that a test can watch the stream alongside a client. The AT source
port does not matter (no client sends from 5556).

Robustness: malformed datagrams (AT garbage, navdata-port payloads over 64 bytes) are counted in
:attr:`ArdroneServer.stats` and dropped; nothing a peer sends stops the loop.

Threading: one daemon thread runs a ``select`` loop (<= 5 ms per turn) that feeds
:class:`sitl.firmware.Firmware` and sends navdata when due; access the firmware from other threads
only under :attr:`ArdroneServer.lock`. ``stop()`` is idempotent and bounded (joins <= 2 s).

Command line (runs until SIGINT/SIGTERM)::

    python -m sitl.server --ardrone --host 127.0.0.1 --at-port 5556 --navdata-port 5554 [--full]
        [--seed N] [--paper configs/paper.toml] [--sitl configs/sitl.toml]
        [--plant linear|nonlinear] [--physics configs/ardrone2_physics.toml]
        [--impair SPEC] [--truth-log F.mcap] [--velocity-bias VX,VY]
        [--mocap CONNSTR [--mocap-rate HZ] [--mocap-noise M] [--mocap-latency S] [--mocap-dropout P]]
        [--video [--video-port 5555] [--video-faults LIST] [--video-latency S]]

Video: ``--video`` serves the drone's cameras on TCP 5555 as the AR.Drone 2.0 does (H.264 access units in
PaVE frames; :mod:`sitl.camera.stream`, docs/cameras.md), rendered from the plant's true pose on a thread
of its own; ``AT*CONFIG video:video_channel`` picks the camera. ``--video-faults`` breaks the stream on
purpose (:class:`sitl.camera.stream.VideoFaults`), e.g. ``cover=4:1.5:bottom``: the bottom camera sees a
uniform dark picture from 4 s after the take-off for 1.5 s, as with a hand over its lens.

Plant transfer functions come from ``configs/paper.toml`` (``[model]``), plant options
(cross-coupling, noise, gusts) from the ``[plant]`` table of ``configs/sitl.toml`` and firmware options
from its ``[firmware]`` table (e.g. the navdata battery, ``vbat_flying_percentage``: ``battery_start_pct``
at start, less ``battery_drain_pct_s`` per second airborne); a user's config folder
(``FLIGHTCTL_CONFIG_DIR``, ``flightctl --config-dir``) overrides the file, and a bad key or value is
one line naming file, key and range (exit status 2). ``--plant nonlinear`` flies the 6-DOF plant
(:mod:`sitl.plant.nonlinear`, physics from ``configs/ardrone2_physics.toml``) instead of the identified
TFs; the linear-model-only ``[plant]`` options (crosscoupling, c_gamma, attitude_tau, yaw_tau) then
come from physics and are ignored, the noise/gust/turbulence ones apply to both. ``--full`` adds the
euler_angles / watchdog / wifi option blocks to full-mode navdata (the rate and mode follow the client's
``general:navdata_demo``).

Ground truth: ``--truth-log F.mcap`` records the plant's true state at 100 Hz beside the flight
(:mod:`sitl.truthlog`), with the sequence number of every navdata packet sent so that a flight log
lines up with it, and what ``--impair`` did to the link. ``--velocity-bias VX,VY`` [m/s] adds the
optical-flow velocity bias of a real drone to the navdata velocities (body frame: x forward, y left;
see :mod:`sitl.firmware`), so the client's dead reckoning drifts as it would in flight.

Motion capture: ``--mocap udpout:HOST:PORT`` sends the plant's true pose as MAVLink ``ODOMETRY``
(MAV_FRAME_LOCAL_NED, north = the paper's x), as a mocap bridge would: ``--mocap-rate`` poses per second
(100), each stamped with the SITL's monotonic clock at the moment it was measured, with Gaussian position
noise of std ``--mocap-noise`` [m] (its square sent as the covariance; 1 mm when 0), sent
``--mocap-latency`` s later, and a pose not sent with probability ``--mocap-dropout`` (seeded by
``--seed``). :class:`MocapSender`.
"""

from __future__ import annotations

import contextlib
import errno
import math
import select
import signal
import socket
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any

from protocols.connstr import parse_connstr
from protocols.mavlink import new_codec
from protocols.mocap import encode_odometry
from protocols.vision import CameraModel
from sitl.args import SitlArgumentParser
from sitl.camera.render import Room, Scene
from sitl.camera.stream import VIDEO_PORT, VideoFaults, VideoSample, VideoServer
from sitl.config import (
    VIDEO_LATENCY_S,
    firmware_options,
    linear_plant_params,
    load_cameras,
    load_tags,
    nonlinear_plant_params,
    video_options,
)
from sitl.firmware import FIRMWARE_SPECS, Firmware, FirmwareConfig
from sitl.impair import ImpairSpec, LinkImpairment
from sitl.plant.linear import LinearPlant, LinearPlantParams, PlantState
from sitl.plant.nonlinear import NonlinearParams, NonlinearPlant
from sitl.plant.protocol import SitlPlant
from sitl.threaded import ThreadedServer
from sitl.truthlog import TruthLogger

__all__ = [
    "MAX_SUBSCRIBERS",
    "PLANTS",
    "TRUTH_PERIOD_US",
    "ArdroneServer",
    "MocapSender",
    "default_nonlinear_params",
    "default_plant_params",
    "main",
    "parse_velocity_bias",
]

PLANTS = ("linear", "nonlinear")

MAX_SUBSCRIBERS = 4
"""Navdata requesters served at once."""
MAX_WAKEUP = 64
"""A navdata-port payload longer than this [bytes] is not a request: counted malformed."""
_LOOP_S = 0.005
TRUTH_PERIOD_US = 10_000
"""The truth log's sample period [us] (100 Hz)."""
TRUTH_IMPAIRMENT_PERIOD_US = 1_000_000
"""How often the truth log records the impairment's counts [us]."""

Address = tuple[str, int]


def default_plant_params(
    paper: Path | str | None = None, sitl: Path | str | None = None
) -> tuple[LinearPlantParams, FirmwareConfig]:
    """Plant params from paper.toml + sitl.toml ``[plant]``, firmware config from ``[firmware]``."""
    return linear_plant_params(paper, sitl), FirmwareConfig.from_table(firmware_options(sitl))


def default_nonlinear_params(
    paper: Path | str | None = None, sitl: Path | str | None = None, physics: Path | str | None = None
) -> tuple[NonlinearParams, FirmwareConfig]:
    """6-DOF plant params from ardrone2_physics.toml + paper.toml + sitl.toml ``[plant]`` (linear-only keys ignored)."""
    return nonlinear_plant_params(paper, sitl, physics), FirmwareConfig.from_table(firmware_options(sitl))


class _ManualClock:
    def __init__(self) -> None:
        self.now_us = 0

    def __call__(self) -> int:
        return self.now_us


def _monotonic_us() -> int:
    return time.monotonic_ns() // 1000


class MocapSender:
    """The SITL's mocap bridge: true poses as ODOMETRY to ``connstr`` (``udpout:HOST:PORT``), see the
    module docstring. :meth:`step` (under the server's lock) samples, delays, drops and sends; ``stats``
    counts poses sampled, dropped and sent."""

    def __init__(self, connstr: str, rate: float = 100.0, noise: float = 0.0, latency: float = 0.0,
                 dropout: float = 0.0, seed: int = 0) -> None:
        import numpy as np

        self.conn = parse_connstr(connstr, kinds=("udpout",))
        if not (0.0 < rate <= 1000.0 and math.isfinite(rate)):
            raise ValueError(f"--mocap-rate {rate}: want (0, 1000] Hz")
        if not (0.0 <= noise < 10.0 and 0.0 <= latency <= 5.0 and 0.0 <= dropout <= 1.0):
            raise ValueError("--mocap-noise in [0, 10) m, --mocap-latency in [0, 5] s, --mocap-dropout in [0, 1]")
        self.period_us = max(1, round(1e6 / rate))
        self.noise = noise
        self.latency_us = round(latency * 1e6)
        self.dropout = dropout
        self._rng = np.random.default_rng(seed + 0x6D6F)
        self._codec = new_codec(src_system=1, src_component=197)
        self._queue: list[tuple[int, bytes]] = []
        self._next_us: int | None = None
        self._sock: socket.socket | None = None
        self.stats = {"sampled": 0, "dropped": 0, "sent": 0, "send_errors": 0}

    def open(self) -> None:
        if self._sock is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            self._sock = s

    def close(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            with contextlib.suppress(OSError):
                s.close()

    def next_due_us(self) -> int | None:
        due = [t for t in (self._next_us, self._queue[0][0] if self._queue else None) if t is not None]
        return min(due) if due else None

    def step(self, now: int, truth: PlantState) -> None:
        if self._next_us is None:
            self._next_us = now
        if now >= self._next_us:  # one pose per turn: after a stall the missed ones are skipped, not repeated
            self.stats["sampled"] += 1
            pos = truth.position
            if self.noise > 0.0:
                d = self._rng.standard_normal(3) * self.noise
                pos = (pos[0] + float(d[0]), pos[1] + float(d[1]), pos[2] + float(d[2]))
            if self.dropout > 0.0 and float(self._rng.random()) < self.dropout:
                self.stats["dropped"] += 1
            else:
                data = encode_odometry(self._codec, now, pos, truth.attitude, truth.velocity,
                                       self.noise if self.noise > 0.0 else 0.001)
                self._queue.append((now + self.latency_us, data))
            nxt = self._next_us + self.period_us
            self._next_us = nxt if nxt > now else now + self.period_us
        while self._queue and self._queue[0][0] <= now:
            _, data = self._queue.pop(0)
            if self._sock is None:
                continue
            try:
                self._sock.sendto(data, (self.conn.host, self.conn.port))
                self.stats["sent"] += 1
            except OSError:
                self.stats["send_errors"] += 1


class ArdroneServer(ThreadedServer):
    """An emulated AR.Drone on UDP. Ports 0 pick free ephemeral ports (read them back after start).

    Parameters
    ----------
    host, at_port, navdata_port:
        Where to bind (default 127.0.0.1:5556 / :5554).
    plant_params:
        :class:`LinearPlantParams` or :class:`NonlinearParams` (must match ``plant``); default from
        configs/paper.toml + configs/sitl.toml (+ configs/ardrone2_physics.toml for the nonlinear plant).
    seed:
        Seed of the plant's noise and turbulence.
    realtime:
        True: firmware time is the monotonic clock. False: time stands still except for
        :meth:`advance_clock` (the sockets are still served), for deterministic tests.
    firmware:
        :class:`FirmwareConfig` (watchdog timings, battery...); default from configs/sitl.toml.
    plant:
        ``"linear"`` (the identified TFs, default) or ``"nonlinear"`` (the 6-DOF physics plant).
    impair:
        Link impairments (:mod:`sitl.impair`, e.g. ``"loss=0.1,delay=20ms,jitter=10ms"``) applied to
        every datagram in both directions: AT commands and navdata requests on their way in, navdata
        on its way out. Seeded by ``impair_seed`` (default ``seed``).
    mocap:
        A :class:`MocapSender` run on the server's loop (the true pose as ODOMETRY), or None.
    video:
        Serve the cameras on TCP ``video_port`` (default 5555; 0 = ephemeral, read :attr:`video_address`):
        the front or bottom camera (``video:video_channel``) rendered from the true pose, H.264 in PaVE
        frames, on its own thread (:mod:`sitl.camera.stream`). Off by default.
    video_faults:
        :class:`sitl.camera.stream.VideoFaults` (or its text, ``"long_headers,garbage_start,truncate=60"``,
        ``"cover=4:1.5:bottom"``: the bottom camera covered from 4 s after the take-off command for 1.5 s).
    video_scene:
        The :class:`sitl.camera.render.Scene` to render (default: ``tags.toml`` in the room of ``sitl.toml``
        ``[video]``); ``video_cameras`` the camera models (default ``cameras.toml``); ``video_gop`` frames
        between IDRs (default ``[video]`` ``gop``, 30).
    sitl_config:
        The ``sitl.toml`` whose ``[video]`` table gives the room and the GOP (the command line's ``--sitl``;
        default the user's or the shipped one, :func:`sitl.config.config_path`).
    video_latency:
        [s] the camera's delay: each frame is sent this long after its pose (0, the default: as soon as it is
        rendered and encoded, about 5 ms; the AR.Drone 2.0's is about 0.075 s, what ``tags://bottom`` assumes).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        at_port: int = 5556,
        navdata_port: int = 5554,
        plant_params: LinearPlantParams | NonlinearParams | None = None,
        seed: int = 0,
        realtime: bool = True,
        firmware: FirmwareConfig | None = None,
        plant: str = "linear",
        impair: ImpairSpec | str | None = None,
        impair_seed: int | None = None,
        truth_log: str | Path | None = None,
        velocity_bias: tuple[float, float] | None = None,
        mocap: MocapSender | None = None,
        video: bool = False,
        video_port: int = VIDEO_PORT,
        video_faults: VideoFaults | str | None = None,
        video_scene: Scene | None = None,
        video_cameras: dict[str, CameraModel] | None = None,
        video_gop: int | None = None,
        video_latency: float = 0.0,
        sitl_config: str | Path | None = None,
    ) -> None:
        if plant not in PLANTS:
            raise ValueError(f"plant {plant!r} not one of {PLANTS}")
        default_params: LinearPlantParams | NonlinearParams | None = None
        default_fw: FirmwareConfig | None = None
        if plant_params is None or firmware is None:
            default_params, default_fw = default_plant_params() if plant == "linear" else default_nonlinear_params()
        params = plant_params if plant_params is not None else default_params
        model: SitlPlant
        if plant == "linear":
            if not isinstance(params, LinearPlantParams):
                raise TypeError("plant='linear' needs LinearPlantParams")
            model = LinearPlant(params, seed=seed)
        else:
            if not isinstance(params, NonlinearParams):
                raise TypeError("plant='nonlinear' needs NonlinearParams")
            model = NonlinearPlant(params, seed=seed)
        self.host = host
        self.plant_kind = plant
        """``"linear"`` or ``"nonlinear"``."""
        self._want = (at_port, navdata_port)
        fw_cfg = firmware or default_fw
        if velocity_bias is not None:
            fw_cfg = replace(fw_cfg or FirmwareConfig(), velocity_bias_x=float(velocity_bias[0]),
                             velocity_bias_y=float(velocity_bias[1]))
        self.firmware = Firmware(model, fw_cfg)
        self.lock = threading.RLock()
        """Hold it to touch :attr:`firmware` from another thread."""
        self.realtime = realtime
        self._clock: Callable[[], int] = _monotonic_us if realtime else _ManualClock()
        self._at: socket.socket | None = None
        self._nav: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._subscribers: OrderedDict[Address, int] = OrderedDict()
        self.navdata_enabled = True
        """Set False to stop sending navdata (emulates a link loss drone -> client)."""
        spec = ImpairSpec.parse(impair) if isinstance(impair, str) else impair
        self.impairment: LinkImpairment | None = (
            LinkImpairment(spec, seed if impair_seed is None else impair_seed)
            if spec is not None and not spec.clean else None)
        """What the link does to datagrams (None: a perfect link); its ``stats()`` count it."""
        self._stats = {
            "at_rx": 0,
            "at_malformed": 0,
            "wakeups": 0,
            "navdata_malformed": 0,
            "navdata_tx": 0,
            "send_errors": 0,
            "loop_errors": 0,
        }
        self.truth_log: TruthLogger | None = None
        """The ground-truth recorder (None without ``truth_log``)."""
        self._truth_path = None if truth_log is None else Path(truth_log)
        self._truth_meta = {"plant": plant, "seed": str(seed), "impair": "" if spec is None else str(spec),
                            "velocity_bias": f"{self.firmware.cfg.velocity_bias_x:g},"
                                             f"{self.firmware.cfg.velocity_bias_y:g}"}
        self._next_truth_us: int | None = None
        self._next_imp_us: int | None = None
        self._last_nav: tuple[int, int] | None = None  # (seq, send time us) of the last navdata sent
        self._last_phase = self.firmware.phase
        self._last_outages = 0
        self._last_subscribers = 0
        self.mocap = mocap
        """The mocap bridge (None without one); its ``stats`` count the poses."""
        self.video: VideoServer | None = None
        """The video port (None without ``video``); its ``stats`` count frames and clients."""
        if video:
            opts = video_options(sitl_config)
            if video_scene is None:
                room = Room.centred(tuple(opts.get("room_size", (8.0, 8.0, 3.0))),  # type: ignore[arg-type]
                                    tuple(opts.get("room_centre", (0.75, 0.75))))  # type: ignore[arg-type]
                video_scene = Scene(load_tags(), room, floor_m_per_px=float(opts.get("floor_m_per_px", 0.003)),
                                    seed=seed)
            faults = VideoFaults.parse(video_faults) if isinstance(video_faults, str) else video_faults
            self.video = VideoServer(video_scene, video_cameras or load_cameras(), self._video_sample, self._clock,
                                     host, video_port, gop=int(video_gop or opts.get("gop", 30)), faults=faults,
                                     record=self._video_record, seed=seed, latency=video_latency)

    # ---- lifecycle

    def start(self) -> ArdroneServer:
        """Bind both sockets and start the loop thread. Returns self."""
        if self._thread is not None:
            return self
        at = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        nav = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            at.bind((self.host, self._want[0]))
            nav.bind((self.host, self._want[1]))
        except OSError:
            at.close()
            nav.close()
            raise
        if self._truth_path is not None and self.truth_log is None:
            try:
                self.truth_log = TruthLogger(self._truth_path, metadata=self._truth_meta,
                                             video=self.video is not None)  # (re)written per start
            except OSError:
                at.close()
                nav.close()
                raise
        at.setblocking(False)
        nav.setblocking(False)
        if self.mocap is not None:
            self.mocap.open()
        if self.video is not None:
            try:
                self.video.start()
            except OSError:
                at.close()
                nav.close()
                raise
        self._at, self._nav = at, nav
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="ardrone-sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the loop and close the sockets. Idempotent, returns within about ``timeout`` s."""
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None and th is not threading.current_thread():
            th.join(timeout)
        for s in (self._at, self._nav):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._at = self._nav = None
        if self.video is not None:
            self.video.stop(timeout)
        if self.mocap is not None:
            self.mocap.close()
        tl, self.truth_log = self.truth_log, None
        if tl is not None:
            with self.lock:
                now = self._clock()
                if self.impairment is not None:
                    tl.impairment(now, self.impairment.stats(), final=True)
                result: dict[str, object] = {"stats": self._stats_locked()}
                if self.impairment is not None:
                    result["impairment"] = self.impairment.stats()
            tl.close(result)

    # ---- introspection

    @property
    def at_address(self) -> Address:
        """(host, port) of the AT socket (after :meth:`start`)."""
        if self._at is None:
            raise RuntimeError("server not started")
        h, p = self._at.getsockname()[:2]
        return str(h), int(p)

    @property
    def navdata_address(self) -> Address:
        """(host, port) of the navdata socket (after :meth:`start`)."""
        if self._nav is None:
            raise RuntimeError("server not started")
        h, p = self._nav.getsockname()[:2]
        return str(h), int(p)

    @property
    def video_address(self) -> Address:
        """(host, port) of the TCP video socket (after :meth:`start`, with ``video=True``)."""
        if self.video is None:
            raise RuntimeError("no video: ArdroneServer(video=True)")
        return self.video.address

    def _video_sample(self) -> VideoSample:
        """The pose and ``video:`` settings for one frame (video thread; the lock only to copy them)."""
        with self.lock:
            fw = self.firmware
            tr = fw.truth()
            return VideoSample(self._clock(), tr.position, tr.attitude, fw.video_channel, fw.codec_fps, fw.bitrate,
                               fw.airborne)

    def _video_record(self, doc: Mapping[str, Any]) -> None:
        tl = self.truth_log
        if tl is None:
            return
        with self.lock:
            if "event" in doc:
                tl.event(self._clock(), str(doc["event"]), str(doc["detail"]))
            else:
                tl.video(int(doc["t_us"]), str(doc["camera"]), int(doc["frame_number"]), int(doc["timestamp_ms"]),
                         str(doc["frame_type"]), int(doc["bytes"]), int(doc["render_us"]), int(doc["encode_us"]),
                         int(doc["clients"]))

    @property
    def stats(self) -> dict[str, int]:
        """Counters (a copy): datagrams received/sent, malformed ones, send errors; plus the
        session's accepted/rejected AT command counts."""
        with self.lock:
            return self._stats_locked()

    def _stats_locked(self) -> dict[str, int]:
        out = dict(self._stats)
        out["at_commands"] = self.firmware.session.commands_accepted
        out["at_rejected"] = self.firmware.session.commands_rejected
        out["at_malformed_commands"] = self.firmware.session.malformed
        return out

    @property
    def subscribers(self) -> list[Address]:
        with self.lock:
            return list(self._subscribers)

    def truth(self) -> PlantState:
        """The plant's noise-free state (flightctl frame, SI), thread-safe."""
        with self.lock:
            return self.firmware.truth()

    def now_us(self) -> int:
        return self._clock()

    def advance_clock(self, dt_s: float) -> None:
        """Advance the manual clock (``realtime=False`` only)."""
        if not isinstance(self._clock, _ManualClock):
            raise RuntimeError("advance_clock needs realtime=False")
        with self.lock:
            self._clock.now_us += round(dt_s * 1e6)
            self.firmware.advance(self._clock.now_us)

    def impairment_stats(self) -> dict[str, object] | None:
        """What the impairment did (``up`` = AT commands and navdata requests, ``down`` = navdata),
        or None on a perfect link."""
        with self.lock:
            return None if self.impairment is None else self.impairment.stats()

    def send_raw_navdata(self, data: bytes) -> None:
        """Send ``data`` from the navdata socket to every subscriber (fault injection in tests)."""
        with self.lock:
            for addr in list(self._subscribers):
                self._sendto(data, addr)

    # ---- loop

    def _run(self) -> None:
        at, nav = self._at, self._nav
        assert at is not None and nav is not None
        while not self._stop.is_set():
            try:
                timeout = _LOOP_S
                with self.lock:
                    nxt = self.firmware.next_navdata_us
                    if self.impairment is not None:
                        due = self.impairment.next_due_us()
                        nxt = due if nxt is None else nxt if due is None else min(nxt, due)
                    if self._next_truth_us is not None:
                        nxt = self._next_truth_us if nxt is None else min(nxt, self._next_truth_us)
                    mdue = self.mocap.next_due_us() if self.mocap is not None else None
                    if mdue is not None:
                        nxt = mdue if nxt is None else min(nxt, mdue)
                    if nxt is not None and self.realtime:
                        timeout = min(timeout, max(0.0, (nxt - self._clock()) / 1e6))
                try:
                    readable, _, _ = select.select([at, nav], [], [], timeout)
                except (OSError, ValueError):
                    if self._stop.is_set():
                        return
                    raise
                for sock in readable:
                    self._drain(sock, is_at=sock is at)
                with self.lock:
                    now = self._clock()
                    imp = self.impairment
                    if imp is not None:
                        for is_at, data, addr in imp.up.due(now):
                            self._receive(is_at, data, addr, now)
                    self.firmware.advance(now)
                    pkt = self.firmware.navdata(now)
                    if pkt is not None and self.navdata_enabled:
                        self._last_nav = (self.firmware.session.navdata_sequence, now)
                        if self.truth_log is not None:
                            self.truth_log.navdata(now, self._last_nav[0], self.firmware.time_us,
                                                   len(self._subscribers))
                        for addr in list(self._subscribers):
                            self._stats["navdata_tx"] += 1
                            if imp is None:
                                self._sendto(pkt, addr)
                            else:
                                imp.down.submit((pkt, addr), now)
                    if imp is not None:
                        for data, addr in imp.down.due(now):
                            self._sendto(data, addr)
                    if self.truth_log is not None:
                        self._record_truth(now)
                    if self.mocap is not None:
                        self.mocap.step(now, self.firmware.truth())
            except Exception:  # noqa: BLE001 - the loop must survive anything a peer causes
                if self._stop.is_set():
                    return
                self._stats["loop_errors"] += 1
                time.sleep(_LOOP_S)

    def _record_truth(self, now: int) -> None:
        """The truth log's share of a loop turn (under :attr:`lock`): the 100 Hz sample when due, the
        impairment counts each second, firmware phase changes, outages and new subscribers."""
        tl = self.truth_log
        assert tl is not None
        fw = self.firmware
        if fw.phase is not self._last_phase:
            tl.event(now, "phase", f"{self._last_phase.value} -> {fw.phase.value}")
            self._last_phase = fw.phase
        n_sub = len(self._subscribers)
        if n_sub != self._last_subscribers:
            tl.event(now, "subscribers", f"{n_sub} navdata subscriber(s)")
            self._last_subscribers = n_sub
        imp = self.impairment
        if imp is not None and imp.outages.count != self._last_outages:
            self._last_outages = imp.outages.count
            tl.event(now, "outage", f"link outage {self._last_outages} began ({imp.spec.outage_s:g} s)")
        if self._next_truth_us is None:
            self._next_truth_us = now
            self._next_imp_us = now + TRUTH_IMPAIRMENT_PERIOD_US
        if now >= self._next_truth_us:
            nav = self._last_nav
            t_plant = fw.time_us if fw.time_us is not None else now
            tl.truth(t_plant, fw.truth(), fw.inputs, fw.phase.value, None if nav is None else nav[0],
                     None if nav is None else nav[1], motors=fw.airborne)
            nxt = self._next_truth_us + TRUTH_PERIOD_US
            self._next_truth_us = nxt if nxt > now else now + TRUTH_PERIOD_US
        if imp is not None and self._next_imp_us is not None and now >= self._next_imp_us:
            tl.impairment(now, imp.stats())
            self._next_imp_us = now + TRUTH_IMPAIRMENT_PERIOD_US

    def _drain(self, sock: socket.socket, *, is_at: bool) -> None:
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(4096)
            except BlockingIOError:
                return
            except OSError as exc:  # e.g. ECONNREFUSED from a stale ICMP error: ignore
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return
                continue
            with self.lock:
                now = self._clock()
                a = (str(addr[0]), int(addr[1]))
                if self.impairment is None:
                    self._receive(is_at, data, a, now)
                else:
                    self.impairment.up.submit((is_at, data, a), now)
                    for due_at, due_data, due_addr in self.impairment.up.due(now):
                        self._receive(due_at, due_data, due_addr, now)

    def _receive(self, is_at: bool, data: bytes, addr: Address, now: int) -> None:
        """A datagram that reached the drone (after the impairment, if any). Under :attr:`lock`."""
        if is_at:
            self._stats["at_rx"] += 1
            before = self.firmware.session.malformed
            self.firmware.receive_at(data, now)
            if self.firmware.session.malformed != before:
                self._stats["at_malformed"] += 1
        elif len(data) > MAX_WAKEUP:
            self._stats["navdata_malformed"] += 1
        else:
            self._stats["wakeups"] += 1
            self._subscribers.pop(addr, None)
            self._subscribers[addr] = now
            while len(self._subscribers) > MAX_SUBSCRIBERS:
                self._subscribers.popitem(last=False)
            self.firmware.receive_wakeup(data, now)

    def _sendto(self, data: bytes, addr: Address) -> None:
        nav = self._nav
        if nav is None:
            return
        try:
            nav.sendto(data, addr)
        except OSError:
            self._stats["send_errors"] += 1


# ---- command line


def parse_velocity_bias(text: str) -> tuple[float, float]:
    """``"0.03,-0.01"`` -> (0.03, -0.01) [m/s]; ValueError unless two finite numbers."""
    parts = [p.strip() for p in text.split(",")]
    try:
        vx, vy = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--velocity-bias {text!r}: give VX,VY in m/s, e.g. 0.03,0") from None
    if not (math.isfinite(vx) and math.isfinite(vy)):
        raise ValueError(f"--velocity-bias {text!r}: values must be finite")
    spec = FIRMWARE_SPECS["velocity_bias_x"]  # the firmware's own range, the same for y
    if not (spec.lo <= vx <= spec.hi and spec.lo <= vy <= spec.hi):
        raise ValueError(f"--velocity-bias {text!r}: each of VX,VY in [{spec.lo:g}, {spec.hi:g}] m/s")
    return vx, vy


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sitl.server --ardrone ...``: serve until SIGINT/SIGTERM, then exit 0."""
    ap = SitlArgumentParser(prog="python -m sitl.server", description="flightctl SITL: emulated AR.Drone 2.0")
    ap.add_argument("--ardrone", action="store_true", help="serve the AR.Drone AT/navdata protocol (the default)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--at-port", type=int, default=5556)
    ap.add_argument("--navdata-port", type=int, default=5554)
    ap.add_argument("--full", action="store_true", help="extra option blocks in full-mode navdata")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper", default=None, help="model file (default configs/paper.toml)")
    ap.add_argument("--sitl", default=None, help="plant/firmware options (default configs/sitl.toml)")
    ap.add_argument("--plant", choices=PLANTS, default="linear",
                    help="linear: the identified TFs (default); nonlinear: the 6-DOF physics plant")
    ap.add_argument("--physics", default=None, help="nonlinear plant physics (default configs/ardrone2_physics.toml)")
    ap.add_argument("--impair", metavar="SPEC", default=None,
                    help="seeded link impairments in both directions, e.g. loss=0.1,delay=20ms,jitter=10ms,"
                         "dup=0.01,burst=4,outage=0.3s/5s (see sitl/impair.py)")
    ap.add_argument("--truth-log", metavar="F.mcap", default=None,
                    help="write the ground truth (100 Hz true state, navdata sequence, impairment counts) to F.mcap")
    ap.add_argument("--velocity-bias", metavar="VX,VY", default=None,
                    help="optical-flow velocity bias [m/s] added to the navdata velocities while airborne, "
                         "body frame (x forward, y left), e.g. 0.03,0")
    ap.add_argument("--mocap", metavar="CONNSTR", default=None,
                    help="send the true pose as MAVLink ODOMETRY to CONNSTR (udpout:HOST:PORT), like a mocap bridge")
    ap.add_argument("--mocap-rate", type=float, default=100.0, help="--mocap: poses per second (100)")
    ap.add_argument("--mocap-noise", type=float, default=0.0, help="--mocap: position noise std [m] (0)")
    ap.add_argument("--mocap-latency", type=float, default=0.0, help="--mocap: measuring-to-sending delay [s] (0)")
    ap.add_argument("--mocap-dropout", type=float, default=0.0, help="--mocap: probability a pose is not sent (0)")
    ap.add_argument("--video", action="store_true",
                    help="serve the front/bottom camera as H.264 in PaVE frames on TCP --video-port (docs/cameras.md)")
    ap.add_argument("--video-port", type=int, default=None,
                    help="--video: TCP port (default sitl.toml [video] port, 5555; 0 = any free port)")
    ap.add_argument("--video-faults", metavar="LIST", default=None,
                    help="--video: stream faults for client tests, e.g. garbage_start,partial_header,long_headers,"
                         "truncate=60,corrupt=15,cover=START:SECONDS[:CAMERA] (the lens covered START s after "
                         "the take-off)")
    ap.add_argument("--video-latency", type=float, default=None, metavar="S",
                    help="--video: send each frame S seconds after its pose (default sitl.toml [video] latency, "
                         "0.075: about the drone's; 0: as soon as encoded)")
    args = ap.parse_args(list(argv) if argv is not None else None)
    faults: VideoFaults | None = None
    if args.video_faults is not None:
        if not args.video:
            ap.error("--video-faults needs --video")
        try:
            faults = VideoFaults.parse(args.video_faults)
        except ValueError as exc:
            ap.error(str(exc))
    if args.video_port is not None and not args.video:
        ap.error("--video-port needs --video")
    if args.video_latency is not None and not args.video:
        ap.error("--video-latency needs --video")
    if args.video_latency is not None and not 0.0 <= args.video_latency <= 1.0:
        ap.error(f"--video-latency {args.video_latency:g}: want a number in [0, 1] s")
    try:
        impair = ImpairSpec.parse(args.impair) if args.impair else None
    except ValueError as exc:
        ap.error(str(exc))
    bias: tuple[float, float] | None = None
    if args.velocity_bias is not None:
        try:
            bias = parse_velocity_bias(args.velocity_bias)
        except ValueError as exc:
            ap.error(str(exc))

    mocap: MocapSender | None = None
    if args.mocap:
        try:
            mocap = MocapSender(args.mocap, args.mocap_rate, args.mocap_noise, args.mocap_latency,
                                args.mocap_dropout, seed=args.seed)
        except ValueError as exc:
            ap.error(str(exc))

    params: LinearPlantParams | NonlinearParams
    try:
        if args.plant == "linear":
            params, fw = default_plant_params(args.paper, args.sitl)
        else:
            params, fw = default_nonlinear_params(args.paper, args.sitl, args.physics)
    except (ValueError, OSError) as exc:  # a bad or missing config file: one line naming file and key
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    if args.full:
        fw = FirmwareConfig(**{**{f: getattr(fw, f) for f in fw.__dataclass_fields__}, "full_options": True})
    try:
        video_port = args.video_port if args.video_port is not None else int(
            video_options(args.sitl).get("port", VIDEO_PORT))
        server = ArdroneServer(args.host, args.at_port, args.navdata_port, params, seed=args.seed, firmware=fw,
                               plant=args.plant, impair=impair, truth_log=args.truth_log, velocity_bias=bias,
                               mocap=mocap, video=args.video, video_port=video_port, video_faults=faults,
                               video_latency=args.video_latency if args.video_latency is not None else float(
                                   video_options(args.sitl).get("latency", VIDEO_LATENCY_S)),
                               sitl_config=args.sitl)
    except (ValueError, OSError) as exc:  # a bad cameras.toml / tags.toml: one line naming file and key
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            server.start()
        except (OSError, OverflowError) as exc:  # a port in use or out of range: one line, not a traceback
            print(f"sitl: cannot bind {args.host} AT {args.at_port} navdata {args.navdata_port}: {exc}",
                  file=sys.stderr)
            return 2
        at, nav = server.at_address, server.navdata_address
        print(f"sitl: AR.Drone on {at[0]} AT {at[1]} navdata {nav[1]}, {args.plant} plant"
              + (f", link impaired: {impair}" if impair is not None else "")
              + (f", velocity bias {bias[0]:g},{bias[1]:g} m/s" if bias is not None else "")
              + (f", truth log {args.truth_log}" if args.truth_log else "")
              + (f", mocap ODOMETRY to {args.mocap}" if mocap is not None else "")
              + (f", video on TCP {server.video_address[1]}" if server.video is not None else "")
              + (f" (faults {faults})" if faults is not None else "") + " (Ctrl-C to stop)",
              file=sys.stderr, flush=True)
        while not done.wait(0.2):
            pass
    finally:
        server.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print(f"sitl: stopped {server.stats}", file=sys.stderr, flush=True)
    if mocap is not None:
        print(f"sitl: mocap {mocap.stats}", file=sys.stderr, flush=True)
    if server.video is not None:
        print(f"sitl: video {server.video.stats}", file=sys.stderr, flush=True)
    if server.impairment is not None:
        print(f"sitl: impairment {server.impairment_stats()}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
