"""MCAP flight log writer: every loop step recorded off the hot path, crash-safe to about one second.

``on_step`` only appends the :class:`~flightctl.runtime.loop.StepRecord` to a bounded deque (no lock, no
serialization); a background thread turns records into JSON messages on the channels of
:mod:`flightctl.logs.schemas` and writes them with ``mcap.writer.Writer``. Behind a paced loop the
thread works only while the loop sleeps between steps, as its clock announces it
(:class:`~flightctl.runtime.clock.LoopSleep`, ``clock.asleep``): Python code in a second thread holds
the GIL for up to a switch interval each time the loop lets go of it (every socket call), so a writer
running during the step would stretch the step by a few such waits.

The loop's events reach ``/events`` through a cursor over the loop's event log (each event once, the
writer keeping nothing per event); the ``final`` JSON given to :meth:`McapLogger.close` adds the
events of it the writer has not written already.

The Writer keeps messages in an in-memory chunk until the chunk closes, so the thread closes the
chunk (``Writer.flush()``: finalize the chunk, write it, flush the stream) and ``fsync``s the file at
least every ``flush_interval_s`` (while the loop sleeps, or at twice the interval): a SIGKILL or power loss
loses at most the open chunk plus the queue (about ``flush_interval_s``). A full queue never blocks
the loop: the record is dropped, counted, and a ``log_drop`` event is written.

The cameras (:meth:`McapLogger.record_video`) are written by the same thread, in the same sleeps of the
loop: each frame one ``foxglove.CompressedVideo`` message on ``/camera/<cam>`` (protobuf, Foxglove plays it
as it is) and one JSON record on ``/camera/<cam>/info`` (the drone's timestamp and frame number), see
:mod:`flightctl.logs.video`. The frames wait in a bounded subscription of the link's
:class:`~flightctl.video.VideoFeed`: the link never waits for the writer, and a frame the writer could
not keep up with is dropped there, counted (``video_dropped``) and told by a ``log_drop`` event.
"""

from __future__ import annotations

import base64
import collections
import contextlib
import json
import math
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol

from mcap.writer import CompressionType, Writer

from flightctl import __version__
from flightctl.logs.schemas import CHANNELS
from flightctl.messages import STAGES, Event, FlightState
from protocols.units import euler_to_quaternion

DEFAULT_BUDGETS_US = {"read": 2000.0, "estimate": 200.0, "control": 1000.0, "send": 500.0}
GAIN_PARAM_NAMES = ("fuzzy_gain", "G_F", "fuzzy.gain", "gain")


def pick_compression() -> CompressionType:
    """zstd: ``zstandard`` is a declared dependency, so every install writes the same files."""
    return CompressionType.ZSTD


def git_revision(timeout: float = 2.0) -> str | None:
    """``git rev-parse HEAD`` of the source tree, or None (no git, not a checkout, timeout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    rev = out.stdout.strip()
    return rev if out.returncode == 0 and rev else None


def run_metadata(scenario: str, controller: str, T: float, link: str, seed: int,
                 config_data: dict[str, Any]) -> dict[str, Any]:
    """Metadata records of a log: what ran (scenario, "" for a mission flight), with which resolved configs."""
    return {
        "run": {"scenario": scenario, "controller": controller, "link": link, "seed": str(seed), "T": str(T)},
        "config": {"paper.toml (resolved)": json.dumps(config_data, default=str)},
    }


def _f(v: Any) -> float | None:
    """A float for JSON: NaN/inf -> None."""
    if v is None:
        return None
    x = float(v)
    return x if math.isfinite(x) else None


def _xyz(v: Any) -> dict[str, float | None]:
    return {"x": _f(v[0]), "y": _f(v[1]), "z": _f(v[2])}


def _rpy(v: Any) -> dict[str, float | None]:
    return {"roll": _f(v[0]), "pitch": _f(v[1]), "yaw": _f(v[2])}


def _quat(roll: float, pitch: float, yaw: float) -> dict[str, float]:
    w, x, y, z = euler_to_quaternion(roll, pitch, yaw)
    return {"x": x, "y": y, "z": z, "w": w}


def encode_message(doc: Mapping[str, Any]) -> bytes:
    """The JSON bytes of one message (as the log stores them and the live view sends them)."""
    return json.dumps(doc, separators=(",", ":")).encode()


def _meta_str(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, default=str, allow_nan=True)


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
            ".yml": "application/yaml", ".txt": "text/plain", ".csv": "text/csv"}.get(suffix,
                                                                                    "application/octet-stream")


class LoopSleepSignal(Protocol):
    """"The loop is asleep until T" as the loop's helpers read it (``clock.asleep``, a
    :class:`~flightctl.runtime.clock.LoopSleep`)."""

    @property
    def paced(self) -> bool: ...
    def room(self, need_s: float) -> bool: ...
    def wait_room(self, need_s: float, timeout_s: float) -> bool: ...
    def wait_next(self, timeout_s: float) -> bool: ...


class FollowedClock(Protocol):
    """The loop's clock as its followers need it."""

    @property
    def asleep(self) -> LoopSleepSignal: ...
    @property
    def monotonic_origin(self) -> float | None: ...


