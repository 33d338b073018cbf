"""Real-time factor of a lockstep flight over ``sitl://`` (UDP, the SITL in its own process) and over
``inproc://``, side by side, same scenario; plus where the time of one ``sitl://`` step goes.

``run(quick)`` returns ``{"cases": {...}, "profile_us": {...}, "ratios": {"sitl_udp_rtf": x,
"inproc_rtf": y, "sitl_over_inproc": x / y, "sitl_link_only_rtf": z}}``; ``quick`` runs shorter. RTF = simulated
seconds / wall seconds of ``flightctl.sim.run_sim`` (build + run + metrics), best of ``repeats``, each link
warmed up first by one flight like the timed ones, as :mod:`flightctl.bench.loop` warms up (the ``sitl://`` one
reported as ``cases["sitl_udp_first"]``): the first ``sitl://`` flight of a process imports the link and its
MAVLink dialect (~55 ms) and meets a SITL process that has not stepped yet, and the first flights fill the FIS
lookup cells they visit, start-up costs that a one-repeat ``quick`` run would otherwise spread over its steps.

* ``sitl_udp`` / ``inproc``: ``run_sim("setpoints", duration=sim_s, link=...)`` -- the hybrid MPC + FIS
  autopilot on the linear plant (seed of the scenario), the SITL started as ``python -m sitl.lockstep``
  on a free 127.0.0.1 port and stopped (SIGTERM, then kill) in ``finally``;
  ``cases["sitl_udp"]["cpus"]``: the CPU this process and the SITL were on at the end of each timed flight
  (``shared_cpu``: both on one at least once; the two polling ends then take turns on it and a step costs
  about twice as much on 2 cores, whatever the code: ``run(pin=True)``, ``bench/sitl_rtf.py --pin``, puts
  them on two CPUs to compare code);
* ``sitl_link_only``: the same link stepped with a constant command and no controller: the floor the
  link and the SITL process set;
* ``sitl_replayed``: the ``sitl_udp`` flight against a server process (placed as the SITL is) that answers
  each datagram with the SITL's answer to it in a recorded flight (no decode, no plant, no encode: a
  ``recvfrom`` and a ``sendto``, polling as the SITL does): the same states reach the same controller
  (``same_metrics`` says so), so ``ratios["replayed_over_inproc"]`` is ``lockstep_over_inproc`` with a SITL
  that costs nothing: the floor the client and the wire set;
* ``profile_us`` (per step, p50): ``client_encode`` (HIL_ACTUATOR_CONTROLS + float64 companion),
  ``client_decode`` (the state reply read into flat values, as the link reads it:
  ``protocols.hil.decode_reply_values``; ``client_decode_general``: the same through ``hil.decode``),
  ``server_handle`` (decode + plant step + measure + encode, in process), ``round_trip`` (one ``send`` +
  ``read_state`` over UDP: both ends plus two datagrams and two process wake-ups), ``controller`` (the
  loop's estimate + control stages during ``sitl_udp``).

``flightctl bench`` merges the ``ratios`` into its own. A program that runs this measurement calls
``sitl.blas.single_threaded_blas()`` first, as the ``flightctl`` command line does (see :mod:`sitl.blas`).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO = "setpoints"


def _sitl_search_path() -> str:
    """The folder the ``sitl`` package of this process is imported from (the child imports the same)."""
    spec = importlib.util.find_spec("sitl")
    if spec is None or spec.origin is None:
        raise RuntimeError("the sitl package is not importable")
    return str(Path(spec.origin).resolve().parent.parent)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SitlProcess:
    """``python -m sitl.lockstep`` on 127.0.0.1:PORT in a child process; always stopped on exit."""

    def __init__(self, port: int | None = None, cpu: int | None = None) -> None:
        self.port = port or _free_port()
        self.cpu = cpu  # pin the SITL to this CPU (None: where the scheduler puts it)
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def uri(self) -> str:
        return f"sitl://127.0.0.1:{self.port}"

    def __enter__(self) -> SitlProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = _sitl_search_path() + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl.lockstep", "--host", "127.0.0.1",
                                      "--port", str(self.port)], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if self.cpu is not None:
            os.sched_setaffinity(self.proc.pid, {self.cpu})
        assert self.proc.stderr is not None
        line = self.proc.stderr.readline().decode(errors="replace")  # "sitl.lockstep: ... on udp HOST:PORT"
        if "lockstep" not in line or self.proc.poll() is not None:
            self.__exit__()
            raise RuntimeError(f"sitl.lockstep did not start: {line.strip()!r}")
        return self

    def __exit__(self, *exc: object) -> None:
        p, self.proc = self.proc, None
        if p is None:
            return
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        if p.stderr is not None:
            p.stderr.close()


def last_cpu(pid: int | None = None) -> int | None:
    """The CPU process ``pid`` (None: this one) last ran on (``/proc/PID/stat``), None where unknown."""
    try:
        stat = Path(f"/proc/{pid or os.getpid()}/stat").read_text()
        return int(stat[stat.rindex(")") + 2:].split()[36])  # field 39, "processor"
    except (OSError, ValueError, IndexError):
        return None


def _sim(link: str, sim_s: float, repeats: int, peer: int | None = None,
         cpus: list[list[int | None]] | None = None) -> tuple[float, Any]:
    """Best RTF of ``repeats`` flights; with ``peer`` (the SITL's pid) each flight's last CPUs of this process
    and the SITL are appended to ``cpus``."""
    from flightctl.sim import run_sim

    best, run = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = run_sim(SCENARIO, controller="hybrid", plant="linear", duration=sim_s, link=link)
        best = min(best, time.perf_counter() - t0)
        if peer is not None and cpus is not None:
            cpus.append([last_cpu(), last_cpu(peer)])
    return sim_s / best, run


def _link_only(uri: str, sim_s: float) -> tuple[float, np.ndarray]:
    from flightctl.links.sitl import SitlTransport
    from flightctl.messages import Command

    n = round(sim_s / 0.01)
    rt = np.empty(n)
    with SitlTransport(uri, period=0.01) as link:
        link.takeoff()
        cmd = Command(0, 0.01, 0.0, 0.1, 0.0)
        t0 = time.perf_counter()
        for k in range(n):
            a = time.perf_counter()
            link.send(cmd)
            link.read_state(0.0)
            rt[k] = time.perf_counter() - a
        wall = time.perf_counter() - t0
    return sim_s / wall, rt * 1e6


def _recorded_exchange(sim_s: float) -> list[tuple[bytes, bytes]]:
    """(datagram, answer) of every exchange of one ``sitl_udp`` flight, in order (a lockstep server in this
    process, which is slower but answers the same)."""
    from sitl.lockstep import LockstepServer

    pairs: list[tuple[bytes, bytes]] = []
    srv = LockstepServer(host="127.0.0.1", port=0)
    handle = srv.handle

    def keep(data: bytes, addr: Any) -> bytes | None:
        reply = handle(data, addr)
        if reply:
            pairs.append((data, reply))
        return reply

    srv.handle = keep  # type: ignore[method-assign]
    srv.start()
    try:
        _sim(srv.uri, sim_s, 1)
    finally:
        srv.stop()
    return pairs


def _replay_server(sock: socket.socket, pairs: list[tuple[bytes, bytes]], cpu: int | None) -> None:
    """The replaying server's process: each datagram gets the next recorded answer (the first datagram of the
    flight, its setup, starts the answers over), polled for without a pause (``sched_yield`` between polls,
    as the SITL polls); ends on an empty datagram."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    sock.setblocking(False)
    first = pairs[0][0]
    answers = [a for _, a in pairs]
    n = len(answers)
    i = 0
    while True:
        try:
            data, addr = sock.recvfrom(65535)
        except BlockingIOError:
            os.sched_yield()
            continue
        if not data:
            return
        if data == first:
            i = 0
        sock.sendto(answers[i % n], addr)
        i += 1


