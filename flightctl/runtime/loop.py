"""The one loop: read -> estimate -> control -> send, each stage timed against its budget.

``flightctl sim`` is this loop over ``inproc://`` with a :class:`LockstepClock`; ``flightctl fly``
is the same loop over a real link with a :class:`WallClock`. An overrun is counted and reported
but never blocks: the command of the step is still sent (the last safe command holds otherwise).
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from flightctl.control.hybrid import Autopilot
from flightctl.links.base import LinkError, Transport
from flightctl.messages import (
    HOVER_COMMAND,
    STAGES,
    Command,
    Event,
    FlightState,
    Setpoint,
    StepResult,
    Truth,
    VehicleState,
)
from flightctl.metrics import LogHistogram
from flightctl.reference import Reference
from flightctl.runtime.clock import Clock


@dataclass(frozen=True)
class Budgets:
    """Per-stage time budgets [us]; the loop period is the total budget."""

    read: float = 2000.0
    estimate: float = 200.0
    control: float = 1000.0
    send: float = 500.0


_NO_ESTIMATE = (float("nan"),) * 3
"""The estimate of a step that did not control (StepRecord.estimate)."""


def _finite_state(s: VehicleState) -> bool:
    p, v, a = s.position, s.velocity, s.attitude
    # one sum: a NaN or an infinity anywhere makes it non-finite (a finite overflow to inf would need
    # values near 1e308, which are as invalid)
    return math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + a[0] + a[1] + a[2])


@dataclass(slots=True)
class StepRecord:
    """Everything one iteration saw and did (what logs and metrics are built from)."""

    t: float
    setpoint: Setpoint
    measured: VehicleState | None
    estimate: tuple[float, float, float]
    result: StepResult | None
    command: Command
    stage_us: dict[str, float]
    lateness_s: float
    overrun: bool
    truth: Truth | None = None


class EventLog:
    """The loop's events in bounded memory: the first ``head`` and the latest ``tail`` of them.

    A normal flight has a few dozen events (every state transition and failsafe), all kept; a
    process that runs for hours (a ground-station wait, a link that keeps failing) keeps its first
    ``head`` and its last ``tail`` and counts the ones between (``omitted``). The MCAP log and the
    live view receive every event as it happens (each through its own :meth:`cursor`), so the log
    has the full history.
    """

    def __init__(self, head: int = 1000, tail: int = 1000) -> None:
        self.head_size = head
        self._head: list[Event] = []
        self._tail: deque[Event] = deque(maxlen=tail)
        self.total = 0  # events appended, kept or not

    def append(self, e: Event) -> None:
        self.total += 1
        if len(self._head) < self.head_size:
            self._head.append(e)
        else:
            self._tail.append(e)

    @property
    def omitted(self) -> int:
        return self.total - len(self._head) - len(self._tail)

    def __len__(self) -> int:
        return len(self._head) + len(self._tail)

    def __iter__(self) -> Iterator[Event]:
        yield from self._head
        yield from self._tail

    def __getitem__(self, i: int) -> Event:
        """The ``i``-th kept event (negative from the end)."""
        return list(self)[i]

    def since(self, n: int) -> list[Event]:
        """The kept events appended after the first ``n`` (those older than the tail are gone); its cost
        is that of the events returned, however many the log keeps."""
        if n >= self.total:
            return []
        tail = self._tail
        first_tail = self.total - len(tail)  # the index (in appended order) of the tail's first
        out = self._head[n:] if n < len(self._head) else []
        k = min(len(tail), self.total - max(n, first_tail))  # the newest k of the tail are after n
        out.extend(tail[i] for i in range(len(tail) - k, len(tail)))  # a deque indexes fast near its ends
        return out

    def cursor(self) -> EventCursor:
        """A reader of the events appended from now on (:class:`EventCursor`)."""
        return EventCursor(self)

    def as_dicts(self) -> list[dict[str, object]]:
        """The JSON list: the kept events, with one ``events_omitted`` entry where some were left out."""
        out: list[dict[str, object]] = [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in self._head]
        if self.omitted:
            t = self._tail[0].t if self._tail else (self._head[-1].t if self._head else 0.0)
            out.append({"t": t, "kind": "events_omitted",
                        "detail": f"{self.omitted} events not kept in memory (the log has every one)"})
        out.extend({"t": e.t, "kind": e.kind, "detail": e.detail} for e in self._tail)
        return out


class EventCursor:
    """Where one follower of an :class:`EventLog` (the log writer, the live view) has read up to.

    :meth:`take` returns the events appended since the last call, oldest first, each once; it keeps
    nothing but two counters. A follower that reads at least once every ``tail`` events (every loop
    step: a step appends a handful) gets every one; events that fell out of the log's kept tail before
    it read them are counted in ``missed``. ``start``: how many events the log had when the cursor was
    made (those are not its business); ``seen``: how many it has read up to.
    """

    __slots__ = ("log", "start", "seen", "missed")

    def __init__(self, log: EventLog) -> None:
        self.log = log
        self.start = log.total
        self.seen = log.total
        self.missed = 0

    def take(self) -> list[Event]:
        """The events appended since the last call (``[]`` when none: no allocation then)."""
        log = self.log
        total = log.total
        if total == self.seen:
            return []
        new = log.since(self.seen)
        self.missed += total - self.seen - len(new)
        self.seen = total
        return new


def _us_histogram() -> LogHistogram:
    return LogHistogram(lo=0.01, hi=1e7)  # 10 ns .. 10 s, 0.58 % relative error


_TIMING_BATCH = 256
"""Steps whose timings :class:`LoopStats` buffers before it adds them to its sketches."""
_PENDING_MAX = 5 * _TIMING_BATCH  # five values a step


class LoopStats:
    """Counters and timing distributions of the loop, in fixed memory however long it runs.

    ``compute_us`` (estimate + control), ``stage_us`` (per stage) and ``jitter_us`` (lateness after
    each deadline) are :class:`~flightctl.metrics.LogHistogram` sketches (p50/p99 within 0.58 %,
    exact max); the per-step values themselves go to the log (``on_step``), not here. The loop hands
    each step's timings to :meth:`add_timing`, which buffers up to :data:`TIMING_BATCH` steps and adds
    them to the sketches in one pass; reading a sketch adds what is buffered first, so a reader always
    sees every step so far. That fold is not synchronized: read the sketches on the loop's thread (its
    ``on_step``, the supervisor, the ground-station bridge) or after the run; :attr:`last_compute_us` adds
    nothing and may be read from anywhere.
    """

    TIMING_BATCH = _TIMING_BATCH
    """Steps buffered before their timings go into the sketches."""

    def __init__(self) -> None:
        self.steps = 0
        self.overruns = 0
        self.fallbacks = 0
        self.missed_reads = 0
        self._compute_us = _us_histogram()
        self._stage_us: dict[str, LogHistogram] = {s: _us_histogram() for s in STAGES}
        self._jitter_us = _us_histogram()
        self.events = EventLog()
        # per step: read, estimate, control, send [us], lateness [s], in one preallocated buffer of unboxed
        # floats (its memory is the same however full it is); _n values of it are pending
        self._pending = array("d", bytes(8 * _PENDING_MAX))
        self._n = 0

    def add_timing(self, read_us: float, estimate_us: float, control_us: float, send_us: float,
                   lateness_s: float) -> None:
        """One step's stage times [us] and its lateness after the deadline [s]."""
        n = self._n
        buf = self._pending
        buf[n] = read_us
        buf[n + 1] = estimate_us
        buf[n + 2] = control_us
        buf[n + 3] = send_us
        buf[n + 4] = lateness_s
        self._n = n = n + 5
        if n >= _PENDING_MAX:
            self._flush()

    def _flush(self) -> None:
        n = self._n
        if not n:
            return
        a = np.frombuffer(self._pending, dtype=float, count=n).reshape(-1, 5)
        self._n = 0  # a is read below, before the next step writes the buffer again
        su = self._stage_us
        su["read"].add_many(a[:, 0])
        su["estimate"].add_many(a[:, 1])
        su["control"].add_many(a[:, 2])
        su["send"].add_many(a[:, 3])
        self._compute_us.add_many(a[:, 1] + a[:, 2])
        self._jitter_us.add_many(a[:, 4] * 1e6)

    @property
    def last_compute_us(self) -> float:
        """[us] estimate + control of the latest step (0.0 before the first); adds nothing to the sketches."""
        n = self._n
        if n:
            pending = self._pending
            return pending[n - 4] + pending[n - 3]
        h = self._compute_us
        return h.last if h.count else 0.0

    @property
    def compute_us(self) -> LogHistogram:
        """[us] estimate + control of each step (0 where the loop did not control)."""
        self._flush()
        return self._compute_us

    @property
    def stage_us(self) -> dict[str, LogHistogram]:
        """[us] each stage's time (``STAGES``)."""
        self._flush()
        return self._stage_us

    @property
    def jitter_us(self) -> LogHistogram:
        """[us] the lateness after each deadline."""
        self._flush()
        return self._jitter_us

    def summary(self) -> dict[str, object]:
        return {
            "steps": self.steps,
            "overruns": self.overruns,
            "fallbacks": self.fallbacks,
            "missed_reads": self.missed_reads,
            "compute_us": self.compute_us.summary(empty=0.0),
        }