class EventReader(Protocol):
    """One follower's place in the loop's events (:class:`~flightctl.runtime.loop.EventCursor`)."""

    @property
    def start(self) -> int: ...
    def take(self) -> list[Event]: ...


class EventFeed(Protocol):
    """The loop's events (:class:`~flightctl.runtime.loop.EventLog`): a cursor for each follower; the
    kept events appended after the first ``n``."""

    def cursor(self) -> EventReader: ...
    def since(self, n: int) -> list[Event]: ...


class FollowedStats(Protocol):
    @property
    def events(self) -> EventFeed: ...


class FlightStateSource(Protocol):
    @property
    def state(self) -> FlightState: ...


class GainSource(Protocol):
    @property
    def gain(self) -> float: ...


class FollowedLoop(Protocol):
    """What the log writer and the live view follow of the loop (:class:`~flightctl.runtime.loop.Loop`):
    its events, its clock's sleeps, the flight state of its supervisor and the fuzzy gain of its
    autopilot (either may be None)."""

    @property
    def stats(self) -> FollowedStats: ...
    @property
    def clock(self) -> FollowedClock: ...
    @property
    def supervisor(self) -> FlightStateSource | None: ...
    @property
    def autopilot(self) -> GainSource | None: ...


def event_key(t: float, kind: str, detail: str) -> tuple[float, str, str]:
    """How two records of one event compare (the loop's times are rounded to the microsecond)."""
    return (round(float(t), 6), str(kind), str(detail))


class LogStats:
    """Counters of a logger (``written`` messages, ``dropped`` step records, ``chunks`` flushed)."""

    def __init__(self) -> None:
        self.written = 0
        self.dropped = 0
        self.steps = 0
        self.flushes = 0
        self.max_queue = 0
        self.video_frames = 0  # camera frames written
        self.video_bytes = 0
        self.video_dropped = 0  # camera frames lost in the subscription's queue
        self.keyframes_without_headers = 0  # keyframes that came without their SPS/PPS

    def as_dict(self) -> dict[str, int]:
        return {"written": self.written, "dropped": self.dropped, "steps": self.steps, "flushes": self.flushes,
                "max_queue": self.max_queue, "video_frames": self.video_frames, "video_bytes": self.video_bytes,
                "video_dropped": self.video_dropped, "keyframes_without_headers": self.keyframes_without_headers}


class _CameraChannels:
    """The two channels of one camera in the log and what the writer keeps of it (its last SPS/PPS)."""

    def __init__(self, video_id: int, info_id: int) -> None:
        self.video_id = video_id
        self.info_id = info_id
        self.parameter_sets = b""
        self.seq = 0


