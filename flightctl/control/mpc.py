"""Constrained linear MPC for one loop (paper Sec. III-A and V-B), condensed QP solved by DAQP or OSQP.

Decision variable: the input sequence U = [u_0 ... u_{N-1}] in model units (deg for pitch/roll,
m/s for vertical). Predictions X = Phi x_0 + Gamma U (x_1..x_N, eq. (13)). Cost (9):

    J = sum_{k=1}^{N-1} (x_k - xs_k)' Q_k (x_k - xs_k) + (x_N - xs_N)' P (x_N - xs_N) + R sum u_k^2

with xs_k the equilibrium at the previewed reference position r_k. Two formulations:

* ``tracking`` (default, flies): Q_k = q C'C (position error only), P from the discrete Riccati
  equation of (A, B, q C'C, R), so the horizon tail is the infinite-horizon cost.
* ``paper``: Sec. V-B read literally, Q_k = q I on the model's states, P = Q. With the states of
  the continuous controllable-canonical realization (MATLAB/scipy ``tf2ss``, then ZOH) this
  reproduces the paper's N = 10 roll and vertical closed-loop poles within 1e-3.
* ``output``: Q_k = q C'C on the position only, P = Q (no Riccati tail). This reproduces the
  paper's N = 10 pitch poles (which are the open-loop poles plus ~1: the 0.1 s horizon barely
  moves them).

Constraints: |u_k| <= u_max, |u_k - u_{k-1}| <= du_max T (u_{-1} the last applied command),
p_min <= C x_k <= p_max. The QP is set up once; each step updates only q, l, u (warm started).
Before the solver, each step checks whether the unconstrained optimum already satisfies every
constraint (one matvec); if so it *is* the QP's solution (KKT, see ``_setup_unconstrained_check``)
and the solver is not called: exact, and most steps of a settled flight take it
(``check_unconstrained = false`` in ``[mpc]`` always calls the solver, for solver benchmarks).
If the solver does not report "solved", the step falls back to the unconstrained receding-horizon law
(eq. (16)), clipped to the input and rate bounds, and says so in the result. This module never
raises inside ``step``.

Offset-free (``[mpc] offset_free``; Pannocchia & Rawlings 2003, Maeder, Borrelli & Morari 2009): the
state handed to :meth:`LoopMPC.step` is then [x0; d], d the observer's input-disturbance estimate
(:mod:`flightctl.control.estimator`). The predictions are X = Phi x0 + Gamma (U + d 1), and the cost
tracks the steady-state target (x_s, u_s) of each previewed r_k, the solution of

    [[A - I, B], [C, 0]] [x_s; u_s] = [-B d; r_k]          (:func:`steady_state_target`)

which for the paper's models (an integrator behind a TF of nonzero DC gain) is x_s = r_k e_position,
u_s = -d: the cost's input term becomes R sum (u_k - u_s)^2. In the condensed QP only the columns of
the state grow by one: Phi gains Gamma 1 and the gradient's F_x gains H 1. The constraints stay on
the applied input u and on the predicted (disturbed) positions, so they hold as before; a constant
disturbance leaves no offset, because at rest the observer's innovation is zero (see the estimator).
``offset_free = false`` is the paper's formulation, the same arithmetic as before it existed.

Solver (``[mpc] solver``): ``configs/paper.toml`` sets ``"daqp"``, the default configuration
(dual active-set, exact; the README's Performance section has the comparison). ``"osqp"`` stays
first-class (set up once, warm-started, only the vectors updated each step); it is also what
:class:`MPCConfig` and :func:`read_mpc_config` fall back to when a config has no ``solver`` key.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from flightctl.config import LOOPS, ConfigError, Section
from flightctl.control.slots import SetupCache, known_key, slot_setters, value_key
from flightctl.model.tf import LoopModel

FORMULATIONS = ("tracking", "paper", "output")
SOLVERS = ("osqp", "daqp")


@dataclass(frozen=True, slots=True)
class MPCConfig:
    """One loop's MPC parameters. Bounds in SI (rad, rad/s, m/s, m); weights in model units."""

    Q: float
    R: float
    N: int
    u_max: float
    du_max: float = math.inf
    p_min: float = -math.inf
    p_max: float = math.inf
    formulation: str = "tracking"
    solver: str = "osqp"
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 400
    check_unconstrained: bool = True  # try the exact unconstrained shortcut before the solver
    offset_free: bool = False  # state [x; d] with an input-disturbance estimate d; False: the paper's MPC


def read_mpc_config(root: Section, loop: str) -> MPCConfig:
    top = root.sub("mpc").check_keys("formulation", "solver", "eps_abs", "eps_rel", "max_iter",
                                     "check_unconstrained", "offset_free", *LOOPS)
    sec = top.sub(loop).check_keys("Q", "R", "N", "u_max", "du_max", "p_min", "p_max")
    cfg = MPCConfig(
        Q=sec.number("Q", lo=0.0, hi=1e9, lo_open=True),
        R=sec.number("R", lo=0.0, hi=1e9, lo_open=True),
        N=sec.integer("N", lo=1, hi=200),
        u_max=sec.number("u_max", lo=0.0, hi=1e6, lo_open=True),
        du_max=sec.number("du_max", default=math.inf, lo=0.0, lo_open=True),
        p_min=sec.number("p_min", default=-math.inf),
        p_max=sec.number("p_max", default=math.inf),
        formulation=top.string("formulation", "tracking", FORMULATIONS),
        solver=top.string("solver", "osqp", SOLVERS),
        eps_abs=top.number("eps_abs", 1e-5, lo=1e-10, hi=1e-1),
        eps_rel=top.number("eps_rel", 1e-5, lo=1e-10, hi=1e-1),
        max_iter=top.integer("max_iter", 400, lo=10, hi=100000),
        check_unconstrained=top.boolean("check_unconstrained", True),
        offset_free=top.boolean("offset_free", False),
    )
    if cfg.p_min >= cfg.p_max:
        raise ConfigError(root.file, f"mpc.{loop}.p_min", f"must be < p_max ({cfg.p_max})")
    return cfg