class SupervisorDecision(Protocol):
    """What the loop does this period, as its supervisor decides it (``kind``: "control", "hover" or
    "idle"; a ``setpoint`` instead of the reference's; a ``yaw_rate``; ``probe``: solve, send hover)."""

    @property
    def kind(self) -> str: ...
    @property
    def setpoint(self) -> Setpoint | None: ...
    @property
    def yaw_rate(self) -> float: ...
    @property
    def probe(self) -> bool: ...


class Supervisor(Protocol):
    """What the loop needs of a supervisor (``fly``'s :class:`~flightctl.runtime.flight.FlightSupervisor`):
    asked once a period what to do, told the solver fallbacks of each solved step; its flight ``state``
    is what the loop's followers (the log, the live view) show."""

    @property
    def state(self) -> FlightState: ...
    def attach(self, loop: Loop) -> None: ...
    def decide(self, t: float, meas: VehicleState | None) -> SupervisorDecision: ...
    def observe_result(self, fallbacks: int) -> None: ...


class Loop:
    """Runs the autopilot against a transport at the clock's period."""

    def __init__(
        self,
        transport: Transport,
        autopilot: Autopilot,
        clock: Clock,
        reference: Reference,
        budgets: Budgets | None = None,
        preview: bool = True,
        on_step: Callable[[StepRecord], None] | None = None,
        read_timeout: float | None = None,
        supervisor: Supervisor | None = None,
        max_link_errors: int | None = None,
    ) -> None:
        self.transport = transport
        self.autopilot = autopilot
        self.clock = clock
        self.reference = reference
        self.budgets = budgets or Budgets()
        self.preview = preview
        self.on_step = on_step
        self.read_timeout = clock.period * 0.5 if read_timeout is None else read_timeout
        self.stats = LoopStats()
        self.last_command: Command = HOVER_COMMAND
        self._initialized = False
        self.supervisor = supervisor
        self.send_errors = 0
        self.read_errors = 0
        self.invalid_states = 0
        # lockstep sims have no failsafe to fall back on: give up after this many link errors in a row
        self.max_link_errors = max_link_errors
        self._link_errors_in_row = 0
        if supervisor is not None:
            supervisor.attach(self)

    def event(self, kind: str, detail: str = "") -> None:
        self.stats.events.append(Event(round(self.clock.now(), 6), kind, detail))

    def step(self) -> StepRecord:
        """One iteration; returns its record (also passed to ``on_step``)."""
        clock = self.clock
        transport = self.transport
        autopilot = self.autopilot
        supervisor = self.supervisor
        t = clock.now()
        perf = time.perf_counter
        ref_sp: Setpoint | None = None
        ref_prev: dict[str, np.ndarray] | None = None
        ref_us = 0.0
        previews = self.preview and autopilot.controller != "pd"
        if supervisor is None:
            # without a supervisor the reference depends on t only: take it before the read, so in
            # lockstep it is computed while the SITL steps the plant (its time counts as control)
            tr = perf()
            ref_sp = self.reference.at(t)
            if previews:
                ref_prev = self.reference.preview(t, autopilot.horizon, clock.period)
            ref_us = (perf() - tr) * 1e6
        t0 = perf()
        link_ok = True
        try:
            meas = transport.read_state(self.read_timeout)
        except Exception as exc:  # noqa: BLE001 - a failing link is "no state", handled by the failsafes
            meas = None
            link_ok = False
            self.read_errors += 1
            self._link_error(f"read: {type(exc).__name__}: {exc}", exc)
        if meas is not None and not _finite_state(meas):
            self.invalid_states += 1
            if self.invalid_states == 1 or self.invalid_states % 100 == 0:
                self.event("invalid_state", f"non-finite vehicle state dropped ({self.invalid_states} so far)")
            meas = None
        t1 = perf()
        read_us = (t1 - t0) * 1e6
        truth = transport.truth()
        t1 = perf()
        result: StepResult | None = None
        est = _NO_ESTIMATE
        probe = False
        if supervisor is not None:
            decision = supervisor.decide(t, meas)
            kind, sp_opt, yaw_rate = decision.kind, decision.setpoint, decision.yaw_rate
            probe = decision.probe
        else:
            kind, sp_opt, yaw_rate = ("control" if meas is not None else "hover"), None, 0.0
        sp = sp_opt if sp_opt is not None else (ref_sp if ref_sp is not None else self.reference.at(t))
        st = self.stats
        if meas is None:
            st.missed_reads += 1
        if (kind == "control" or probe) and (meas is not None or autopilot.initialized):
            if meas is not None:
                if not self._initialized:
                    autopilot.reset(meas)
                    self._initialized = True
                autopilot.estimate(meas)
            else:
                autopilot.predict()  # no fresh measurement this period: predict only
            t2 = perf()
            estimate_us = (t2 - t1) * 1e6
            prev = ref_prev
            if prev is None and previews:
                prev = self.reference.preview(t, autopilot.horizon, clock.period)
            result = autopilot.control(sp, prev)
            t3 = perf()
            control_us = (t3 - t2) * 1e6 + ref_us
            cmd = replace(result.command, yaw_rate=yaw_rate) if yaw_rate else result.command
            if probe:  # solved to watch the solver recover, but the hover command is what goes out
                cmd = HOVER_COMMAND
                autopilot.applied_hover()
        else:
            cmd = HOVER_COMMAND
            estimate_us = 0.0
            control_us = 0.0
            t3 = perf()
            if meas is not None and self._initialized:
                autopilot.estimate(meas)  # keep the estimate fresh while hovering
            if kind == "hover" and self._initialized:
                autopilot.applied_hover()  # the model's input this period is the hover command
        if kind != "idle":
            try:
                transport.send(cmd)
                if link_ok:
                    self._link_errors_in_row = 0  # a whole step (read and send) went through
            except (LinkError, OSError) as exc:  # a lost link must not crash the loop
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 100 == 0:
                    self.event("send_error", f"{type(exc).__name__}: {exc} ({self.send_errors} so far)")
                self._link_error(f"send: {exc}", exc)
        t4 = perf()
        send_us = (t4 - t3) * 1e6
        for ev_kind, ev_detail in transport.drain_events():  # the link's own events (REF confirmed...)
            self.event(ev_kind, ev_detail)
        # bookkeeping that the command does not wait for (in lockstep it overlaps the SITL's step)
        if result is not None:
            n_fb = 0
            for ls in result.loops:  # StepResult.fallbacks, without the generator
                if ls.fallback:
                    n_fb += 1
            st.fallbacks += n_fb
            if supervisor is not None:
                supervisor.observe_result(n_fb)
            e = autopilot.estimators
            est = (e["pitch"].position, e["roll"].position, e["vertical"].position)
        self.last_command = cmd
        b = self.budgets
        overrun = read_us > b.read or estimate_us > b.estimate or control_us > b.control or send_us > b.send
        if overrun:
            st.overruns += 1
        st.steps += 1
        lateness = clock.wait_next()
        st.add_timing(read_us, estimate_us, control_us, send_us, lateness)
        rec = StepRecord(t, sp, meas, est, result, cmd,
                         {"read": read_us, "estimate": estimate_us, "control": control_us, "send": send_us},
                         lateness, overrun, truth)
        if self.on_step is not None:
            self.on_step(rec)
        return rec

    def _link_error(self, what: str, exc: BaseException) -> None:
        self._link_errors_in_row += 1
        if self._link_errors_in_row == 1:
            self.event("link_error", what)
        if self.max_link_errors is not None and self._link_errors_in_row >= self.max_link_errors:
            raise LinkError(f"{self.transport.uri}: {self._link_errors_in_row} link errors in a row, "
                            f"giving up ({what})") from exc

    def run(self, duration: float) -> LoopStats:
        n = int(round(duration / self.clock.period))
        for _ in range(n):
            self.step()
        return self.stats