class McapLogger:
    """One MCAP file for one flight. Use as a context manager or call :meth:`close`.

    metadata: ``{name: dict}`` entries become MCAP metadata records of that name (non-string values JSON
        encoded); ``{key: str}`` entries go into the ``flightctl`` record next to version, git revision,
        host and start time.
    attachments: ``{file name: bytes}`` (e.g. the config files), written as MCAP attachments.
    raw: register ``/link/raw`` (datagrams given to :meth:`raw_datagram`); otherwise they are ignored.
    budgets: per-stage budgets [us] for ``/timing`` (default: the loop's defaults).
    period_s: the loop period (written to metadata; ``log summary`` uses it as T of the metrics).
    video_queue: camera frames a :meth:`record_video` subscription holds for the writer before the oldest
        is dropped (256: about 8 s of one camera at 30 fps, a few MB).
    """

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str | Mapping[str, Any]] | None = None,
                 attachments: Mapping[str, bytes | str] | None = None, raw: bool = False,
                 flush_interval_s: float = 1.0, queue_size: int = 20000, chunk_size: int = 512 * 1024,
                 budgets: Mapping[str, float] | None = None, period_s: float | None = None,
                 fuzzy_gain: float | None = None, compression: CompressionType | None = None,
                 fsync: bool = True, video_queue: int = 256) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.raw = raw
        self.flush_interval_s = float(flush_interval_s)
        self.queue_size = int(queue_size)
        self.budgets = {s: float((budgets or DEFAULT_BUDGETS_US).get(s, DEFAULT_BUDGETS_US[s])) for s in STAGES}
        self.period_s = period_s
        self.stats = LogStats()
        self.error: str | None = None
        self.on_error: Callable[[str], None] | None = None
        """Called once, on the writer's thread, with why the log stopped being written ("error in thread ...:
        OSError: ..."): ``fly`` lands on it, as on any error in a helper thread."""
        self.start_unix_ns = time.time_ns()
        self._mono0 = time.monotonic()  # the same instant on the monotonic clock (frames' arrival times)
        self.video_queue = int(video_queue)
        self._video_subs: list[Any] = []  # VideoSubscription of record_video
        self._cameras: dict[str, _CameraChannels] = {}
        self._encoder: Any = None
        self._video_schema = self._info_schema = 0  # registered with the first camera
        self._video_dropped_reported = 0
        self._fsync = fsync
        self._q: collections.deque[tuple[Any, ...]] = collections.deque()
        self._closed = False  # close() was called
        self._accepting = True  # False after close() or a write error
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._seq: dict[int, int] = {}
        self._last_t = 0.0
        self._dropped_reported = 0
        self._events: EventFeed | None = None  # the loop's event log, read through _cursor
        self._cursor: EventReader | None = None
        self._sup: FlightStateSource | None = None
        self._ap: GainSource | None = None
        self._clock: FollowedClock | None = None
        self._clock_sent = False
        self._asleep: LoopSleepSignal | None = None  # when the loop sleeps (its clock's)
        self._compression = pick_compression() if compression is None else compression
        self._fh: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=self._compression)
        self._w.start(profile="", library=f"flightctl {__version__} (mcap python)")
        self._ch: dict[str, int] = {}
        self._msgs = FlightMessages(self._write_msg, self.start_unix_ns, self.budgets, period_s, fuzzy_gain)
        for topic, (sname, schema) in CHANNELS.items():
            if topic == "/link/raw" and not raw:
                continue
            sid = self._w.register_schema(sname, "jsonschema", json.dumps(schema).encode())
            self._ch[topic] = self._w.register_channel(topic, "json", sid)
        self._write_metadata(metadata or {})
        for name, data in (attachments or {}).items():
            blob = data.encode() if isinstance(data, str) else bytes(data)
            self._w.add_attachment(self.start_unix_ns, self.start_unix_ns, name, _media_type(name), blob)
        self._fh.flush()
        self._last_flush = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="flightctl-mcap-log", daemon=True)
        self._thread.start()

    @property
    def native_thread_id(self) -> int | None:
        """The writer thread's id for the OS (its scheduling can be raised with the loop's)."""
        return self._thread.native_id

    # ---------------------------------------------------------------- public, called from the loop thread
    def attach(self, loop: FollowedLoop) -> McapLogger:
        """Follow ``loop.stats.events`` (forwarded to ``/events`` on each step), the flight state of
        ``loop.supervisor`` (``/state.flight_state``) and the live fuzzy gain of ``loop.autopilot``; write
        only while the loop sleeps when its clock paces it (``loop.clock.asleep``)."""
        self._events = loop.stats.events
        self._cursor = self._events.cursor()
        self._sup = loop.supervisor
        self._ap = loop.autopilot
        self._clock = loop.clock
        self._asleep = loop.clock.asleep
        return self

    def record_video(self, feed: Any) -> Any:
        """Log every frame of ``feed`` (a :class:`~flightctl.video.VideoFeed`): the writer thread takes them
        from a bounded subscription (``video_queue`` frames) while the loop sleeps; the producer never waits.
        Frames wait there until the loop's first step fixes the loop's clock origin (their ``t``). Returns
        the subscription (its ``dropped`` counts the frames lost). Call from any thread, before or after
        :meth:`attach`."""
        from flightctl.logs.video import FrameEncoder  # noqa: PLC0415 - foxglove-sdk's encoder, for video only

        if self._encoder is None:
            self._encoder = FrameEncoder()
        sub = feed.subscribe(maxlen=self.video_queue)
        if not self._accepting:
            sub.close()
            return sub
        self._video_subs.append(sub)
        return sub

    def _take_events(self) -> None:
        """The loop's events since the last call into the queue (every one, however few the loop keeps)."""
        cur = self._cursor
        if cur is not None:
            for e in cur.take():
                self._q.append(("event", e.t, e.kind, e.detail))

    def on_step(self, rec: Any) -> None:
        """Hot path: enqueue the record (never blocks, never raises on a full queue)."""
        if not self._accepting:
            return
        q = self._q
        if not self._clock_sent:
            self._clock_sent = True
            t0 = self._clock.monotonic_origin if self._clock is not None else None  # fixed by the first step
            if t0 is not None:
                q.append(("clock", float(t0)))
        self._take_events()
        if len(q) >= self.queue_size:
            self.stats.dropped += 1
            return
        sup = self._sup
        state = sup.state.value if sup is not None else None
        ap = self._ap
        gain = ap.gain if ap is not None else None  # None: the last gain param
        q.append(("step", rec, state, gain))

    def event(self, t: float, kind: str, detail: str = "") -> None:
        if self._accepting:
            self._q.append(("event", float(t), str(kind), str(detail)))

    def params(self, t: float, name: str, value: Any) -> None:
        if self._accepting:
            self._q.append(("param", float(t), str(name), value))

    def raw_datagram(self, t: float, direction: str, data: bytes) -> None:
        if self.raw and self._accepting:
            if len(self._q) >= self.queue_size:  # bounded like the steps (events/params are rare: kept)
                self.stats.dropped += 1
                return
            self._q.append(("raw", float(t), str(direction), bytes(data)))

    def close(self, final: Mapping[str, Any] | None = None) -> None:
        """Drain the queue, write ``final`` as metadata ``result`` and the summary section; idempotent."""
        if self._closed:
            return
        if self._accepting:
            self._take_events()  # the loop's events after its last step (its landing, an error)
        self._closed = True
        self._accepting = False
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=30.0)
        if self._fh.closed:
            return
        try:
            if self.error is None:
                self._drain(yield_gil=False)
            for sub in self._video_subs:
                sub.close()
            self._count_video_drops()
            if self.stats.dropped > self._dropped_reported or self.stats.video_dropped > self._video_dropped_reported:
                self._flush()  # writes the log_drop event
            if final is not None:
                written = self._forwarded()
                for e in final.get("events", []) or []:  # the ones not written already (a live_drop...)
                    if isinstance(e, Mapping) and "t" in e:
                        key = event_key(e["t"], e.get("kind", ""), e.get("detail", ""))
                        if written[key] > 0:
                            written[key] -= 1
                            continue
                        self._msgs.event(float(e["t"]), key[1], key[2])
                self._w.add_metadata("result", {str(k): _meta_str(v) for k, v in final.items()})
            self._w.add_metadata("log_stats", {k: str(v) for k, v in self.stats.as_dict().items()}
                                 | {"error": self.error or ""})
            self._w.finish()
            self._fh.flush()
            if self._fsync:
                os.fsync(self._fh.fileno())
        except OSError as exc:  # the disk (still) full: the log ends where it could be written, the flight's
            if self.error is None:  # JSON is not lost for it
                self.error = f"{type(exc).__name__}: {exc}"
        finally:
            with contextlib.suppress(OSError):
                self._fh.close()

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _forwarded(self) -> collections.Counter[tuple[float, str, str]]:
        """The events of the loop the writer has written that the loop still keeps (what a final JSON
        lists of them): bounded by the loop's event log, not by the length of the flight."""
        if self._events is None or self._cursor is None:
            return collections.Counter()
        return collections.Counter(event_key(e.t, e.kind, e.detail) for e in self._events.since(self._cursor.start))

    # ---------------------------------------------------------------- background thread
    def _write_metadata(self, metadata: Mapping[str, Any]) -> None:
        info: dict[str, str] = {
            "version": __version__, "git_revision": git_revision() or "", "host": socket.gethostname(),
            "python": sys.version.split()[0], "platform": platform.platform(), "pid": str(os.getpid()),
            "start_unix_ns": str(self.start_unix_ns),
            "start_utc": datetime.fromtimestamp(self.start_unix_ns / 1e9, UTC).isoformat(),
            "flush_interval_s": str(self.flush_interval_s), "compression": self._compression.name.lower(),
            "budgets_us": json.dumps(self.budgets), "raw": str(self.raw).lower(),
            "period_s": "" if self.period_s is None else repr(float(self.period_s)),
        }
        records: dict[str, dict[str, str]] = {}
        for key, value in metadata.items():
            if isinstance(value, Mapping):
                records[key] = {str(k): _meta_str(v) for k, v in value.items()}
            else:
                info[key] = _meta_str(value)
        self._w.add_metadata("flightctl", info)
        for name, rec in records.items():
            self._w.add_metadata(name, rec)

    def _run(self) -> None:
        poll = min(0.05, self.flush_interval_s / 4)
        try:
            while True:
                self._drain(yield_gil=True)
                if self._flush_due():
                    self._flush()
                if self._stop.is_set():
                    return
                self._wake.wait(poll)
        except Exception as exc:  # disk full, ...: stop logging, never take the loop down (on_error: land)
            self.error = f"{type(exc).__name__}: {exc}"
            self._accepting = False
            if self.on_error is not None:
                self.on_error(f"error in thread {threading.current_thread().name}: {self.error}")

    def _count_video_drops(self) -> None:
        self.stats.video_dropped = sum(int(s.dropped) for s in self._video_subs)

    def _flush(self) -> None:
        self._count_video_drops()
        if self.stats.video_dropped > self._video_dropped_reported:
            n = self.stats.video_dropped - self._video_dropped_reported
            self._video_dropped_reported = self.stats.video_dropped
            self._msgs.event(self._last_t, "log_drop",
                             f"{n} camera frames dropped (log video queue full), {self.stats.video_dropped} so far")
        if self.stats.dropped > self._dropped_reported:
            n = self.stats.dropped - self._dropped_reported
            self._dropped_reported = self.stats.dropped
            self._msgs.event(self._last_t, "log_drop",
                             f"{n} step records dropped (log queue full), {self.stats.dropped} so far")
        self._w.flush()  # closes the open chunk, writes it and flushes the stream
        if self._fsync:
            os.fsync(self._fh.fileno())
        self._last_flush = time.monotonic()
        self.stats.flushes += 1

    GATE_WAIT_S = 0.02
    """How long the writer waits for the loop to sleep [s] before it writes anyway (a loop that does
    not sleep is late every step, or not stepping: holding the queue back would help nobody)."""
    RECORD_ROOM_S = 0.0005
    """The loop's sleep left [s] for the writer to start a step record (building one takes ~0.2 ms)."""
    FLUSH_ROOM_S = 0.004
    """The sleep left [s] to close a chunk (index, compression, write: ~1 ms a second of flight)."""

    def _room(self, need_s: float) -> bool:
        """The loop sleeps for at least ``need_s`` more (always True behind a loop that is not paced)."""
        asleep = self._asleep
        return asleep is None or asleep.room(need_s)

    def _wait_room(self, need_s: float) -> bool:
        """Wait for a sleep of the loop with ``need_s`` left; False after :attr:`GATE_WAIT_S` without one."""
        asleep = self._asleep
        return asleep is None or asleep.wait_room(need_s, self.GATE_WAIT_S)

    def _flush_due(self) -> bool:
        since = time.monotonic() - self._last_flush
        # the chunk closes while the loop sleeps; at twice the interval it closes anyway
        return since >= self.flush_interval_s and (self._room(self.FLUSH_ROOM_S) or since >= 2 * self.flush_interval_s)

    def _drain(self, yield_gil: bool) -> None:
        q = self._q
        n = len(q)
        if n > self.stats.max_queue:
            self.stats.max_queue = n
        asleep = self._asleep
        gate = asleep if yield_gil and asleep is not None and asleep.paced else None
        ungated = 0  # records to write without looking at the gate (after it stayed shut)
        while q:
            if gate is not None:
                if ungated:
                    ungated -= 1
                elif not self._wait_room(self.RECORD_ROOM_S):
                    ungated = len(q) - 1
            item = q.popleft()
            kind = item[0]
            if kind == "step":
                self._last_t = float(item[1].t)
                self.stats.steps += 1
                self._msgs.step(item[1], item[2], item[3])
            elif kind == "event":
                self._msgs.event(item[1], item[2], item[3])
            elif kind == "param":
                self._msgs.param(item[1], item[2], item[3])
            elif kind == "clock":
                # t = 0 of the loop on the machine's monotonic clock: lines a flight up with the SITL's truth log
                self._w.add_metadata("clock", {"monotonic_t0_s": repr(float(item[1])), "source": "monotonic"})
            elif kind == "raw":
                self._write_msg("/link/raw", item[1], {"t": item[1], "direction": item[2], "length": len(item[3]),
                                                       "data_b64": base64.b64encode(item[3]).decode()})
            if yield_gil:
                if gate is None:
                    time.sleep(0)  # let the loop thread take the GIL between records
                if self._flush_due():
                    self._flush()
        if self._video_subs:
            self._drain_video(gate, final=not yield_gil)

    def _video_origin(self, final: bool) -> float | None:
        """The loop's t = 0 on the monotonic clock for the frames' ``t``; None while it is not fixed yet
        (a loop attached, its first step not taken: frames wait in their subscription)."""
        clock = self._clock
        if clock is None:
            return self._mono0
        origin = clock.monotonic_origin
        if origin is None:  # simulated time: the logger's own start
            return self._mono0
        return origin if (self._clock_sent or final) else None

    def _drain_video(self, gate: LoopSleepSignal | None, final: bool) -> None:
        origin = self._video_origin(final)
        if origin is None:
            return
        ungated = 0
        for sub in list(self._video_subs):
            frames = sub.drain()
            for k, f in enumerate(frames):
                if gate is not None:
                    if ungated:
                        ungated -= 1
                    elif not self._wait_room(self.RECORD_ROOM_S):
                        ungated = len(frames) - k - 1
                self._write_frame(f, origin)
                if not final:
                    if gate is None:
                        time.sleep(0)
                    if self._flush_due():
                        self._flush()

    def _camera(self, camera: str) -> _CameraChannels:
        ch = self._cameras.get(camera)
        if ch is None:
            from flightctl.logs.video import (  # noqa: PLC0415
                INFO_SCHEMA,
                INFO_SCHEMA_NAME,
                SCHEMA_NAME,
                compressed_video_schema,
                info_topic,
                video_topic,
            )

            if not self._cameras:
                self._video_schema = self._w.register_schema(SCHEMA_NAME, "protobuf", compressed_video_schema())
                self._info_schema = self._w.register_schema(INFO_SCHEMA_NAME, "jsonschema",
                                                            json.dumps(INFO_SCHEMA).encode())
            vid = self._w.register_channel(video_topic(camera), "protobuf", self._video_schema)
            iid = self._w.register_channel(info_topic(camera), "json", self._info_schema)
            ch = self._cameras[camera] = _CameraChannels(vid, iid)
        return ch

    def _write_frame(self, f: Any, origin: float) -> None:
        """One frame: its CompressedVideo message and its info record, at its arrival time."""
        from flightctl.logs.video import has_parameter_sets, parameter_sets  # noqa: PLC0415

        ch = self._camera(f.camera)
        data = f.data
        headers = added = False
        if f.keyframe:
            headers = has_parameter_sets(data)
            if headers:
                ch.parameter_sets = parameter_sets(data)
            else:
                self.stats.keyframes_without_headers += 1
                if ch.parameter_sets:  # Foxglove needs an SPS in every keyframe: the camera's last one
                    data = ch.parameter_sets + data
                    added = True
        t = float(f.t_local) - origin
        ns = self.start_unix_ns + int(round(t * 1e9))
        self._w.add_message(ch.video_id, log_time=ns, publish_time=ns, sequence=int(f.number) & 0xFFFFFFFF,
                            data=self._encoder.encode(f.camera, ns, data))
        info: dict[str, Any] = {"t": t, "t_wall": float(f.t_wall), "camera": f.camera, "drone_ms": int(f.drone_ms),
                                "number": int(f.number), "keyframe": bool(f.keyframe), "bytes": len(data),
                                "headers": headers}
        if added:
            info["headers_added"] = True
        self._w.add_message(ch.info_id, log_time=ns, publish_time=ns, sequence=ch.seq, data=encode_message(info))
        ch.seq += 1
        self.stats.video_frames += 1
        self.stats.video_bytes += len(data)
        self.stats.written += 2

    def _write_msg(self, topic: str, t: float, doc: dict[str, Any]) -> None:
        cid = self._ch.get(topic)
        if cid is None:
            return
        ns = self.start_unix_ns + int(round(t * 1e9))
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=ns, data=encode_message(doc),
                            publish_time=ns, sequence=seq)
        self.stats.written += 1


