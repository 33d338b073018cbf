"""The flight live in Foxglove: the flight-log channels served over the Foxglove WebSocket protocol.

:class:`LivePublisher` serves a flight as it happens (``fly --foxglove``, ``sim --foxglove``): the same
channels, schemas and JSON as the MCAP log, built by the same :class:`~flightctl.logs.writer.FlightMessages`.
Like the log writer it stays off the loop's hot path: ``on_step`` only appends the step record (and the
loop's new events, read through a cursor over its event log) to a bounded queue (no lock, no wake-up; a
full queue drops the record and counts it). A publisher thread builds the messages while the loop sleeps
between its periods, as the loop's clock announces it (``clock.asleep``, the signal the log writer
follows too), and hands them to the server of the ``foxglove-sdk`` package, which sends them to each
client from its own threads with a bounded backlog per client (a slow client loses its oldest messages,
it never holds the loop back).

:func:`replay` serves a recorded log the same way (``log serve F.mcap``), paced by its log times.

The cameras (:meth:`LivePublisher.publish_video`) go out as the log has them: ``/camera/front`` and
``/camera/bottom``, ``foxglove.CompressedVideo`` in protobuf (:mod:`flightctl.logs.video`), one message a
frame, taken by the publisher thread from a bounded subscription of the link's video feed (the oldest
frames dropped and counted when it falls behind) and sent only to subscribed clients.

The server speaks the ``foxglove.sdk.v1`` subprotocol of the protocol (the one foxglove-sdk 0.30
negotiates; a client asking only for ``foxglove.websocket.v1`` is refused in the handshake).
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from flightctl.logs.schemas import CHANNELS
from flightctl.logs.writer import (
    DEFAULT_BUDGETS_US,
    EventReader,
    FlightMessages,
    FlightStateSource,
    FollowedLoop,
    GainSource,
    LoopSleepSignal,
    encode_message,
)
from flightctl.messages import STAGES

DEFAULT_ADDRESS = "127.0.0.1:8765"
SUBPROTOCOL = "foxglove.sdk.v1"
LIVE_TOPICS = tuple(t for t in CHANNELS if t != "/link/raw")  # raw datagrams stay in the log


class LiveError(ValueError):
    """The live view cannot start (address taken or malformed)."""


def parse_address(address: str | None) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, or ``HOST``) -> (host, port); defaults from ``127.0.0.1:8765``."""
    text = (address or DEFAULT_ADDRESS).strip()
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, DEFAULT_ADDRESS.rsplit(":", 1)[1]
    host = host.strip("[]") or DEFAULT_ADDRESS.rsplit(":", 1)[0]
    try:
        port = int(port_s)
    except ValueError:
        raise LiveError(f"--foxglove {address!r}: expected HOST:PORT") from None
    if not 0 <= port <= 65535:
        raise LiveError(f"--foxglove {address!r}: port {port} out of range")
    return host, port


def _sdk() -> Any:
    """The foxglove-sdk package (a declared dependency), imported when a live view starts: start-up time."""
    import foxglove

    return foxglove


