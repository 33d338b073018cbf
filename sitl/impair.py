"""Seeded link impairments for the SITL's UDP faces: loss, burst loss, delay with jitter (and so
reordering), duplication and outages, applied to datagrams on their real path.

Pure and clock-free: a :class:`LinkImpairment` takes datagrams with the time they were sent
(``submit``) and hands them back when they are due (``due``); the server owns the sockets and the
clock. It holds one :class:`Channel` per direction (``up``: client -> vehicle, ``down``: vehicle ->
client). The two directions draw their loss, delay and duplication independently; an outage is a
property of the radio link, so both directions share one outage schedule.

Spec (``--impair``), comma-separated ``key=value``; durations take ``s``, ``ms`` or ``us`` (bare
numbers are seconds)::

    loss=0.1          probability that a datagram is lost (with burst=: the long-run loss rate)
    burst=4           Gilbert-Elliott burst loss: mean burst length [datagrams]; 0 = iid loss.
                      A burst ends with a delivered datagram, so loss <= burst / (1 + burst):
                      burst=1 allows loss up to 0.5, burst=4 up to 0.8 (a larger loss is refused)
    delay=20ms        one-way delay
    jitter=10ms       uniform +- jitter around the delay; datagrams overtake each other (reordering)
    dup=0.01          probability that a datagram arrives twice (the copy with its own delay)
    outage=0.3s/5s    an outage of 0.3 s every 5 s (the first one 5 s after the first datagram)
    outage=0.3s/~5s   outages of 0.3 s with exponential gaps of mean 5 s between them
    outage=0.5s@2s    one outage of 0.5 s, 2 s after the first datagram

A datagram submitted while the link is out is lost. The same seed gives the same impairment for the
same sequence of (datagram, time) submissions.
"""

from __future__ import annotations

import heapq
import random
import re
from dataclasses import dataclass, fields
from typing import Any, Generic, TypeVar

__all__ = ["Channel", "ImpairSpec", "LinkImpairment", "Outages", "parse_duration"]

T = TypeVar("T")

_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us)?\s*$")
_UNIT_S = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}


def parse_duration(text: str, key: str = "duration") -> float:
    """``"20ms"`` -> 0.02 [s]; ``"0.3s"``, ``"300us"`` and bare seconds too. ValueError names ``key``."""
    m = _DURATION.match(text)
    if m is None:
        raise ValueError(f"impair: {key}={text!r} is not a duration (e.g. 20ms, 0.3s, 300us)")
    return float(m.group(1)) * _UNIT_S[m.group(2)]


def _probability(text: str, key: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise ValueError(f"impair: {key}={text!r} is not a number in [0, 1]") from None
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"impair: {key}={p} outside allowed range [0, 1]")
    return p