def _replayed(sim_s: float, repeats: int, cpu: int | None) -> tuple[float, Any]:
    """Best RTF of ``repeats`` ``sitl_udp`` flights against a replaying server (module doc), and the last run."""
    import multiprocessing

    pairs = _recorded_exchange(sim_s)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    proc = multiprocessing.get_context("fork").Process(target=_replay_server, args=(sock, pairs, cpu), daemon=True)
    proc.start()
    try:
        return _sim(f"sitl://127.0.0.1:{port}", sim_s, repeats)
    finally:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"", ("127.0.0.1", port))
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
        sock.close()


def _codec_profile(n: int) -> dict[str, float]:
    from protocols import hil
    from protocols.mavlink import new_codec
    from sitl.lockstep import LockstepServer

    srv = LockstepServer(port=0)  # handle() only: no socket, no thread
    client = new_codec(1, 1)
    addr = ("127.0.0.1", 1)
    reply = srv.handle(hil.encode_setup(client, {"v": 1, "initial": [0.0, 0.0, 1.0], "standard": False}), addr)
    assert reply is not None and srv.session is not None
    enc, dec, hdl, gen = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    pc = time.perf_counter
    for k in range(n):
        a = pc()
        dgram = hil.encode_command(client, srv.session.t_us, (0.01, 0.0, 0.1, 0.0))
        b = pc()
        out = srv.handle(dgram, addr)
        c = pc()
        assert out is not None
        assert hil.decode_reply_values(client, out) is not None
        d = pc()
        hil.decode(client, out)
        e = pc()
        enc[k], hdl[k], dec[k], gen[k] = b - a, c - b, d - c, e - d
    return {"client_encode": float(np.median(enc) * 1e6), "server_handle": float(np.median(hdl) * 1e6),
            "client_decode": float(np.median(dec) * 1e6), "client_decode_general": float(np.median(gen) * 1e6)}


