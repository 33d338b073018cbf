"""``flightctl fly``: the one loop over a real link, paced by the wall clock, with the flight state
machine and failsafes of :mod:`flightctl.runtime.flight`."""

from __future__ import annotations

import contextlib
import gc
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import urlsplit

import numpy as np

from flightctl.config import (
    ConfigError,
    Section,
    blame_overrides,
    check_paper_overrides,
    config_file,
    paper_config,
    paper_data,
    paper_path,
)
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.links import LinkError, Transport, open_link
from flightctl.messages import HOVER_COMMAND, FlightState, Severity
from flightctl.metrics import TrackingAccumulator
from flightctl.mission import load_mission, mission_path
from flightctl.runtime.clock import Clock, WallClock
from flightctl.runtime.flight import LAND_REPEAT_S, FlightConfig, FlightSupervisor, read_flight_config
from flightctl.runtime.loop import Budgets, Loop, StepRecord
from flightctl.runtime.realtime import Scheduling, realtime_thread
from flightctl.scenario import deep_merge


def _inproc_options(T: float) -> dict[str, Any]:
    from sitl.plant.linear import LinearPlant, params_from_data

    plant = LinearPlant(params_from_data(paper_data()), seed=0)
    plant.reset((0.0, 0.0, 0.0))
    return {"plant": plant, "period": T, "flying": False}


SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval during a flight [s] (CPython's default is 5 ms): the
longest the loop waits for the GIL held by another thread of ours (the log writer)."""


@contextlib.contextmanager
def steady_interpreter() -> Iterator[None]:
    """Keep the interpreter from stalling the loop for the flight, and restore it afterwards.

    * Everything built before the flight (modules, configs, the controller's matrices, the link)
      is collected once and frozen (:func:`gc.freeze`), so a collection during the flight scans
      only what the flight itself allocates: no pause grows with the size of the process.
    * The thread switch interval drops to :data:`SWITCH_INTERVAL_S`, so the log writer thread
      hands the GIL back to the loop within half a millisecond instead of five.
    """
    old = sys.getswitchinterval()
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(old)
        gc.unfreeze()


class FlightAborted(BaseException):
    """A signal (Ctrl-C, SIGTERM, SIGHUP) before the flight began: ``fly`` ends at once, nothing was
    commanded. ``signum``: the signal; the exit status is 128 + signum, as a shell reports it."""

    def __init__(self, signum: int, when: str) -> None:
        self.signum = signum
        super().__init__(f"stopped by {signal.Signals(signum).name} {when}: nothing was commanded")


STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
"""The signals that end a flight: each lands it (before the start: ends ``fly`` at once)."""


class _Signals:
    """The stop signals for one ``fly``: before the supervisor started, a signal raises
    :class:`FlightAborted` wherever the program is (building the controller, opening the link, waiting
    for the vehicle); after, the first asks the supervisor to land and a second one is told that the
    landing goes on (only a kill stops the motors)."""

    def __init__(self, status: TextIO | None) -> None:
        self.status = status
        self.sup: FlightSupervisor | None = None
        self.stage = "during start-up"
        self._old: dict[int, Any] = {}

    def install(self) -> None:
        for sig in STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, self._on_signal)

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        sup = self.sup
        if sup is None:
            raise FlightAborted(signum, self.stage)
        name = signal.Signals(signum).name
        if sup.stop_requested:
            if self.status is not None:
                self.status.write(f"\n{name}: still landing; kill from the ground station to stop the motors\n")
                self.status.flush()
            return
        sup.request_stop(f"signal {name}")


def _land_before_close(link: Transport, sup: FlightSupervisor, clk: Clock, fc: FlightConfig, loop: Loop) -> None:
    """After an error in the loop, before the link closes: command land on the link itself (the loop
    is not trusted any more), again every LAND_REPEAT_S, the hover command in between, until the vehicle
    reports landed or ``land_wait`` has passed. A link that fails three times in a row is left to the
    vehicle's own link-loss failsafe."""
    if sup.state in (FlightState.LANDED, FlightState.EMERGENCY) or not link.is_open:
        return
    t_end = clk.now() + fc.land_wait
    next_land, failures = clk.now(), 0
    loop.event("failsafe", "error: landing on the link before it closes")
    while clk.now() < t_end and failures < 3:
        try:
            if clk.now() >= next_land:
                link.land()
                next_land = clk.now() + LAND_REPEAT_S
            state = link.read_state(0.0)
            if state is not None and state.landed:
                loop.event("state", f"{sup.state.value} -> LANDED (touch-down after an error)")
                sup.state = FlightState.LANDED
                return
            link.send(HOVER_COMMAND)
            failures = 0
        except Exception as exc:  # noqa: BLE001 - the link failing too: keep trying, bounded
            failures += 1
            loop.event("link_error", f"landing after an error: {type(exc).__name__}: {exc}")
        clk.wait_next()
    loop.event("land_wait", "closing after an error without a confirmed touch-down")


LinkFactory = Callable[..., Transport]
"""``(uri, **options) -> Transport`` (a :class:`Transport` subclass is one)."""


def run_fly(link: str | Transport, mission: str | Path | None, rate: float | None = None, controller: str = "hybrid",
            flight_cfg: FlightConfig | None = None, max_duration: float = 600.0, status: TextIO | None = None,
            link_options: dict[str, Any] | None = None, clock: Clock | None = None,
            install_signals: bool = True, log: str | Path | None = None,
            gcs: str | None = None, stop: Any = None, mavlink_key: str | Path | None = None,
            log_raw: bool = False, link_factory: LinkFactory | None = None,
            overrides: dict[str, Any] | None = None, live: str | Any = None,
            position: str | Any = None, video: str | None = None) -> dict[str, Any]:
    """Fly ``mission`` over ``link``; returns the fly JSON (sim keys + link, final_state, events).

    ``link``: a URI, built through the link registry (or by ``link_factory`` with the options
    ``run_fly`` derives from the URI: the in-process plant, the loop period, the signing key); or a
    :class:`Transport` built by the caller (not yet open; no ``link_options``). Either way ``run_fly``
    opens and closes it. ``overrides``: ``paper.toml`` keys to change for this flight (``fly --set``),
    checked like the sim's. ``position``: an external position source (``fly --position``), a URI of
    the position registry (``mavlink://udpin:127.0.0.1:14560``) or a built (not yet open)
    :class:`~flightctl.position.PositionSource`: its fixes are fused in the estimator each period (their
    age from the message's own time), and its health is ``position_health`` in the JSON.

    ``video``: the camera the link streams (``front``/``bottom``, ``fly --video``; ardrone:// only, another
    link refuses it naming itself). A ``tags://CAMERA`` position source implies that camera (the AR.Drone
    streams one camera at a time: another ``video`` is refused). Once the link is open its
    :attr:`~flightctl.links.base.Transport.video` feed goes to the log, the live view and the position
    source (each that takes video), and its counters are ``link_health.video`` in the JSON.

    ``live``: serve the flight over the Foxglove WebSocket protocol: an address ``HOST:PORT``, or a
    :class:`~flightctl.logs.live.LivePublisher` built by the caller; ``run_fly`` closes it.
    ``stop``: called after every period; True asks the flight to end (land). ``install_signals``:
    SIGINT, SIGTERM and SIGHUP end the flight (see :class:`FlightAborted`).
    """
    signals = _Signals(status)
    if install_signals:
        signals.install()  # first: a Ctrl-C while the controller is built ends fly at once
    try:
        req = FlyRequest(link, mission, rate, controller, flight_cfg, max_duration, status, link_options, clock,
                         log, gcs, stop, mavlink_key, log_raw, link_factory, overrides, live, position, video)
        return FlightSession(req, signals).run()
    finally:
        signals.restore()


@dataclass(frozen=True)
class FlyRequest:
    """What :func:`run_fly` was asked for (its parameters, as one value)."""

    link: str | Transport
    mission: str | Path | None
    rate: float | None
    controller: str
    flight_cfg: FlightConfig | None
    max_duration: float
    status: TextIO | None
    link_options: dict[str, Any] | None
    clock: Clock | None
    log: str | Path | None
    gcs: str | None
    stop: Any
    mavlink_key: str | Path | None
    log_raw: bool
    link_factory: LinkFactory | None
    overrides: dict[str, Any] | None
    live: str | Any
    position: str | Any
    video: str | None = None


class FlightSession:
    """One flight: its parts built in order (controller, link, supervisor, log, live view), opened in
    order (position source, link, loop, ground-station bridge), flown, and released in the reverse
    order whatever happens: the bridge, then the link (after the vehicle has landed, or was handed to
    its own failsafe), the position source, the live view and the log. :meth:`run` returns the fly JSON.
    """

    def __init__(self, req: FlyRequest, signals: _Signals) -> None:
        self.req, self.signals = req, signals
        self.fc = fc = req.flight_cfg or read_flight_config()
        self.hz = req.rate or fc.rate_hz
        self.T = T = 1.0 / self.hz
        self.paper, self.ap_cfg, self.autopilot = _controller(req.controller, req.overrides, T)
        self.video = _video_camera(req)
        self.link, self.link_uri, self.key = _make_link(req, T, self.video)
        self.source: Any = None
        if req.position is not None:
            from flightctl.position import open_position

            self.source = open_position(req.position) if isinstance(req.position, str) else req.position
            self.autopilot.attach_position()
        self.mission = load_mission(req.mission) if req.mission is not None else None
        self.sup = FlightSupervisor(fc, self.mission, autonomous_takeoff=self.link.autonomous_takeoff,
                                    gcs_mode=req.gcs is not None and self.mission is None,
                                    kill_confirm_s=self.link.kill_confirm_s)
        self.clk = req.clock or WallClock(T)
        self.budgets = {"read": fc.budget_read_us, "estimate": fc.budget_estimate_us,
                        "control": fc.budget_control_us, "send": fc.budget_send_us}
        # the tracking metrics of the mission, accumulated step by step: the process holds no per-step
        # history however long it flies (the MCAP log has every step)
        self.tracking = TrackingAccumulator(T)
        self.logger = self._make_logger()
        self.publisher = self._make_publisher()
        for helper in (self.logger, self.publisher):  # an error in their threads: land (docs/safety.md)
            if helper is not None:
                helper.on_error = self.sup.request_stop
        if req.status is not None:
            self.sup.listeners.append(self._tell)
        self.loop: Loop | None = None
        self.bridge: Any = None
        self.scheduling: Scheduling | None = None
        self.feed_state: dict[str, Any] = {}  # _feed_position's: the next health event's time, the last fix
        self.t_start = time.monotonic()

    # -- the parts ---------------------------------------------------------------------------------
    def _make_logger(self) -> Any:
        req = self.req
        if req.log is None:
            return None
        from flightctl.logs.writer import McapLogger, run_metadata

        attach = {"paper.toml": paper_path().read_bytes(), "flight.toml": config_file("flight.toml").read_bytes()}
        if self.mission is not None and req.mission is not None:
            attach[mission_path(req.mission).name] = mission_path(req.mission).read_bytes()
        meta = run_metadata("", self.ap_cfg.controller, self.ap_cfg.T, self.link_uri, 0, self.paper.raw())
        return McapLogger(req.log, metadata=meta, attachments=attach, period_s=self.T, raw=req.log_raw,
                          fuzzy_gain=self.ap_cfg.fuzzy_scaling.gain, budgets=self.budgets)

    def _make_publisher(self) -> Any:
        req = self.req
        if req.live is None:
            return None
        from flightctl.logs.live import LivePublisher

        publisher = req.live if isinstance(req.live, LivePublisher) else LivePublisher(
            req.live, budgets=self.budgets, period_s=self.T, fuzzy_gain=self.ap_cfg.fuzzy_scaling.gain)
        if req.status is not None:
            req.status.write(f"live on {publisher.url} (Foxglove WebSocket protocol)\n")
        return publisher

    def _tell(self, severity: Severity, text: str) -> None:
        """A notice of the supervisor (a failsafe, a refusal) on the terminal, on a line of its own."""
        assert self.req.status is not None
        self.req.status.write(("\n" if _is_tty(self.req.status) else "") + f"{severity.name}: {text}\n")

    def _record(self, rec: StepRecord) -> None:
        if self.logger is not None:
            self.logger.on_step(rec)
        if self.publisher is not None:
            self.publisher.on_step(rec)
        if self.sup.state == FlightState.MISSION and rec.measured is not None:
            tr, sp = rec.truth, rec.setpoint
            self.tracking.add(rec.t, (sp.x, sp.y, sp.z), tr.position if tr is not None else rec.measured.position)

    # -- the flight --------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        try:
            if self.source is not None:
                self.source.open()
            self.signals.stage = "while the link opened"
            try:
                self.link.open()
                self._attach_video()
                loop = self._open_loop()
                try:
                    self._fly(loop)
                except Exception as exc:
                    loop.event("error", f"{type(exc).__name__}: {exc}")
                    _land_before_close(self.link, self.sup, self.clk, self.fc, loop)
                    raise
                finally:
                    if self.bridge is not None:
                        self.bridge.close()  # also saves the signing state
                health = self.link.health()
            finally:
                self.link.close()
        except BaseException:
            if self.logger is not None:
                self.logger.close()
            if self.publisher is not None:
                self.publisher.close()
            raise
        finally:
            if self.source is not None:
                self.source.close()
            if self.req.status is not None and _is_tty(self.req.status):
                self.req.status.write("\n")  # end the status line rewritten in place
        return self._report(loop, health)

    def _attach_video(self) -> None:
        """The link's camera feed to its consumers, each that takes one (methods looked up, so a consumer
        without video is left as it is): the log (``record_video``), the live view (``publish_video``) and
        the position source (``attach_video``). Each subscribes with a bounded queue of its own: none of
        them can hold the link's video thread, nor the loop, up."""
        feed = getattr(self.link, "video", None)
        if feed is None:
            return
        for part, method in ((self.logger, "record_video"), (self.publisher, "publish_video"),
                             (self.source, "attach_video")):
            if part is not None and hasattr(part, method):
                getattr(part, method)(feed)

    def _open_loop(self) -> Loop:
        link, clk, sup = self.link, self.clk, self.sup
        fc = self.fc
        budgets = Budgets(fc.budget_read_us, fc.budget_estimate_us, fc.budget_control_us, fc.budget_send_us)
        # read_timeout 0: the clock paces the loop; a read never waits (the newest state, or none)
        self.loop = loop = Loop(link, self.autopilot, clk, sup, budgets, on_step=self._record, supervisor=sup,
                                read_timeout=0.0)
        # the vehicle's own limits bound the MPCs (before the ground station's parameters are read from them)
        video = link.health().video
        if video is not None:
            loop.event("video", f"{video.get('camera')} camera streaming from the link")
        limits = link.vehicle_limits
        changed = self.autopilot.fly_vehicle(limits)
        loop.event("vehicle_limits", "; ".join(changed) if changed
                   else f"none narrower than paper.toml (the link's: {limits.describe()})")
        if self.publisher is not None:
            self.publisher.attach(loop)
        if self.logger is not None:
            logger = self.logger
            logger.attach(loop)
            if self.req.log_raw:
                link.raw_hook = lambda direction, datagram: logger.raw_datagram(clk.now(), direction, datagram)
        if self.req.gcs is not None:
            from flightctl.gcs.bridge import GcsBridge

            self.bridge = GcsBridge(self.req.gcs, sup, self.autopilot, loop, signing_key=self.key,
                                    key_path=self.req.mavlink_key, position_source=self.source)
        if self.source is not None and self.autopilot.fusion is not None:
            sup.position_check = _position_check(self.source, self.autopilot,
                                                 on_ground=lambda: sup.state == FlightState.LANDED)
            # where the vehicle is (the pre-flight fence check, holds, fence, mission)
            sup.position_estimate = _fused_position(self.autopilot, self.feed_state)
            self.autopilot.fusion.clock = clk.now  # the fusion's history in the loop's time (a stall too)
            self.source.add_heading_listener(self.autopilot.set_heading_fixes)  # the source's yaw: the heading
        return loop

    def _fly(self, loop: Loop) -> None:
        """The periods of the flight, paced by the clock, until the supervisor is done; past
        ``max_duration`` a stop lands it through the loop, bounded by ``land_wait``."""
        clk, sup, req = self.clk, self.sup, self.req
        old_excepthook = threading.excepthook

        def thread_error(args: Any) -> None:  # an error in a helper thread (log writer, live view): land
            name = args.thread.name if args.thread is not None else "?"
            sup.request_stop(f"error in thread {name}: {args.exc_type.__name__}: {args.exc_value}")
            old_excepthook(args)

        with contextlib.ExitStack() as steady:
            if isinstance(clk, WallClock):
                steady.enter_context(steady_interpreter())
                # after the threads of the log, the live view and the links have started: they must
                # not inherit the loop's real-time priority
                helpers = [h.native_thread_id for h in (self.logger, self.publisher) if h is not None]
                if self.bridge is not None:
                    helpers += self.bridge.native_thread_ids  # its worker (MPC builds, key file) and signing store
                helpers += getattr(self.link, "helper_thread_ids", [])  # the link's own (the video thread)
                self.scheduling = steady.enter_context(realtime_thread(self.fc.realtime_priority, self.fc.cpu,
                                                                       helpers))
                if self.scheduling.reason:
                    loop.event("scheduling", self.scheduling.reason)
                clk.restart()  # the link open (bootstrap, configs) must not count as lateness
            threading.excepthook = thread_error
            steady.callback(setattr, threading, "excepthook", old_excepthook)
            sup.start(clk.now())
            self.signals.sup = sup  # from now on a signal lands the flight
            last_status = -math.inf
            # on a terminal one line rewritten in place; in a file or a pipe a line every few seconds
            on_tty = req.status is not None and _is_tty(req.status)
            every = STATUS_TTY_S if on_tty else STATUS_LOG_S
            while not sup.done and clk.now() < req.max_duration:
                rec = self._period(loop)
                if req.stop is not None and not sup.stop_requested and req.stop():
                    sup.request_stop("stop requested")
                if req.status is not None and clk.now() - last_status >= every:
                    last_status = clk.now()
                    line = status_line(sup, rec, loop)
                    req.status.write("\r" + line + " " * 4 if on_tty else line + "\n")
                    req.status.flush()
            if not sup.done:  # land through the loop, so links that act on the next send get it
                loop.event("timeout", f"flight exceeded {req.max_duration:.0f} s; landing")
                sup.request_stop("max duration")
                t_end = clk.now() + self.fc.land_wait + 1.0
                while not sup.done and clk.now() < t_end:
                    self._period(loop)

    def _period(self, loop: Loop) -> StepRecord:
        """One period: the position fixes in, the loop's step, the ground station's turn."""
        if self.source is not None:
            sup = self.sup
            sup.position_fixes += _feed_position(self.source, self.autopilot, loop, self.feed_state)
            fusion = self.autopilot.fusion
            sup.dead_reckoning = fusion is not None and fusion.in_dropout  # the position-lost failsafe's input
        rec = loop.step()
        if self.bridge is not None:
            self.bridge.step(self.clk.now())
        return rec

    def _report(self, loop: Loop, health: Any) -> dict[str, Any]:
        """The fly JSON; closes the live view and the log (which stores the JSON as its final record)."""
        sup, stats, clk = self.sup, loop.stats, self.clk
        ms = self.mission
        doc: dict[str, Any] = {
            "scenario": ms.name if ms is not None else None,
            "mission": ms.name if ms is not None else None,
            "controller": self.req.controller,
            "plant": "vehicle" if not self.link_uri.startswith("inproc:") else "linear",
            "seed": 0,
            "duration_s": round(time.monotonic() - self.t_start, 3) if isinstance(clk, WallClock) else clk.now(),
            "link": self.link_uri,
            "final_state": sup.state.value,
            "metrics": self.tracking.metrics(),
            "loop": {**stats.summary(), "rate_hz": self.hz, "send_errors": loop.send_errors,
                     "jitter_us": stats.jitter_us.summary(empty=0.0),
                     **({"scheduling": self.scheduling.as_dict()} if self.scheduling is not None else {})},
            "time_in_state_s": {k: round(v, 3) for k, v in sup.time_in_state.items() if v > 0},
            "failsafes": sup.failsafes,
            "events": stats.events.as_dicts(),
            "link_health": {"packets_rx": health.packets_rx, "packets_tx": health.packets_tx,
                            "malformed": health.malformed, "foreign": health.foreign, "stale": health.stale,
                            **({"video": health.video} if getattr(health, "video", None) is not None else {})},
        }
        if self.publisher is not None:
            from flightctl.logs.live import drop_event

            doc["loop"]["foxglove"] = self.publisher.close()
            drop = drop_event(doc["loop"]["foxglove"], clk.now())
            if drop is not None:
                doc["events"].append(drop)
        fusion = self.autopilot.fusion
        if self.source is not None and fusion is not None:
            doc["position_health"] = {**self.source.health(), **fusion.health()}
        if self.logger is not None:
            self.logger.close(final=doc)
            doc["log"] = str(self.req.log)
            if self.logger.error is not None:  # the log ends where it could be written
                doc["log_error"] = self.logger.error
        return doc


def _controller(controller: str, overrides: dict[str, Any] | None, T: float) -> tuple[Section, Any, Autopilot]:
    """paper.toml (with ``fly --set`` overrides, checked like the sim's), the autopilot's config and
    the autopilot, its FIS table precomputed (the paced loop never computes a lookup cell)."""
    paper = paper_config()
    if overrides:
        check_paper_overrides(overrides, "<overrides>")
        paper = Section(deep_merge(paper.raw(), overrides), paper_path())
    try:
        ap_cfg = read_autopilot_config(paper, controller, T=T)
    except ConfigError as exc:  # a value from fly --set is blamed on the command line, not on paper.toml
        raise blame_overrides(exc, (overrides, "<command line> --set")) from None
    autopilot = Autopilot(ap_cfg)
    autopilot.fis.precompute()
    return paper, ap_cfg, autopilot


VIDEO_SCHEMES = ("ardrone",)
"""The link schemes that stream a camera (``fly --video``)."""


def _video_camera(req: FlyRequest) -> str | None:
    """The camera the flight streams: ``req.video``, or the one a ``tags://CAMERA`` position source reads
    (which needs it); both, disagreeing: ValueError (the AR.Drone streams one camera at a time)."""
    from protocols.vision import CAMERAS

    video = req.video
    if video is not None and video not in CAMERAS:
        raise ConfigError("<command line>", "--video", f"{video!r}: want one of {', '.join(CAMERAS)}")
    pos = req.position
    needs: str | None = None
    if isinstance(pos, str):
        if pos.startswith("tags://"):
            needs = urlsplit(pos).hostname or None
    elif isinstance(camera := getattr(pos, "camera", None), str):  # a built source that reads a camera
        needs = camera
    if needs is None or needs not in CAMERAS:
        return video
    if video is not None and video != needs:
        raise ConfigError("<command line>", "--video",
                          f"{video} conflicts with --position {pos if isinstance(pos, str) else 'tags://' + needs}, "
                          f"which needs the {needs} camera: the AR.Drone streams one camera at a time")
    return needs


def _make_link(req: FlyRequest, T: float, video: str | None = None) -> tuple[Transport, str, bytes | None]:
    """The link (not yet open), its URI and the MAVLink signing key (``--mavlink-key``); ``video`` (a
    camera) goes to a link that streams one, another link refuses it (LinkError naming the link)."""
    link = req.link
    opts = dict(req.link_options or {})
    uri = link.uri if isinstance(link, Transport) else link
    if video is not None:
        scheme = uri.partition(":")[0]
        if scheme not in VIDEO_SCHEMES:
            raise LinkError(f"{uri}: --video {video}: the {scheme}:// link has no video (only "
                            f"{', '.join(s + '://' for s in VIDEO_SCHEMES)} streams a camera)")
        if isinstance(link, Transport):
            asked = getattr(getattr(link, "video_config", None), "camera", None)
            if asked != video:
                raise LinkError(f"{uri}: --video {video}: this link was built with video {asked!r}; build it "
                                f"with video={video!r}")
        else:
            opts["video"] = video
    key: bytes | None = None
    if req.mavlink_key is not None:
        from flightctl.signing import load_key

        key = load_key(req.mavlink_key)
        if uri.startswith("mavlink:"):
            opts.setdefault("key_file", str(req.mavlink_key))
    if isinstance(link, Transport):
        if req.link_options or req.link_factory is not None:
            raise ValueError("run_fly: link_options and link_factory are for a link given by URI")
        return link, uri, key
    if uri.startswith("inproc:") and "plant" not in opts:
        opts.update(_inproc_options(T))
    if uri.startswith("sitl:"):
        opts.setdefault("period", T)  # the SITL steps by the loop period (its default setup: ground, origin)
    return (req.link_factory or open_link)(uri, **opts), uri, key


POSITION_HEALTH_EVENT_S = 5.0
"""How often the position source's health is written as a ``position_health`` event [s]."""


def _fused_position(autopilot: Autopilot,
                    feed_state: dict[str, Any]) -> Callable[[], tuple[float, float, float] | None]:
    """The supervisor's ``position_estimate``: the autopilot's fused position once its estimate has started (the
    first controlled period), before that the source's last fix (``_feed_position`` keeps it: on the ground, for
    the pre-flight geofence check), None before a first fix."""

    def fused() -> tuple[float, float, float] | None:
        if autopilot.initialized:
            return autopilot.fused_position()
        fix: tuple[float, float, float] | None = feed_state.get("last_fix")
        return fix

    return fused


def _feed_position(source: Any, autopilot: Autopilot, loop: Loop, state: dict[str, Any]) -> int:
    """This period's fixes from ``source`` into the autopilot (age: now - the pose's local time), the
    fusion's events (dropout, recovery) into the loop's, and every few seconds the source's health.
    Returns how many fixes came."""
    fixes = source.poll()
    now = time.monotonic()
    autopilot.set_position_fixes([(f.position, f.sigma, now - f.t_local) for f in fixes])
    if fixes:
        state["last_fix"] = tuple(fixes[-1].position)
    fusion = autopilot.fusion
    if fusion is None:
        return len(fixes)
    for kind, detail in fusion.events:
        loop.event(kind, detail)
    fusion.events.clear()
    if now >= state.get("next_health", now):
        state["next_health"] = now + POSITION_HEALTH_EVENT_S
        h = source.health()
        age = h.get("age_p50_s")
        aged = f"age {age * 1e3:.0f} ms" if age is not None else "no fix yet"
        loop.event("position_health",
                   f"{h.get('rate_hz', 0):.0f} Hz, {aged}, "
                   f"gaps {h.get('gaps', 0)}, rejected {sum(h.get('rejected', {}).values())}, "
                   f"gated {fusion.gated}, slewed {fusion.slewed}")
    return len(fixes)


STATUS_TTY_S = 0.5
"""[s] the status line's refresh on a terminal (rewritten in place)."""
STATUS_LOG_S = 5.0
"""[s] the status line's period when stderr is a file or a pipe (one line each, so a log stays readable)."""


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or a bare stream
        return False


def status_line(sup: FlightSupervisor, rec: StepRecord, loop: Loop) -> str:
    """One line of the flight's state: time, state, position (the fused estimate with ``--position``, else
    the link's), its distance to the set point, the last step's compute time and the overruns."""
    m = rec.measured or sup.last_meas
    if sup.position_estimate is not None and all(math.isfinite(v) for v in rec.estimate):
        pos = rec.estimate  # fused with the source: the link's own x, y is only dead reckoned
    else:  # no source, or a period the controller did not run (the vehicle's own climb and landing)
        pos = m.position if m is not None else (float("nan"),) * 3
    sp = rec.setpoint
    err = float(np.linalg.norm(np.array([sp.x, sp.y, sp.z]) - np.array(pos)))
    c = loop.stats.last_compute_us
    return (f"[{rec.t:6.1f} s] {sup.state.value:<10} pos ({pos[0]:+.2f}, {pos[1]:+.2f}, {pos[2]:+.2f}) m "
            f"err {err:.2f} m  step {c:.0f} us  overruns {loop.stats.overruns}")


PREFLIGHT_WAIT_S = 2.0
"""[s] how long ``flightctl preflight`` listens for the vehicle (and the position source) before judging."""
_STEPPED_SCHEMES = ("inproc", "sitl")  # links whose time moves with each command sent (lockstep)


def run_preflight(link: str, position: str | None = None, flight_cfg: FlightConfig | None = None,
                  wait: float = PREFLIGHT_WAIT_S) -> dict[str, Any]:
    """``flightctl preflight``: open ``link`` (and ``position``), listen for ``wait`` seconds, run the
    pre-flight checks a start would run (:mod:`flightctl.runtime.preflight`), close; never arms or
    commands anything (on lockstep links, the hover command steps time). Returns
    ``{"ok", "link", "checks": [{"name", "ok", "value", "limit", "detail"}, ...]}``."""
    from flightctl.runtime.preflight import PreflightInputs, run_checks

    fc = flight_cfg or read_flight_config()
    T = 1.0 / fc.rate_hz
    opts: dict[str, Any] = {}
    if link.startswith("inproc:"):
        opts.update(_inproc_options(T))
    if link.startswith("sitl:"):
        opts["period"] = T
    source: Any = None
    if position is not None:
        from flightctl.position import open_position

        source = open_position(position)
        camera = getattr(getattr(source, "cfg", None), "camera", None)  # tags://CAMERA reads that camera
        if isinstance(camera, str) and link.partition(":")[0] in VIDEO_SCHEMES:
            opts["video"] = camera
    transport = open_link(link, **opts)
    stepped = transport.scheme in _STEPPED_SCHEMES
    state = None
    t_state = -math.inf
    try:
        if source is not None:
            source.open()
        transport.open()
        feed = getattr(transport, "video", None)
        if source is not None and feed is not None and hasattr(source, "attach_video"):
            source.attach_video(feed)
        t_end = time.monotonic() + wait
        while time.monotonic() < t_end:
            if stepped:
                transport.send(HOVER_COMMAND)
            got = transport.read_state(0.0 if stepped else 0.05)
            if got is not None:
                state, t_state = got, time.monotonic()
            if source is not None:
                source.poll()
        # the check a start runs, on the ground (a source that cannot see there: its camera decodes)
        position_check = _position_check(source, None)() if source is not None else None
        checks = run_checks(PreflightInputs(
            state=state, state_age=time.monotonic() - t_state if state is not None else math.inf,
            link_open=transport.is_open, link_lost=transport.link_lost, position=position_check,
            geofence=fc.geofence, flat_trim=transport.flat_trim, in_emergency=False,
            min_battery_pct=fc.min_battery_pct, max_state_age=max(fc.link_timeout, 0.05)))
    finally:
        transport.close()
        if source is not None:
            source.close()
    return {"ok": all(c.ok for c in checks), "link": link, "checks": [c.as_dict() for c in checks]}


POSITION_FIX_MAX_AGE_S = 1.0
"""[s] the pre-flight check of ``--position``: the source's last accepted fix at most this old."""


def _position_check(source: Any, autopilot: Autopilot | None,
                    on_ground: Callable[[], bool] = lambda: True) -> Callable[[], tuple[bool, str]]:
    """The pre-flight check of ``--position``: the source delivers fixes (its last accepted one at most
    POSITION_FIX_MAX_AGE_S old) and the fusion is not dead reckoning. A source that cannot see on the ground
    (``sees_on_ground`` False: the floor's tags under a camera centimetres above them) instead passes its
    own ``ground_check`` (its input flows) while it has no fresh fix and the vehicle is on the ground
    (``on_ground``); its fixes come from the take-off on. In the air (a ground station's mission start) every
    source needs fresh fixes."""
    def check() -> tuple[bool, str]:
        h = source.health()
        since = h.get("since_last_s")
        fresh = bool(h.get("accepted")) and since is not None and since <= POSITION_FIX_MAX_AGE_S
        if not getattr(source, "sees_on_ground", True) and not fresh and on_ground():
            ok, why = source.ground_check()
            return bool(ok), str(why)
        if not h.get("accepted") or since is None:
            return False, "position source: no fix yet"
        if since > POSITION_FIX_MAX_AGE_S:
            return False, f"position source: last fix {since:.1f} s ago > {POSITION_FIX_MAX_AGE_S:g} s"
        fusion = autopilot.fusion if autopilot is not None else None
        if fusion is not None and fusion.in_dropout:
            return False, "position source: fusion dead reckoning"
        return True, f"position source healthy ({h.get('rate_hz', 0):.0f} Hz)"

    return check


__all__ = [
    "STOP_SIGNALS",
    "SWITCH_INTERVAL_S",
    "FlightAborted",
    "FlightSession",
    "FlyRequest",
    "run_fly",
    "run_preflight",
    "status_line",
    "steady_interpreter",
]