Emit = Callable[[str, float, dict[str, Any]], None]
"""``(topic, t, doc)``: one message of a flight-log channel, ``t`` in seconds since the loop started."""


class FlightMessages:
    """The messages of the flight-log channels (:mod:`flightctl.logs.schemas`), built from loop step records,
    events and parameter changes: the one place each message is made. The MCAP writer and the live
    Foxglove publisher (:mod:`flightctl.logs.live`) each hold one and pass what it builds to ``emit``.

    gain: the fuzzy gain ``/fuzzy.G_F`` shows when a step gives none (a parameter change updates it).
    wants: which step channels to build (default: all); the live view builds only what is subscribed to.
    """

    def __init__(self, emit: Emit, start_unix_ns: int, budgets: Mapping[str, float], period_s: float | None,
                 gain: float | None = None, wants: Callable[[str], bool] | None = None) -> None:
        self.emit = emit
        self.wants = wants
        self.start_unix_ns = start_unix_ns
        self.budgets = dict(budgets)
        self.period_s = period_s
        self.gain = gain
        self._prev_t: float | None = None

    def log_time_ns(self, t: float) -> int:
        return self.start_unix_ns + int(round(t * 1e9))

    def stamp(self, t: float) -> dict[str, int]:
        ns = self.log_time_ns(t)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    def event(self, t: float, kind: str, detail: str) -> None:
        """One event on ``/events`` and ``/log`` (each event given once: the builder keeps nothing of it)."""
        self.emit("/events", t, {"t": t, "kind": kind, "detail": detail})
        level = 4 if kind in ("failsafe", "emergency") else 3 if kind in ("log_drop", "send_error", "timeout") else 2
        self.emit("/log", t, {"timestamp": self.stamp(t), "level": level, "message": f"{kind}: {detail}",
                               "name": "flightctl", "file": "", "line": 0})

    def param(self, t: float, name: str, value: Any) -> None:
        if name in GAIN_PARAM_NAMES:
            try:
                self.gain = float(value)
            except (TypeError, ValueError):
                pass
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError):
            value = str(value)
        self.emit("/params", t, {"t": t, "name": name, "value": value})
        self.event(t, "param", f"{name} = {value}")

    def step(self, rec: Any, flight_state: str | None, gain: float | None) -> None:
        t = float(rec.t)
        if gain is None:
            gain = self.gain
        sp, m, tr, c, res = rec.setpoint, rec.measured, rec.truth, rec.command, rec.result
        wants = self.wants
        if wants is None or wants("/state"):
            self._state(t, m, tr, rec.estimate, flight_state)
        if wants is None or wants("/setpoint"):
            self.emit("/setpoint", t, {"t": t, "t_us": int(sp.t_us), "x": _f(sp.x), "y": _f(sp.y),
                                        "z": _f(sp.z), "yaw": _f(sp.yaw)})
        controller = res.controller if res is not None else None
        loops = res.loops if res is not None else ()
        if wants is None or wants("/command"):
            statuses = {s.status for s in loops}
            status = ("hover" if c.hover else "none") if not loops else (
                statuses.pop() if len(statuses) == 1 else ";".join(f"{s.loop}:{s.status}" for s in loops))
            fallbacks = sum(1 for s in loops if s.fallback)
            self.emit("/command", t, {"t": t, "t_us": int(c.t_us), "theta_in": _f(c.theta_in),
                                       "phi_in": _f(c.phi_in), "v_z_in": _f(c.v_z_in), "yaw_rate": _f(c.yaw_rate),
                                       "u_F": _f(c.u_F), "hover": bool(c.hover), "controller": controller,
                                       "status": status, "fallbacks": fallbacks})
        if wants is None or wants("/fuzzy"):
            p, r = res.fuzzy_inputs if res is not None else (0.0, 0.0)
            self.emit("/fuzzy", t, {"t": t, "p": _f(p), "r": _f(r), "u_F": _f(c.u_F), "G_F": _f(gain),
                                     "active": controller == "hybrid"})
        if loops and (wants is None or wants("/mpc")):
            self.emit("/mpc", t, {"t": t, "controller": controller, "loops": {
                s.loop: {"status": s.status, "iterations": int(s.iterations), "solve_us": _f(s.solve_us),
                         "fallback": bool(s.fallback)} for s in loops}})
        jitter = None
        if self.period_s and self._prev_t is not None:
            jitter = abs(t - self._prev_t - self.period_s) * 1e6
        self._prev_t = t
        if wants is None or wants("/timing"):
            stage = rec.stage_us
            b = self.budgets
            self.emit("/timing", t, {
                "t": t, "stage_us": {s: _f(v) for s, v in stage.items()}, "budget_us": b,
                "over_budget": {s: bool(v > b.get(s, math.inf)) for s, v in stage.items()},
                "total_us": _f(sum(stage.values())), "period_us": _f(self.period_s * 1e6) if self.period_s else None,
                "overrun": bool(rec.overrun), "lateness_us": _f(rec.lateness_s * 1e6), "jitter_us": _f(jitter)})
        if wants is None or wants("/pose"):
            self._pose(t, rec.estimate, m, tr)
        if tr is not None and (wants is None or wants("/pose/truth")):
            tp, ta = tr.position, tr.attitude
            if all(math.isfinite(v) for v in (*tp, *ta)):
                self.emit("/pose/truth", t, {"timestamp": self.stamp(t), "frame_id": "world", "pose": {
                    "position": {"x": float(tp[0]), "y": float(tp[1]), "z": float(tp[2])},
                    "orientation": _quat(ta[0], ta[1], ta[2])}})

    def _state(self, t: float, m: Any, tr: Any, estimate: Any, flight_state: str | None) -> None:
        meas = None
        if m is not None:
            meas = {"t_us": int(m.t_us), "position": _xyz(m.position), "velocity": _xyz(m.velocity),
                    "attitude": _rpy(m.attitude), "battery_pct": _f(m.battery_pct), "landed": bool(m.landed),
                    "flying": bool(m.flying), "emergency": bool(m.emergency), "flags": int(m.flags),
                    "seq": getattr(m, "seq", None)}
        truth = None
        if tr is not None:
            truth = {"position": _xyz(tr.position), "velocity": _xyz(tr.velocity), "attitude": _rpy(tr.attitude),
                     "gamma": _f(getattr(tr, "gamma", None)), "wind": _xyz(getattr(tr, "wind", (0.0, 0.0, 0.0)))}
        self.emit("/state", t, {"t": t, "flight_state": flight_state, "estimate": _xyz(estimate), "measured": meas,
                                 "truth": truth})

    def _pose(self, t: float, estimate: Any, m: Any, tr: Any) -> None:
        # Foxglove pose: estimate (or measurement) with the measured attitude; truth when the SITL gives it
        pos = estimate
        att = m.attitude if m is not None else (tr.attitude if tr is not None else (0.0, 0.0, 0.0))
        if not all(math.isfinite(v) for v in pos) and m is not None:
            pos = m.position
        if all(math.isfinite(v) for v in pos) and all(math.isfinite(v) for v in att):
            self.emit("/pose", t, {"timestamp": self.stamp(t), "frame_id": "world", "pose": {
                "position": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
                "orientation": _quat(att[0], att[1], att[2])}})


__all__ = ["EventFeed", "EventReader", "FlightMessages", "FollowedClock", "FollowedLoop", "LogStats",
           "LoopSleepSignal", "McapLogger", "encode_message", "event_key", "git_revision", "pick_compression",
           "run_metadata"]