def _metrics(run: Any) -> str:
    return json.dumps(run.result["metrics"], sort_keys=True)


def _pin_apart() -> tuple[int, int] | None:
    """(this process's CPU, the SITL's): two of the CPUs this process may run on, None with fewer."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return (allowed[-1], allowed[-2]) if len(allowed) >= 2 else None


def run(quick: bool = False, pin: bool = False) -> dict[str, Any]:
    """The measurement (module doc). ``pin``: this process (both links' flights) and the SITL each on a CPU of
    its own for the run (this process's affinity restored after), so that the scheduler cannot put the two
    polling ends on one CPU: for comparing code; the default leaves placement to the scheduler."""
    apart = _pin_apart() if pin else None
    if apart is None:
        return _run(quick, None)
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {apart[0]})
    try:
        return _run(quick, apart)
    finally:
        os.sched_setaffinity(0, before)


def _run(quick: bool, apart: tuple[int, int] | None) -> dict[str, Any]:
    sim_s = 5.0 if quick else 20.0
    repeats = 1 if quick else 3
    _sim("inproc://", sim_s, 1)  # the warm-up
    r_in, run_in = _sim("inproc://", sim_s, repeats)
    cpus: list[list[int | None]] = []
    with SitlProcess(cpu=apart[1] if apart else None) as sitl:
        r_first, _ = _sim(sitl.uri, sim_s, 1)  # imports and the SITL's first steps included: the warm-up
        assert sitl.proc is not None
        r_udp, run_udp = _sim(sitl.uri, sim_s, repeats, sitl.proc.pid, cpus)
        r_link, rt = _link_only(sitl.uri, sim_s)
    r_replay, run_replay = _replayed(sim_s, repeats, apart[1] if apart else None)
    prof = _codec_profile(500 if quick else 2000)
    st = run_udp.loop.stats
    prof.update({"round_trip": float(np.median(rt)), "round_trip_p99": float(np.percentile(rt, 99)),
                 "controller": st.compute_us.quantile(50),  # estimate + control
                 "loop_send_sitl": st.stage_us["send"].quantile(50),
                 "loop_send_inproc": run_in.loop.stats.stage_us["send"].quantile(50)})
    same = _metrics(run_udp) == _metrics(run_in)
    return {
        "cases": {
            "sitl_udp": {"rtf": round(r_udp, 2), "scenario": SCENARIO, "plant": "linear", "controller": "hybrid",
                         "sim_s": sim_s, "server": "python -m sitl.lockstep (separate process)",
                         # the CPUs the link's two processes were on at the end of each flight: one CPU for both
                         # (the scheduler's choice) makes the flight about twice as slow on 2 cores
                         "cpus": cpus, "shared_cpu": any(a is not None and a == b for a, b in cpus),
                         "pinned": apart is not None},
            "sitl_udp_first": {"rtf": round(r_first, 2), "sim_s": sim_s,
                               "note": "the process's first sitl:// flight: link imports and the SITL's first steps"},
            "inproc": {"rtf": round(r_in, 2), "scenario": SCENARIO, "plant": "linear", "controller": "hybrid",
                       "sim_s": sim_s},
            "sitl_link_only": {"rtf": round(r_link, 2), "sim_s": sim_s, "controller": None},
            "sitl_replayed": {"rtf": round(r_replay, 2), "sim_s": sim_s,
                              "same_metrics": _metrics(run_replay) == _metrics(run_udp),
                              "server": "the recorded answers, replayed (no plant, no codec)"},
            "same_metrics": same,
        },
        "profile_us": {k: round(v, 1) for k, v in prof.items()},
        "target": {"sitl_udp_rtf": 50.0, "goal": 100.0},
        "ratios": {"sitl_udp_rtf": round(r_udp, 2), "inproc_rtf": round(r_in, 2),
                   "sitl_over_inproc": round(r_udp / r_in, 3), "lockstep_over_inproc": round(r_udp / r_in, 3),
                   "sitl_link_only_rtf": round(r_link, 2), "replayed_over_inproc": round(r_replay / r_in, 3)},
    }

