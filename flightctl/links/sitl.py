"""``sitl://HOST:PORT``: the built-in SITL in lockstep over UDP (MAVLink 2 HIL, time_usec driven).

The SITL is a separate program (``flightctl sitl --lockstep PORT`` = ``python -m sitl.lockstep``);
wire format and handshake in :mod:`protocols.hil`. ``open()`` sends the setup (plant, model, plant
options, initial position, seed, period: what the scenario builds for ``inproc://``) and receives the
state at t0. Each ``send(cmd)`` sends HIL_ACTUATOR_CONTROLS stamped with the current simulated time and
blocks until the SITL answers with the state one period later (resending every ``retry`` s; the SITL
answers a repeat from its cache, it never steps twice); no answer within ``timeout`` -> ``LinkError``
(the loop counts it, the failsafes see the missing state). ``read_state`` returns that state, so
simulated time equals controller time whatever the pacing (unpaced in ``sim``, wall clock in ``fly``).

With the float64 companions (default) the numbers are those of ``inproc://`` bit for bit; ``?exact=0``
uses only the standard float32 fields (see :mod:`protocols.hil` on precision).

URI: ``sitl://HOST:PORT[?timeout=S&retry=S&exact=0|1&standard=0|1]`` (default 127.0.0.1:4560,
timeout 1 s, retry 0.2 s, exact 1, standard = not exact). Options: ``setup`` (dict, see
:func:`sim_setup`; None = :data:`DEFAULT_SETUP`: the SITL's default plant on the ground at the origin,
what ``fly`` needs), ``period`` [s] (``fly`` passes its loop period), ``timeout``, ``retry``, ``exact``,
``standard`` (ask the SITL for the float32 LOCAL_POSITION_NED / ATTITUDE / EXTENDED_SYS_STATE too).
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass
from typing import Any

from flightctl.links.base import LinkError, Transport
from flightctl.messages import Command, VehicleState
from protocols import hil
from protocols.mavlink import mavlink2, new_codec

__all__ = ["DEFAULT_SETUP", "SitlTransport", "SitlTruth", "sim_setup"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 4560
_MAX_DATAGRAM = 65535
DEFAULT_SETUP: dict[str, Any] = {"v": 1, "initial": [0.0, 0.0, 0.0], "flying": False}
"""The setup sent without an explicit ``setup`` (``flightctl fly --link sitl://...``): the SITL's default
plant, model, plant options and seed, on the ground at (0, 0, 0), not flying -- take-off is the
controller's, exactly as ``fly`` over ``inproc://``."""


@dataclass(frozen=True, slots=True)
class SitlTruth:
    """The SITL plant's noise-free state (the fields of ``sitl.plant.linear.PlantState``)."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    attitude: tuple[float, float, float]
    gamma: float = 0.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)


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
    autonomous_takeoff = False

    def __init__(self, uri: str = f"sitl://{DEFAULT_HOST}:{DEFAULT_PORT}", **options: Any) -> None:
        super().__init__(uri, **options)
        self.host = self.host or DEFAULT_HOST
        self.port: int = self.port or DEFAULT_PORT
        q = self.query
        self.timeout = float(options.get("timeout", q.get("timeout", 1.0)))
        self.retry = float(options.get("retry", q.get("retry", 0.2)))
        self.exact = _truthy(options.get("exact", q.get("exact", "1")))
        if not self.timeout > 0.0 or not self.retry > 0.0:
            raise LinkError(f"{uri}: timeout and retry must be > 0")
        setup = options.get("setup")
        self.setup: dict[str, Any] = dict(setup) if setup is not None else dict(DEFAULT_SETUP)
        if "period" in options:
            self.setup["period"] = float(options["period"])
        self.period = float(self.setup.get("period", 0.01))
        # an exact client reads the float64 companions only: spare the SITL the float32 duplicates
        self.setup.setdefault("standard", _truthy(options.get("standard", q.get("standard", not self.exact))))
        self._codec = new_codec(src_system=1, src_component=1)
        self._sock: socket.socket | None = None
        self._sock_timeout = math.inf  # what the socket's settimeout() was last set to
        self._state: hil.HilState | None = None
        self._truth: SitlTruth | None = None
        self._fresh = False
        self._lost = False
        self._events = 0
        self._armed = False
        for k in ("timeouts", "retries", "stale_replies", "sitl_errors", "datagrams_rx"):
            self._health.detail[k] = 0

    # -- lifecycle ----------------------------------------------------------------------------------
    def _open_link(self) -> None:
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((self.host, self.port))
        except OSError as exc:
            raise LinkError(f"{self.uri}: cannot open UDP socket: {exc}") from exc
        self._sock = sock
        self._sock_timeout = math.inf
        try:
            dgram = hil.encode_setup(self._codec, self.setup)
            state = self._exchange(dgram, after_us=None, what="setup")
        except BaseException:
            self._sock = None
            sock.close()
            raise
        self._accept(state)

    def _close_link(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    # -- data ---------------------------------------------------------------------------------------
    def _read_state(self, timeout: float) -> VehicleState | None:
        if self._fresh or (self._state is not None and not self._lost):
            self._fresh = False
            return self._vehicle_state()
        # the last step's answer never came: wait a little for a late one, else report nothing
        st = self._receive(time.monotonic() + timeout, after_us=self._state.t_us if self._state else None)
        if st is None:
            return None
        self._accept(st)
        self._fresh = False
        return self._vehicle_state()

    def _send(self, cmd: Command) -> None:
        t_us = self._state.t_us if self._state is not None else 0
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0
        dgram = hil.encode_command(self._codec, t_us, (cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate),
                                   hil.FLAG_LOCKSTEP | self._events, mode, exact=self.exact)
        try:
            state = self._exchange(dgram, after_us=t_us, what=f"step at t={t_us} us")
        except LinkError:
            self._lost, self._fresh = True, False
            raise
        self._events = 0  # applied by the SITL exactly once (its time_usec dedup covers our retries)
        self._accept(state)

    def truth(self) -> SitlTruth | None:
        """The SITL plant's noise-free state at the current simulated time (for metrics and plots)."""
        return self._truth

    # -- flight actions: events on the next step ------------------------------------------------------
    def arm(self) -> None:
        self._armed = True

    def _action(self, name: str) -> None:
        bit = {"takeoff": hil.EVT_TAKEOFF, "land": hil.EVT_LAND, "emergency": hil.EVT_EMERGENCY}.get(name, 0)
        self._events |= bit
        if name == "takeoff":
            self._armed = True

    # -- internals ----------------------------------------------------------------------------------
    def _accept(self, st: tuple[hil.HilState, hil.HilTruth | None]) -> None:
        state, truth = st
        self._state = state
        if truth is not None:
            self._truth = SitlTruth(truth.t, truth.position, truth.velocity, truth.attitude, truth.gamma, truth.wind)
        self._fresh = True
        self._lost = False

    def _vehicle_state(self) -> VehicleState:
        s = self._state
        assert s is not None
        flying = bool(s.status & hil.STATUS_FLYING)
        return VehicleState(t_us=s.t_us, position=s.position, velocity=s.velocity, attitude=s.attitude,
                            landed=bool(s.status & hil.STATUS_LANDED), flying=flying,
                            emergency=bool(s.status & hil.STATUS_EMERGENCY), flags=s.status)

    def _exchange(self, dgram: bytes, after_us: int | None, what: str) -> tuple[hil.HilState, hil.HilTruth | None]:
        """Send ``dgram`` (again every ``retry`` s) until a state newer than ``after_us`` arrives."""
        sock = self._sock
        if sock is None:
            raise LinkError(f"{self.uri}: link is not open")
        deadline = time.monotonic() + self.timeout
        if self._sock_timeout != self.retry:  # one timeout for every receive of the exchange
            self._sock_timeout = self.retry
            sock.settimeout(self.retry)
        first = True
        while True:
            if not first:
                self._health.detail["retries"] += 1
            first = False
            try:
                sock.send(dgram)
            except OSError as exc:  # ICMP unreachable from an earlier send can surface here
                if not isinstance(exc, ConnectionRefusedError):
                    raise LinkError(f"{self.uri}: send failed: {exc}") from exc
            now = time.monotonic()
            got = self._receive(min(deadline, now + self.retry), after_us)
            if got is not None:
                return got
            if time.monotonic() >= deadline:
                self._health.detail["timeouts"] += 1
                raise LinkError(f"{self.uri}: no answer from the SITL to the {what} within {self.timeout:g} s")

    def _receive(self, until: float, after_us: int | None) -> tuple[hil.HilState, hil.HilTruth | None] | None:
        sock = self._sock
        if sock is None:
            return None
        h = self._health
        while True:
            left = until - time.monotonic()
            if left <= 0.0:
                return None
            if left < self._sock_timeout:  # settimeout() is a syscall: only shorten it when the deadline needs
                self._sock_timeout = left
                sock.settimeout(left)
            try:
                data = sock.recv(_MAX_DATAGRAM)
            except TimeoutError:
                continue  # the deadline decides (the socket's timeout may be shorter than what is left)
            except ConnectionRefusedError:  # nobody listens (yet): keep waiting until the deadline
                time.sleep(min(left, 0.01))
                continue
            except OSError as exc:
                raise LinkError(f"{self.uri}: receive failed: {exc}") from exc
            h.detail["datagrams_rx"] += 1
            d = hil.decode(self._codec, data, exact=self.exact)
            if d.bad:
                h.malformed += d.bad
            if d.error is not None:
                h.detail["sitl_errors"] += 1
                raise LinkError(f"{self.uri}: SITL says: {d.error}")
            if d.state is None:
                if not d.bad:
                    h.foreign += 1
                continue
            if after_us is not None and d.state.t_us <= after_us:
                h.stale += 1
                h.detail["stale_replies"] += 1
                continue
            return d.state, d.truth