class _Listener:
    """Counts the clients' subscriptions (called from the server's threads: no work beyond counting)."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()
        self.subscriptions = 0
        self.clients: set[int] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.subscriptions += 1
        self.clients.add(int(client.id))
        self.subscribed.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class LiveServer:
    """A Foxglove WebSocket server with JSON channels: ``channels`` is ``{topic: (schema name, JSON Schema
    as a dict or its encoded bytes)}``. ``port`` 0 takes a free port (see :attr:`port`)."""

    def __init__(self, address: str | None, channels: Mapping[str, tuple[str, Mapping[str, Any] | bytes]],
                 name: str = "flightctl", message_backlog: int = 1024, video_topics: tuple[str, ...] = ()) -> None:
        fg = _sdk()
        host, port = parse_address(address)
        self.context = fg.Context()
        self.listener = _Listener()
        try:
            self._server = fg.start_server(name=name, host=host, port=port, context=self.context,
                                           server_listener=self.listener, message_backlog_size=message_backlog)
        except Exception as exc:  # the SDK raises its own error type for a taken or bad address
            raise LiveError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host = host
        self.port = int(self._server.port)
        self.channels: dict[str, Any] = {}
        for topic, (sname, schema) in channels.items():
            data = schema if isinstance(schema, bytes) else json.dumps(schema).encode()
            self.channels[topic] = fg.Channel(topic, message_encoding="json", context=self.context,
                                              schema=fg.Schema(name=sname, encoding="jsonschema", data=data))
        for topic in video_topics:
            self.add_video_channel(topic)
        self._closed = False

    def add_video_channel(self, topic: str) -> Any:
        """A ``foxglove.CompressedVideo`` channel (protobuf, the SDK's schema) for encoded frames."""
        from flightctl.logs.video import SCHEMA_NAME, compressed_video_schema

        ch = self.channels.get(topic)
        if ch is None:
            fg = _sdk()
            ch = self.channels[topic] = fg.Channel(
                topic, message_encoding="protobuf", context=self.context,
                schema=fg.Schema(name=SCHEMA_NAME, encoding="protobuf", data=compressed_video_schema()))
        return ch

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> bool:
        """Send one message to the clients subscribed to ``topic``; False if none is."""
        ch = self.channels.get(topic)
        if ch is None or not ch.has_sinks():
            return False
        ch.log(data, log_time=log_time_ns)
        return True

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._server.stop()


@dataclass
class LiveStats:
    """Counters of a live publisher: step records queued and dropped, the loop's events forwarded,
    messages sent to subscribers."""

    steps: int = 0
    dropped: int = 0
    published: int = 0
    max_queue: int = 0
    error: str | None = None
    events: int = 0
    video_frames: int = 0  # camera frames sent to subscribers
    video_dropped: int = 0  # camera frames lost in the subscription's queue

    def as_dict(self) -> dict[str, Any]:
        out = {"steps": self.steps, "dropped": self.dropped, "published": self.published,
               "max_queue": self.max_queue, "events": self.events, "error": self.error}
        if self.video_frames or self.video_dropped:
            out |= {"video_frames": self.video_frames, "video_dropped": self.video_dropped}
        return out


class LivePublisher:
    """Serves one flight live. Call :meth:`attach` with the loop, :meth:`on_step` from the loop's step
    record (hot path: a bounded queue put), :meth:`close` at the end (returns the JSON of its health).

    address: ``HOST:PORT`` (default ``127.0.0.1:8765``; port 0 takes a free one: see :attr:`port`).
    queue_size: step records waiting for the publisher thread before new ones are dropped (counted, and
        a ``live_drop`` event on ``/events``).
    period_s: the loop's period (``/timing``'s period and jitter).

    Behind a paced loop (:meth:`attach`) the publisher thread builds messages only while the loop
    sleeps, with room left (``clock.asleep``): a step that lets go of the GIL (a solver, a socket) never
    has to wait for a message being built. It wakes as each sleep begins. Otherwise it looks at the
    queue every ``poll_s``.
    """

    def __init__(self, address: str | None = None, *, budgets: Mapping[str, float] | None = None,
                 period_s: float | None = None, fuzzy_gain: float | None = None, queue_size: int = 500,
                 poll_s: float = 0.02, name: str = "flightctl") -> None:
        self.server = LiveServer(address, {t: CHANNELS[t] for t in LIVE_TOPICS}, name=name)
        self.stats = LiveStats()
        self.queue_size = int(queue_size)
        self.poll_s = float(poll_s)
        self.start_unix_ns = time.time_ns()
        b = {s: float((budgets or DEFAULT_BUDGETS_US).get(s, DEFAULT_BUDGETS_US[s])) for s in STAGES}
        self._msgs = FlightMessages(self._emit, self.start_unix_ns, b, period_s, fuzzy_gain, wants=self._wants)
        self._q: collections.deque[tuple[Any, ...]] = collections.deque()
        self._accepting = True
        self.on_error: Callable[[str], None] | None = None
        """Called once, on the publisher's thread, with why it stopped ("error in thread ...: ..."): ``fly``
        lands on it, as on any error in a helper thread."""
        self._stop = threading.Event()
        self._cursor: EventReader | None = None
        self._sup: FlightStateSource | None = None
        self._ap: GainSource | None = None
        self._asleep: LoopSleepSignal | None = None
        self._origin: Callable[[], float | None] = lambda: None  # the loop clock's monotonic origin
        self._mono0 = time.monotonic()  # start_unix_ns on the monotonic clock
        self._video_subs: list[Any] = []
        self._encoder: Any = None
        self._last_t = 0.0
        self._dropped_reported = 0
        self._thread = threading.Thread(target=self._run, name="flightctl-foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def native_thread_id(self) -> int | None:
        """The publisher thread's id for the OS (its scheduling can be raised with the loop's)."""
        return self._thread.native_id

    @property
    def url(self) -> str:
        return self.server.url

    # ---------------------------------------------------------------- loop thread
    def attach(self, loop: FollowedLoop) -> LivePublisher:
        """Follow ``loop.stats.events`` (to ``/events`` and ``/log``), the flight state of ``loop.supervisor``,
        the fuzzy gain of ``loop.autopilot``, and the sleeps of ``loop.clock`` (the publisher works in them)."""
        self._cursor = loop.stats.events.cursor()
        self._sup = loop.supervisor
        self._ap = loop.autopilot
        self._asleep = loop.clock.asleep
        clock = loop.clock
        self._origin = lambda: clock.monotonic_origin
        return self

    VIDEO_QUEUE = 30
    """Camera frames waiting for the publisher thread before the oldest is dropped (1 s at 30 fps)."""

    def publish_video(self, feed: Any, cameras: tuple[str, ...] | None = None) -> Any:
        """Serve the frames of ``feed`` (a :class:`~flightctl.video.VideoFeed`) on ``/camera/<cam>``
        (advertised now, for ``cameras``, default both): the publisher thread takes them from a bounded
        subscription (:attr:`VIDEO_QUEUE`), never the producer's thread. Returns the subscription."""
        from flightctl.logs.video import CAMERAS, FrameEncoder, video_topic

        if self._encoder is None:
            self._encoder = FrameEncoder()
        for cam in cameras or CAMERAS:
            self.server.add_video_channel(video_topic(cam))
        sub = feed.subscribe(maxlen=self.VIDEO_QUEUE)
        if self._accepting:
            self._video_subs.append(sub)
        else:
            sub.close()
        return sub

    def on_step(self, rec: Any) -> None:
        """Hot path: queue the record (never blocks; a full queue drops it and counts the drop)."""
        if not self._accepting:
            return
        q = self._q
        cur = self._cursor
        if cur is not None:
            for e in cur.take():  # every event, however few the loop keeps
                q.append(("event", e.t, e.kind, e.detail))
        if len(q) >= self.queue_size:
            self.stats.dropped += 1
            return
        sup = self._sup
        ap = self._ap
        q.append(("step", rec, sup.state.value if sup is not None else None, ap.gain if ap is not None else None))

    def event(self, t: float, kind: str, detail: str = "") -> None:
        if self._accepting:
            self._q.append(("event", float(t), str(kind), str(detail)))

    LINGER_S = 0.2
    """How long the server stays up after the last message when a client is connected [s]: stopping
    it drops what it has not sent yet, the last steps of the flight."""

    def close(self) -> dict[str, Any]:
        """Send what is queued, stop the server; returns the live health JSON (idempotent)."""
        if self._accepting:
            self._accepting = False
            self._stop.set()
            self._thread.join(timeout=10.0)
            for sub in self._video_subs:
                sub.close()
            if self.server.listener.clients:
                time.sleep(self.LINGER_S)  # let the server send the last messages
            self.server.close()
        return self.health()

    def health(self) -> dict[str, Any]:
        lst = self.server.listener
        return {"address": f"{self.server.host}:{self.server.port}", "subprotocol": SUBPROTOCOL,
                **self.stats.as_dict(), "clients": len(lst.clients), "subscriptions": lst.subscriptions}

    # ---------------------------------------------------------------- publisher thread
    def _wants(self, topic: str) -> bool:
        ch = self.server.channels.get(topic)
        return ch is not None and bool(ch.has_sinks())  # nobody subscribed: do not even build it

    def _emit(self, topic: str, t: float, doc: dict[str, Any]) -> None:
        ch = self.server.channels.get(topic)
        if ch is None or not ch.has_sinks():  # nobody subscribed: skip the encoding
            return
        ch.log(encode_message(doc), log_time=self._msgs.log_time_ns(t))
        self.stats.published += 1

    GATE_WAIT_S = 0.02
    """How long the publisher waits for the loop to sleep [s] before it builds anyway (as the log
    writer's :attr:`~flightctl.logs.writer.McapLogger.GATE_WAIT_S`)."""
    RECORD_ROOM_S = 0.0005
    """The loop's sleep left [s] for the publisher to start on a record."""

    def _run(self) -> None:
        q = self._q
        msgs = self._msgs
        stats = self.stats
        try:
            while True:
                stopping = self._stop.is_set()  # read before the drain: what was queued before close() goes out
                if len(q) > stats.max_queue:
                    stats.max_queue = len(q)
                asleep = self._asleep
                gate = asleep if asleep is not None and asleep.paced and not stopping else None
                ungated = 0  # records to build without looking at the gate (after it stayed shut)
                while q:
                    if gate is not None:
                        if ungated:
                            ungated -= 1
                        elif not gate.wait_room(self.RECORD_ROOM_S, self.GATE_WAIT_S):
                            ungated = len(q) - 1
                    item = q.popleft()
                    if item[0] == "step":
                        self._last_t = float(item[1].t)
                        stats.steps += 1
                        msgs.step(item[1], item[2], item[3])
                    else:
                        stats.events += 1
                        msgs.event(item[1], item[2], item[3])
                    if gate is None:
                        time.sleep(0)  # let the loop thread take the GIL between records
                if self._video_subs:
                    self._send_video(gate)
                self._report_drops()
                if stopping:
                    return
                if gate is not None:
                    gate.wait_next(self.poll_s)  # the loop's next sleep: the record of its step is queued
                else:
                    self._stop.wait(self.poll_s)
        except Exception as exc:  # never take the loop down: stop publishing, say why in the health JSON
            stats.error = f"{type(exc).__name__}: {exc}"
            self._accepting = False
            if self.on_error is not None:  # fly: land
                self.on_error(f"error in thread {threading.current_thread().name}: {stats.error}")

    def _send_video(self, gate: LoopSleepSignal | None) -> None:
        from flightctl.logs.video import video_topic

        origin = self._origin()
        if origin is None:
            origin = self._mono0
        for sub in list(self._video_subs):
            frames = sub.drain()
            self.stats.video_dropped = sum(int(s.dropped) for s in self._video_subs)
            ungated = 0
            for k, f in enumerate(frames):
                topic = video_topic(f.camera)
                ch = self.server.channels.get(topic)
                if ch is None:
                    ch = self.server.add_video_channel(topic)
                if not ch.has_sinks():
                    continue  # nobody watches this camera: not even encoded
                if gate is not None:
                    if ungated:
                        ungated -= 1
                    elif not gate.wait_room(self.RECORD_ROOM_S, self.GATE_WAIT_S):
                        ungated = len(frames) - k - 1
                ns = self.start_unix_ns + int(round((float(f.t_local) - origin) * 1e9))
                ch.log(self._encoder.encode(f.camera, ns, f.data), log_time=ns)
                self.stats.video_frames += 1
                self.stats.published += 1

    def _report_drops(self) -> None:
        dropped = self.stats.dropped
        if dropped > self._dropped_reported:
            n = dropped - self._dropped_reported
            self._dropped_reported = dropped
            self._msgs.event(self._last_t, "live_drop",
                             f"{n} step records dropped (live queue full), {dropped} so far")


def drop_event(health: Mapping[str, Any], t: float) -> dict[str, Any] | None:
    """The ``live_drop`` event of a flight's JSON (``None`` when the live view dropped nothing)."""
    n = int(health.get("dropped", 0) or 0)
    if n <= 0:
        return None
    return {"t": round(float(t), 6), "kind": "live_drop",
            "detail": f"{n} step records not sent to the live view (queue full)"}


class _Announces(Protocol):
    """Where a pacer tells its sleeps (:class:`~flightctl.runtime.clock.LoopSleep`, the loop clock's)."""

    paced: bool

    def begin(self, until: float) -> None: ...
    def end(self) -> None: ...


def realtime_pacer(period_s: float, speed: float = 1.0,
                   clock: Callable[[], float] = time.monotonic,
                   sleep: Callable[[float], None] = time.sleep,
                   asleep: _Announces | None = None) -> Callable[[Any], None]:
    """An ``on_step`` that holds a lockstep sim to the wall clock: step ``k`` ends no earlier than
    ``k * period / speed`` after the first (the simulated numbers do not change, only when they come).

    ``asleep``: the loop clock's :class:`~flightctl.runtime.clock.LoopSleep`; the pacer announces each
    of its sleeps there (and makes it paced), so the log writer and the live view work while it sleeps."""
    origin: list[float] = []
    if asleep is not None:
        asleep.paced = True

    def pace(rec: Any) -> None:
        now = clock()
        if not origin:
            origin.append(now - float(rec.t) / speed)
        delay = origin[0] + (float(rec.t) + period_s) / speed - now
        if delay > 0:
            if asleep is None:
                sleep(delay)
                return
            asleep.begin(now + delay)
            try:
                sleep(delay)
            finally:
                asleep.end()

    return pace


# -------------------------------------------------------------------- log serve
def replay(path: str | Path, address: str | None = None, speed: float = 1.0, wait_s: float | None = None,
           on_ready: Callable[[LiveServer], None] | None = None, stop: Callable[[], bool] | None = None,
           linger_s: float = 0.5, settle_s: float = 0.3) -> dict[str, Any]:
    """Serve the log ``path`` live: its channels with their own schemas, each message at its log time
    divided by ``speed``. Waits for a client's first subscription first (at most ``wait_s`` seconds,
    ``None`` = as long as it takes, 0 = start at once). ``on_ready(server)`` is called once the server
    listens; ``stop()`` ends the replay early. Returns the JSON of ``flightctl log serve``."""
    import heapq

    from flightctl.logs.review import LogError, read_log

    if not speed > 0:
        raise LiveError(f"--speed must be > 0, not {speed}")
    try:
        log = read_log(path)  # tolerant of a log cut short by a crash
    except LogError as exc:
        raise LiveError(str(exc)) from None
    from flightctl.logs.video import SCHEMA_NAME, iter_video

    specs = {topic: (name, schema) for topic, (name, schema) in log.schemas.items() if topic in log.messages}
    video_topics = tuple(t for t, (name, _) in log.binary_schemas.items()
                         if name == SCHEMA_NAME and log.binary_log_time_ns.get(t))
    # every channel's messages are in log-time order already: merge them (the frames streamed from the file,
    # as they are: the log's protobuf messages)
    def channel(topic: str, docs: list[dict[str, Any]]) -> Any:
        return ((ns, topic, doc) for ns, doc in zip(log.log_time_ns[topic], docs, strict=False))

    json_streams = [channel(topic, docs) for topic, docs in log.messages.items() if topic in specs]
    video_stream = ((m.log_time_ns, m.topic, m.raw) for m in iter_video(path)) if video_topics else iter(())
    stream = heapq.merge(*json_streams, video_stream, key=lambda m: m[0])
    p = Path(path)
    server = LiveServer(address, specs, name=f"flightctl log serve {p.name}", video_topics=video_topics)
    sent = published = 0
    t_first: int | None = None
    t_last = 0
    wall0 = wall1 = time.monotonic()
    try:
        if on_ready is not None:
            on_ready(server)
        if wait_s is None or wait_s > 0:
            deadline = None if wait_s is None else time.monotonic() + wait_s
            while not server.listener.subscribed.wait(0.1):
                if (stop is not None and stop()) or (deadline is not None and time.monotonic() >= deadline):
                    break
            else:
                time.sleep(settle_s)  # a viewer subscribes to its topics one after another: let it finish
        wall0 = time.monotonic()
        for ns, topic, payload in stream:
            if t_first is None:
                t_first = ns
            delay = wall0 + (ns - t_first) / 1e9 / speed - time.monotonic()
            while delay > 0 and not (stop is not None and stop()):
                time.sleep(min(delay, 0.1))
                delay = wall0 + (ns - t_first) / 1e9 / speed - time.monotonic()
            if stop is not None and stop():
                break
            published += server.publish(topic, ns, payload if isinstance(payload, bytes) else encode_message(payload))
            sent += 1
            t_last = ns
        wall1 = time.monotonic()
        time.sleep(linger_s)  # let the server send the last messages
    finally:
        server.close()
    lst = server.listener
    return {"file": str(p), "address": f"{server.host}:{server.port}", "subprotocol": SUBPROTOCOL,
            "speed": speed, "topics": sorted([*specs, *video_topics]), "messages": sent,
            "published": published,
            "log_duration_s": round((t_last - t_first) / 1e9, 3) if t_first is not None else 0.0,
            "wall_s": round(wall1 - wall0, 3), "clients": len(lst.clients),
            "subscriptions": lst.subscriptions}


__all__ = ["DEFAULT_ADDRESS", "LIVE_TOPICS", "SUBPROTOCOL", "LiveError", "LivePublisher", "LiveServer",
           "LiveStats", "drop_event", "parse_address", "realtime_pacer", "replay"]
