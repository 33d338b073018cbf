"""The SITL's lockstep MAVLink HIL face over UDP (``sitl://HOST:PORT``): simulated time moves only when
the controller steps, so a flight runs as fast as both ends compute.

Wire format: :mod:`protocols.hil` (HIL_ACTUATOR_CONTROLS in, HIL_STATE_QUATERNION + LOCAL_POSITION_NED +
ATTITUDE + EXTENDED_SYS_STATE + float64 TUNNEL companions out). Per datagram from a client:

* **setup** (TUNNEL PT_SETUP JSON) -> (re)builds the plant, makes the sender the session's client and
  answers with the state at t0 (one ``measure()``, as ``inproc://``'s first read). JSON keys, all
  optional: ``plant`` ("linear" | "nonlinear", default the server's), ``model`` (a paper.toml
  ``[model]`` table: num/den/input_unit per loop; default configs/paper.toml), ``options`` (a
  ``[plant]`` table; default configs/sitl.toml ``[plant]``; ``{}`` = none), ``initial`` [x, y, z]
  (default [0, 0, 0]), ``seed`` (default the server's), ``period`` [s] (default the server's),
  ``flying`` (default true when ``initial`` z > 0), ``standard`` (default true: also send
  LOCAL_POSITION_NED / ATTITUDE / EXTENDED_SYS_STATE, see :func:`protocols.hil.encode_state`).
  A bad setup is answered with STATUSTEXT (ERROR).
* **step** (HIL_ACTUATOR_CONTROLS with time_usec == the plant's time) -> applies the flag events,
  advances the plant by exactly one period exactly as ``flightctl.links.inproc`` does (on the ground:
  time passes only; landing: 0.5 m/s descent until z <= 2 cm, then landed; emergency: the motors cut,
  the plant put on the ground below where it was, at rest, reported landed and in emergency from then
  on, take-off refused), measures (seeded noise, server-side) and replies. time_usec == the previous
  step's -> the cached reply again (a client retry; no second step). An older time_usec (a very late
  retry) -> counted, no answer; a newer one, or a step before any setup -> counted, STATUSTEXT (the
  client raises ``LinkError``).

Robustness: undecodable datagrams are counted in :attr:`LockstepServer.stats` (``malformed``) and
dropped; one client session at a time (the last setup wins; steps from another address are
``foreign``). Threading: ``start()`` serves from one daemon thread, ``serve()`` from the calling thread
(the command line); both wait at most 50 ms at a time, so ``stop()`` is idempotent and bounded (joins
within its timeout, 2 s default).

Busy polling (``spin_s``, the command line's ``--spin``, default 2 ms there, 0 = off in the class):
after each reply the server polls its non-blocking socket for up to ``spin_s`` before it sleeps in
``select``. On a 2-core machine (measured 2026-12-14), a CPU that went idle for even 50 us comes back running
Python about 3x slower (measured: ``handle()`` 54 us hot, 141-196 us after a 50 us-1 ms sleep), and a
lockstep step always idles while the other side computes; polling keeps both ends hot. Each empty
poll calls ``sched_yield``: when the kernel puts client and server on one CPU (it does at times), a
bare spin would hold the other off for its whole window. It is adaptive:
when the previous request came later than the window (a paced client, ``fly`` at 100 Hz), the server
does not poll for the next one, so a paced flight costs no spinning CPU. Spin only in a process of its
own: a polling thread competes for the GIL with the other threads of its process. With client and server
on one CPU an unpaced step costs about twice what it costs on two (measured 2026-12-22 on 2 cores: the two
take turns, polling or not, and each runs slower after the other); ``taskset`` the two apart for speed.

Command line (runs until SIGINT/SIGTERM)::

    python -m sitl.lockstep [--host 127.0.0.1] [--port 4560] [--plant linear|nonlinear] [--seed N]
        [--period 0.01] [--spin 0.002]

A bad ``sitl.toml`` (the user's config folder's, else the shipped one) stops it at start: one line naming
the file, the key and what is wrong, exit status 2.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

import numpy as np

from protocols import hil
from protocols.mavlink import new_codec
from sitl.args import SitlArgumentParser
from sitl.blas import single_threaded_blas
from sitl.config import linear_plant_params, load_sitl_toml, nonlinear_plant_params, plant_options
from sitl.plant.linear import LinearPlant
from sitl.threaded import ThreadedServer

__all__ = ["LockstepServer", "build_plant", "main"]

_RECV_S = 0.05
_MAX_DATAGRAM = 65535
_yield = getattr(os, "sched_yield", lambda: None)
_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
# the linear-plant options flightctl.sim.build drops for the 6-DOF plant (physics gives them there)
_LINEAR_ONLY = ("crosscoupling", "attitude_tau", "yaw_tau", "c_gamma", "pole_shift")

Address = tuple[str, int]
PlantFactory = Callable[[dict[str, Any]], Any]


def build_plant(setup: dict[str, Any], default_plant: str = "linear", default_seed: int = 0) -> Any:
    """The plant a setup describes, built exactly as ``flightctl.sim.build`` builds it (not yet reset)."""
    kind = str(setup.get("plant", default_plant))
    seed = int(setup.get("seed", default_seed))
    opts = dict(setup["options"] or {}) if "options" in setup else plant_options()
    if kind == "linear":
        return LinearPlant(linear_plant_params(options=opts, model=setup.get("model")), seed=seed)
    if kind == "nonlinear":
        from sitl.plant.nonlinear import NonlinearPlant

        for ignored in _LINEAR_ONLY:
            opts.pop(ignored, None)
        return NonlinearPlant(nonlinear_plant_params(options=opts), seed=seed, compile_later=True)  # lockstep
    raise ValueError(f"plant {kind!r} not one of linear, nonlinear")


class _Session:
    """One client's plant and the minimal firmware of ``inproc://`` (take-off, land, emergency)."""

    def __init__(self, plant: Any, period: float, flying: bool, addr: Address, standard: bool = True) -> None:
        self.plant = plant
        self.standard = standard
        self.period = period
        self.flying = flying
        self.landing = False
        self.emergency = False
        self.addr = addr
        self.prev_t_us: int | None = None
        self.reply = b""
        # (measured, truth) as flat lists (sitl.plant.linear.LinearPlant.measure_and_truth_values), when
        # the plant has it; else its PlantStates are flattened here
        self._values: Callable[[], tuple[Sequence[float], Sequence[float]]] | None = getattr(
            plant, "measure_and_truth_values", None)

    @property
    def t_us(self) -> int:
        return round(self.plant.t * 1e6)

    def events(self, flags: int) -> None:
        if flags & hil.EVT_TAKEOFF and not self.emergency:
            self.flying, self.landing = True, False
        if flags & hil.EVT_LAND:
            self.landing = True
        if flags & hil.EVT_EMERGENCY:
            # the kill: motors cut wherever the plant is; it falls and lies on the ground below, at rest
            if self.flying:
                self.plant.hold_on_ground()
            self.emergency, self.flying, self.landing = True, False, False

    def advance(self, t_usec: int, controls: Sequence[float], flags: int, codec: Any) -> bytes:
        """The step at ``t_usec`` (the plant's time): its events, one period of the plant, the reply."""
        self.events(flags)
        self.step(controls)
        self.prev_t_us = t_usec
        return self.observe(codec)

    def step(self, controls: Sequence[float]) -> None:
        pl = self.plant
        if not self.flying:
            pl.t += self.period  # on the ground: time passes, nothing moves
            return
        if self.landing:
            pl.step(0.0, 0.0, -0.5, 0.0, self.period)
            if pl.truth().position[2] <= 0.02:
                self.flying, self.landing = False, False
            return
        pl.step(controls[0], controls[1], controls[2], controls[3], self.period)

    def observe(self, codec: Any) -> bytes:
        status = (hil.STATUS_FLYING if self.flying else hil.STATUS_LANDED)
        if self.emergency:
            status |= hil.STATUS_EMERGENCY
        if self.landing and self.flying:
            status |= hil.STATUS_LANDING
        values = self._values
        if values is not None:  # the plant's flat lists straight into the encoder: no dataclasses between
            m, tr = values()
        else:
            ms, ts = self.plant.measure_and_truth()
            m = (ms.t, *ms.position, *ms.velocity, *ms.attitude)
            tr = (ts.t, *ts.position, *ts.velocity, *ts.attitude, ts.gamma, *ts.wind)
        self.reply = hil.encode_state_values(codec, m, status, tr, self.standard)
        return self.reply


