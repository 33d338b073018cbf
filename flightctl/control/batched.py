"""The three loops' per-step linear algebra in one matvec each, for the hot path of the autopilot.

Each loop keeps its own :class:`~flightctl.control.estimator.LoopEstimator` and
:class:`~flightctl.control.mpc.LoopMPC` (the paper's three MPCs, their solvers and their state);
this module only stacks the parts of a step that are plain matvecs, block-diagonally, so that a
step of all three loops costs the numpy-call overhead of one:

* :class:`BatchedEstimators`: the steady-state Kalman updates ``x+ = F_a [x_a; u_a; p_a; v_a]`` of
  every loop as one matvec over ``Z = [x_1..x_L; u_1..u_L; p_1..p_L; v_1..v_L]``.
* :class:`BatchedShortcut`: the MPCs' exact unconstrained shortcut (see
  ``LoopMPC._setup_unconstrained_check``): every loop's feasibility check ``[G; -G] w_a - b_a >= 0``
  and its first move ``u0_a = K_U[0] w_a``, all in one matvec over
  ``W = [x_1..x_L; r_1..r_L; u_prev_1..u_prev_L]``. The last applied input enters ``W`` (instead of
  the per-loop right-hand side the single-loop check rewrites every step), so the stacked right-hand
  side is constant. A loop whose check fails takes its own ``LoopMPC.step`` (the solver), exactly as
  without this module; when its stacked check value lies below minus the rounding margin of the two ways
  of computing it (:meth:`~flightctl.control.mpc.LoopMPC.check_fails`), its own check would fail too, and
  the loop skips it (``LoopMPC.advance(..., infeasible=True)``: the same numbers, one matvec fewer).

Per step, :meth:`BatchedShortcut.settle` reads the estimates in one copy when they are still the views
the batched update made (:meth:`BatchedEstimators.stacked`), leaves a reference segment alone while its set
point is the very float (or read-only preview array) it was filled from, and reads every loop's verdict and
first move in one reduction; the matrices, the matvecs (``ndarray.dot``, the same BLAS call as ``@``) and
so the numbers are those of the plain fill, bit for bit (``tests/unit/control/test_step_fast_path.py``).

The arithmetic is the per-loop arithmetic; only the order of the floating-point sums inside a
matvec differs (the tests compare against the per-loop path to 1e-9 over whole flights). Units as
in the per-loop classes: model units (deg or m/s for inputs), metres for positions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from flightctl.control.estimator import LoopEstimator
from flightctl.control.mpc import LoopMPC
from flightctl.control.slots import SetupCache

__all__ = ["BatchedEstimators", "BatchedShortcut", "ShortcutStep"]


_isfinite = math.isfinite
_NOTHING = object()  # no reference held (a segment filled from an array, or not yet)


def _sum_finite(a: np.ndarray) -> bool:
    """``math.isfinite(a.sum())``, cheaper where it is clear: a dot product ``a . a`` below 1e300 bounds
    every element by 1e150, so the sum is finite; otherwise (overflow, inf, NaN) the sum itself decides."""
    return bool(a.dot(a) < 1e300) or math.isfinite(np.add.reduce(a))


class BatchedEstimators:
    """``LoopEstimator.update`` of every loop at once (all must be initialized; see :meth:`ready`)."""

    def __init__(self, estimators: Sequence[LoopEstimator]) -> None:
        self.estimators = tuple(estimators)
        L = len(self.estimators)
        ns = [e.nx for e in self.estimators]  # with a disturbance state, n + 1
        nx = sum(ns)
        self.nx = nx
        self._slices = []
        F = np.zeros((nx, nx + 3 * L))
        o = 0
        for a, (e, n) in enumerate(zip(self.estimators, ns, strict=True)):
            Fa = e.update_matrix  # (n, n + 3): columns x, u, p, v
            F[o:o + n, o:o + n] = Fa[:, :n]
            F[o:o + n, nx + a] = Fa[:, n]
            F[o:o + n, nx + L + a] = Fa[:, n + 1]
            F[o:o + n, nx + 2 * L + a] = Fa[:, n + 2]
            self._slices.append(slice(o, o + n))
            o += n
        self._F = F
        self._Z = np.zeros(nx + 3 * L)
        self._pairs = tuple(zip(self.estimators, self._slices, strict=True))
        self._three = self._pairs if L == 3 else None
        self._ready = False
        self._X: np.ndarray | None = None  # the last update's result, each estimate a view of it
        self._views: list[np.ndarray] = []

    def ready(self) -> bool:
        """True when every estimator is initialized (before that, ``update`` resets them one by one)."""
        if not self._ready:  # an estimator never goes back to uninitialized: once true, stays true
            self._ready = all(e.initialized for e in self.estimators)
        return self._ready

    def update(self, upv: list[float]) -> bool:
        """Predict with the last applied inputs (model units), correct with the measured positions [m]
        and velocities [m/s]: ``upv`` = [u_1..u_L, p_1..p_L, v_1..v_L], loops in the order of the
        estimators. Returns False, and changes nothing, when the result is not finite: a NaN/inf of
        one loop would spread through the dense matvec into the others, so the caller updates each
        loop alone then.

        Each estimate becomes a view of one new stacked array (:meth:`stacked`), so the next update
        (and the shortcut's check) read all of them in one copy while no estimate was replaced."""
        Z = self._Z
        nx = self.nx
        X = self.stacked()
        if X is not None:  # every estimate is still (a view of) the last result
            Z[:nx] = X
        else:
            for e, sl in self._pairs:
                Z[sl] = e.x
        Z[nx:] = upv
        X = self._F.dot(Z)  # ndarray.dot: the same BLAS gemv as @, less call overhead
        if not X.dot(X) < 1e300 and not _sum_finite(X):  # the first test settles it almost always
            return False
        self._X = X
        if self._three is not None:  # the autopilot's three loops, without the loop
            (e0, s0), (e1, s1), (e2, s2) = self._three
            v0, v1, v2 = X[s0], X[s1], X[s2]
            e0.x = v0
            e1.x = v1
            e2.x = v2
            self._views = [v0, v1, v2]
            return True
        views = []
        for e, sl in self._pairs:
            v = X[sl]
            e.x = v
            views.append(v)
        self._views = views
        return True

    def _current(self) -> bool:
        views = self._views
        if len(views) == 3:  # the autopilot's three loops, without the loop
            e0, e1, e2 = self.estimators
            return e0.x is views[0] and e1.x is views[1] and e2.x is views[2]
        for e, v in zip(self.estimators, views, strict=True):
            if e.x is not v:
                return False
        return True

    def stacked(self) -> np.ndarray | None:
        """``[x_1..x_L]`` as one array when every estimate is still the view the last :meth:`update` gave it
        (estimates changed in place, e.g. turned with the yaw, are in it), else None (an estimate was
        replaced since: read them one by one)."""
        X = self._X
        if X is None:
            return None
        views = self._views
        if len(views) == 3:  # _current() inline: the autopilot's three loops
            e0, e1, e2 = self.estimators
            return X if e0.x is views[0] and e1.x is views[1] and e2.x is views[2] else None
        return X if self._current() else None


class ShortcutStep:
    """One loop's outcome from the batched check: ``u_model`` (clipped first move, model units) and
    ``u_raw`` (the unconstrained optimum's first move before the clip)."""

    __slots__ = ("u_model", "u_raw")

    def __init__(self, u_model: float, u_raw: float) -> None:
        self.u_model = u_model
        self.u_raw = u_raw


class _StackedCheck:
    """The stacked check's matrices of a tuple of MPCs (see :class:`BatchedShortcut`), read-only: a function
    of the MPCs' shortcut rows alone, shared by every BatchedShortcut of the same rows (:func:`_stacked_check`).
    Holds the rows it was built from, so the ids in its cache key name them while it is cached."""

    __slots__ = ("G", "b", "starts", "segments", "r_lo", "r_hi", "x_slices", "r_slices", "rows", "nx", "nr", "ncol",
                 "parts")

    def __init__(self, mpcs: Sequence[LoopMPC]) -> None:
        L = len(mpcs)
        ns = [m.nx for m in mpcs]  # offset-free: [x; d], the estimators' augmented state
        Ns = [m.N for m in mpcs]
        nx, nr = sum(ns), sum(Ns)
        ncol = nx + nr + L
        blocks_G: list[np.ndarray] = []
        blocks_b: list[np.ndarray] = []
        K0 = np.zeros((L, ncol))
        self.x_slices: list[slice] = []
        self.r_slices: list[slice] = []
        r_lo, r_hi = np.empty(nr), np.empty(nr)
        starts = []
        parts: list[object] = []
        ox, orr, rows = 0, nx, 0
        for a, (m, n, N) in enumerate(zip(mpcs, ns, Ns, strict=True)):
            G2, b2 = m.shortcut_rows()  # over w_a = [x_a; r_a; u_prev_a], constant right-hand side
            G = np.zeros((G2.shape[0], ncol))
            G[:, ox:ox + n] = G2[:, :n]
            G[:, orr:orr + N] = G2[:, n:n + N]
            G[:, nx + nr + a] = G2[:, n + N]
            blocks_G.append(G)
            blocks_b.append(b2)
            starts.append(rows)
            rows += G2.shape[0]
            k0 = m.shortcut_first_move()  # over [x_a; r_a]
            K0[a, ox:ox + n] = k0[:n]
            K0[a, orr:orr + N] = k0[n:]
            parts.extend((G2, b2, k0))
            self.x_slices.append(slice(ox, ox + n))
            self.r_slices.append(slice(orr, orr + N))
            r_lo[orr - nx:orr - nx + N] = m.cfg.p_min
            r_hi[orr - nx:orr - nx + N] = m.cfg.p_max
            ox += n
            orr += N
        # the first-move rows ride along at the bottom of the check's matrix: one matvec gives both
        self.rows = rows
        self.G = np.ascontiguousarray(np.vstack(blocks_G + [K0]))
        self.b = np.concatenate(blocks_b + [np.zeros(L)])
        self.starts = np.array(starts, dtype=np.intp)
        self.segments = np.array(starts + [rows + a for a in range(L)], dtype=np.intp)
        self.r_lo, self.r_hi = r_lo, r_hi
        self.nx, self.nr, self.ncol = nx, nr, ncol
        self.parts = tuple(parts)
        for arr in (self.G, self.b, self.starts, self.segments, self.r_lo, self.r_hi):
            arr.flags.writeable = False


_STACKED: SetupCache[_StackedCheck] = SetupCache(16)


def _stacked_check(mpcs: Sequence[LoopMPC]) -> _StackedCheck:
    """The :class:`_StackedCheck` of ``mpcs``, from the cache when MPCs with the very same shortcut rows (the
    same shared set-up: equal models and configurations) were stacked before, in this order."""
    key = tuple((id(G2), id(b2), id(m.shortcut_first_move()), m.nx, m.N, float(m.cfg.p_min).hex(),
                 float(m.cfg.p_max).hex()) for m in mpcs for G2, b2 in (m.shortcut_rows(),))
    return _STACKED.get(key, lambda: _StackedCheck(mpcs))


class BatchedShortcut:
    """The unconstrained shortcut of every loop's MPC as one check (see the module docstring)."""

    def __init__(self, mpcs: Sequence[LoopMPC]) -> None:
        self.mpcs = tuple(mpcs)
        L = len(self.mpcs)
        st = _stacked_check(self.mpcs)
        nx, nr, ncol = st.nx, st.nr, st.ncol
        Ns = [m.N for m in self.mpcs]
        self._x_slices, self._r_slices = st.x_slices, st.r_slices
        self._m = st.rows
        self._G, self._b = st.G, st.b
        self._starts, self._segments = st.starts, st.segments
        r_lo, r_hi = st.r_lo, st.r_hi
        self._L = L
        self._W = np.zeros(ncol)
        self._R = self._W[nx:nx + nr]  # all references, contiguous (a view)
        self._r_lo, self._r_hi = r_lo, r_hi
        self._nx = nx
        self._u0_at = nx + nr
        # per loop: its MPC, reference slice, horizon, bounds and the view of W on that slice (a float is
        # filled through the view: the same elements, without the slice assignment's indexing)
        self._refs_plan = tuple((m, rs, N, m.cfg.p_min, m.cfg.p_max, self._W[rs])
                                for m, rs, N in zip(self.mpcs, self._r_slices, Ns, strict=True))
        # the float (or read-only array) each reference segment was filled from, while nothing else wrote it
        self._r_held: list[object] = [_NOTHING] * L
        self._u_plan = tuple((nx + nr + a, m) for a, m in enumerate(self.mpcs))  # where each u_prev goes
        # a scalar reference filled as min(max(r, p_min), p_max) is inside the bounds already, so the
        # array clamp would leave it as it is, bit for bit, unless a bound is 0 (the clamp may turn a -0.0
        # into 0.0): then it runs anyway
        self._clamp_idle = bool(np.all(r_lo != 0.0) and np.all(r_hi != 0.0))
        self.batched_steps = 0  # steps whose every loop was settled by the one check
        self._none_infeasible = [False] * L  # (never changed: shared by every step it describes)
        self._all_ok = [True] * L
        self._margins = tuple((m, *m.check_margin_terms()) for m in self.mpcs)
        self.infeasible: list[bool] = self._none_infeasible
        """Per loop, after :meth:`settle`: True when its check failed by more than the rounding margin, so
        its own check (``LoopMPC.advance(..., infeasible=True)``) would fail too."""
        self.check_us = 0.0  # the last check's wall time [us]

    def _fails(self, a: int, value: float, w_max: float) -> bool:
        """``LoopMPC.check_fails(value, w_max)`` of loop ``a``, with its constants read once (the same test)."""
        m, g1, b, rate, kq = self._margins[a]
        margin = 1e-12 * (g1 * w_max + b + (abs(m.u_prev_m) if rate else 0.0)) + 1e-300
        return value < -margin and kq * w_max * w_max < 1e299

    def step(self, states: Sequence[np.ndarray], refs: Sequence[float | np.ndarray]) -> list[ShortcutStep | None]:
        """Check every loop at state ``states[a]`` (model state) toward ``refs[a]`` (a position [m] or
        a previewed sequence); a loop whose unconstrained optimum is feasible gets its step (the
        MPC's last input and shortcut counter are updated as ``LoopMPC.step`` does), the others
        None (the caller runs their ``LoopMPC.step``)."""
        return [None if u is None else ShortcutStep(u, u) for u in self.settle(states, refs)]

    def settle(self, states: Sequence[np.ndarray] | np.ndarray,
               refs: Sequence[float | np.ndarray]) -> list[float | None]:
        """:meth:`step`, each settled loop's first move (model units; unclipped and clipped are the same
        number) or None. ``states`` may also be every loop's state stacked in one array
        (:meth:`BatchedEstimators.stacked`, the same layout as here), copied in one go."""
        t0 = time.perf_counter()
        W = self._W
        if type(states) is np.ndarray and states.ndim == 1:
            W[:self._nx] = states
        else:
            for xs, x in zip(self._x_slices, states, strict=True):
                W[xs] = x
        clamp = not self._clamp_idle
        held = self._r_held
        plan = self._refs_plan
        if len(refs) != len(plan):
            raise ValueError(f"{len(refs)} references for {len(plan)} loops")
        if (len(held) == 3 and type(refs[0]) is float and type(refs[1]) is float and type(refs[2]) is float
                and refs[0] is held[0] and refs[1] is held[1] and refs[2] is held[2]):
            refs = ()  # the three set points as last step, every segment as it was (the loop below, unrolled)
        elif (len(held) == 3 and type(refs[0]) is float and type(refs[1]) is float
              and (ref_z := refs[2]) is held[2]
              and (type(ref_z) is float or not ref_z.flags.writeable)):  # type: ignore[union-attr]
            # two new floats (the horizontal set points turned with the yaw), the third as it was: the loop
            # below, unrolled
            ref_x, ref_y = refs[0], refs[1]
            if ref_x is not held[0]:
                _, _, _, lo, hi, r_seg = plan[0]
                v = lo if lo > ref_x else ref_x  # min(max(ref_x, lo), hi) without the two calls (the same value)
                r_seg.fill(hi if hi < v else v)
                held[0] = ref_x
            if ref_y is not held[1]:
                _, _, _, lo, hi, r_seg = plan[1]
                v = lo if lo > ref_y else ref_y  # min(max(ref_y, lo), hi) without the two calls (the same value)
                r_seg.fill(hi if hi < v else v)
                held[1] = ref_y
            refs = ()
        for a, ref in enumerate(refs):
            # the very float, or read-only array owning its data, the segment was filled (and clamped) from:
            # held here, so no other object can be it, and neither can have changed; the segment is as it was
            if ref is held[a] and (isinstance(ref, float) or not ref.flags.writeable):
                continue
            m, rs, N, lo, hi, r_seg = plan[a]
            if type(ref) is float:  # what reference_vector fills, in one fill
                v = lo if lo > ref else ref  # min(max(ref, lo), hi) without the two calls (the same value, NaN too)
                r_seg.fill(hi if hi < v else v)
                held[a] = ref
            elif type(ref) is np.ndarray and ref.ndim == 1 and ref.shape[0] >= N:
                W[rs] = ref[:N]
                # a constant preview is the same read-only array step after step (ScenarioReference.preview)
                held[a] = ref if not ref.flags.writeable and ref.base is None else _NOTHING
                clamp = True
            else:
                m.reference_vector(ref, W[rs])
                held[a] = _NOTHING
        if clamp:  # clamped into [p_min, p_max] as LoopMPC.reference_vector does
            R = self._R
            np.minimum(R, self._r_hi, out=R)
            np.maximum(R, self._r_lo, out=R)
            if not self._clamp_idle:  # it may have changed a scalar segment (-0.0 at a bound of 0)
                for a in range(len(held)):
                    held[a] = _NOTHING
        if len(self._u_plan) == 3:  # the loop below, unrolled
            (i0, m0), (i1, m1), (i2, m2) = self._u_plan
            W[i0] = m0.u_prev_m
            W[i1] = m1.u_prev_m
            W[i2] = m2.u_prev_m
        else:
            for i, m in self._u_plan:
                W[i] = m.u_prev_m
        gu = self._G.dot(W)
        gu -= self._b
        # each loop's check rows are its own segment, each first-move row one more (the minimum of one
        # element is that element): [min of loop 1 .. min of loop L, u0_1 .. u0_L] in one reduction
        vals: list[float] = np.minimum.reduceat(gu, self._segments).tolist()
        L = self._L
        if L == 3:  # the autopilot's three loops, unrolled (what the loops below do for any L)
            s0, s1, s2, v0, v1, v2 = vals  # NaN compares false: a non-finite input never passes
            k0, k1, k2 = s0 >= 0.0, s1 >= 0.0, s2 >= 0.0
            if k0 and k1 and k2:
                self.batched_steps += 1
                self.infeasible = self._none_infeasible
            elif (ww := W.dot(W)) < 1e300 or _isfinite(np.add.reduce(W)):  # finite (see _sum_finite)
                w_max = math.sqrt(ww) * (1.0 + 1e-9) + 1e-150  # see below
                self.infeasible = [not k0 and self._fails(0, s0, w_max), not k1 and self._fails(1, s1, w_max),
                                   not k2 and self._fails(2, s2, w_max)]
            else:  # see below
                k0 = k1 = k2 = False
                self.infeasible = self._none_infeasible
            m0, m1, m2 = self.mpcs
            # the check held the input and rate bounds with the margin tol (1e-9), so LoopMPC's final
            # clip would return each move unchanged: it is skipped
            if k0 and _isfinite(v0):
                m0.u_prev_m = v0
                m0.unconstrained_steps += 1
                r0: float | None = v0
            else:
                r0 = None
            if k1 and _isfinite(v1):
                m1.u_prev_m = v1
                m1.unconstrained_steps += 1
                r1: float | None = v1
            else:
                r1 = None
            if k2 and _isfinite(v2):
                m2.u_prev_m = v2
                m2.unconstrained_steps += 1
                r2: float | None = v2
            else:
                r2 = None
            self.check_us = (time.perf_counter() - t0) * 1e6
            return [r0, r1, r2]
        seg = vals[:L]  # NaN compares false: a non-finite input never passes
        out: list[float | None] = vals[L:]  # type: ignore[assignment]  # the first moves (b is 0 on those rows)
        if all(v >= 0.0 for v in seg):
            self.batched_steps += 1
            ok = self._all_ok
            self.infeasible = self._none_infeasible
        elif (ww := W.dot(W)) < 1e300 or _isfinite(np.add.reduce(W)):  # finite (see _sum_finite): which loops hold
            ok = [v >= 0.0 for v in seg]
            # a loop whose check value lies below minus the rounding margin fails its own check too, and its
            # gradient is finite: its LoopMPC skips both tests (LoopMPC.check_fails, _fails). max |W_i| <= |W|_2,
            # computed to a few ulps (an overflow to inf gives an infinite margin: no skip; the 1e-150 covers
            # an underflow of W . W)
            w_max = math.sqrt(ww) * (1.0 + 1e-9) + 1e-150
            self.infeasible = [not k and self._fails(a, v, w_max) for a, (k, v) in enumerate(zip(ok, seg, strict=True))]
        else:
            # a NaN/inf of one loop spreads through the dense matvec (0 * nan = nan) into every row:
            # leave every loop to its own step(), which judges its own inputs
            ok = self._none_infeasible
            self.infeasible = ok
        for a, (m, k, u) in enumerate(zip(self.mpcs, ok, vals[L:], strict=True)):
            if k and _isfinite(u):
                # the check held the input and rate bounds with the margin tol (1e-9), so LoopMPC's
                # final clip would return u unchanged: it is skipped
                m.u_prev_m = u
                m.unconstrained_steps += 1
            else:
                out[a] = None
        self.check_us = (time.perf_counter() - t0) * 1e6
        return out
