"""``sitl://HOST:PORT``: the built-in SITL in lockstep over UDP (MAVLink 2 HIL, time_usec driven).

The SITL is a separate program (``flightctl sitl --lockstep PORT`` = ``python -m sitl.lockstep``);
wire format and handshake in :mod:`protocols.hil`. ``open()`` sends the setup (plant, model, plant
options, initial position, seed, period: what the scenario builds for ``inproc://``) and receives the
state at t0. Each ``send(cmd)`` sends HIL_ACTUATOR_CONTROLS stamped with the current simulated time and
returns; the next ``read_state`` waits for the SITL's answer, the state one period later (resending
every ``retry`` s; the SITL answers a repeat from its cache, it never steps twice), so the loop's own
bookkeeping of a step overlaps the SITL's plant step. No answer within ``timeout`` -> ``LinkError``
from ``read_state`` (the loop counts it, the failsafes see the missing state). ``close()`` does not wait
for the answer to a step still in flight: the SITL may take that last step after the link has closed.
Simulated time equals controller time whatever the pacing (unpaced in ``sim``, wall clock in ``fly``).

With the float64 companions (default) the numbers are those of ``inproc://`` bit for bit; ``?exact=0``
uses only the standard float32 fields (see :mod:`protocols.hil` on precision).

URI: ``sitl://HOST:PORT[?timeout=S&retry=S&spin=S&exact=0|1&standard=0|1]`` (default 127.0.0.1:4560,
timeout 1 s, retry 0.2 s, spin auto, exact 1, standard = not exact). A step's answer is waited for in
the kernel: one blocking ``recv`` woken by the datagram (the socket's ``SO_RCVTIMEO`` returns it every
:data:`WAIT_SLICE_S` to look at the retry and timeout clocks; ``select`` for what is left below a slice).
``spin``: how long a step polls for the answer first (``sched_yield`` between polls) before it waits so;
``auto`` (default) = :data:`AUTO_SPIN_S` (0.3 ms, about what the SITL takes to answer) while this process has a
single thread, else 0: a short poll spares a quiet machine the wake-up of an idle CPU, and a long one makes the
process a CPU hog on cores shared with other work (measured 2026-12-22 on 2 cores, see
docs/developers/performance.md); with other threads it would hold the GIL against them (an in-process SITL is
the very thread it waits for). Options: ``setup`` (dict, see
:func:`sim_setup`; None = :data:`DEFAULT_SETUP`: the SITL's default plant on the ground at the origin,
what ``fly`` needs), ``period`` [s] (``fly`` passes its loop period), ``timeout``, ``retry``, ``spin``, ``exact``,
``standard`` (ask the SITL for the float32 LOCAL_POSITION_NED / ATTITUDE / EXTENDED_SYS_STATE too).
"""

from __future__ import annotations

import os
import select
import socket
import struct
import threading
import time
from typing import Any

from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, VehicleState
from protocols import hil
from protocols.mavlink import mavlink2, new_codec