@dataclass(frozen=True, slots=True)
class MPCStep:
    """Outcome of one MPC step. ``u`` in SI (rad or m/s); ``u_model`` in model units."""

    u: float
    u_model: float
    status: str
    fallback: bool
    iterations: int
    solve_us: float
    predicted_positions: np.ndarray | None = None
    position_violation: float = 0.0  # [m] slack of the softened position bound (0 when it holds)
    u_raw_model: float = math.nan  # the solver's own first move before the final clip (NaN on fallback)


def _mpc_step_builder() -> Callable[[float, float, str, bool, int, float, np.ndarray | None, float, float], MPCStep]:
    """``MPCStep(...)`` with every field given, the same value built by setting its slots
    (:mod:`flightctl.control.slots`)."""
    setters = slot_setters(MPCStep, ("u", "u_model", "status", "fallback", "iterations", "solve_us",
                                     "predicted_positions", "position_violation", "u_raw_model"))
    if setters is None:  # the result changed shape: its own constructor, by field name
        return lambda u, u_model, status, fallback, iterations, solve_us, predicted_positions, position_violation, \
            u_raw_model: MPCStep(u=u, u_model=u_model, status=status, fallback=fallback, iterations=iterations,
                                 solve_us=solve_us, predicted_positions=predicted_positions,
                                 position_violation=position_violation, u_raw_model=u_raw_model)
    new = object.__new__
    s_u, s_um, s_st, s_fb, s_it, s_us, s_pred, s_viol, s_raw = setters

    def build(u: float, u_model: float, status: str, fallback: bool, iterations: int, solve_us: float,
              predicted_positions: np.ndarray | None, position_violation: float, u_raw_model: float) -> MPCStep:
        o: MPCStep = new(MPCStep)
        s_u(o, u)
        s_um(o, u_model)
        s_st(o, status)
        s_fb(o, fallback)
        s_it(o, iterations)
        s_us(o, solve_us)
        s_pred(o, predicted_positions)
        s_viol(o, position_violation)
        s_raw(o, u_raw_model)
        return o

    return build