@dataclass(frozen=True)
class ImpairSpec:
    """What a link does to datagrams. Times in seconds, probabilities in [0, 1]."""

    loss: float = 0.0
    burst: float = 0.0
    """Mean length of a loss burst [datagrams] (Gilbert-Elliott); 0 = independent losses."""
    delay_s: float = 0.0
    jitter_s: float = 0.0
    dup: float = 0.0
    outage_s: float = 0.0
    """Length of one outage; 0 = no outages."""
    outage_every_s: float = 0.0
    """Periodic outages: the period; random outages: the mean gap between them."""
    outage_random: bool = False
    outage_at_s: float | None = None
    """One outage at this time after the first datagram (instead of periodic ones)."""

    KEYS = ("loss", "burst", "delay", "jitter", "dup", "outage")

    @classmethod
    def parse(cls, spec: str) -> ImpairSpec:
        """``"loss=0.1,delay=20ms,jitter=10ms,outage=0.3s/5s"`` -> ImpairSpec. Errors name the key."""
        kw: dict[str, object] = {}
        for item in filter(None, (s.strip() for s in spec.split(","))):
            if "=" not in item:
                raise ValueError(f"impair: {item!r} is not KEY=VALUE (keys: {', '.join(cls.KEYS)})")
            key, value = (s.strip() for s in item.split("=", 1))
            if key in ("loss", "dup"):
                kw[key] = _probability(value, key)
            elif key == "burst":
                try:
                    burst = float(value)
                except ValueError:
                    raise ValueError(f"impair: burst={value!r} is not a number of datagrams") from None
                if burst != 0 and not 1.0 <= burst <= 1e6:
                    raise ValueError(f"impair: burst={value} outside allowed range [1, 1e6] (or 0 = iid)")
                kw["burst"] = burst
            elif key in ("delay", "jitter"):
                kw[f"{key}_s"] = parse_duration(value, key)
            elif key == "outage":
                kw.update(cls._parse_outage(value))
            else:
                raise ValueError(f"impair: unknown key {key!r} (keys: {', '.join(cls.KEYS)})")
        return cls(**kw)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        if not self.burst:
            return
        if self.loss >= 1.0:
            raise ValueError("impair: loss=1 with burst= leaves no good state; use loss=1 alone")
        most = self.max_burst_loss(self.burst)
        if self.loss > most * (1.0 + 1e-12):
            raise ValueError(
                f"impair: loss={self.loss:g} with burst={self.burst:g} outside allowed range [0, {most:.6g}]: "
                f"bursts of mean length {self.burst:g} end with a delivered datagram, so at most "
                f"burst/(1+burst) is lost; for loss={self.loss:g} give burst >= {self.loss / (1.0 - self.loss):.6g}")

    @staticmethod
    def max_burst_loss(burst: float) -> float:
        """The largest long-run loss rate with bursts of mean length ``burst``: ``burst / (1 + burst)``
        (every burst followed by exactly one delivered datagram)."""
        return burst / (1.0 + burst)

    @staticmethod
    def _parse_outage(value: str) -> dict[str, object]:
        if "@" in value:
            dur, at = value.split("@", 1)
            return {"outage_s": parse_duration(dur, "outage"), "outage_at_s": parse_duration(at, "outage")}
        if "/" not in value:
            raise ValueError(f"impair: outage={value!r}: give DURATION/PERIOD, DURATION/~MEAN or DURATION@TIME")
        dur, every = value.split("/", 1)
        random_gaps = every.strip().startswith("~")
        period = parse_duration(every.strip().lstrip("~"), "outage")
        if period <= 0:
            raise ValueError(f"impair: outage={value!r}: the period must be > 0")
        return {"outage_s": parse_duration(dur, "outage"), "outage_every_s": period, "outage_random": random_gaps}

    @property
    def clean(self) -> bool:
        """True when the spec changes nothing."""
        return self == ImpairSpec()

    def __str__(self) -> str:
        parts = []
        for key, val in (("loss", self.loss), ("burst", self.burst), ("dup", self.dup)):
            if val:
                parts.append(f"{key}={val:g}")
        for key, val in (("delay", self.delay_s), ("jitter", self.jitter_s)):
            if val:
                parts.append(f"{key}={val * 1e3:g}ms")
        if self.outage_s:
            if self.outage_at_s is not None:
                parts.append(f"outage={self.outage_s:g}s@{self.outage_at_s:g}s")
            else:
                tilde = "~" if self.outage_random else ""
                parts.append(f"outage={self.outage_s:g}s/{tilde}{self.outage_every_s:g}s")
        return ",".join(parts)

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Outages:
    """When the link is out. Times in microseconds; the schedule starts at the first query
    (:meth:`down`), so "5 s after the first datagram" means the flight's, not the server's, start."""

    def __init__(self, spec: ImpairSpec, rng: random.Random) -> None:
        self.spec = spec
        self._rng = rng
        self._t0: int | None = None
        self._next: tuple[int, int] | None = None  # the current or next random outage [start, end) us
        self._forced: list[tuple[int, int]] = []
        self.count = 0
        """Outages begun so far (scheduled and forced)."""
        self._last_in: tuple[int, int] | None = None

    def force(self, now_us: int, duration_s: float) -> None:
        """An outage from ``now_us`` for ``duration_s`` (for tests: an outage at a chosen moment)."""
        self._forced.append((now_us, now_us + round(duration_s * 1e6)))

    def _interval(self, now_us: int) -> tuple[int, int] | None:
        """The outage interval that holds ``now_us``, or None."""
        for iv in self._forced:
            if iv[0] <= now_us < iv[1]:
                return iv
        s = self.spec
        if s.outage_s <= 0:
            return None
        if self._t0 is None:
            self._t0 = now_us
        t = now_us - self._t0
        dur = round(s.outage_s * 1e6)
        if s.outage_at_s is not None:
            start = round(s.outage_at_s * 1e6)
            return (self._t0 + start, self._t0 + start + dur) if start <= t < start + dur else None
        period = round(s.outage_every_s * 1e6)
        if not s.outage_random:
            k = t // period
            if k >= 1 and t - k * period < dur:
                return self._t0 + k * period, self._t0 + k * period + dur
            return None
        if self._next is None:
            start = self._t0 + round(self._rng.expovariate(1.0 / s.outage_every_s) * 1e6)
            self._next = (start, start + dur)
        while now_us >= self._next[1]:  # times only move forward: draw the following gaps in order
            start = self._next[1] + round(self._rng.expovariate(1.0 / s.outage_every_s) * 1e6)
            self._next = (start, start + dur)
        return self._next if self._next[0] <= now_us else None

    def down(self, now_us: int) -> bool:
        iv = self._interval(now_us)
        if iv is not None and iv != self._last_in:
            self._last_in = iv
            self.count += 1
        return iv is not None


