"""``flightctl sim``: a scenario flown by the one loop over ``inproc://`` with a lockstep clock."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flightctl.analysis.metrics import tracking_metrics
from flightctl.config import Section, configs_dir
from flightctl.control.hybrid import Autopilot, AutopilotConfig, read_autopilot_config
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.loop import Loop, StepRecord
from flightctl.scenario import Scenario, deep_merge, load_scenario
from sitl.plant.linear import LinearPlant, params_from_data


def paper_data() -> dict[str, Any]:
    with (configs_dir() / "paper.toml").open("rb") as fh:
        return tomllib.load(fh)


@dataclass
class SimTrace:
    """Arrays of a run, one row per loop step (what plots and analyses read)."""

    t: list[float] = field(default_factory=list)
    ref: list[tuple[float, float, float]] = field(default_factory=list)
    pos: list[tuple[float, float, float]] = field(default_factory=list)
    vel: list[tuple[float, float, float]] = field(default_factory=list)
    meas: list[tuple[float, float, float]] = field(default_factory=list)
    att: list[tuple[float, float, float]] = field(default_factory=list)
    cmd: list[tuple[float, float, float]] = field(default_factory=list)
    u_F: list[float] = field(default_factory=list)
    gamma: list[float] = field(default_factory=list)

    def add(self, rec: StepRecord) -> None:
        tr = rec.truth
        self.t.append(rec.t)
        self.ref.append((rec.setpoint.x, rec.setpoint.y, rec.setpoint.z))
        if tr is not None:
            self.pos.append(tr.position)  # type: ignore[attr-defined]
            self.vel.append(tr.velocity)  # type: ignore[attr-defined]
            self.att.append(tr.attitude)  # type: ignore[attr-defined]
            self.gamma.append(tr.gamma)  # type: ignore[attr-defined]
        m = rec.measured
        self.meas.append(m.position if m is not None else (np.nan, np.nan, np.nan))
        c = rec.command
        self.cmd.append((c.theta_in, c.phi_in, c.v_z_in))
        self.u_F.append(c.u_F)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k), dtype=float) for k in
                ("t", "ref", "pos", "vel", "meas", "att", "cmd", "u_F", "gamma")}


@dataclass
class SimRun:
    scenario: Scenario
    config: AutopilotConfig
    trace: SimTrace
    result: dict[str, Any]
    loop: Loop


def build(scenario: Scenario, controller: str | None = None, seed: int | None = None,
          overrides: dict[str, Any] | None = None, plant_overrides: dict[str, Any] | None = None,
          ) -> tuple[AutopilotConfig, LinearPlant, dict[str, Any]]:
    data = deep_merge(paper_data(), scenario.overrides)
    if overrides:
        data = deep_merge(data, overrides)
    root = Section(data, configs_dir() / "paper.toml")
    cfg = read_autopilot_config(root, controller or scenario.controller)
    popts = dict(scenario.plant)
    if plant_overrides:
        popts.update(plant_overrides)
    plant = LinearPlant(params_from_data(data, popts), seed=scenario.seed if seed is None else seed)
    plant.reset(scenario.initial)
    return cfg, plant, data


def run_sim(scenario: Scenario | str, controller: str | None = None, plant: str = "linear",
            duration: float | None = None, seed: int | None = None,
            overrides: dict[str, Any] | None = None, plant_overrides: dict[str, Any] | None = None,
            on_step: Any = None) -> SimRun:
    """Fly ``scenario`` in process; returns the trace and the DESIGN.md sim JSON."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if plant != "linear":
        raise ValueError(f"plant {plant!r} is not available yet (only 'linear')")
    cfg, lin, _ = build(sc, controller, seed, overrides, plant_overrides)
    autopilot = Autopilot(cfg)
    link = InprocTransport("inproc://", plant=lin, period=cfg.T)
    trace = SimTrace()

    def record(rec: StepRecord) -> None:
        trace.add(rec)
        if on_step is not None:
            on_step(rec)

    dur = sc.duration_s if duration is None else duration
    with link:
        loop = Loop(link, autopilot, LockstepClock(cfg.T), sc.reference, preview=sc.preview, on_step=record)
        stats = loop.run(dur)
    arr = trace.arrays()
    metrics = tracking_metrics(arr["t"], arr["ref"], arr["pos"], cfg.T)
    result: dict[str, Any] = {
        "scenario": sc.name,
        "controller": cfg.controller,
        "plant": plant,
        "seed": sc.seed if seed is None else seed,
        "duration_s": dur,
        "fuzzy_gain": cfg.fuzzy_scaling.gain if cfg.controller == "hybrid" else None,
        "formulation": cfg.mpc["pitch"].formulation,
        "metrics": metrics,
        "loop": stats.summary(),
        "events": [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in stats.events],
    }
    return SimRun(sc, cfg, trace, result, loop)
