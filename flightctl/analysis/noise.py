"""Noise-rejection study (Santoso et al. 2018, Sec. VII, Figs. 25-28).

The paper's figure of merit is the noise-rejection gain

    G_n = 20 log10(N_p,RMS / N_i,RMS)  [dB]

with N_p the RMS noise at the controlled position and N_i the RMS of the injected noise, plotted
against the noise "power in Watts". Here a power ``P`` means white Gaussian noise of variance
``P`` in the SI unit of the channel it enters:

* ``input``: noise added to the controller's command at the plant input, in rad for theta_in /
  phi_in (pitch, roll) and m/s for v_z_in (vertical); it enters the TF in model units
  (``LoopModel.input_scale``: deg for pitch/roll). G_n is then in dB of m/rad (pitch, roll) or
  m/(m/s) (vertical). This is the paper's "input disturbance noise" and the ``loops`` section.
* ``measurement``: noise added to the measured position [m] (and, for the MPC's estimator, an
  independent noise of the same std on the measured velocity [m/s], see below); G_n in dB of m/m
  (true position RMS over measurement-noise RMS).

Each loop is closed on its own discrete position model (ZOH of the TF + integrator at
``T = 0.01`` s, model units) with a seeded noise sequence (``n_steps`` samples after a
``burn_in``), zero reference:

* ``mpc``: the constrained :class:`~flightctl.control.mpc.LoopMPC` (real QP solves with the
  configured solver, DAQP or OSQP; input, rate and position bounds of paper.toml). For input
  noise it sees the true model state (the paper's Sec. V-B assumption that x_k is measured).
  For measurement noise it needs a state estimate: a
  :class:`~flightctl.control.estimator.LoopEstimator` fed with the noisy position and a
  velocity whose measurement std is set to 1e3 m/s, i.e. effectively position-only, so it gets
  the same information as the PD. (A variant with a real velocity sensor of equal noise and the
  default estimator tuning is reported from the exact analysis.)
* ``mpc_unconstrained``: the receding-horizon law u = -k_N x (eq. (16)) in the same harness.
* ``pd``: the paper's PD (Figs. 25-27 gains) on the raw measured position, output clipped to the
  MPC's input bound (as in the autopilot).
* ``pd_similar_settling``: the paper says MPC beats a "PD of similar settling time"; the printed
  PD gains do not have the MPC's settling time (linear 2 % step: pitch PD ~13 s vs MPC ~2.2 s,
  roll PD 0.4 s vs 6 s, vertical PD 40 s vs 2 s), so kp and kd are scaled by a common factor
  (kd/kp and kf kept) until the settling time matches the unconstrained MPC's within 5 %, with
  at most max(5 %, MPC's + 1 %) overshoot; when no common factor can (pitch: kf = 0.71 rad/s
  caps it at ~7 s), kp and kd, then kf too, are searched independently
  (:func:`similar_settling_pd`).
* ``pd_similar_settling_low_noise``: the matched PD with the smallest Nyquist gain |C(-1)| found
  by the three-parameter search: the least noise-amplifying PD of that settling time, the
  strongest baseline (the paper's roll PD keeps kf = 1151 rad/s, far above Nyquist, whose
  derivative turns any position-measurement noise into bang-bang commands).

Exact values and simulation. Every unconstrained loop above is linear: its stationary output
variance follows from the discrete Lyapunov equation P = A_cl P A_cl' + G G' of the closed loop
(``scipy.linalg.solve_discrete_lyapunov``) and G_n = 10 log10(C P C'). **For a linear loop G_n
does not depend on the noise power.** The linear controllers (unconstrained MPC, clipped PDs) are
simulated in a vectorized harness, ``replicas`` independent runs pooled per point (seeded,
distinct per power and controller): these loops are slow and the position noise strongly
correlated, so one 10k-step run scatters by ~1 dB, the pooled 640k samples by ~0.1-0.2 dB.
``lyapunov_check`` pins the simulated unconstrained MPC against the exact value (0.5 dB). The
constrained MPC runs in a scalar harness (one run per power, real QP solves); its ``gn_db.mpc``
is the control-variate estimate exact + (constrained - unconstrained simulated on the same
noise), exact when no bound is active. The constrained MPC and the clipped PD become power
dependent once bounds are hit; the fraction of steps with an active bound is reported.

FIS (Fig. 28). The fuzzy compensator is memoryless: noise of variance ``P`` (normalized units,
i.e. fractions of theta_ref / phi_ref) added to the normalized pitch and/or roll input, output
the change of the normalized surface (fraction of full-scale u_F). G_n [dB] = 20 log10(RMS of the
output change / RMS of the input noise); ``gn_db_si`` converts to (m/s of u_F) per rad of
command. At level attitude the surface is flat (the bottom of the bowl), so the output is of
higher than first order in the noise and G_n grows with the power: the "filtering" is the zero
slope at level, not dynamics. At a tilted operating point the slope passes the noise linearly
(G_n ~ 20 log10 of the local slope, about -1.5 dB at p = 0.5).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import scipy.linalg
from scipy import signal

from flightctl.analysis.sweep import Sweep, serial
from flightctl.config import LOOPS, Section, paper_config
from flightctl.control.estimator import EstimatorConfig, LoopEstimator, read_estimator_config
from flightctl.control.fuzzy import FuzzyCompensator, FuzzyConfig
from flightctl.control.mpc import LoopMPC, MPCConfig, read_mpc_config
from flightctl.control.pd import PDController, PDGains
from flightctl.metrics import settling_time
from flightctl.model.tf import LoopModel, read_model_config

ENTRIES = ("input", "measurement")
DEFAULT_POWERS = tuple(float(p) for p in np.logspace(-4.0, -1.0, 5))
LYAPUNOV_TOL_DB = 0.5
POSITION_ONLY_SIGMA_V = 1e3  # [m/s] velocity "measurement" std that makes the Kalman position-only


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopSetup:
    """Everything one loop of the study needs (model units inside)."""

    loop: str
    model: LoopModel
    mpc: MPCConfig
    pd: PDGains
    estimator: EstimatorConfig
    k_N: np.ndarray
    k_r_sum: float

    @property
    def u_max_model(self) -> float:
        return self.mpc.u_max * self.model.input_scale


def read_setups(root: Section | None = None, solver: str | None = None) -> dict[str, LoopSetup]:
    """Models, MPC, PD and estimator settings of every loop from paper.toml.

    ``solver`` overrides ``[mpc] solver`` ("osqp" or "daqp"); None keeps the configured one.
    """
    root = paper_config() if root is None else root
    mc = read_model_config(root)
    est = read_estimator_config(root)
    pds = root.sub("pd").check_keys(*LOOPS)
    out: dict[str, LoopSetup] = {}
    for loop in LOOPS:
        model = mc.loop_model(loop)
        cfg = replace(read_mpc_config(root, loop), offset_free=False)  # the paper's MPC (no disturbance state)
        if solver is not None:
            cfg = replace(cfg, solver=solver)
        s = pds.sub(loop).check_keys("kp", "kd", "kf")
        gains = PDGains(s.number("kp"), s.number("kd"), s.number("kf"))
        mpc = LoopMPC(model, cfg)
        out[loop] = LoopSetup(loop, model, cfg, gains, est, mpc.k_N.copy(), float(mpc.k_r.sum()))
    return out


def position_only(est: EstimatorConfig) -> EstimatorConfig:
    """The estimator tuning with the velocity measurement effectively switched off."""
    return replace(est, sigma_v=POSITION_ONLY_SIGMA_V)


# ------------------------------------------------------------------------------------------------
# exact (Lyapunov) analysis of the linear closed loops
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinearLoop:
    """z+ = A z + G n (n unit-variance white, one column per channel); position = Cp z."""

    A: np.ndarray
    G: np.ndarray
    Cp: np.ndarray

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))

    def output_variance(self) -> float:
        """Stationary variance of the position (inf when the loop is unstable)."""
        if self.spectral_radius >= 1.0:
            return math.inf
        P = scipy.linalg.solve_discrete_lyapunov(self.A, self.G @ self.G.T)
        return float((self.Cp @ P @ self.Cp.T)[0, 0])

    def gain_db(self) -> float:
        """G_n = 10 log10(var_p / var_noise) for unit-variance noise on every channel."""
        v = self.output_variance()
        return 10.0 * math.log10(v) if math.isfinite(v) and v > 0 else math.inf


def pd_state_space(gains: PDGains, T: float) -> tuple[float, float, float, float]:
    """(a, b, c, d) scalars of the discrete PD: xc+ = a xc + b e, u = c xc + d e."""
    num, den = PDController(gains, T).transfer_function()
    Ac, Bc, Cc, Dc = signal.tf2ss(num, den)
    return float(Ac[0, 0]), float(Bc[0, 0]), float(Cc[0, 0]), float(Dc[0, 0])


def state_feedback_loop(model: LoopModel, k: np.ndarray) -> LinearLoop:
    """u = -k x on the true state; input noise [SI] enters as B * input_scale."""
    A = model.A - model.B @ k[None, :]
    return LinearLoop(A, model.B * model.input_scale, model.C)


def observer_loop(model: LoopModel, k: np.ndarray, est: EstimatorConfig, entry: str) -> LinearLoop:
    """u = -k xh with the steady-state Kalman of :class:`LoopEstimator` (z = [x; xh]).

    ``measurement``: channels = position and velocity measurement noise (unit variance each, so
    the velocity sensor has the same std in m/s as the position one in m). ``input``: one
    channel, input noise in SI units, with noiseless measurements.
    """
    L = LoopEstimator(model, est).L
    Cm = np.vstack([model.C, model.Cv])
    n = model.n
    A, B = model.A, model.B
    F = np.eye(n) - L @ Cm
    K = k[None, :]
    Az = np.zeros((2 * n, 2 * n))
    Az[:n, :n] = A
    Az[:n, n:] = -B @ K
    Az[n:, :n] = L @ Cm @ A
    # xh+ = F (A - B K) xh + L Cm x+,  x+ = A x - B K xh + B w
    Az[n:, n:] = F @ (A - B @ K) - L @ Cm @ B @ K
    if entry == "measurement":
        G = np.zeros((2 * n, 2))
        G[n:, :] = L
    else:
        G = np.zeros((2 * n, 1))
        G[:n, 0] = B[:, 0] * model.input_scale
        G[n:, 0] = (L @ Cm @ B)[:, 0] * model.input_scale
    Cp = np.zeros((1, 2 * n))
    Cp[0, :n] = model.C[0]
    return LinearLoop(Az, G, Cp)


def pd_loop(model: LoopModel, gains: PDGains, entry: str) -> LinearLoop:
    """PD on the measured position, unclipped (z = [x; xc])."""
    a, b, c, d = pd_state_space(gains, model.T)
    n = model.n
    A, B, C = model.A, model.B, model.C
    Az = np.zeros((n + 1, n + 1))
    Az[:n, :n] = A - d * (B @ C)
    Az[:n, n] = c * B[:, 0]
    Az[n, :n] = -b * C[0]
    Az[n, n] = a
    G = np.zeros((n + 1, 1))
    if entry == "measurement":
        G[:n, 0] = -d * B[:, 0]
        G[n, 0] = -b
    else:
        G[:n, 0] = B[:, 0] * model.input_scale
    Cp = np.zeros((1, n + 1))
    Cp[0, :n] = C[0]
    return LinearLoop(Az, G, Cp)


# ------------------------------------------------------------------------------------------------
# step responses and the PD of similar settling time
# ------------------------------------------------------------------------------------------------
def _tf_step(num: np.ndarray, den: np.ndarray, n: int) -> np.ndarray:
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    b = np.concatenate([np.zeros(den.size - num.size), num])
    return np.asarray(signal.lfilter(b / den[0], den / den[0], np.ones(n)))


def mpc_linear_step(setup: LoopSetup, duration: float = 60.0) -> np.ndarray:
    """Unit position step of the unconstrained MPC loop (positions at samples 0..n-1)."""
    m = setup.model
    Acl = m.A - m.B @ setup.k_N[None, :]
    num, den = signal.ss2tf(Acl, m.B * setup.k_r_sum, m.C, np.zeros((1, 1)))
    return _tf_step(num[0], den, int(round(duration / m.T)))


def _pd_scaled(g: PDGains, sp: float, sd: float, sf: float) -> PDGains:
    return PDGains(g.kp * sp, g.kd * sd, g.kf * sf)


def pd_linear_step(model: LoopModel, gains: PDGains, duration: float = 60.0,
                   plant_tf: tuple[np.ndarray, np.ndarray] | None = None,
                   ) -> tuple[np.ndarray, float]:
    """Unit position step of the unclipped PD loop and its closed-loop spectral radius."""
    if plant_tf is None:
        pn2, pdn = signal.ss2tf(model.A, model.B, model.C, np.zeros((1, 1)))
        pn = pn2[0]
    else:
        pn, pdn = plant_tf
    cn, cd = PDController(gains, model.T).transfer_function()
    ln = np.convolve(pn, cn)
    ld = np.convolve(pdn, cd)
    den = ld.copy()
    den[ld.size - ln.size :] += ln
    rho = float(np.max(np.abs(np.roots(den))))
    n = int(round(duration / model.T))
    if rho >= 1.0:
        return np.full(n, np.nan), rho
    return _tf_step(ln, den, n), rho


def step_summary(y: np.ndarray, T: float) -> dict[str, float]:
    """2 % settling time (:func:`flightctl.metrics.settling_time`, from sample 0) and overshoot of a unit step."""
    if not np.all(np.isfinite(y)):
        return {"settling_time_s": math.nan, "overshoot_pct": math.nan}
    return {
        "settling_time_s": settling_time(T, y - 1.0, 0.02),
        "overshoot_pct": max(0.0, float(np.max(y) - 1.0) * 100.0),
    }


def nyquist_gain(gains: PDGains, T: float) -> float:
    """|C(z = -1)| of the discrete PD: its gain to sample-to-sample (measurement) noise."""
    num, den = PDController(gains, T).transfer_function()
    return float(abs(np.polyval(num, -1.0) / np.polyval(den, -1.0)))


Scales = tuple[float, float, float]


def similar_settling_pd(setup: LoopSetup, tol: float = 0.05, first_stage: int = 0
                        ) -> dict[str, Any]:
    """A PD whose linear 2 % step settling time matches the unconstrained MPC's.

    Stage 1 scales kp and kd of the paper's PD by one factor (kd/kp and kf kept). If no stable
    factor gets within ``tol`` (relative) of the MPC's settling time with an overshoot of at most
    max(5 %, MPC overshoot + 1 %), stage 2 scales kp and kd independently (kf kept), stage 3 also
    kf (log grids). Among matching candidates the one with the smallest high-frequency (Nyquist)
    gain is kept, i.e. the least noise-amplifying PD of that settling time (the strongest
    baseline), then improved by a pattern search that lowers the Nyquist gain while staying
    matched. Stage 1 (one free parameter) instead refines to the closest settling time. A
    stage-3 miss is returned flagged ``matched = False``. ``first_stage = 2`` skips straight to
    the three-parameter search: the least noise-amplifying PD of that settling time.
    """
    m = setup.model
    mpc_step = step_summary(mpc_linear_step(setup), m.T)
    target = mpc_step["settling_time_s"]
    os_cap = max(5.0, mpc_step["overshoot_pct"] + 1.0)
    pn2, pdn = signal.ss2tf(m.A, m.B, m.C, np.zeros((1, 1)))
    plant_tf = (pn2[0], pdn)
    duration = max(20.0, 6.0 * target)
    cache: dict[Scales, tuple[float, float]] = {}

    def evaluate(sc: Scales) -> tuple[float, float]:
        if sc not in cache:
            y, rho = pd_linear_step(m, _pd_scaled(setup.pd, *sc), duration, plant_tf)
            st = step_summary(y, m.T) if rho < 1.0 else {"settling_time_s": math.nan,
                                                          "overshoot_pct": math.nan}
            cache[sc] = (st["settling_time_s"], st["overshoot_pct"])
        return cache[sc]

    def err_of(sc: Scales) -> float:
        ts_, os2 = evaluate(sc)
        if not (math.isfinite(ts_) and os2 <= os_cap):
            return math.inf
        return abs(ts_ - target) / target

    def nyq(sc: Scales) -> float:
        return nyquist_gain(_pd_scaled(setup.pd, *sc), m.T)

    def pattern(start: Scales, free: tuple[int, ...], cost: Any) -> Scales:
        best, f_best = start, cost(start)
        step = 0.1
        while step > 2e-3:
            improved = False
            for d in free:
                for sign in (1.0, -1.0):
                    c = list(best)
                    f = 10 ** (sign * step)
                    if free == (0,):  # stage 1: kp and kd together
                        c[0], c[1] = best[0] * f, best[1] * f
                    else:
                        c[d] = best[d] * f
                    cand = (c[0], c[1], c[2])
                    fc = cost(cand)
                    if fc < f_best:
                        best, f_best, improved = cand, fc, True
            if not improved:
                step /= 2.0
        return best

    def matched_nyq(sc: Scales) -> float:
        return nyq(sc) if err_of(sc) <= tol else math.inf

    g1 = np.logspace(-2, 2, 401)
    stages: list[tuple[str, tuple[int, ...], list[Scales]]] = [
        ("common kp/kd scale", (0,), [(float(s), float(s), 1.0) for s in g1]),
        ("independent kp and kd scales", (0, 1),
         [(float(a), float(b), 1.0) for a in np.logspace(-2, 2.5, 40)
          for b in np.logspace(-2, 2.5, 40)]),
        ("kp, kd and kf scales", (0, 1, 2),
         [(float(a), float(b), float(c)) for a in np.logspace(-1, 2.5, 28)
          for b in np.logspace(-2, 2.5, 28) for c in np.logspace(-1, 3, 13)]),
    ]
    sc: Scales = (1.0, 1.0, 1.0)
    used = stages[0][0]
    ok = False
    for name, free, cands in stages[first_stage:]:
        used = name
        errs = [err_of(c) for c in cands]
        good = [c for c, e in zip(cands, errs, strict=True) if e <= tol]
        if free == (0,):
            i = int(np.argmin(errs))
            if math.isfinite(errs[i]):
                sc = pattern(cands[i], free, err_of)
        elif good:
            sc = pattern(min(good, key=nyq), free, matched_nyq)
        else:
            i = int(np.argmin(errs))
            if math.isfinite(errs[i]):
                sc = pattern(cands[i], free, err_of)
        ok = err_of(sc) <= tol
        if ok:
            break
    gains = _pd_scaled(setup.pd, *sc)
    ts, os_ = evaluate(sc)
    paper_step = step_summary(pd_linear_step(m, setup.pd)[0], m.T)
    return {
        "gains": gains,
        "search": used,
        "matched": ok,
        "tolerance": tol,
        "scale_kp": sc[0],
        "scale_kd": sc[1],
        "scale_kf": sc[2],
        "kp": gains.kp,
        "kd": gains.kd,
        "kf": gains.kf,
        "ts_target_s": target,
        "mpc_overshoot_pct": mpc_step["overshoot_pct"],
        "overshoot_cap_pct": os_cap,
        "ts_pd_s": ts,
        "overshoot_pct": os_,
        "nyquist_gain": nyquist_gain(gains, m.T),
        "paper_pd_nyquist_gain": nyquist_gain(setup.pd, m.T),
        "paper_pd_ts_s": paper_step["settling_time_s"],
        "paper_pd_overshoot_pct": paper_step["overshoot_pct"],
    }


# ------------------------------------------------------------------------------------------------
# simulation harness
# ------------------------------------------------------------------------------------------------
class _Controller(Protocol):
    saturated: int
    fallbacks: int

    def __call__(self, x: np.ndarray, p_meas: float, v_meas: float) -> float: ...


class _StateFeedback:
    """u = -k x (true state) or u = -k xh (Kalman estimate), model units, no bounds."""

    def __init__(self, k: np.ndarray, estimator: LoopEstimator | None = None) -> None:
        self.k = k
        self.est = estimator
        self.u_prev = 0.0
        self.saturated = 0
        self.fallbacks = 0

    def __call__(self, x: np.ndarray, p_meas: float, v_meas: float) -> float:
        if self.est is not None:
            x = self.est.update(self.u_prev, p_meas, v_meas)
        self.u_prev = float(-self.k @ x)
        return self.u_prev


class _MPC:
    """The constrained LoopMPC (real QP solves), on the true state or a Kalman estimate."""

    def __init__(self, mpc: LoopMPC, estimator: LoopEstimator | None = None) -> None:
        self.mpc = mpc
        self.est = estimator
        self.u_prev = 0.0
        self.saturated = 0
        self.fallbacks = 0
        self._umax = mpc.u_max_m * (1.0 - 1e-6)
        self._du = mpc.du_step_m * (1.0 - 1e-6)

    def __call__(self, x: np.ndarray, p_meas: float, v_meas: float) -> float:
        if self.est is not None:
            x = self.est.update(self.u_prev, p_meas, v_meas)
        res = self.mpc.step(x, 0.0)
        u = res.u_model
        if abs(u) >= self._umax or abs(u - self.u_prev) >= self._du:
            self.saturated += 1
        self.fallbacks += int(res.fallback)
        self.u_prev = u
        return u


class _PD:
    """PDController on the measured position error (reference 0), clipped to +-u_max."""

    def __init__(self, pd: PDController) -> None:
        self.pd = pd
        self._umax = pd.bounds[1] * (1.0 - 1e-9)
        self.saturated = 0
        self.fallbacks = 0

    def __call__(self, x: np.ndarray, p_meas: float, v_meas: float) -> float:
        u = self.pd.step(-p_meas)
        if abs(u) >= self._umax:
            self.saturated += 1
        return u


@dataclass(frozen=True)
class SimOut:
    """One simulated G_n: pooled over ``replicas`` independent runs of ``steps`` samples."""

    gn_db: float
    rms_position: float
    rms_noise: float
    bound_active_frac: float
    fallbacks: int
    steps: int
    replicas: int


def _gain(pos: np.ndarray, noise: np.ndarray) -> tuple[float, float, float]:
    rms_p = float(np.sqrt(np.mean(pos * pos)))
    rms_n = float(np.sqrt(np.mean(noise * noise)))
    if not math.isfinite(rms_p):
        return math.inf, rms_p, rms_n
    return (20.0 * math.log10(rms_p / rms_n) if rms_p > 0 else -math.inf), rms_p, rms_n


def simulate(model: LoopModel, ctrl: _Controller, entry: str, sigma: float, n_steps: int,
             burn_in: int, seed: int) -> SimOut:
    """Close ``ctrl`` on the discrete model, white noise of std ``sigma`` (SI) at ``entry``.

    Scalar harness (any controller, e.g. the constrained MPC). Noise: ``rng.standard_normal``
    twice (first: the channel's noise, second: the velocity-sensor noise), seeded.
    """
    total = n_steps + burn_in
    rng = np.random.default_rng(seed)
    w1 = rng.standard_normal(total) * sigma
    w2 = rng.standard_normal(total) * sigma
    A, b, c, cv = model.A, model.B[:, 0], model.C[0], model.Cv[0]
    scale = model.input_scale
    x = np.zeros(model.n)
    pos = np.empty(total)
    meas_noise = entry == "measurement"
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(total):
            p = float(c @ x)
            pos[k] = p
            if meas_noise:
                x = A @ x + b * ctrl(x, p + w1[k], float(cv @ x) + w2[k])
            else:
                x = A @ x + b * (ctrl(x, p, float(cv @ x)) + scale * w1[k])
    gn, rp, rn = _gain(pos[burn_in:], w1[burn_in:])
    return SimOut(gn, rp, rn, ctrl.saturated / total, ctrl.fallbacks, n_steps, 1)


def simulate_batch(setup: LoopSetup, kind: str, entry: str, sigma: float, n_steps: int,
                   burn_in: int, seed: int, replicas: int, pd_gains: PDGains | None = None,
                   ) -> SimOut:
    """Vectorized harness over ``replicas`` independent noise realizations (linear controllers).

    ``kind``: ``mpc_unconstrained`` (u = -k_N x on the true state for input noise, on the
    position-only Kalman estimate, the equations of :meth:`LoopEstimator.update` with its gain,
    for measurement noise) or ``pd`` (the PD of :class:`PDController` in state-space form,
    output clipped to +-u_max; ``pd_gains`` defaults to the paper's). With ``replicas = 1``
    the noise equals that of :func:`simulate` for the same seed.
    """
    m = setup.model
    total = n_steps + burn_in
    rng = np.random.default_rng(seed)
    w1 = rng.standard_normal((total, replicas)) * sigma
    w2 = rng.standard_normal((total, replicas)) * sigma
    A, c, cv = m.A, m.C[0], m.Cv[0]
    bcol = m.B  # (n, 1): broadcasts over the replicas
    scale = m.input_scale
    X = np.zeros((m.n, replicas))
    pos = np.empty((total, replicas))
    meas_noise = entry == "measurement"
    sat = 0
    umax = setup.u_max_model
    if kind == "mpc_unconstrained":
        k = setup.k_N
        L = LoopEstimator(m, position_only(setup.estimator)).L if meas_noise else None
        Cm = np.vstack([m.C, m.Cv])
        Xh = np.zeros((m.n, replicas))
        U = np.zeros(replicas)
        for i in range(total):
            P = c @ X
            pos[i] = P
            if L is not None:
                Xp = A @ Xh + bcol * U
                Y = np.vstack([P + w1[i], cv @ X + w2[i]])
                Xh = Xp + L @ (Y - Cm @ Xp)
                U = -k @ Xh
                X = A @ X + bcol * U
            else:
                U = -k @ X
                X = A @ X + bcol * (U + scale * w1[i])
    elif kind == "pd":
        a, bb, cc, dd = pd_state_space(setup.pd if pd_gains is None else pd_gains, m.T)
        Xc = np.zeros(replicas)
        w_in = scale * w1
        for i in range(total):
            P = c @ X
            pos[i] = P
            E = -(P + w1[i]) if meas_noise else -P
            U = cc * Xc + dd * E
            Xc = a * Xc + bb * E
            over = np.abs(U) > umax
            if over.any():
                sat += int(np.count_nonzero(over))
                U = np.minimum(np.maximum(U, -umax), umax)
            X = A @ X + bcol * (U if meas_noise else U + w_in[i])
    else:
        raise ValueError(f"unknown batch controller {kind!r}")
    gn, rp, rn = _gain(pos[burn_in:], w1[burn_in:])
    return SimOut(gn, rp, rn, sat / (total * replicas), 0, n_steps, replicas)


def make_controller(setup: LoopSetup, kind: str, entry: str) -> _Controller:
    """Scalar-harness controllers: ``mpc`` (constrained) | ``mpc_unconstrained`` | ``pd``."""
    m = setup.model
    est = LoopEstimator(m, position_only(setup.estimator)) if entry == "measurement" else None
    if kind == "mpc":
        return _MPC(LoopMPC(m, setup.mpc), est)
    if kind == "mpc_unconstrained":
        return _StateFeedback(setup.k_N, est)
    if kind == "pd":
        return _PD(PDController(setup.pd, m.T, -setup.u_max_model, setup.u_max_model))
    raise ValueError(f"unknown controller kind {kind!r}")


def exact_gains(setup: LoopSetup, pd_similar: PDGains, pd_low_noise: PDGains | None = None
                ) -> dict[str, dict[str, float]]:
    """Lyapunov G_n [dB] of every linear (unconstrained / unclipped) loop, per entry."""
    m = setup.model
    out: dict[str, dict[str, float]] = {}
    for entry in ENTRIES:
        if entry == "input":
            mpc_u = state_feedback_loop(m, setup.k_N).gain_db()
            extra = {"mpc_unconstrained_kalman_clean_sensors": observer_loop(
                m, setup.k_N, setup.estimator, "input").gain_db()}
        else:
            mpc_u = observer_loop(m, setup.k_N, position_only(setup.estimator), entry).gain_db()
            extra = {"mpc_unconstrained_kalman_with_velocity_sensor": observer_loop(
                m, setup.k_N, setup.estimator, entry).gain_db()}
        out[entry] = {
            "mpc_unconstrained": mpc_u,
            "pd": pd_loop(m, setup.pd, entry).gain_db(),
            "pd_similar_settling": pd_loop(m, pd_similar, entry).gain_db(),
            **extra,
        }
        if pd_low_noise is not None:
            out[entry]["pd_similar_settling_low_noise"] = pd_loop(m, pd_low_noise, entry).gain_db()
    return out


# ------------------------------------------------------------------------------------------------
# FIS
# ------------------------------------------------------------------------------------------------
def fuzzy_from_config(root: Section) -> tuple[FuzzyCompensator, dict[str, float]]:
    fz = root.sub("fuzzy").check_keys("gain", "n_mfs", "theta_ref", "phi_ref", "output_scale")
    cfg = FuzzyConfig(n_mfs=fz.integer("n_mfs", 6), gain=fz.number("gain"),
                      output_scale=fz.number("output_scale"))
    scal = {"gain": cfg.gain, "output_scale": cfg.output_scale,
            "theta_ref": fz.number("theta_ref"), "phi_ref": fz.number("phi_ref")}
    return FuzzyCompensator(cfg), scal


def fis_gain(fis: FuzzyCompensator, power: float, channel: str, op: tuple[float, float],
             n: int, seed: int) -> dict[str, float]:
    """G_n of the memoryless FIS for normalized input noise of variance ``power``."""
    rng = np.random.default_rng(seed)
    sd = math.sqrt(power)
    n_p = rng.standard_normal(n) * sd if channel in ("pitch", "both") else np.zeros(n)
    n_r = rng.standard_normal(n) * sd if channel in ("roll", "both") else np.zeros(n)
    p = np.clip(op[0] + n_p, -1.0, 1.0)
    r = np.clip(op[1] + n_r, -1.0, 1.0)
    y = fis.normalized_array(p, r) - fis.normalized(op[0], op[1])
    applied = np.concatenate(
        ([p - op[0]] if channel in ("pitch", "both") else [])
        + ([r - op[1]] if channel in ("roll", "both") else [])
    )
    rms_in = float(np.sqrt(np.mean(applied * applied)))
    rms_out = float(np.sqrt(np.mean(y * y)))
    std_out = float(np.std(y))
    return {
        "gn_db": 20.0 * math.log10(rms_out / rms_in) if rms_out > 0 else -math.inf,
        "gn_db_ac": 20.0 * math.log10(std_out / rms_in) if std_out > 0 else -math.inf,
        "rms_out": rms_out,
        "rms_in": rms_in,
    }


# ------------------------------------------------------------------------------------------------
# the study
# ------------------------------------------------------------------------------------------------
def _mean(xs: list[float]) -> float:
    v = [x for x in xs if math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def power_case(case: tuple[Any, ...]) -> dict[str, Any]:
    """One noise power of one loop and entry (a row), or one high-power probe of the constrained MPC
    (module level: a sweep may run it on another process)."""
    (kind, entry, _loop, _i), st, ex, pd_sim_gains, pd_low_gains, pw, sd, steps, fis_val = case
    if kind == "probe":
        probe_steps, mpc_burn_in = steps
        mpc = simulate(st.model, make_controller(st, "mpc", entry), entry, math.sqrt(pw),
                       probe_steps, mpc_burn_in, sd)
        unc1 = simulate(st.model, make_controller(st, "mpc_unconstrained", entry), entry,
                        math.sqrt(pw), probe_steps, mpc_burn_in, sd)
        return {"power": pw, "mpc_constraint_effect_db": mpc.gn_db - unc1.gn_db,
                "gn_db_mpc": ex["mpc_unconstrained"] + mpc.gn_db - unc1.gn_db,
                "bound_active_frac": mpc.bound_active_frac,
                "mpc_fallbacks": mpc.fallbacks, "steps": probe_steps}
    n_steps, burn_in, replicas, mpc_steps, mpc_burn_in = steps
    sigma = math.sqrt(pw)
    unc = simulate_batch(st, "mpc_unconstrained", entry, sigma, n_steps, burn_in,
                         sd, replicas)
    pd = simulate_batch(st, "pd", entry, sigma, n_steps, burn_in, sd + 1, replicas)
    pds = simulate_batch(st, "pd", entry, sigma, n_steps, burn_in, sd + 2, replicas,
                         pd_sim_gains)
    pdl = pds if pd_low_gains == pd_sim_gains else simulate_batch(
        st, "pd", entry, sigma, n_steps, burn_in, sd + 4, replicas, pd_low_gains)
    mpc = simulate(st.model, make_controller(st, "mpc", entry), entry, sigma,
                   mpc_steps, mpc_burn_in, sd + 3)
    unc1 = simulate(st.model, make_controller(st, "mpc_unconstrained", entry), entry,
                    sigma, mpc_steps, mpc_burn_in, sd + 3)
    effect = mpc.gn_db - unc1.gn_db
    return {
        "power": pw,
        "gn_db": {"mpc": ex["mpc_unconstrained"] + effect, "pd": pd.gn_db,
                  "fis": fis_val},
        "gn_db_more": {
            "pd_similar_settling": pds.gn_db,
            "pd_similar_settling_low_noise": pdl.gn_db,
            "mpc_unconstrained_sim": unc.gn_db,
            "mpc_constrained_single_run": mpc.gn_db,
            "mpc_unconstrained_single_run_same_noise": unc1.gn_db,
            "mpc_constraint_effect_db": effect,
        },
        "rms_position_m": {"mpc_single_run": mpc.rms_position,
                           "mpc_unconstrained": unc.rms_position,
                           "pd": pd.rms_position,
                           "pd_similar_settling": pds.rms_position,
                           "pd_similar_settling_low_noise": pdl.rms_position},
        "bound_active_frac": {"mpc": mpc.bound_active_frac,
                              "pd": pd.bound_active_frac,
                              "pd_similar_settling": pds.bound_active_frac,
                              "pd_similar_settling_low_noise": pdl.bound_active_frac},
        "mpc_fallbacks": mpc.fallbacks,
    }


def noise_study(
    plot_dir: Path | None = None,
    *,
    powers: tuple[float, ...] = DEFAULT_POWERS,
    n_steps: int = 10000,
    replicas: int = 64,
    mpc_steps: int = 8000,
    burn_in: int = 2000,
    mpc_burn_in: int = 1000,
    probe_powers: tuple[float, ...] = (1.0, 10.0),
    probe_steps: int = 5000,
    seed: int = 2018,
    loops: tuple[str, ...] = LOOPS,
    fis_samples: int = 20000,
    mpc_solver: str | None = None,
    sweep: Sweep | None = None,
) -> tuple[dict[str, Any], str]:
    """G_n versus noise power, MPC vs PD per loop, input and measurement noise, plus the FIS.

    Linear controllers (unconstrained MPC, clipped PDs) run in the vectorized harness
    (``replicas`` x ``n_steps`` samples per point). The constrained MPC runs one scalar run of
    ``mpc_steps`` with real QP solves; to keep its Monte-Carlo error small it is reported as a
    control-variate estimate: exact unconstrained G_n + (constrained - unconstrained simulated
    on the *same* noise sequence). The raw single-run value is reported too. ``probe_powers``
    (beyond the paper's range, constrained MPC only) show where the bounds start to matter.
    ``mpc_solver`` overrides the configured QP solver of the constrained MPC. ``sweep`` maps the
    (entry, loop, power) cases, by default here in order; the numbers do not depend on it.
    """
    t_start = time.perf_counter()
    root = paper_config()
    setups = read_setups(root, mpc_solver)
    fis, fscal = fuzzy_from_config(root)
    similar = {loop: similar_settling_pd(setups[loop]) for loop in loops}
    low_noise = {loop: similar[loop] if similar[loop]["search"] == "kp, kd and kf scales"
                 else similar_settling_pd(setups[loop], first_stage=2) for loop in loops}
    exact = {loop: exact_gains(setups[loop], similar[loop]["gains"], low_noise[loop]["gains"])
             for loop in loops}

    fis_cases = {
        "pitch_level": ("pitch", (0.0, 0.0)),
        "roll_level": ("roll", (0.0, 0.0)),
        "both_level": ("both", (0.0, 0.0)),
        "pitch_tilted_0.5": ("pitch", (0.5, 0.0)),
        "both_tilted_0.5": ("both", (0.5, 0.5)),
    }
    si_db = 20.0 * math.log10(fscal["gain"] * fscal["output_scale"] / fscal["theta_ref"])
    fis_rows: dict[str, list[dict[str, float]]] = {}
    for name, (chan, op) in fis_cases.items():
        frows: list[dict[str, float]] = []
        for i, pw in enumerate(powers):
            g = fis_gain(fis, pw, chan, op, fis_samples, seed + 100 + i)
            frows.append({"power": pw, **g, "gn_db_si": g["gn_db"] + si_db})
        fis_rows[name] = frows

    cases: list[tuple[Any, ...]] = []
    for e_idx, entry in enumerate(ENTRIES):
        for loop in loops:
            st = setups[loop]
            for i, pw in enumerate(powers):
                fis_val: float | None = None
                if entry == "input" and loop in ("pitch", "roll"):
                    fis_val = fis_rows[f"{loop}_level"][i]["gn_db"]
                cases.append((("row", entry, loop, i), st, exact[loop][entry], similar[loop]["gains"],
                              low_noise[loop]["gains"], pw, seed + 1000 * e_idx + 10 * i,
                              (n_steps, burn_in, replicas, mpc_steps, mpc_burn_in), fis_val))
            for i, pw in enumerate(probe_powers):
                cases.append((("probe", entry, loop, i), st, exact[loop][entry], None, None, pw,
                              seed + 1000 * e_idx + 500 + 10 * i, (probe_steps, mpc_burn_in), None))
    done = dict(zip([c[0] for c in cases], (sweep or serial)(power_case, cases), strict=True))
    sections: dict[str, dict[str, Any]] = {}
    check: dict[str, dict[str, Any]] = {}
    for entry in ENTRIES:
        rows_by_loop: dict[str, list[dict[str, Any]]] = {}
        probes_by_loop: dict[str, list[dict[str, Any]]] = {}
        check[entry] = {}
        for loop in loops:
            ex = exact[loop][entry]
            rows = [done[("row", entry, loop, i)] for i in range(len(powers))]
            rows_by_loop[loop] = rows
            probes_by_loop[loop] = [done[("probe", entry, loop, i)] for i in range(len(probe_powers))]
            sim_db = [r["gn_db_more"]["mpc_unconstrained_sim"] for r in rows]
            single = [r["gn_db_more"]["mpc_unconstrained_single_run_same_noise"] for r in rows]
            diffs = np.abs(np.array(sim_db) - ex["mpc_unconstrained"])
            check[entry][loop] = {
                "controller": "mpc_unconstrained (u = -k_N x)",
                "exact_db": ex["mpc_unconstrained"],
                "simulated_db": sim_db,
                "max_abs_diff_db": float(np.max(diffs)),
                "ok": bool(np.max(diffs) <= LYAPUNOV_TOL_DB),
                "samples_per_point": n_steps * replicas,
                "single_run_db": single,
                "single_run_max_abs_diff_db": float(
                    np.max(np.abs(np.array(single) - ex["mpc_unconstrained"]))),
                "single_run_samples": mpc_steps,
                "pd_exact_db": ex["pd"],
                "pd_simulated_db": [r["gn_db"]["pd"] for r in rows],
                "pd_bound_active_frac": [r["bound_active_frac"]["pd"] for r in rows],
            }
        sections[entry] = {"loops": rows_by_loop, "mpc_high_power_probe": probes_by_loop}

    comparison: dict[str, dict[str, Any]] = {}
    for entry in ENTRIES:
        comparison[entry] = {}
        for loop in loops:
            rows = sections[entry]["loops"][loop]
            mp = [r["gn_db"]["mpc"] for r in rows]
            d_pd = [r["gn_db"]["mpc"] - r["gn_db"]["pd"] for r in rows]
            d_sim = [r["gn_db"]["mpc"] - r["gn_db_more"]["pd_similar_settling"] for r in rows]
            d_low = [r["gn_db"]["mpc"] - r["gn_db_more"]["pd_similar_settling_low_noise"]
                     for r in rows]
            ex = exact[loop][entry]
            comparison[entry][loop] = {
                "mpc_minus_pd_db": d_pd,
                "mpc_minus_pd_similar_db": d_sim,
                "mean_mpc_minus_pd_db": _mean(d_pd),
                "mean_mpc_minus_pd_similar_db": _mean(d_sim),
                "mpc_minus_pd_similar_low_noise_db": d_low,
                "mean_mpc_minus_pd_similar_low_noise_db": _mean(d_low),
                "exact_mpc_minus_pd_db": ex["mpc_unconstrained"] - ex["pd"],
                "exact_mpc_minus_pd_similar_db":
                    ex["mpc_unconstrained"] - ex["pd_similar_settling"],
                "exact_mpc_minus_pd_similar_low_noise_db":
                    ex["mpc_unconstrained"] - ex["pd_similar_settling_low_noise"],
                "mpc_power_dependence_db": (max(mp) - min(mp)) if mp else math.nan,
                "mpc_better_than_pd_at": [r["power"] for r, d in zip(rows, d_pd, strict=True)
                                          if d < 0],
                "mpc_better_than_pd_similar_at": [
                    r["power"] for r, d in zip(rows, d_sim, strict=True) if d < 0],
            }

    all_ok = all(c["ok"] for e in check.values() for c in e.values())
    doc: dict[str, Any] = {
        "study": "noise",
        "paper": "Santoso et al. 2018, Sec. VII, Figs. 25-28",
        "definition": "G_n = 20 log10(RMS position noise / RMS injected noise) [dB]",
        "units": {
            "power": "variance of the white noise in the SI unit of its channel (the paper's 'W')",
            "input": "noise on theta_in/phi_in [rad] or v_z_in [m/s]; G_n in dB of m per rad or"
                     " m per m/s",
            "measurement": "noise on the measured position [m]; G_n in dB of m per m",
            "fis": "normalized input noise (fraction of theta_ref/phi_ref), output change of the"
                   " normalized surface (fraction of full-scale u_F); gn_db_si in (m/s)/rad",
        },
        "powers": list(powers),
        "settings": {
            "T": setups["pitch"].model.T,
            "n_steps": n_steps,
            "replicas": replicas,
            "mpc_steps": mpc_steps,
            "burn_in": burn_in,
            "mpc_burn_in": mpc_burn_in,
            "probe_powers": list(probe_powers),
            "probe_steps": probe_steps,
            "seed": seed,
            "mpc_solver": setups[loops[0]].mpc.solver,
            "mpc_state": {"input": "true model state",
                          "measurement": "LoopEstimator, position-only (sigma_v = "
                                         f"{POSITION_ONLY_SIGMA_V:g} m/s)"},
            "pd_measurement": "raw measured position",
            "gn_db.mpc": "exact unconstrained + (constrained - unconstrained) on the same noise",
        },
        "loops": sections["input"]["loops"],
        "input": {**sections["input"], "exact_db": {lp: exact[lp]["input"] for lp in loops}},
        "measurement": {**sections["measurement"],
                        "exact_db": {lp: exact[lp]["measurement"] for lp in loops}},
        "lyapunov_check": {"tolerance_db": LYAPUNOV_TOL_DB, "all_ok": all_ok, **check},
        "pd_similar_settling": {lp: {k: v for k, v in similar[lp].items() if k != "gains"}
                                for lp in loops},
        "pd_similar_settling_low_noise": {
            lp: {k: v for k, v in low_noise[lp].items() if k != "gains"} for lp in loops},
        "comparison": comparison,
        "fis": {"cases": {k: {"channel": c, "operating_point": list(o)}
                          for k, (c, o) in fis_cases.items()},
                "rows": fis_rows, "scaling": fscal},
        "runtime_s": 0.0,
    }
    doc["runtime_s"] = time.perf_counter() - t_start
    if plot_dir is not None:
        doc["plots"] = [str(p) for p in _plots(doc, loops, Path(plot_dir))]
    return doc, _summary(doc, loops)


# ------------------------------------------------------------------------------------------------
# output
# ------------------------------------------------------------------------------------------------
def _f(x: float | None, fmt: str = "{:7.2f}") -> str:
    return fmt.format(x) if x is not None and math.isfinite(x) else f"{'n/a':>7}"


def _summary(doc: dict[str, Any], loops: tuple[str, ...]) -> str:
    lines = ["noise rejection G_n [dB] (Sec. VII): 20 log10(RMS position / RMS noise)"]
    for entry in ENTRIES:
        sec = doc[entry]
        unit = "m/rad or m/(m/s)" if entry == "input" else "m/m"
        lines.append(f"\n{entry} noise ({unit}); exact = Lyapunov of the unconstrained loop")
        for loop in loops:
            ex = sec["exact_db"][loop]
            lines.append(
                f"  {loop:<9} exact: mpc {_f(ex['mpc_unconstrained'])}  pd {_f(ex['pd'])}"
                f"  pd~ts {_f(ex['pd_similar_settling'])}"
                f"  pd~ts-lown {_f(ex.get('pd_similar_settling_low_noise'))}")
            lines.append(f"    {'power':>9} {'mpc':>7} {'mpc-1run':>8} {'mpc-unc':>7} {'pd':>7}"
                         f" {'pd~ts':>7} {'pd~ts-ln':>8} {'fis':>7} {'mpc act':>7}"
                         f" {'pd act':>7}")
            for r in sec["loops"][loop]:
                g, gm, ba = r["gn_db"], r["gn_db_more"], r["bound_active_frac"]
                lines.append(
                    f"    {r['power']:9.2e} {_f(g['mpc'])} {_f(gm['mpc_constrained_single_run'])} "
                    f"{_f(gm['mpc_unconstrained_sim'])}"
                    f" {_f(g['pd'])} {_f(gm['pd_similar_settling'])}"
                    f" {_f(gm['pd_similar_settling_low_noise'], '{:8.2f}')} {_f(g['fis'])}"
                    f" {_f(ba['mpc'], '{:7.3f}')} {_f(ba['pd'], '{:7.3f}')}")
    lc = doc["lyapunov_check"]
    lines.append(f"\nLyapunov check (|sim - exact| <= {lc['tolerance_db']} dB): "
                 f"{'OK' if lc['all_ok'] else 'FAILED'}")
    for entry in ENTRIES:
        for loop in loops:
            c = lc[entry][loop]
            lines.append(f"  {entry:<11} {loop:<9} exact {c['exact_db']:7.2f} dB, max |diff| "
                         f"{c['max_abs_diff_db']:.3f} dB ({c['samples_per_point']} samples);"
                         f" single {c['single_run_samples']}-step run: "
                         f"{c['single_run_max_abs_diff_db']:.2f} dB")
    for key, title in (("pd_similar_settling", "PD of similar settling time (paper PD rescaled)"),
                       ("pd_similar_settling_low_noise",
                        "PD of similar settling time, least noise-amplifying")):
        lines.append(f"\n{title}:")
        for loop in loops:
            s = doc[key][loop]
            lines.append(
                f"  {loop:<9} MPC ts {s['ts_target_s']:.2f} s; paper PD ts"
                f" {_f(s['paper_pd_ts_s'])} s; {s['search']}: kp {s['kp']:.4g} kd {s['kd']:.4g}"
                f" kf {s['kf']:.4g} -> ts {s['ts_pd_s']:.2f} s, overshoot"
                f" {s['overshoot_pct']:.1f} %, Nyquist gain {s['nyquist_gain']:.4g}"
                f" (paper {s['paper_pd_nyquist_gain']:.4g})"
                f"{'' if s['matched'] else ' (NOT matched)'}")
    lines.append("\nMPC minus PD [dB] (negative = MPC rejects better), mean over powers:")
    for entry in ENTRIES:
        for loop in loops:
            c = doc["comparison"][entry][loop]
            lines.append(
                f"  {entry:<11} {loop:<9} vs paper PD {_f(c['mean_mpc_minus_pd_db'])}"
                f"  vs PD~ts {_f(c['mean_mpc_minus_pd_similar_db'])}"
                f"  vs PD~ts-lown {_f(c['mean_mpc_minus_pd_similar_low_noise_db'])}"
                f"  MPC spread over power {_f(c['mpc_power_dependence_db'])}")
    lines.append("\nFIS (normalized units), G_n [dB] per power:")
    for name, rows in doc["fis"]["rows"].items():
        lines.append(f"  {name:<18}" + " ".join(_f(r["gn_db"]) for r in rows))
    lines.append("\nconstrained MPC beyond the paper's range"
                 " (constraint effect [dB], bound active):")
    for entry in ENTRIES:
        for loop in loops:
            pr = doc[entry]["mpc_high_power_probe"][loop]
            lines.append(f"  {entry:<11} {loop:<9}" + "  ".join(
                f"P={r['power']:g}: {r['mpc_constraint_effect_db']:+.2f} dB"
                f" ({r['bound_active_frac']:.0%})" for r in pr))
    lines.append(
        "note: linear loops have a power-independent G_n (Lyapunov); only bounds (MPC input/rate,"
        " PD clip) make it depend on power. The FIS G_n grows with power because the surface is"
        " flat at level attitude.")
    lines.append(f"runtime {doc['runtime_s']:.1f} s")
    return "\n".join(lines)


def _plots(doc: dict[str, Any], loops: tuple[str, ...], out_dir: Path) -> list[Path]:
    from flightctl.plots import line_plot

    out: list[Path] = []
    pw = np.array(doc["powers"])
    for entry in ENTRIES:
        for loop in loops:
            rows = doc[entry]["loops"][loop]
            ex = doc[entry]["exact_db"][loop]
            series = [
                ("MPC constrained (control variate)", pw,
                 np.array([r["gn_db"]["mpc"] for r in rows])),
                ("MPC constrained (single run)", pw,
                 np.array([r["gn_db_more"]["mpc_constrained_single_run"] for r in rows])),
                ("MPC unconstrained (sim)", pw,
                 np.array([r["gn_db_more"]["mpc_unconstrained_sim"] for r in rows])),
                ("MPC unconstrained (Lyapunov)", pw, np.full(pw.size, ex["mpc_unconstrained"])),
                ("PD paper gains (sim)", pw, np.array([r["gn_db"]["pd"] for r in rows])),
                ("PD similar settling (sim)", pw,
                 np.array([r["gn_db_more"]["pd_similar_settling"] for r in rows])),
                ("PD similar settling, low noise (sim)", pw,
                 np.array([r["gn_db_more"]["pd_similar_settling_low_noise"] for r in rows])),
            ]
            out.append(line_plot(series, "noise power (variance, SI units)", "G_n [dB]",
                                 f"noise rejection, {entry} noise, {loop} loop",
                                 out_dir / f"noise-{entry}-{loop}.png", logx=True, style="o-"))
    series = [(name, pw, np.array([r["gn_db"] for r in rows]))
              for name, rows in doc["fis"]["rows"].items()]
    out.append(line_plot(series, "noise power (variance, normalized units)", "G_n [dB]",
                         "FIS noise rejection (Fig. 28)", out_dir / "noise-fis.png", logx=True,
                         style="o-"))
    return out