__all__ = ["DEFAULT_SETUP", "SitlTransport", "SitlTruth", "sim_setup"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 4560
_yield = getattr(os, "sched_yield", lambda: None)
AUTO_SPIN_S = 0.0003
"""``spin=auto``: poll this long for an answer before waiting in the kernel, when this process runs no other
thread (else 0; see the module doc)."""
_MAX_DATAGRAM = 65535
_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
WAIT_SLICE_S = 0.02
"""The longest one wait in the kernel lasts (``SO_RCVTIMEO`` of the link's socket): a blocked ``recv`` returns
at least this often to look at the clock (the retry and the timeout of a step)."""
DEFAULT_SETUP: dict[str, Any] = {"v": 1, "initial": [0.0, 0.0, 0.0], "flying": False}
"""The setup sent without an explicit ``setup`` (``flightctl fly --link sitl://...``): the SITL's default
plant, model, plant options and seed, on the ground at (0, 0, 0), not flying -- take-off is the
controller's, exactly as ``fly`` over ``inproc://``."""


SitlTruth = hil.HilTruth
"""The SITL plant's noise-free state (the fields of ``sitl.plant.linear.PlantState``), as decoded."""


def sim_setup(plant: str, config_data: dict[str, Any], plant_options: dict[str, Any],
              initial: tuple[float, float, float], seed: int, period: float, flying: bool = True) -> dict[str, Any]:
    """The setup that makes the SITL build the plant ``flightctl.sim.build`` builds for ``inproc://``.

    ``config_data``: the resolved paper.toml data (its ``[model]`` num/den/input_unit are sent);
    ``plant_options``: the scenario's ``[plant]`` table with the overrides applied.
    """
    model = {
        loop: {k: tbl[k] for k in ("num", "den", "input_unit") if k in tbl}
        for loop, tbl in config_data.get("model", {}).items() if isinstance(tbl, dict)
    }
    return {"v": 1, "plant": plant, "model": model, "options": dict(plant_options),
            "initial": [float(v) for v in initial], "seed": int(seed), "period": float(period), "flying": bool(flying)}


def _truthy(v: Any) -> bool:
    return str(v).strip().lower() not in ("0", "false", "no", "off", "")


class SitlTransport(Transport):
    scheme = "sitl"

    def __init__(self, uri: str = f"sitl://{DEFAULT_HOST}:{DEFAULT_PORT}", **options: Any) -> None:
        super().__init__(uri, **options)
        self.host = self.host or DEFAULT_HOST
        self.port: int = self.port or DEFAULT_PORT
        q = self.query
        try:
            self.timeout = float(options.get("timeout", q.get("timeout", 1.0)))
            self.retry = float(options.get("retry", q.get("retry", 0.2)))
        except (TypeError, ValueError) as exc:
            raise LinkError(f"{uri!r}: timeout and retry must be numbers of seconds: {exc}") from None
        self.exact = _truthy(options.get("exact", q.get("exact", "1")))
        spin = str(options.get("spin", q.get("spin", "auto")))
        self.spin_auto = spin == "auto"
        try:
            self.spin = AUTO_SPIN_S if self.spin_auto else float(spin)
        except ValueError:
            raise LinkError(f"{uri!r}: spin must be 'auto' or a number of seconds, not {spin!r}") from None
        if not self.timeout > 0.0 or not self.retry > 0.0:
            raise LinkError(f"{uri!r}: timeout and retry must be > 0")
        if not 0.0 <= self.spin <= self.timeout:
            raise LinkError(f"{uri!r}: spin must be in [0, timeout]")
        setup = options.get("setup")
        self.setup: dict[str, Any] = dict(setup) if setup is not None else dict(DEFAULT_SETUP)
        if "period" in options:
            self.setup["period"] = float(options["period"])
        self.period = float(self.setup.get("period", 0.01))
        # an exact client reads the float64 companions only: spare the SITL the float32 duplicates
        self.setup.setdefault("standard", _truthy(options.get("standard", q.get("standard", not self.exact))))
        self._codec = new_codec(src_system=1, src_component=1)
        self._sock: socket.socket | None = None
        self._state: VehicleState | None = None  # the last state received, as read_state returns it
        # the step in flight: (datagram, its t_us, sent at, the event bits it carries)
        self._pending: tuple[bytes, int, float, int] | None = None
        self._truth: SitlTruth | None = None
        self._fresh = False
        self._lost = False
        self._events = 0
        self._armed = False
        self._slice = min(WAIT_SLICE_S, self.retry, self.timeout)
        self._kwait = False  # the socket blocks in recv for at most _slice (SO_RCVTIMEO): one syscall a wait
        self._dontwait = 0  # MSG_DONTWAIT when _kwait: a poll of that blocking socket
        for k in ("timeouts", "retries", "stale_replies", "sitl_errors", "datagrams_rx"):
            self._health.detail[k] = 0

    # -- lifecycle ----------------------------------------------------------------------------------
    def _open_link(self) -> None:
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((self.host, self.port))
            self._kwait = self._kernel_wait(sock)  # else non-blocking: _datagram() polls, then waits in select()
            self._dontwait = _DONTWAIT if self._kwait else 0
        except OSError as exc:
            sock.close()
            raise LinkError(f"{self.uri}: cannot open UDP socket: {exc}") from exc
        self._sock = sock
        try:
            dgram = hil.encode_setup(self._codec, self.setup)
            state = self._exchange(dgram, after_us=None, what="setup")
        except BaseException:
            self._sock = None
            sock.close()
            raise
        self._accept(state)

    def _kernel_wait(self, sock: socket.socket) -> bool:
        """Make ``sock`` block in ``recv`` for at most :attr:`_slice` (``SO_RCVTIMEO``): a step's answer is
        then waited for in one system call, woken by its arrival. False (``sock`` left non-blocking) where the
        platform has no ``MSG_DONTWAIT`` / ``SO_RCVTIMEO``."""
        if _DONTWAIT and hasattr(socket, "SO_RCVTIMEO"):
            sec = int(self._slice)
            usec = max(1, round((self._slice - sec) * 1e6)) if sec == 0 else round((self._slice - sec) * 1e6)
            try:
                sock.setblocking(True)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", sec, usec))
                return True
            except (OSError, struct.error):
                pass
        sock.setblocking(False)
        return False

    def _close_link(self) -> None:
        self._pending = None
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    # -- data ---------------------------------------------------------------------------------------
    def _read_state(self, timeout: float) -> VehicleState | None:
        if self._pending is not None:
            # lockstep: the answer to the step in flight, waited for up to the link's own timeout (not
            # the loop's ``timeout``): simulated time never moves without it, so a slow host must not
            # turn into a missed read
            self._complete()
            self._fresh = False
            return self._state
        if self._fresh or (self._state is not None and not self._lost):
            self._fresh = False
            return self._state
        # the last step's answer never came: wait a little for a late one, else report nothing
        st = self._receive(time.monotonic() + timeout, after_us=self._state.t_us if self._state else None)
        if st is None:
            return None
        self._accept(st)
        self._fresh = False
        return self._state

    def _send(self, cmd: Command) -> None:
        if self._pending is not None:
            self._complete()  # one step in flight at a time: a second send first takes the first's answer
        state = self._state
        t_us = state.t_us if state is not None else 0
        events = self._events
        dgram = hil.encode_command(self._codec, t_us, (cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate),
                                   hil.FLAG_LOCKSTEP | events, _ARMED if self._armed else 0, exact=self.exact)
        sent_at = self._transmit(dgram)
        # the answer is taken by the next read_state(): the loop's bookkeeping of this step runs while
        # the SITL steps the plant
        self._pending = (dgram, t_us, sent_at, events)
        self._fresh = False

    def _complete(self) -> None:
        pending, self._pending = self._pending, None
        assert pending is not None
        dgram, t_us, sent_at, events = pending
        try:
            state = self._polled_answer(t_us) or self._await(dgram, t_us, sent_at, None)
        except LinkError:
            self._lost, self._fresh = True, False
            raise
        # applied by the SITL exactly once (its time_usec dedup covers our retries); an action taken
        # while this step was in flight stays for the next one
        self._events &= ~events
        self._accept(state)

    @property
    def link_lost(self) -> bool:
        """True after a step's answer did not come within ``timeout`` (the ``LinkError`` of ``read_state``),
        until the next state arrives; False on a link not open."""
        return self._open and self._lost

    def truth(self) -> SitlTruth | None:
        """The SITL plant's noise-free state at the current simulated time (for metrics and plots)."""
        return self._truth

    # -- flight actions: events on the next step ------------------------------------------------------
    def _action(self, name: FlightAction) -> None:
        if name == "arm":
            self._armed = True
            return
        bit = {"takeoff": hil.EVT_TAKEOFF, "land": hil.EVT_LAND, "emergency": hil.EVT_EMERGENCY}[name]
        self._events |= bit
        if name == "takeoff":
            self._armed = True

    # -- internals ----------------------------------------------------------------------------------
    def _accept(self, st: tuple[VehicleState, hil.HilTruth | None]) -> None:
        state, truth = st
        self._state = state
        if truth is not None:
            self._truth = truth
        self._fresh = True
        self._lost = False

    @staticmethod
    def _vehicle_state(s: hil.HilState) -> VehicleState:
        """The state the loop reads from a decoded HIL state (the SITL's status bits as its flags)."""
        status = s.status
        return VehicleState(s.t_us, s.position, s.velocity, s.attitude, 100.0, bool(status & hil.STATUS_LANDED),
                            status, bool(status & hil.STATUS_FLYING), bool(status & hil.STATUS_EMERGENCY))

    def _exchange(self, dgram: bytes, after_us: int | None, what: str) -> tuple[VehicleState, hil.HilTruth | None]:
        """Send ``dgram`` and wait for its answer (see :meth:`_await`)."""
        return self._await(dgram, after_us, self._transmit(dgram), what)

    def _transmit(self, dgram: bytes) -> float:
        """One datagram out; returns the monotonic time it left."""
        sock = self._sock
        if sock is None:
            raise LinkError(f"{self.uri}: link is not open")
        try:
            sock.send(dgram, self._dontwait)
        except (ConnectionRefusedError, BlockingIOError):
            pass  # ICMP unreachable from an earlier send / a full buffer: the retry covers it
        except OSError as exc:
            raise LinkError(f"{self.uri}: send failed: {exc}") from exc
        return time.monotonic()

    def _await(self, dgram: bytes, after_us: int | None, sent_at: float,
               what: str | None) -> tuple[VehicleState, hil.HilTruth | None]:
        """The first state newer than ``after_us``; ``dgram`` (sent at ``sent_at``) is sent again every
        ``retry`` s; none within ``timeout`` of ``sent_at`` -> LinkError."""
        deadline = sent_at + self.timeout
        next_retry = sent_at + self.retry
        while True:
            got = self._receive(min(deadline, next_retry), after_us)
            if got is not None:
                return got
            if time.monotonic() >= deadline:
                self._health.detail["timeouts"] += 1
                step = what or f"step at t={after_us} us"  # what: None for a step (named by its time)
                raise LinkError(f"{self.uri}: no answer from the SITL to the {step} within {self.timeout:g} s")
            self._health.detail["retries"] += 1
            next_retry = self._transmit(dgram) + self.retry

    def _datagram(self, sock: socket.socket, until: float) -> bytes | None:
        """The next datagram before ``until`` (monotonic): polled for ``spin`` s, then waited for in the
        kernel: in ``recv`` itself (one system call, at most one :data:`WAIT_SLICE_S` at a time) while at
        least a slice is left, else in ``select`` up to ``until``."""
        spin = self.spin
        if spin and self.spin_auto and threading.active_count() > 1:
            spin = 0.0  # polling would hold the GIL against this process's other threads (an in-process SITL)
        now = time.monotonic()
        spin_until = now + spin
        kwait, wait_slice, dontwait = self._kwait, self._slice, self._dontwait
        while True:
            block = kwait and now >= spin_until and until - now >= wait_slice
            try:
                return sock.recv(_MAX_DATAGRAM, 0 if block else dontwait)
            except BlockingIOError:  # nothing yet (a blocking recv: a slice passed)
                pass
            except ConnectionRefusedError:  # nobody listens (yet): keep waiting until the deadline
                time.sleep(max(0.0, min(until - time.monotonic(), 0.01)))
            except OSError as exc:
                raise LinkError(f"{self.uri}: receive failed: {exc}") from exc
            now = time.monotonic()
            if now >= until:
                return None
            if now < spin_until:
                _yield()  # if the SITL shares this CPU, let it run (a bare spin would hold it off)
            elif not (kwait and until - now >= wait_slice):
                select.select([sock], [], [], until - now)

    def _polled_answer(self, after_us: int) -> tuple[VehicleState, hil.HilTruth | None] | None:
        """The answer to the step in flight (the first state newer than ``after_us``) if it comes within the
        poll window (``spin``), else None (:meth:`_await` then waits on): :meth:`_datagram`'s poll and
        :meth:`_judge`, without the calls and clocks a wait in the kernel needs."""
        sock = self._sock
        spin = self.spin
        if sock is None or not spin or (self.spin_auto and threading.active_count() > 1):
            return None
        recv, dontwait, clock = sock.recv, self._dontwait, time.monotonic
        end = clock() + spin
        while True:
            try:
                data = recv(_MAX_DATAGRAM, dontwait)
            except BlockingIOError:
                if clock() >= end:
                    return None
                _yield()  # if the SITL shares this CPU, let it run (a bare spin would hold it off)
                continue
            except OSError:  # nobody listens, or worse: the general wait reports it
                return None
            got = self._judge(data, after_us)
            if got is not None:
                return got
            if clock() >= end:
                return None

    def _receive(self, until: float, after_us: int | None) -> tuple[VehicleState, hil.HilTruth | None] | None:
        sock = self._sock
        if sock is None:
            return None
        while True:
            data = self._datagram(sock, until)
            if data is None:
                return None
            got = self._judge(data, after_us)
            if got is not None:
                return got

    def _judge(self, data: bytes, after_us: int | None) -> tuple[VehicleState, hil.HilTruth | None] | None:
        """One datagram: the state it carries when newer than ``after_us``, else None (counted: stale,
        malformed or foreign); a STATUSTEXT error from the SITL raises LinkError."""
        h = self._health
        h.detail["datagrams_rx"] += 1
        exact = self.exact
        fast = hil.decode_reply_values(self._codec, data) if exact else None
        if fast is not None:  # a step's reply: straight into the loop's state (what decode() makes of it)
            v, w = fast
            t_us = round(v[0] * 1e6)
            if after_us is not None and t_us <= after_us:
                h.stale += 1
                h.detail["stale_replies"] += 1
                return None
            status = v[10]
            state = VehicleState(t_us, (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), 100.0,
                                 bool(status & hil.STATUS_LANDED), status, bool(status & hil.STATUS_FLYING),
                                 bool(status & hil.STATUS_EMERGENCY))
            return state, hil.HilTruth(w[0], (w[1], w[2], w[3]), (w[4], w[5], w[6]), (w[7], w[8], w[9]), w[10],
                                       (w[11], w[12], w[13]))
        d = hil.decode(self._codec, data, exact=exact)
        if d.bad:
            h.malformed += d.bad
        if d.error is not None:
            h.detail["sitl_errors"] += 1
            raise LinkError(f"{self.uri}: SITL says: {d.error}")
        if d.state is None:
            if not d.bad:
                h.foreign += 1
            return None
        if after_us is not None and d.state.t_us <= after_us:
            h.stale += 1
            h.detail["stale_replies"] += 1
            return None
        return self._vehicle_state(d.state), d.truth