class LockstepServer(ThreadedServer):
    """UDP lockstep HIL server. ``port=0`` picks a free port (see :attr:`address`).

    plant_factory
        ``setup dict -> plant`` (reset by the server); default :func:`build_plant`.
    plant
        a ready plant object used for every session instead (its rng is reseeded with the setup's
        ``seed`` when one is given), for tests.
    period
        default loop period [s] when the setup names none.
    spin_s
        busy-poll window after each reply [s] (module docstring); 0 = always sleep in ``select``.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 4560, plant_factory: PlantFactory | None = None,
                 plant: Any = None, period: float = 0.01, default_plant: str = "linear", seed: int = 0,
                 spin_s: float = 0.0) -> None:
        if not 0.0 <= spin_s <= 1.0:
            raise ValueError(f"spin_s {spin_s} outside [0, 1] s")
        self.host = host
        self.port = port
        self.period = float(period)
        self.spin_s = float(spin_s)
        self.default_plant = default_plant
        self.seed = int(seed)
        self._fixed_plant = plant
        self._factory = plant_factory
        self._codec = new_codec(src_system=1, src_component=1)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lock = threading.Lock()
        self.session: _Session | None = None
        self._kwait = False  # the socket blocks in recvfrom for at most _RECV_S (SO_RCVTIMEO)
        self._stats = {k: 0 for k in ("datagrams", "setups", "steps", "duplicates", "out_of_sequence", "no_session",
                                      "foreign", "malformed", "bad_setups", "ignored", "send_errors")}

    # -- lifecycle ----------------------------------------------------------------------------------
    def _bind(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError:
            sock.close()
            raise
        self._kwait = _kernel_wait(sock, _RECV_S)  # else non-blocking: _run polls, then waits in select()
        self._sock = sock
        self.port = sock.getsockname()[1]
        self._stop.clear()
        return sock

    def start(self) -> LockstepServer:
        """Bind and serve from a daemon thread (for use beside other code in one process)."""
        if self._thread is not None:
            return self
        self._bind()
        self._thread = threading.Thread(target=self._run, name=f"sitl-lockstep-{self.port}", daemon=True)
        self._thread.start()
        return self

    def serve(self, ready: Callable[[], None] | None = None) -> None:
        """Bind and serve from the calling thread until :meth:`stop` (e.g. from a signal handler);
        ``ready`` is called once the socket is bound. Raises OSError when the address is taken."""
        self._bind()
        try:
            if ready is not None:
                ready()
            self._run()
        finally:
            sock, self._sock = self._sock, None
            if sock is not None:
                sock.close()

    def stop(self, timeout: float = 2.0) -> None:
        """Idempotent and bounded: stops the thread (joins <= ``timeout`` s) and closes the socket."""
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None and th is not threading.current_thread():
            th.join(timeout)
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    @property
    def address(self) -> Address:
        return (self.host, self.port)

    @property
    def uri(self) -> str:
        return f"sitl://{self.host}:{self.port}"

    @property
    def stats(self) -> dict[str, int]:
        with self.lock:
            return dict(self._stats)

    # -- protocol -----------------------------------------------------------------------------------
    def handle(self, data: bytes, addr: Address) -> bytes | None:
        """One datagram in, the reply datagram out (None: no reply). Sans-socket; the thread calls it."""
        with self.lock:
            st = self._stats
            st["datagrams"] += 1
            s = self.session
            if s is not None and addr == s.addr:
                fast = hil.decode_command_values(self._codec, data)  # a step as the exact client sends it
                if fast is not None and fast[0] == s.t_us:
                    reply = s.advance(fast[0], fast[1], fast[2], self._codec)
                    st["steps"] += 1
                    return reply
            d = hil.decode(self._codec, data)
            if d.bad:
                st["malformed"] += 1
            if d.setup is not None:
                return self._setup(d.setup, addr)
            if d.command is None:
                if not d.bad:
                    st["ignored"] += 1
                return None
            s = self.session
            if s is None:
                st["no_session"] += 1
                return hil.encode_error(self._codec, "lockstep: no session, send setup first")
            if addr != s.addr:
                st["foreign"] += 1
                return hil.encode_error(self._codec, "lockstep: another client holds the session")
            cmd = d.command
            if cmd.time_usec == s.t_us:
                reply = s.advance(cmd.time_usec, cmd.controls, cmd.flags, self._codec)
                st["steps"] += 1
                return reply
            if cmd.time_usec == s.prev_t_us:
                st["duplicates"] += 1
                return s.reply
            st["out_of_sequence"] += 1
            if s.prev_t_us is not None and cmd.time_usec < s.prev_t_us:
                return None  # a very late retry of an old step: its answer is long gone, stay silent
            return hil.encode_error(self._codec, f"lockstep: time_usec {cmd.time_usec} != {s.t_us}")

    def _setup(self, setup: dict[str, Any], addr: Address) -> bytes:
        st = self._stats
        try:
            period = float(setup.get("period", self.period))
            if not 0.0 < period <= 1.0:
                raise ValueError(f"period {period} outside (0, 1] s")
            initial = tuple(float(v) for v in setup.get("initial", (0.0, 0.0, 0.0)))
            if len(initial) != 3:
                raise ValueError("initial needs 3 numbers")
            if self._fixed_plant is not None:
                plant = self._fixed_plant
                if "seed" in setup:
                    plant.rng = np.random.default_rng(int(setup["seed"]))
            elif self._factory is not None:
                plant = self._factory(setup)
            else:
                plant = build_plant(setup, self.default_plant, self.seed)
            plant.reset(initial)
            flying = bool(setup.get("flying", initial[2] > 0.0))
            standard = bool(setup.get("standard", True))
        except Exception as exc:  # any bad setup is the client's error, reported, never fatal here
            st["bad_setups"] += 1
            return hil.encode_error(self._codec, f"setup: {type(exc).__name__}: {exc}")
        self.session = _Session(plant, period, flying, addr, standard)
        st["setups"] += 1
        return self.session.observe(self._codec)

    def _run(self) -> None:
        sock = self._sock
        assert sock is not None
        stop = self._stop
        spin = self.spin_s
        clock = time.perf_counter
        spin_until = 0.0  # poll until then; sleep in select() after
        replied_at = -math.inf
        kwait = self._kwait
        dontwait = _DONTWAIT if kwait else 0
        while not stop.is_set():
            try:
                # a blocking socket (kwait) waits in recvfrom itself, at most _RECV_S: one system call
                data, addr = sock.recvfrom(_MAX_DATAGRAM, dontwait if spin_until else 0)
            except BlockingIOError:
                if spin_until and clock() < spin_until:
                    _yield()  # if the client shares this CPU, let it run (a bare spin would hold it off)
                    continue
                spin_until = 0.0
                if kwait:
                    continue  # _RECV_S passed in recvfrom (or the spin ended): look at stop, wait again
                try:
                    select.select([sock], [], [], _RECV_S)
                except (OSError, ValueError):  # closed by stop()
                    if stop.is_set():
                        break
                continue
            except OSError:
                if stop.is_set():
                    break
                continue  # e.g. ICMP port unreachable from a vanished client (Linux reports it on recv)
            arrived = clock()
            reply = self.handle(data, (addr[0], addr[1]))
            if reply:
                try:
                    sock.sendto(reply, dontwait, addr)  # never blocks (a full buffer: counted)
                except OSError:
                    with self.lock:
                        self._stats["send_errors"] += 1
            if spin > 0.0:
                # poll for the next request only if this one came within the window (an unpaced client)
                now = clock()
                spin_until = now + spin if arrived - replied_at <= spin else 0.0
                replied_at = now


def _kernel_wait(sock: socket.socket, timeout_s: float) -> bool:
    """Make ``sock`` block in ``recvfrom`` for at most ``timeout_s`` (``SO_RCVTIMEO``; polls pass
    ``MSG_DONTWAIT``). False (``sock`` left non-blocking) where the platform lacks either."""
    if _DONTWAIT and hasattr(socket, "SO_RCVTIMEO"):
        sec = int(timeout_s)
        try:
            sock.setblocking(True)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                            struct.pack("@ll", sec, max(1, round((timeout_s - sec) * 1e6))))
            return True
        except (OSError, struct.error):
            pass
    sock.setblocking(False)
    return False


def main(argv: Sequence[str] | None = None) -> int:
    ap = SitlArgumentParser(prog="python -m sitl.lockstep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=4560)
    ap.add_argument("--plant", choices=("linear", "nonlinear"), default="linear",
                    help="plant when a client's setup names none")
    ap.add_argument("--seed", type=int, default=0, help="seed when a client's setup names none")
    ap.add_argument("--period", type=float, default=0.01, help="loop period [s] when a setup names none")
    ap.add_argument("--spin", type=float, default=0.002, metavar="S",
                    help="busy-poll window after each reply [s], 0 = off (see the module docstring)")
    args = ap.parse_args(argv)
    if not 0.0 <= args.spin <= 1.0:
        ap.error(f"--spin {args.spin} outside [0, 1] s")
    try:  # the setups without options read sitl.toml: a bad key or value is one line now, not per setup
        load_sitl_toml()
    except (ValueError, OSError) as exc:
        print(f"sitl.lockstep: {exc}", file=sys.stderr)
        return 2
    single_threaded_blas()  # an idle BLAS worker spins ~0.1 s after each plant build (sitl.blas)
    server = LockstepServer(args.host, args.port, period=args.period, default_plant=args.plant, seed=args.seed,
                            spin_s=args.spin)

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        server.stop()  # the serve loop sees it at its next poll (or within 50 ms)

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread
            signal.signal(sig, _on_signal)

    def _ready() -> None:
        print(f"sitl.lockstep: {args.plant} plant, lockstep MAVLink HIL on udp {server.host}:{server.port}",
              file=sys.stderr, flush=True)

    try:
        server.serve(_ready)  # in this thread: no GIL shared with a waiting main thread
    except (OSError, OverflowError) as exc:  # a port in use or out of range
        print(f"sitl.lockstep: cannot bind {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
