"""``flightctl sim``: a scenario flown by the one loop over ``inproc://`` with a lockstep clock."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.config import (
    PAPER_SET_ENV,
    ConfigError,
    Section,
    blame_overrides,
    check_paper_overrides,
    config_file,
    configs_dir,
    paper_data,
    paper_path,
    resolve_config,
)
from flightctl.control.hybrid import Autopilot, AutopilotConfig, read_autopilot_config
from flightctl.links.inproc import InprocTransport
from flightctl.metrics import tracking_metrics
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.loop import Budgets, Loop, StepRecord
from flightctl.scenario import Scenario, check_plant_options, deep_merge, load_scenario
from sitl.plant.linear import LinearPlant, params_from_data

_NAN3 = (float("nan"),) * 3

# the columns of one trace row (SimTrace.add): name, first column, width
_TRACE_COLUMNS = (("t", 0, 1), ("ref", 1, 3), ("pos", 4, 3), ("vel", 7, 3), ("meas", 10, 3), ("att", 13, 3),
                  ("cmd", 16, 3), ("u_F", 19, 1), ("gamma", 20, 1))
_TRACE_WIDTH = 21
_TRUTH_KEYS = frozenset(("pos", "vel", "att", "gamma"))


class SimTrace:
    """The arrays of a run, one row per loop step (what plots and analyses read): :meth:`arrays`.

    Each step is appended as one flat row of floats (one list extend, no per-column lists); a step whose
    record has no true state (a link without one) has no row in ``pos``, ``vel``, ``att`` and ``gamma``.
    The columns as lists (``trace.t``, ``trace.pos``, ...) are there for tests and small scripts.
    """

    def __init__(self) -> None:
        self._rows: list[float] = []
        self._no_truth: list[int] = []  # the steps without a true state

    def add(self, rec: StepRecord) -> None:
        tr = rec.truth
        sp = rec.setpoint
        m = rec.measured
        c = rec.command
        if tr is None:
            self._no_truth.append(len(self._rows) // _TRACE_WIDTH)
            p = v = a = _NAN3
            g = float("nan")
        else:
            p, v, a, g = tr.position, tr.velocity, tr.attitude, tr.gamma
        mp = m.position if m is not None else _NAN3
        self._rows += (rec.t, sp.x, sp.y, sp.z, *p, *v, *mp, *a, c.theta_in, c.phi_in, c.v_z_in, c.u_F, g)

    def __len__(self) -> int:
        return len(self._rows) // _TRACE_WIDTH

    def arrays(self) -> dict[str, np.ndarray]:
        """Each column as a float array: (n,) for ``t``, ``u_F``, ``gamma``, (n, 3) for the triples (``ref``,
        ``pos``, ``vel``, ``meas``, ``att``, ``cmd``); shape (0,) each when the trace is empty."""
        n = len(self)
        if n == 0:
            return {k: np.zeros(0) for k, _, _ in _TRACE_COLUMNS}
        rows = np.array(self._rows, dtype=float).reshape(n, _TRACE_WIDTH)
        out: dict[str, np.ndarray] = {}
        for k, j, w in _TRACE_COLUMNS:
            col = rows[:, j] if w == 1 else rows[:, j:j + w]
            if self._no_truth and k in _TRUTH_KEYS:
                col = np.delete(col, self._no_truth, axis=0)
            out[k] = np.ascontiguousarray(col)
        return out

    def _column(self, key: str) -> list[Any]:
        j, w = next((j, w) for k, j, w in _TRACE_COLUMNS if k == key)
        r = self._rows
        skip = set(self._no_truth) if key in _TRUTH_KEYS else set()
        rows = range(len(self))
        if w == 1:
            return [r[i * _TRACE_WIDTH + j] for i in rows if i not in skip]
        return [tuple(r[i * _TRACE_WIDTH + j:i * _TRACE_WIDTH + j + w]) for i in rows if i not in skip]

    @property
    def t(self) -> list[float]:
        """[s] the time of each step."""
        return self._column("t")

    @property
    def ref(self) -> list[tuple[float, float, float]]:
        """[m] the set point (x, y, z) of each step."""
        return self._column("ref")

    @property
    def pos(self) -> list[tuple[float, float, float]]:
        """[m] the true position of each step with a true state."""
        return self._column("pos")

    @property
    def vel(self) -> list[tuple[float, float, float]]:
        """[m/s] the true velocity of each step with a true state."""
        return self._column("vel")

    @property
    def meas(self) -> list[tuple[float, float, float]]:
        """[m] the measured position of each step (nan where none was read)."""
        return self._column("meas")

    @property
    def att(self) -> list[tuple[float, float, float]]:
        """[rad] the true attitude (roll, pitch, yaw) of each step with a true state."""
        return self._column("att")

    @property
    def cmd(self) -> list[tuple[float, float, float]]:
        """The command (theta_in, phi_in, v_z_in) of each step."""
        return self._column("cmd")

    @property
    def u_F(self) -> list[float]:
        """[m/s] the fuzzy feedforward of each step."""
        return self._column("u_F")

    @property
    def gamma(self) -> list[float]:
        """[m/s] the true cross-coupling altitude drop gamma of each step with a true state."""
        return self._column("gamma")


@dataclass
class SimRun:
    scenario: Scenario
    config: AutopilotConfig
    trace: SimTrace
    result: dict[str, Any]
    loop: Loop


PLANTS = ("linear", "nonlinear")

MAX_DURATION_S = 3600.0
"""The longest run [s] (a scenario's ``duration_s`` has the same bound)."""


class DurationError(ConfigError):
    """The ``duration`` given to :func:`run_sim` is outside its range (the command line names it ``--duration``)."""


def check_duration(duration: float, period: float, file: str | Path, key: str,
                   error: type[ConfigError] = ConfigError) -> float:
    """``duration`` [s] when it is a number in [``period``, :data:`MAX_DURATION_S`]: a run is at least one
    loop period (one step); ``error`` naming ``file`` and ``key`` and the allowed range otherwise."""
    d = float(duration)
    if not period <= d <= MAX_DURATION_S:  # also refuses nan
        raise error(file, key, f"{d:g} s outside allowed range [{period:g}, {MAX_DURATION_S:g}] s "
                               f"(a run is at least one loop period, T = {period:g} s)")
    return d


_PAPER: dict[tuple[Any, ...], dict[str, Any]] = {}
_PHYSICS_CHECKED: set[tuple[Any, ...]] = set()


def _stamp(path: Path) -> tuple[Any, ...]:
    st = path.stat()
    return (str(path), st.st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns)


def _paper_data() -> dict[str, Any]:
    """:func:`~flightctl.config.paper_data`, parsed again only when ``paper.toml`` (or ``analyze --set``'s
    overrides) changed. Shared: only read it (``deep_merge`` returns a new dict)."""
    try:
        key = (*_stamp(paper_path()), os.environ.get(PAPER_SET_ENV))
    except OSError:
        return paper_data()  # the reader names the missing file
    data = _PAPER.get(key)
    if data is None:
        data = paper_data()
        _PAPER.clear()
        _PAPER[key] = data
    return data


_SCENARIOS: dict[tuple[Any, ...], Scenario] = {}


def _load_scenario(name: str) -> Scenario:
    """:func:`~flightctl.scenario.load_scenario`, read again only when its file, the ``paper.toml`` it is
    checked against or ``analyze --set``'s overrides changed (a campaign's runs load the same one)."""
    try:
        key = (*_stamp(resolve_config(name, "scenarios")), *_stamp(configs_dir() / "paper.toml"),
               os.environ.get(PAPER_SET_ENV))
    except (OSError, ConfigError):
        return load_scenario(name)  # it names what is missing
    sc = _SCENARIOS.get(key)
    if sc is None:
        sc = load_scenario(name)
        if len(_SCENARIOS) > 64:
            _SCENARIOS.clear()
        _SCENARIOS[key] = sc
    return sc


def build(scenario: Scenario, controller: str | None = None, seed: int | None = None,
          overrides: dict[str, Any] | None = None, plant_overrides: dict[str, Any] | None = None,
          plant: str = "linear") -> tuple[AutopilotConfig, Any, dict[str, Any]]:
    data = deep_merge(_paper_data(), scenario.overrides)  # a new dict: the shared parse stays as it was
    if overrides:
        check_paper_overrides(overrides, "<overrides>")
        data = deep_merge(data, overrides)
    root = Section(data, paper_path())
    try:
        cfg = read_autopilot_config(root, controller or scenario.controller)
    except ConfigError as exc:  # a value from --set or the scenario is blamed on them, not on paper.toml
        raise blame_overrides(exc, (overrides, "<command line> --set"),
                              (scenario.overrides, f"{scenario.file} [overrides]")) from None
    popts = dict(scenario.plant)
    if plant_overrides:
        check_plant_options(plant_overrides, "<plant overrides>")
        popts.update(plant_overrides)
    sd = scenario.seed if seed is None else seed
    if plant == "linear":
        pl: Any = LinearPlant(params_from_data(data, popts), seed=sd)
    elif plant == "nonlinear":
        from sitl.config import check_physics
        from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params, read_toml_cached

        physics = config_file("ardrone2_physics.toml")
        stamp = _stamp(physics)
        if stamp not in _PHYSICS_CHECKED:  # its keys, as the SITL checks them (once per version of the file)
            check_physics(read_toml_cached(physics), physics)
            _PHYSICS_CHECKED.add(stamp)
        for ignored in ("crosscoupling", "attitude_tau", "yaw_tau", "c_gamma", "pole_shift", "pole_shift_axes"):
            popts.pop(ignored, None)  # linear-plant options: on the 6-DOF plant these come from physics
        # lockstep: the compiled kernel is loaded once the run is long enough to gain from it
        pl = NonlinearPlant(load_nonlinear_params(physics, paper_path(), popts), seed=sd, compile_later=True)
    else:
        raise ValueError(f"plant {plant!r} not one of {PLANTS}")
    pl.reset(scenario.initial)
    return cfg, pl, data


def run_sim(scenario: Scenario | str, controller: str | None = None, plant: str = "linear",
            duration: float | None = None, seed: int | None = None,
            overrides: dict[str, Any] | None = None, plant_overrides: dict[str, Any] | None = None,
            on_step: Any = None, log: str | Path | None = None, link: str = "inproc://",
            live: str | Any = None, realtime: bool = False) -> SimRun:
    """Fly ``scenario`` in lockstep, in process (``inproc://``) or against the lockstep SITL
    (``sitl://HOST:PORT``, started with ``flightctl sitl --lockstep PORT``); returns the trace and
    the sim JSON (README, Commands). Both links give the same numbers for the same scenario and seed.

    ``duration`` [s] (default the scenario's ``duration_s``) is at least one loop period and at most
    :data:`MAX_DURATION_S`: :class:`DurationError` (a :class:`~flightctl.config.ConfigError`) otherwise, and a
    ConfigError naming the scenario file when its own ``duration_s`` is shorter than one period.

    ``live``: serve the run over the Foxglove WebSocket protocol (``HOST:PORT`` or a
    :class:`~flightctl.logs.live.LivePublisher`); ``realtime``: pace the steps to the wall clock (same numbers)."""
    sc = _load_scenario(scenario) if isinstance(scenario, str) else scenario
    cfg, lin, merged = build(sc, controller, seed, overrides, plant_overrides, plant)
    if duration is None:
        dur = check_duration(sc.duration_s, cfg.T, sc.file, "scenario.duration_s")
    else:
        dur = check_duration(duration, cfg.T, "<duration>", "duration", DurationError)
    autopilot = Autopilot(cfg)
    sd = sc.seed if seed is None else seed
    transport: Any
    if link.startswith("sitl://"):
        from flightctl.links.sitl import SitlTransport, sim_setup

        popts = dict(sc.plant)
        if plant_overrides:
            popts.update(plant_overrides)
        transport = SitlTransport(link, period=cfg.T, setup=sim_setup(plant, merged, popts, sc.initial, sd, cfg.T))
    elif link.startswith("inproc:"):
        transport = InprocTransport("inproc://", plant=lin, period=cfg.T)
    else:
        raise ValueError(f"sim runs over inproc:// or sitl://HOST:PORT, not {link!r} (use `flightctl fly`)")
    trace = SimTrace()

    logger: Any = None
    publisher: Any = None
    pace: Any = None
    if live is not None or realtime:
        from flightctl.logs.live import LivePublisher, realtime_pacer

        if live is not None:
            publisher = live if isinstance(live, LivePublisher) else LivePublisher(
                live, budgets={"send": float("inf")}, period_s=cfg.T, fuzzy_gain=cfg.fuzzy_scaling.gain)
        if realtime:
            pace = realtime_pacer(cfg.T)

    def record(rec: StepRecord) -> None:
        trace.add(rec)
        if logger is not None:
            logger.on_step(rec)
        if publisher is not None:
            publisher.on_step(rec)
        if on_step is not None:
            on_step(rec)
        if pace is not None:
            pace(rec)

    if log is not None:
        from flightctl.logs.writer import McapLogger, run_metadata

        logger = McapLogger(log, metadata=run_metadata(sc.name, cfg.controller, cfg.T, link, sd, merged),
                            attachments={Path(sc.file).name: Path(sc.file).read_bytes(),
                                         "paper.toml": paper_path().read_bytes()},
                            period_s=cfg.T, fuzzy_gain=cfg.fuzzy_scaling.gain)
    with transport:
        # in lockstep the send stage advances the simulated plant: it is not the controller's cost
        budgets = Budgets(send=float("inf"))
        # nothing but the trace to feed: the trace's own add, without record's checks each step
        plain = logger is None and publisher is None and on_step is None and pace is None
        loop = Loop(transport, autopilot, LockstepClock(cfg.T), sc.reference, budgets=budgets, preview=sc.preview,
                    on_step=trace.add if plain else record, max_link_errors=3)
        if logger is not None:
            logger.attach(loop)
        if publisher is not None:
            publisher.attach(loop)
        try:
            stats = loop.run(dur)
        except BaseException:
            if logger is not None:
                logger.close()
            if publisher is not None:
                publisher.close()
            raise
    arr = trace.arrays()
    metrics = tracking_metrics(arr["t"], arr["ref"], arr["pos"], cfg.T)
    result: dict[str, Any] = {
        "scenario": sc.name,
        "controller": cfg.controller,
        "plant": plant,
        "link": link,
        "seed": sd,
        "duration_s": dur,
        "fuzzy_gain": cfg.fuzzy_scaling.gain if cfg.controller == "hybrid" else None,
        "formulation": cfg.mpc["pitch"].formulation,
        "metrics": metrics,
        "loop": stats.summary(),
        "events": [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in stats.events],
    }
    if publisher is not None:
        from flightctl.logs.live import drop_event

        result["loop"]["foxglove"] = publisher.close()
        drop = drop_event(result["loop"]["foxglove"], dur)
        if drop is not None:
            result["events"].append(drop)
    if logger is not None:
        logger.close(final=result)
        result["log"] = str(log)
    return SimRun(sc, cfg, trace, result, loop)