class Channel(Generic[T]):
    """One direction of an impaired link: ``submit`` datagrams as they are sent, collect them from
    ``due`` when they arrive (in arrival order; equal arrival times keep the sending order). An item
    is the datagram, or whatever the server carries with it (its address, its socket)."""

    def __init__(self, spec: ImpairSpec, rng: random.Random, outages: Outages) -> None:
        self.spec = spec
        self._rng = rng
        self._outages = outages
        self._queue: list[tuple[int, int, T]] = []  # (arrival us, submission number, datagram)
        self._n = 0
        self._bad = False  # Gilbert-Elliott state
        self._last_delivered = -1
        # Gilbert-Elliott with a lossless good and an always-losing bad state: bursts last 1 / r on average
        # and the long-run loss is p / (p + r), so p = loss r / (1 - loss) (<= 1 for every spec accepted)
        r = 1.0 / spec.burst if spec.burst else 1.0
        self._p_good_to_bad = min(1.0, spec.loss * r / (1.0 - spec.loss)) if spec.burst and spec.loss < 1 else 0.0
        self._p_bad_to_good = r
        self.stats = {"submitted": 0, "delivered": 0, "lost": 0, "lost_outage": 0, "duplicated": 0,
                      "delayed": 0, "reordered": 0}

    def _lost(self) -> bool:
        s = self.spec
        if not s.burst:
            return s.loss > 0 and self._rng.random() < s.loss
        if self._bad:
            if self._rng.random() < self._p_bad_to_good:
                self._bad = False
        elif self._rng.random() < self._p_good_to_bad:
            self._bad = True
        return self._bad

    def _arrival(self, now_us: int) -> int:
        s = self.spec
        d = s.delay_s
        if s.jitter_s:
            d += self._rng.uniform(-s.jitter_s, s.jitter_s)
        return now_us + max(0, round(d * 1e6))

    def submit(self, data: T, now_us: int) -> None:
        self.stats["submitted"] += 1
        if self._outages.down(now_us):
            self.stats["lost_outage"] += 1
            return
        if self._lost():
            self.stats["lost"] += 1
            return
        copies = 2 if self.spec.dup and self._rng.random() < self.spec.dup else 1
        if copies == 2:
            self.stats["duplicated"] += 1
        for _ in range(copies):
            t = self._arrival(now_us)
            if t > now_us:
                self.stats["delayed"] += 1
            heapq.heappush(self._queue, (t, self._n, data))  # n is unique: items are never compared
        self._n += 1

    def due(self, now_us: int) -> list[T]:
        out: list[T] = []
        q = self._queue
        while q and q[0][0] <= now_us:
            _, n, data = heapq.heappop(q)
            if n < self._last_delivered:
                self.stats["reordered"] += 1
            self._last_delivered = max(self._last_delivered, n)
            out.append(data)
        self.stats["delivered"] += len(out)
        return out

    def next_due_us(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    def __len__(self) -> int:
        return len(self._queue)


class LinkImpairment:
    """Both directions of one impaired link, seeded: ``up`` (client -> vehicle) and ``down``."""

    def __init__(self, spec: ImpairSpec | str, seed: int = 0) -> None:
        self.spec = ImpairSpec.parse(spec) if isinstance(spec, str) else spec
        self.seed = seed
        # string seeds are hashed with SHA-512 by random.Random: stable across runs and platforms
        self.outages = Outages(self.spec, random.Random(f"impair/{seed}/outage"))
        self.up: Channel[Any] = Channel(self.spec, random.Random(f"impair/{seed}/up"), self.outages)
        self.down: Channel[Any] = Channel(self.spec, random.Random(f"impair/{seed}/down"), self.outages)

    def next_due_us(self) -> int | None:
        times = [t for t in (self.up.next_due_us(), self.down.next_due_us()) if t is not None]
        return min(times) if times else None

    def stats(self) -> dict[str, object]:
        """What the impairment did, per direction, plus the outages begun (a JSON-ready dict)."""
        return {"spec": str(self.spec), "seed": self.seed, "outages": self.outages.count,
                "up": dict(self.up.stats), "down": dict(self.down.stats)}