_mpc_step = _mpc_step_builder()


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Phi (nN x n) and Gamma (nN x N) of eq. (13): X = Phi x0 + Gamma U, X = [x_1; ...; x_N]."""
    n = A.shape[0]
    Phi = np.zeros((n * N, n))
    Gam = np.zeros((n * N, N))
    Ak = np.eye(n)
    powers = []
    for _ in range(N):
        powers.append(Ak @ B)  # A^k B for k = 0..N-1
        Ak = A @ Ak
        Phi[(len(powers) - 1) * n : len(powers) * n] = Ak
    for i in range(N):
        for j in range(i + 1):
            Gam[i * n : (i + 1) * n, j] = powers[i - j][:, 0]
    return Phi, Gam


def steady_state_target(model: LoopModel, r: float, d: float) -> tuple[np.ndarray, float]:
    """(x_s, u_s): the equilibrium of ``x+ = A x + B (u + d)`` with position C x_s = ``r`` [m], for an
    input disturbance ``d`` [model units]. Raises ValueError when the target is not unique (the loop
    has a transmission zero at 1)."""
    n = model.n
    M = np.block([[model.A - np.eye(n), model.B], [model.C, np.zeros((1, 1))]])
    if np.linalg.matrix_rank(M) < n + 1:
        raise ValueError(f"{model.loop}: no unique steady-state target (zero at z = 1)")
    sol = np.linalg.solve(M, np.concatenate([-model.B[:, 0] * d, [r]]))
    return sol[:n], float(sol[n])


def weight_matrices(model: LoopModel, q: float, r: float, N: int, formulation: str) -> np.ndarray:
    """Block-diagonal Qbar over x_1..x_N (the last block is the terminal P)."""
    n = model.n
    if formulation == "tracking":
        Qs = q * (model.C.T @ model.C)
        P = scipy.linalg.solve_discrete_are(model.A, model.B, Qs + 1e-12 * np.eye(n), np.array([[r]]))
    elif formulation == "paper":
        Qs = q * np.eye(n)
        P = Qs
    elif formulation == "output":
        Qs = q * (model.C.T @ model.C)
        P = Qs
    else:
        raise ValueError(f"unknown formulation {formulation!r}; one of {FORMULATIONS}")
    blocks = [Qs] * (N - 1) + [P]
    return np.asarray(scipy.linalg.block_diag(*blocks))


class _Setup:
    """What a :class:`LoopMPC` derives from its model and configuration alone: the prediction, condensed-QP
    and shortcut matrices (read-only, shared by every LoopMPC of the same model and configuration values)
    and the initial bound vectors (templates, each LoopMPC fills its own copy)."""

    __slots__ = ("Phi", "Gam", "H", "Fx", "Fr", "nx", "k_N", "k_r", "HinvFx", "HinvFr", "c_phi", "c_gam",
                 "has_rate", "has_pos", "nz", "Acon", "l0", "u0", "rate0", "pos_at", "Hz", "qz0", "K_U", "F_q",
                 "G2", "b2", "rate_lo", "rate_hi", "tol", "A_gen", "shortcut_G", "shortcut_b", "first_move",
                 "c_phi_c", "check_scale")

    def __init__(self, model: LoopModel, cfg: MPCConfig) -> None:
        scale = model.input_scale
        n, N = model.n, cfg.N
        u_max_m = cfg.u_max * scale
        du_step_m = cfg.du_max * model.T * scale
        Phi, Gam = prediction_matrices(model.A, model.B, N)
        self.Gam = Gam
        Qbar = weight_matrices(model, cfg.Q, cfg.R, N, cfg.formulation)
        S = np.zeros((n * N, N))
        for k in range(N):
            S[k * n, k] = 1.0  # xs_k = r_k e_position
        G_Q = Gam.T @ Qbar
        H = 2.0 * (G_Q @ Gam + cfg.R * np.eye(N))
        Fx = 2.0 * G_Q @ Phi
        Fr = 2.0 * G_Q @ S
        self.nx = n
        if cfg.offset_free:
            # the target of a reference r and a disturbance d must be (r e_position, -d): what S and
            # the extra columns below encode (true for every loop with an integrator and no zero at 1)
            xs, us = steady_state_target(model, 1.0, 1.0)
            if not (np.allclose(xs, S[:n, 0], atol=1e-9) and abs(us + 1.0) < 1e-9):
                raise ValueError(f"{model.loop}: offset-free target is not (r e_position, -d)")
            ones = np.ones((N, 1))
            Phi = np.hstack([Phi, Gam @ ones])  # X = Phi x0 + Gamma (U + d 1)
            Fx = np.hstack([Fx, H @ ones])  # gradient of R |U + d 1|^2 + the d in X
            self.nx = n + 1
        self.Phi, self.H, self.Fx, self.Fr = Phi, H, Fx, Fr
        Hinv = np.linalg.inv(H)
        # unconstrained law u0 = -k_N x0 + k_r . r   (eq. (16)); in model units
        self.k_N = (Hinv @ Fx)[0].copy()
        self.k_r = (Hinv @ Fr)[0].copy()
        self.HinvFx = Hinv @ Fx
        self.HinvFr = Hinv @ Fr
        # position rows of the predictions: p_k = c_phi[k] x0 + c_gam[k] U
        self.c_phi = Phi[0::n]
        self.c_gam = Gam[0::n]
        # the same rows, contiguous: numpy hands a strided matrix to BLAS as a contiguous copy, so the
        # product is the same, without the copy each step
        self.c_phi_c = np.ascontiguousarray(self.c_phi)
        # Decision z = [U (N), s (1)]: s >= 0 softens the position bounds (exact L1 penalty plus a
        # small quadratic), because with a 0.1 s horizon a vehicle moving fast cannot always stop
        # inside the bound within the horizon; a hard bound would then make the QP infeasible.
        self.has_rate = math.isfinite(du_step_m)
        self.has_pos = math.isfinite(cfg.p_min) or math.isfinite(cfg.p_max)
        nz = N + 1
        self.nz = nz
        rows = [np.eye(nz)]
        if self.has_rate:
            D = np.zeros((N, nz))
            D[:, :N] = np.eye(N) - np.eye(N, k=-1)
            rows.append(D)
        if self.has_pos:
            up = np.hstack([self.c_gam, -np.ones((N, 1))])
            lo = np.hstack([self.c_gam, np.ones((N, 1))])
            rows.extend([up, lo])
        self.Acon = np.vstack(rows)
        m_rows = self.Acon.shape[0]
        l0 = np.full(m_rows, -1e20)
        u0 = np.full(m_rows, 1e20)
        l0[:N] = -u_max_m
        u0[:N] = u_max_m
        l0[N] = 0.0  # slack >= 0
        u0[N] = 0.0 if not self.has_pos else 1e20
        o = nz
        self.rate0 = -1
        if self.has_rate:
            l0[o + 1 : o + N] = -du_step_m
            u0[o + 1 : o + N] = du_step_m
            self.rate0 = o
            o += N
        self.pos_at = o
        self.l0, self.u0 = l0, u0
        # penalty sized to the position weight: large enough to act as an exact penalty in practice,
        # small enough to keep OSQP well conditioned
        w_lin = 100.0 * max(cfg.Q, 1.0)
        Hz = np.zeros((nz, nz))
        Hz[:N, :N] = H
        Hz[N, N] = 2.0 * max(cfg.Q, 1.0)
        self.Hz = Hz
        qz0 = np.zeros(nz)
        qz0[N] = w_lin
        self.qz0 = qz0
        self._unconstrained_check(N, u_max_m, du_step_m, cfg)
        # DAQP takes simple bounds first (all nz variables), then general rows
        self.A_gen = np.ascontiguousarray(self.Acon[nz:]) if cfg.solver == "daqp" else self.Acon[:0]
        for name in self.__slots__:
            a = getattr(self, name)
            if isinstance(a, np.ndarray):
                a.flags.writeable = False

    def _unconstrained_check(self, N: int, u_max_m: float, du_step_m: float, cfg: MPCConfig) -> None:
        """Matrices of the exact shortcut in :meth:`LoopMPC.step`, over w = [x0; r_1..r_N].

        U_unc = K_U w is the unconstrained optimum. If it (with slack 0) satisfies every constraint,
        it is the QP's solution: the cost gradient in U vanishes and the slack's (w_lin > 0) is met by
        the multiplier of s >= 0, so the KKT conditions hold with every other multiplier 0. The check
        is one matvec: g = G w stacks U, the moves U_k - U_{k-1} (row 0: U_0, compared against a
        window around u_prev) and the predicted positions, and lo <= g <= hi is checked as
        min([G; -G] w - [lo; -hi]) >= 0, three numpy calls in all.
        """
        self.K_U = np.hstack([-self.HinvFx, self.HinvFr])
        self.F_q = np.hstack([self.Fx, -self.Fr])  # q[:N] = F_q w
        D = np.eye(N) - np.eye(N, k=-1)
        pos = np.hstack([self.c_phi, np.zeros((N, N))]) + self.c_gam @ self.K_U
        G = np.vstack([self.K_U, D @ self.K_U, pos])
        du = du_step_m if self.has_rate else math.inf
        self.tol = 1e-9  # strictly inside by this much: a bound touched to rounding goes to the solver
        lo = np.concatenate([np.full(N, -u_max_m), np.full(N, -du), np.full(N, cfg.p_min)]) + self.tol
        hi = np.concatenate([np.full(N, u_max_m), np.full(N, du), np.full(N, cfg.p_max)]) - self.tol
        keep = np.isfinite(np.concatenate([lo, -hi]))  # an infinite bound is no row
        keep[N] = keep[4 * N] = self.has_rate  # the u_prev window rows (lo and hi side of U_0)
        self.G2 = np.vstack([G, -G])[keep]
        self.b2 = np.concatenate([lo, -hi])[keep]
        self.rate_lo = int(np.count_nonzero(keep[:N])) if self.has_rate else -1  # their rows in b2
        self.rate_hi = int(np.count_nonzero(keep[: 4 * N])) if self.has_rate else -1
        # the check as rows over [x0; r; u_prev] with a constant right-hand side (LoopMPC.shortcut_rows)
        Gs = np.hstack([self.G2, np.zeros((self.G2.shape[0], 1))])
        bs = self.b2.copy()
        if self.has_rate:  # U_0 - u_prev >= -du + tol and u_prev - U_0 >= -du + tol
            Gs[self.rate_lo, -1] = -1.0
            Gs[self.rate_hi, -1] = 1.0
            bs[self.rate_lo] = bs[self.rate_hi] = -du_step_m + self.tol
        self.shortcut_G, self.shortcut_b = Gs, bs
        self.first_move = self.K_U[0].copy()
        # (the largest row 1-norm of the check over w, the largest |right-hand side| of its constant rows):
        # what bounds the rounding of a check value, see LoopMPC.check_margin
        const = np.ones(self.b2.shape[0], dtype=bool)
        if self.has_rate:
            const[[self.rate_lo, self.rate_hi]] = False
        self.check_scale = (float(np.abs(self.G2).sum(axis=1).max(initial=0.0)),
                            float(np.abs(self.b2[const]).max(initial=0.0)),
                            N * float(np.abs(self.F_q).sum(axis=1).max(initial=0.0)) ** 2)


_SETUPS: SetupCache[_Setup] = SetupCache(32)
_DAQP_WARM = False  # DAQP has solved a QP in this process (LoopMPC.__init__)


class _DirectDAQP:
    """``daqp.solve`` without its Python wrapper: the extension's own C entry point ``daqp_quadprog``, which
    ``daqp.solve`` calls, with the problem, settings and result structs built once over an instance's
    persistent arrays (about 3.5 us of the ~12 us of a call are the wrapper's argument and result conversions).
    The same C function on the same inputs and settings (the defaults of ``daqp.solve``): the same numbers.

    Only for the DAQP release whose struct layouts these are (:data:`LAYOUT_VERSION`, csrc/include/types.h
    and api.h of its sources), and only once one QP solved both ways gave the same bits (:func:`direct_daqp`);
    otherwise ``daqp.solve`` is called."""

    LAYOUT_VERSION = "0.11.0"

    def __init__(self, daqp: object) -> None:
        import ctypes
        import inspect

        c_int, c_double, c_void_p = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

        class Problem(ctypes.Structure):
            _fields_ = [("n", c_int), ("m", c_int), ("ms", c_int), ("H", c_void_p), ("f", c_void_p),
                        ("A", c_void_p), ("bupper", c_void_p), ("blower", c_void_p), ("sense", c_void_p),
                        ("break_points", c_void_p), ("nh", c_int), ("problem_type", c_int)]

        class Settings(ctypes.Structure):
            _fields_ = ([(f, c_double) for f in ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol")]
                        + [("cycle_tol", c_int), ("iter_limit", c_int)]
                        + [(f, c_double) for f in ("fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt",
                                                   "abs_subopt", "sing_tol", "refactor_tol", "time_limit", "w_soft")]
                        + [("eq_reduction", c_int), ("presolve", c_int)])

        class Result(ctypes.Structure):
            _fields_ = [("x", c_void_p), ("lam", c_void_p), ("fval", c_double), ("soft_slack", c_double),
                        ("exitflag", c_int), ("iter", c_int), ("nodes", c_int), ("solve_time", c_double),
                        ("setup_time", c_double)]

        self.Problem, self.Result = Problem, Result
        defaults = inspect.signature(daqp.solve).parameters  # type: ignore[attr-defined]
        self.settings = Settings(**{f: defaults[f].default for f, _ in Settings._fields_})
        self.settings_at = ctypes.addressof(self.settings)
        fn = ctypes.CDLL(daqp.__file__).daqp_quadprog  # type: ignore[attr-defined]
        fn.restype = None
        fn.argtypes = [c_void_p, c_void_p, c_void_p]
        self.quadprog = fn
        self._addressof = ctypes.addressof
        from_buffer = ctypes.c_char.from_buffer
        # an array's data address (what ndarray.ctypes.data gives, in a third of the time); writable arrays only
        self._data_at = lambda a: ctypes.addressof(from_buffer(a))

    def bind(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray, blower: np.ndarray,
             sense: np.ndarray, x: np.ndarray, lam: np.ndarray) -> tuple[object, int, int]:
        """(result struct, its address, the problem's address) of the QP over these arrays (C-contiguous,
        writable, float64; ``sense`` intc), which must live and stay in place as long as the structs are used
        (the result struct holds them)."""
        n, m, mA = H.shape[0], bupper.shape[0], A.shape[0]
        at = self._data_at
        prob = self.Problem(n, m, m - mA, at(H), at(f), at(A), at(bupper), at(blower), at(sense), None, 0, 0)
        res = self.Result(at(x), at(lam), 0.0, 0.0, 0, 0, 0, 0.0, 0.0)
        res._keep = (prob, H, f, A, bupper, blower, sense, x, lam)  # type: ignore[attr-defined]
        return res, self._addressof(res), self._addressof(prob)


_DIRECT: _DirectDAQP | None = None
_DIRECT_CHECKED = False
_UNBOUND = ("unbound",)  # LoopMPC._direct before its first solve binds it (see LoopMPC._bind_direct)


def direct_daqp(daqp: object, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray,
                blower: np.ndarray, sense: np.ndarray) -> _DirectDAQP | None:
    """The process's :class:`_DirectDAQP`, checked once on this QP (copies of the arrays: nothing changes):
    solved by ``daqp.solve`` and by the direct call, the solution, multipliers, exit flag and iterations must
    be the same bits. None for another DAQP release or when the check fails (then ``daqp.solve`` it is)."""
    global _DIRECT, _DIRECT_CHECKED
    if _DIRECT_CHECKED:
        return _DIRECT
    _DIRECT_CHECKED = True
    try:
        from importlib.metadata import version

        if version("daqp") != _DirectDAQP.LAYOUT_VERSION:
            return None
        d = _DirectDAQP(daqp)
        Hc, fc, Ac, uc, lc = (np.array(a, order="C") for a in (H, f, A, bupper, blower))
        sc = np.array(sense, dtype=np.intc)
        want = daqp.solve(Hc, fc, Ac, uc, lc, sc)  # type: ignore[attr-defined]
        x, lam = np.empty(H.shape[0]), np.empty(bupper.shape[0])
        res, res_at, prob_at = d.bind(Hc, fc, Ac, uc, lc, sc, x, lam)
        d.quadprog(res_at, prob_at, d.settings_at)
        if (x.tobytes() == np.asarray(want[0]).tobytes() and lam.tobytes() == np.asarray(want[3]["lam"]).tobytes()
                and res.exitflag == want[2] and res.iter == want[3]["iterations"]):  # type: ignore[attr-defined]
            _DIRECT = d
    except Exception:  # noqa: BLE001 - no direct call: daqp.solve, as before
        _DIRECT = None
    return _DIRECT


def loop_setup(model: LoopModel, cfg: MPCConfig) -> _Setup:
    """The set-up of a :class:`LoopMPC` of ``model`` and ``cfg``, from the cache when a LoopMPC of the same
    model and configuration values was built before in this process (built and cached otherwise)."""
    try:
        key = (known_key(model), value_key(cfg))
    except TypeError:  # a value without a key (not a plain model): built for this one
        return _Setup(model, cfg)
    return _SETUPS.get(key, lambda: _Setup(model, cfg))


class LoopMPC:
    """Constrained MPC of one loop; ``step`` is the hot path (no allocation of solver structures).

    The matrices come from :func:`loop_setup` (shared, read-only); the bounds, the gradient, the shortcut's
    right-hand side and the solver's workspace are this instance's own."""

    def __init__(self, model: LoopModel, cfg: MPCConfig) -> None:
        self.model = model
        self.cfg = cfg
        self.scale = model.input_scale
        N = cfg.N
        self.N = N
        self.u_max_m = cfg.u_max * self.scale
        self.du_step_m = cfg.du_max * model.T * self.scale
        s = loop_setup(model, cfg)
        self._setup = s
        self._Phi, self._Gam = s.Phi, s.Gam
        self.H, self.Fx, self.Fr = s.H, s.Fx, s.Fr
        self.nx = s.nx
        """Length of the state ``step`` takes: n, or n + 1 ([x0; d]) when offset-free."""
        self.k_N, self.k_r = s.k_N, s.k_r
        self._HinvFx, self._HinvFr = s.HinvFx, s.HinvFr
        self.c_phi, self.c_gam = s.c_phi, s.c_gam
        self._c_phi_c = s.c_phi_c
        self._has_rate, self._has_pos = s.has_rate, s.has_pos
        self.nz = s.nz
        self.Acon = s.Acon
        self._l = s.l0.copy()  # this instance's bounds (the solver's l and u, filled each solve)
        self._u = s.u0.copy()
        if self._has_rate:
            self._rate0 = s.rate0
        o = s.pos_at
        self._pos_up = o
        self._pos_lo = o + N
        self._u_pos = self._u[o : o + N]  # the position rows' bounds, views filled each solve
        self._l_pos = self._l[o + N : o + 2 * N]
        self._pmax_finite = math.isfinite(cfg.p_max)  # an infinite side keeps its +-1e20 row bound
        self._pmin_finite = math.isfinite(cfg.p_min)
        # the bounds as vectors: p - free elementwise, the same subtraction as with the scalar, one call
        self._pmax_vec = np.full(N, cfg.p_max)
        self._pmin_vec = np.full(N, cfg.p_min)
        self.Hz = s.Hz
        self._qz = s.qz0.copy()
        self._q_head = self._qz[:N]  # the gradient's U part (a view), filled each solve
        self._check = cfg.check_unconstrained
        self.u_prev_m = 0.0
        self.iterations_total = 0
        self.unconstrained_steps = 0  # steps whose QP was settled by the feasibility check alone
        self._setup_unconstrained_check()
        self._solver_name = cfg.solver
        self._qp_fast: tuple | None = None  # type: ignore[type-arg]  # see below
        self._direct: tuple | None = None  # type: ignore[type-arg]  # see below
        if cfg.solver == "osqp":
            self._setup_osqp()
        else:
            import daqp  # a runtime dependency (pyproject.toml); imported only when chosen

            self._daqp = daqp
            self._daqp_solve = daqp.solve
            # DAQP takes writable buffers only: this instance's own copies
            self._H_c = np.array(s.Hz, order="C")
            self._A_gen = np.array(s.A_gen, order="C")
            # every constraint a plain inequality (what daqp.solve makes of sense=None; DAQP copies it
            # into its workspace and never writes it)
            self._sense = np.zeros(self._u.shape[0], dtype=np.intc)
            # advance()'s QP path when the caller settled the shortcut's tests (infeasible=True), with a rate
            # and both position bounds (every paper loop but the vertical): its arrays and constants in one tuple
            # DAQP's C entry point called directly over this instance's arrays when the release allows
            # (_DirectDAQP), its structs bound at the first solve (_bind_direct: a construction does not pay)
            if direct_daqp(daqp, self._H_c, self._qz, self._A_gen, self._u, self._l, self._sense) is not None:
                self._direct = _UNBOUND
            if self._has_rate and self._has_pos and self._pmax_finite and self._pmin_finite:
                self._qp_fast = (self._w, self._w_ref, self._n, self._F_q, self._qz, self._q_head, self._l, self._u,
                                 self._rate0, self._c_phi_c, self._pmax_vec, self._u_pos, self._pmin_vec, self._l_pos,
                                 cfg.p_min, cfg.p_max)
            global _DAQP_WARM
            if not _DAQP_WARM:  # once per process: the solver's first call (its code paged in) not in a step
                _DAQP_WARM = True
                try:  # on copies: nothing of this instance changes; a failure shows in the steps, as before
                    self._daqp_solve(self._H_c.copy(), self._qz.copy(), self._A_gen.copy(), self._u.copy(),
                                     self._l.copy(), self._sense.copy())
                except Exception:  # noqa: BLE001, S110 - the warm-up only
                    pass

    def _bind_direct(self) -> tuple | None:  # type: ignore[type-arg]
        """The direct DAQP call over this instance's arrays (:class:`_DirectDAQP`), bound now:
        ``(quadprog, result, its address, the problem's address, the settings' address, x)``; the solution
        lands in ``x`` (``_x_qp``, a buffer of this instance). None when there is no direct call."""
        direct = _DIRECT
        bound = None
        if direct is not None:
            self._x_qp = np.empty(self.nz)
            self._lam_qp = np.empty(self._u.shape[0])
            res, res_at, prob_at = direct.bind(self._H_c, self._qz, self._A_gen, self._u, self._l, self._sense,
                                               self._x_qp, self._lam_qp)
            bound = (direct.quadprog, res, res_at, prob_at, direct.settings_at, self._x_qp)
        self._direct = bound
        return bound

    def _setup_unconstrained_check(self) -> None:
        """The exact shortcut in :meth:`step` (its matrices: :meth:`_Setup._unconstrained_check`): this
        instance's w = [x0; r_1..r_N] and the check's right-hand side, whose u_prev window rows it
        rewrites each step."""
        s = self._setup
        n, N = self.nx, self.N  # [x0; d] when offset-free
        self._n = n
        self._w = np.zeros(n + N)
        self._w_ref = self._w[n:]  # the reference part of w (a view)
        self._z_unc = np.zeros(N + 1)
        self._K_U = s.K_U
        self._F_q = s.F_q
        self._tol = s.tol
        self._G2 = s.G2
        self._b2 = s.b2.copy()
        self._rate_lo = s.rate_lo
        self._rate_hi = s.rate_hi

    def shortcut_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The shortcut's check as rows over ``[x0; r_1..r_N; u_prev]`` with a constant right-hand
        side: ``G @ [x0; r; u_prev] - b >= 0`` (every row) iff the unconstrained optimum is feasible.
        The last applied input (model units) moves from the right-hand side into the matrix: what
        :class:`flightctl.control.batched.BatchedShortcut` stacks for all loops. Read-only arrays (shared
        by every LoopMPC of the same model and configuration values)."""
        return self._setup.shortcut_G, self._setup.shortcut_b

    def shortcut_first_move(self) -> np.ndarray:
        """Row of the unconstrained optimum's first move over ``[x0; r_1..r_N]`` (model units), read-only."""
        return self._setup.first_move

    def check_margin_terms(self) -> tuple[float, float, bool, float]:
        """The constants of :meth:`check_margin` and :meth:`check_fails`: ``(g1, b, rate, kq)`` with the margin
        ``1e-12 (g1 w_max + b + (|u_prev| if rate else 0)) + 1e-300`` and the gradient bound
        ``q . q <= kq w_max**2`` (``g1`` the largest row 1-norm of the check, ``b`` the largest right-hand side
        of its constant rows plus ``du + tol`` with a rate bound, ``kq = N max_row |F_q|_1**2``)."""
        g1, b_max, kq = self._setup.check_scale
        return g1, b_max + (self.du_step_m + self._tol if self._has_rate else 0.0), self._has_rate, kq

    def check_fails(self, value: float, w_max: float) -> bool:
        """True when ``value``, a value of this loop's shortcut check computed another way (the stacked
        check of :meth:`shortcut_rows`) for ``max |[x0; r; u_prev]| <= w_max`` and the current last input,
        proves both that this check fails (``value < -check_margin(w_max)``) and that the QP's gradient
        ``q[:N] = F_q w`` is finite (``|q_i| <= max_row |F_q|_1 w_max``, so ``q . q < 1e300``): then
        :meth:`advance` may skip both tests (``infeasible=True``), the numbers are the same."""
        return value < -self.check_margin(w_max) and self._setup.check_scale[2] * w_max * w_max < 1e299

    def check_margin(self, w_max: float) -> float:
        """A bound on how far two roundings of one value of the shortcut's check can lie apart, for
        ``max |[x0; r; u_prev]| <= w_max`` and the current last input.

        A check value is ``g . w - b`` (b from ``u_prev`` on the rate rows); this check and the stacked one of
        :meth:`shortcut_rows` compute it as a dot product of at most ~60 terms and one subtraction, in other
        orders. Each lies within ``(m + 2) eps (sum_j |g_j w_j| + |b| + |u_prev| + du)`` of the exact value
        (``eps = 2**-53``, m terms: about ``7e-15 (...)``); the margin is ``1e-12 (...)``, with
        ``sum_j |g_j w_j| <= max_row |g|_1 w_max``. A stacked value below ``-margin`` therefore makes this
        check's value negative too (the check fails), whatever the order of its sums. Infinite or NaN
        input: an infinite or NaN margin, which no comparison passes."""
        g1, b, rate, _ = self.check_margin_terms()
        return 1e-12 * (g1 * w_max + b + (abs(self.u_prev_m) if rate else 0.0)) + 1e-300

    def _unconstrained_if_feasible(self) -> np.ndarray | None:
        """U_unc when it satisfies every constraint (then it is the exact QP optimum), else None."""
        if self._has_rate:  # U_0 is compared against a window around the last applied command
            self._b2[self._rate_lo] = self.u_prev_m - self.du_step_m + self._tol
            self._b2[self._rate_hi] = -(self.u_prev_m + self.du_step_m - self._tol)
        w = self._w
        if np.minimum.reduce(self._G2.dot(w) - self._b2) >= 0.0:  # NaN compares false: never accepted
            return self._K_U.dot(w)
        return None

    # -- solver backends ------------------------------------------------------------------------
    def _solve(self, x0: np.ndarray) -> tuple[np.ndarray | None, int, str]:
        """The QP for the current ``_w`` = [x0; r]: (solution z or None, iterations, status)."""
        q = self._qz
        qx = self._F_q.dot(self._w)
        q[: self.N] = qx
        # any NaN/inf in state or reference: the sum of q[:N] (= qx) is not finite (qx . qx < 1e300 says
        # it is, without the sum)
        if not qx.dot(qx) < 1e300 and not math.isfinite(np.add.reduce(qx)):
            raise FloatingPointError("non-finite state or reference")
        self._fill_bounds(x0)
        if self._solver_name == "osqp":
            self._solver.update(q=q, l=self._l, u=self._u)
            res = self._solver.solve(raise_error=False)
            if res.info.status_val == self._solved:
                return res.x, int(res.info.iter), "solved"
            return None, int(res.info.iter), f"fallback:{res.info.status}"
        x, _f, flag, info = self._daqp.solve(self._H_c, q, self._A_gen, self._u, self._l)
        iters = int(info.get("iterations", 0))
        if flag == 1:
            return np.asarray(x), iters, "solved"
        return None, iters, f"fallback:daqp_exitflag_{flag}"

    def _setup_osqp(self) -> None:
        import osqp
        import scipy.sparse as sp  # only OSQP takes sparse matrices (DAQP, the default, dense ones)

        self._osqp_mod = osqp
        self._solver = osqp.OSQP()
        Hs = sp.csc_matrix(np.triu(self.Hz))
        As = sp.csc_matrix(self.Acon)
        self._fill_bounds(np.zeros(self.nx))
        self._solver.setup(
            Hs,
            self._qz.copy(),
            As,
            self._l.copy(),
            self._u.copy(),
            verbose=False,
            warm_starting=True,
            polishing=True,
            eps_abs=self.cfg.eps_abs,
            eps_rel=self.cfg.eps_rel,
            max_iter=self.cfg.max_iter,
            adaptive_rho=True,
        )
        self._solved = osqp.SolverStatus.OSQP_SOLVED

    def _fill_bounds(self, x0: np.ndarray) -> None:
        if self._has_rate:
            self._l[self._rate0] = self.u_prev_m - self.du_step_m
            self._u[self._rate0] = self.u_prev_m + self.du_step_m
        if self._has_pos:
            free = self.c_phi.dot(x0)
            if self._pmax_finite:
                np.subtract(self._pmax_vec, free, out=self._u_pos)
            if self._pmin_finite:
                np.subtract(self._pmin_vec, free, out=self._l_pos)

    # -- public API -----------------------------------------------------------------------------
    def reset(self, u_prev: float = 0.0) -> None:
        """Forget the last command (SI units); e.g. on take-off or controller switch."""
        self.u_prev_m = u_prev * self.scale

    def unconstrained_model(self, x0: np.ndarray, ref: np.ndarray) -> float:
        """First move of the unconstrained optimum (model units)."""
        return float(-self.k_N @ x0 + self.k_r @ ref)

    def clip(self, u_m: float) -> float:
        """``u_m`` (model units) clipped to the input bound and the rate window around the last input."""
        lo, hi = -self.u_max_m, self.u_max_m
        if self._has_rate:
            lo = max(lo, self.u_prev_m - self.du_step_m)
            hi = min(hi, self.u_prev_m + self.du_step_m)
        return min(max(u_m, lo), hi)

    def reference_vector(self, ref: float | np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """A constant setpoint or a previewed trajectory, as N positions r_1..r_N [m] (into ``out``).

        References are clamped into [p_min, p_max]: a 0.1 s horizon cannot brake a vehicle in
        time, so the position bound is enforced on the goal as well as (softly) in the QP.
        """
        N = self.N
        o = np.empty(N) if out is None else out
        if type(ref) is float:  # the common constant-setpoint case, without array clipping
            o.fill(min(max(ref, self.cfg.p_min), self.cfg.p_max))
            return o
        if isinstance(ref, float | int):
            o.fill(min(max(float(ref), self.cfg.p_min), self.cfg.p_max))
            return o
        if type(ref) is np.ndarray and ref.shape == (N,) and self._pmax_finite and self._pmin_finite:
            np.minimum(ref, self.cfg.p_max, out=o)  # a preview of the horizon's length: clamp in place
            np.maximum(o, self.cfg.p_min, out=o)
            return o
        r = np.asarray(ref, dtype=float)
        if r.ndim == 0:
            o.fill(float(r))
        elif r.size >= N:
            o[:] = r[:N]
        else:
            o[: r.size] = r
            o[r.size :] = r[-1]
        if self._pmax_finite:
            np.minimum(o, self.cfg.p_max, out=o)
        if self._pmin_finite:
            np.maximum(o, self.cfg.p_min, out=o)
        return o

    def advance(self, x0: np.ndarray, ref: float | np.ndarray, infeasible: bool = False
                ) -> tuple[float, str, int, float, np.ndarray | None]:
        """:meth:`step` without its result message: ``(u_model, status, iterations, solve_us, z)``, ``u_model``
        the applied input (model units), ``z`` the QP's solution ``[U; s]`` (None on fallback; the shortcut's,
        and DAQP's when called directly (:class:`_DirectDAQP`), is this instance's buffer, valid until the next
        step). What the autopilot's loops call.

        ``infeasible``: the caller has shown (:meth:`check_fails`) that the shortcut's check fails for this
        state, reference and last input and that the QP's gradient is finite: the check and the gradient's
        finiteness test are skipped, since they would fail and pass."""
        fast = self._qp_fast
        if infeasible and fast is not None and type(ref) is float:
            return self._advance_qp(fast, x0, ref)
        w = self._w
        n, N = self._n, self.N
        w[:n] = x0
        rvec = self.reference_vector(ref, self._w_ref)
        t0 = time.perf_counter()
        status = "solved"
        iters = 0
        U: np.ndarray | None = None
        u_prev = self.u_prev_m
        du = self.du_step_m
        has_rate = self._has_rate
        try:
            # the shortcut (see _unconstrained_if_feasible; a non-finite state or reference fails every
            # comparison: it never passes the check)
            if self._check and not infeasible:
                b2 = self._b2
                if has_rate:  # U_0 is compared against a window around the last applied command
                    tol = self._tol
                    b2[self._rate_lo] = u_prev - du + tol
                    b2[self._rate_hi] = -(u_prev + du - tol)
                if np.minimum.reduce(self._G2.dot(w) - b2) >= 0.0:
                    U = self._z_unc
                    U[:N] = self._K_U.dot(w)  # and slack U[N] = 0: every position bound holds
            if U is not None:
                self.unconstrained_steps += 1
            elif self._solver_name == "daqp":  # _solve, inline
                q = self._qz
                qx = self._F_q.dot(w, out=self._q_head)  # q[:N], in place
                # any NaN/inf in state or reference: the sum of q[:N] is not finite (see _solve)
                if not infeasible and not qx.dot(qx) < 1e300 and not math.isfinite(np.add.reduce(qx)):
                    raise FloatingPointError("non-finite state or reference")
                lo_b, hi_b = self._l, self._u
                if has_rate:
                    lo_b[self._rate0] = u_prev - du
                    hi_b[self._rate0] = u_prev + du
                if self._has_pos:
                    free = self._c_phi_c.dot(x0)
                    if self._pmax_finite:
                        np.subtract(self._pmax_vec, free, out=self._u_pos)
                    if self._pmin_finite:
                        np.subtract(self._pmin_vec, free, out=self._l_pos)
                x, flag, iters = self._daqp_qp(q, hi_b, lo_b)
                if flag == 1:
                    U = x
                else:
                    status = f"fallback:daqp_exitflag_{flag}"
            else:
                U, iters, status = self._solve(x0)
        except Exception as exc:  # noqa: BLE001 - never raise inside the loop
            status = f"fallback:{type(exc).__name__}"
            U = None
        # the final clip (clip(), inline): the input bound and the rate window around the last input
        lo, hi = -self.u_max_m, self.u_max_m
        if has_rate:
            lo = max(lo, u_prev - du)
            hi = min(hi, u_prev + du)
        return self._finish(U, x0, rvec, u_prev, lo, hi, t0, iters, status)

    def _advance_qp(self, fast: tuple, x0: np.ndarray, ref: float  # type: ignore[type-arg]
                    ) -> tuple[float, str, int, float, np.ndarray | None]:
        """:meth:`advance` with ``infeasible=True``, DAQP, a rate and both position bounds and a constant set
        point: the same operations in the same order, its arrays read from one tuple."""
        (w, w_ref, n, F_q, q, q_head, lo_b, hi_b, rate0, c_phi, pmax_v, u_pos, pmin_v, l_pos, p_min, p_max) = fast
        w[:n] = x0
        w_ref.fill(min(max(ref, p_min), p_max))  # reference_vector()
        t0 = time.perf_counter()
        u_prev = self.u_prev_m
        du = self.du_step_m
        status = "solved"
        iters = 0
        U: np.ndarray | None = None
        try:
            F_q.dot(w, out=q_head)  # q[:N], in place
            lo_b[rate0] = u_prev - du
            hi_b[rate0] = u_prev + du
            free = c_phi.dot(x0)
            np.subtract(pmax_v, free, out=u_pos)
            np.subtract(pmin_v, free, out=l_pos)
            x, flag, iters = self._daqp_qp(q, hi_b, lo_b)
            if flag == 1:
                U = x
            else:
                status = f"fallback:daqp_exitflag_{flag}"
        except Exception as exc:  # noqa: BLE001 - never raise inside the loop
            status = f"fallback:{type(exc).__name__}"
            U = None
        u_max = self.u_max_m
        lo = max(-u_max, u_prev - du)  # the final clip, as in advance()
        hi = min(u_max, u_prev + du)
        return self._finish(U, x0, w_ref, u_prev, lo, hi, t0, iters, status)

    def _daqp_qp(self, q: np.ndarray, hi_b: np.ndarray, lo_b: np.ndarray) -> tuple[np.ndarray, int, int]:
        """DAQP on this loop's QP with gradient ``q`` and bounds ``[lo_b, hi_b]`` (its own arrays): the solution,
        the exit flag and the iterations; through daqp.solve's own C call over the same arrays when bound
        (:class:`_DirectDAQP`), else ``daqp.solve``."""
        direct = self._direct
        if direct is _UNBOUND:
            direct = self._bind_direct()
        if direct is not None:
            quadprog, res, res_at, prob_at, settings_at, x = direct
            quadprog(res_at, prob_at, settings_at)
            return x, res.exitflag, res.iter
        x, _f, flag, info = self._daqp_solve(self._H_c, q, self._A_gen, hi_b, lo_b, self._sense)
        return x, flag, int(info["iterations"])

    def _finish(self, U: np.ndarray | None, x0: np.ndarray, rvec: np.ndarray, u_prev: float, lo: float, hi: float,
                t0: float, iters: int, status: str) -> tuple[float, str, int, float, np.ndarray | None]:
        """The step's move: the solution's first input within [lo, hi] (the input bound and the rate window),
        else the unconstrained move, else the last input (a solver failure falls back safely); its time since
        ``t0`` [us]; the counters."""
        if U is not None:
            u_m = min(max(float(U[0]), lo), hi)
        else:
            try:
                u_m = min(max(self.unconstrained_model(x0, rvec), lo), hi)
                if not math.isfinite(u_m):
                    u_m = min(max(u_prev, lo), hi)
            except Exception:  # noqa: BLE001
                u_m = min(max(u_prev, lo), hi)
        solve_us = (time.perf_counter() - t0) * 1e6
        self.u_prev_m = u_m
        self.iterations_total += iters
        return u_m, status, iters, solve_us, U

    def step(self, x0: np.ndarray, ref: float | np.ndarray, predict: bool = False) -> MPCStep:
        """One receding-horizon step from state ``x0`` (model state; [x; d] when offset-free) toward
        ``ref`` [m]."""
        u_m, status, iters, solve_us, U = self.advance(x0, ref)
        violation = 0.0
        u_raw = math.nan
        if U is not None:
            violation = max(0.0, float(U[self.N]))
            u_raw = float(U[0])
        pred = None
        if predict:
            Uf = U[: self.N] if U is not None else np.full(self.N, u_m)
            pred = self.c_phi @ x0 + self.c_gam @ Uf
        return _mpc_step(u_m / self.scale, u_m, status, U is None, iters, solve_us, pred, violation, u_raw)

    # -- analysis ---------------------------------------------------------------------------------
    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of A - B k_N (eq. (16)) for the unconstrained receding-horizon law."""
        return np.linalg.eigvals(self.model.A - self.model.B @ self.k_N[None, : self.model.n])


def unconstrained_gain(model: LoopModel, q: float, r: float, N: int, formulation: str) -> np.ndarray:
    """k_N of eq. (16) such that u = -k_N x (model units), without building a solver."""
    Phi, Gam = prediction_matrices(model.A, model.B, N)
    Qbar = weight_matrices(model, q, r, N, formulation)
    H = Gam.T @ Qbar @ Gam + r * np.eye(N)
    F = Gam.T @ Qbar @ Phi
    return np.asarray(np.linalg.solve(H, F)[0])
