"""Compiled inner loop of the nonlinear plant: 2 kHz Heun substeps, 500 Hz firmware ticks, ground contact.

The same arithmetic as the plain-float path of :mod:`sitl.plant.nonlinear`, operation for operation and in
the same order (its reference-model products rounded as the BLAS the plain-float path calls: :func:`_gemv_t`),
so the two give bit-identical trajectories (tests/unit/sitl/test_nonlinear_plant.py checks it); it runs a
whole ``NonlinearPlant.step`` (20 substeps at dt = 10 ms) in one call without touching Python objects. It
is compiled with numba (a dependency) and the machine code is cached on disk: beside the module, or in the
user's cache folder (``~/.cache/numba``, or ``NUMBA_CACHE_DIR``) when the package folder is
read-only, so only the first start-up on a machine compiles. Loading numba and the cached code still costs
about 0.4 s in each process, more than a short flight spends in the plain-float path: a lockstep run
(``flightctl sim``, ``sitl.lockstep``) steps its nonlinear plants in plain floats for the process's first
:data:`COMPILE_AFTER_STEPS` steps (``SITL_NUMBA_AFTER`` when set; 0: at once) and takes the compiled kernel
from then on, in every plant (the two paths give the same numbers; a plant built with ``compile_later=False``,
the default, loads the kernel at once, as the paced SITL needs). ``SITL_NUMBA=0`` (or no numba) keeps the
plain-float path. Nothing here is imported by commands that do not build the nonlinear plant.

Everything a step reads or writes lives in one float vector owned by the plant (layout below): the state,
the constants ``kc`` (indices below), the rotor table ``rot`` (hub x, y, z, spin k_M), the mixer, the
reference models' matrices and states, and scratch; a step passes it, its int layout ``lay`` and the command
and wind as numbers, since the cost of a call grows with each array it passes. The kernel writes the truth
after the step into the vector too (what the loop reads next), so the plant does not convert its state back
into Python floats each step.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

# indices into ``kc``
M, G, RR, K1, TH0, K1H, KHX, KHY, DISK, ETL, CQ = range(11)
JXX, JYY, JZZ, JXZ = range(11, 15)
JI = 15  # 9 entries of J^-1, row-major
TAU, CX, CY, IXX, IYY, IZZ, DP, DQ, DZ, KR, KA, YAWKP, VZKP, TILT, KF, OMMIN, OMMAX = range(24, 41)
GDEN = 41  # (m vz_kp + d) K_z: the denominator of the truth's gamma [kg/s]
N_CONST = 42

# The plant's one float buffer ``buf`` (what a step passes: one array, not a dozen), fixed part first.
S = 0  # 13: position [m], velocity [m/s], quaternion w, x, y, z, body rates [rad/s]
OM = 13  # 4 prop speeds [rad/s]
OC = 17  # 4 prop speed commands [rad/s]
LAM = 21  # 4 inflow ratios
THR = 25  # 4 rotor thrusts [N]
CMD = 29  # 4 the held command: theta_in, phi_in [rad], v_z_in [m/s], yaw_rate [rad/s]
WD = 33  # 3 wind [m/s], world frame
TRUTH = 36  # 10 the truth after the step, without t and wind: x, y, z, vx, vy, vz, phi, theta, psi, gamma
K1S = 46  # 13 scratch: the Heun stages k1, k2, the predictor s + h k1, the end-of-substep prop speeds (4)
K2S = 59
S1 = 72
OM1 = 85
KC = 89  # N_CONST constants
ROT = KC + N_CONST  # 4 x 4 rotor table: hub x, y, z [m], spin k_M
MIX = ROT + 16  # 4 x 4 inverse mixer
FIXED = MIX + 16
"""Where the reference models' parts start. Per model (pitch, roll, vertical) ``lay`` holds 8 ints from
``8 * i``: the offset of its state x (``n`` floats), n, the offset of [Dh; Ad] ((k + n) x n, row-major), k
(the derivatives it returns), the offsets of du_h (k), of Bd (n) and of its scratch product (k + n), and 1
when the product is computed here as the BLAS rounds it (:func:`blas_order_holds`), 0 for the BLAS call."""


def _deriv(s: Any, om: Any, wd: Any, newton: bool, kc: Any, rot: Any, lam: Any, thr: Any, out: Any) -> None:
    """The vector field f(s, Omega) into ``out``; warm-started Newton on the inflow when ``newton``."""
    vx = s[3]
    vy = s[4]
    vz = s[5]
    w = s[6]
    x = s[7]
    y = s[8]
    z = s[9]
    pr = s[10]
    qr = s[11]
    rr = s[12]
    Rr = kc[RR]
    k1 = kc[K1]
    k1h = kc[K1H]
    th0 = kc[TH0]
    khx = kc[KHX]
    khy = kc[KHY]
    disk = kc[DISK]
    etl = kc[ETL]
    R00 = 1.0 - 2.0 * (y * y + z * z)
    R01 = 2.0 * (x * y - w * z)
    R02 = 2.0 * (x * z + w * y)
    R10 = 2.0 * (x * y + w * z)
    R11 = 1.0 - 2.0 * (x * x + z * z)
    R12 = 2.0 * (y * z - w * x)
    R20 = 2.0 * (x * z - w * y)
    R21 = 2.0 * (y * z + w * x)
    R22 = 1.0 - 2.0 * (x * x + y * y)
    ax = vx - wd[0]
    ay = vy - wd[1]
    az = vz - wd[2]
    ubx = R00 * ax + R10 * ay + R20 * az
    uby = R01 * ax + R11 * ay + R21 * az
    ubz = R02 * ax + R12 * ay + R22 * az
    Fx = 0.0
    Fy = 0.0
    Fz = 0.0
    Mx = 0.0
    My = 0.0
    Mz = 0.0
    for i in range(4):
        hx = rot[i, 0]
        hy = rot[i, 1]
        hz = rot[i, 2]
        skm = rot[i, 3]
        ux = ubx + qr * hz - rr * hy
        uy = uby + rr * hx - pr * hz
        o = om[i]
        OR = o * Rr
        if OR > 1.0:
            un = ubz + pr * hy - qr * hx
            iOR = 1.0 / OR
            mu2 = etl * (ux * ux + uy * uy) * iOR * iOR
            lc = un * iOR
            lp = lam[i]
            th3 = th0 * (1.0 + 1.5 * mu2)
            if newton:
                sq = math.sqrt(mu2 + lp * lp + 1e-12)
                d = lp - lc
                lp -= (2.0 * d * sq - k1 * th3 + k1h * lp) / (2.0 * sq + 2.0 * d * lp / sq + k1h)
                lam[i] = lp
            T = k1 * (th3 - 0.5 * lp) * disk * OR * OR
            if T < 0.0:
                T = 0.0
            Hx = -khx * o * ux
            Hy = -khy * o * uy
            Fx += Hx
            Fy += Hy
            Fz += T
            Mx += hy * T - hz * Hy
            My += hz * Hx - hx * T
            Mz += hx * Hy - hy * Hx - skm * o * o
        else:
            T = 0.0
        thr[i] = T
    m = kc[M]
    dq = -kc[CQ] * math.sqrt(ax * ax + ay * ay + az * az)
    Jxx = kc[JXX]
    Jyy = kc[JYY]
    Jzz = kc[JZZ]
    Jxz = kc[JXZ]
    hxa = Jxx * pr + Jxz * rr
    hya = Jyy * qr
    hza = Jxz * pr + Jzz * rr
    ex = Mx - (qr * hza - rr * hya)
    ey = My - (rr * hxa - pr * hza)
    ez = Mz - (pr * hya - qr * hxa)
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = (R00 * Fx + R01 * Fy + R02 * Fz) / m + dq * ax
    out[4] = (R10 * Fx + R11 * Fy + R12 * Fz) / m + dq * ay
    out[5] = (R20 * Fx + R21 * Fy + R22 * Fz) / m + dq * az - kc[G]
    out[6] = 0.5 * (-x * pr - y * qr - z * rr)
    out[7] = 0.5 * (w * pr + y * rr - z * qr)
    out[8] = 0.5 * (w * qr + z * pr - x * rr)
    out[9] = 0.5 * (w * rr + x * qr - y * pr)
    out[10] = kc[JI + 0] * ex + kc[JI + 1] * ey + kc[JI + 2] * ez
    out[11] = kc[JI + 3] * ex + kc[JI + 4] * ey + kc[JI + 5] * ez
    out[12] = kc[JI + 6] * ex + kc[JI + 7] * ey + kc[JI + 8] * ez


def _euler(s: Any) -> tuple[float, float, float]:
    """ZYX Euler angles of the quaternion s[6:10] (as protocols.units.unit_quaternion_to_euler)."""
    w = s[6]
    x = s[7]
    y = s[8]
    z = s[9]
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r10 = 2.0 * (x * y + w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    return math.atan2(r21, r22), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r10, r00)


def fma_exact(a: float, b: float, c: float) -> float:
    """a b + c rounded once, in exact rational arithmetic (slow: the reference the tests hold the compiled
    kernel's fma to; the kernel has LLVM's fma instead)."""
    from fractions import Fraction

    if not (math.isfinite(a) and math.isfinite(b)):
        return a * b + c  # an infinite or NaN product: as the float product is
    if not math.isfinite(c):
        return c
    p = Fraction(a) * Fraction(b) + Fraction(c)
    if p == 0:  # the sign of an exact zero: -0 only for -0 + -0
        neg = math.copysign(1.0, a) * math.copysign(1.0, b) < 0.0 and (a == 0.0 or b == 0.0)
        return -0.0 if neg and c == 0.0 and math.copysign(1.0, c) < 0.0 else 0.0
    try:
        return float(p)
    except OverflowError:
        return math.inf if p > 0 else -math.inf


_fma = fma_exact  # the compiled kernel's: LLVM's (see compiled_advance)


def _gemv_t(a: Any, ao: int, x: Any, xo: int, y: Any, yo: int, m: int, n: int) -> None:
    """y = A x for the m x n ``A`` at ``a[ao:]`` (row-major, 4 or 5 columns), x at ``x[xo:]``, y into ``y[yo:]``
    (flat arrays and offsets: the kernel's products read and write its buffer in place), rounded as
    OpenBLAS's x86-64 (Haswell, Zen) dgemv kernel rounds a product with more than one row, which is what
    numpy's ``A.dot(x)`` and numba's ``np.dot`` call: four lanes fused-multiply-added from zero, summed
    (l0 + l2) + (l1 + l3), added to the zeroed y, a fifth column fused on. A BLAS call costs about 100 ns;
    this about 20. The kernel uses it only where :func:`blas_order_holds` found it equal to this machine's
    BLAS (others add in other orders)."""
    x0 = x[xo]
    x1 = x[xo + 1]
    x2 = x[xo + 2]
    x3 = x[xo + 3]
    x4 = x[xo + 4] if n == 5 else 0.0
    for r in range(m):
        o = ao + r * n
        l0 = _fma(a[o], x0, 0.0)
        l1 = _fma(a[o + 1], x1, 0.0)
        l2 = _fma(a[o + 2], x2, 0.0)
        l3 = _fma(a[o + 3], x3, 0.0)
        v = 0.0 + ((l0 + l2) + (l1 + l3))
        if n == 5:
            v = _fma(a[o + 4], x4, v)
        y[yo + r] = v


def _same(a: float, b: float) -> bool:
    """Equal to the bit, but any NaN equals any NaN (signed zeros differ)."""
    if a != a or b != b:
        return a != a and b != b
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def _gemv_matches(A: Any, xs: Any) -> bool:
    """Whether :func:`_gemv_t` gives what the BLAS call ``np.dot`` gives for each ``xs[i]``, bit for bit."""
    m, n = A.shape
    a = A.ravel()
    y = np.empty(m)
    z = np.empty(m)
    for i in range(xs.shape[0]):
        x = xs[i]
        _gemv_t(a, 0, x, 0, y, 0, m, n)
        np.dot(A, x, z)
        for r in range(m):
            if not _same(y[r], z[r]):
                return False
    return True


_ORDER_CHECKED: dict[tuple[int, int], bool] = {}


def blas_order_holds(shape: tuple[int, int]) -> bool:
    """Whether the compiled :func:`_gemv_t` rounds ``A x`` as the BLAS does on this machine for an ``A`` of
    ``shape``: checked once per shape and process on 200 products of mixed magnitudes, with signed zeros,
    infinities and NaN (a BLAS that adds in another order differs on most of them). False for a shape it was
    not written for (not 4 or 5 columns, or one row) and without the compiled kernel."""
    m, n = shape
    if n not in (4, 5) or m < 2 or compiled_advance() is None:
        return False
    hit = _ORDER_CHECKED.get(shape)
    if hit is None:
        rng = np.random.default_rng(0)
        A = rng.standard_normal(shape) * np.exp(rng.uniform(-40.0, 40.0, shape))
        xs = rng.standard_normal((200, n)) * np.exp(rng.uniform(-40.0, 40.0, (200, n)))
        special = np.array([0.0, -0.0, 5e-324, -5e-324, 1e300, -1e300, np.inf, -np.inf, np.nan])
        pick = rng.random((50, n)) < 0.3
        xs[:50][pick] = rng.choice(special, int(pick.sum()))
        hit = _ORDER_CHECKED[shape] = bool(_gemv_matches(A, xs)) and bool(_gemv_matches(np.abs(A), xs))
    return hit


def _ref_derivs(buf: Any, lay: Any, i: int, u: float) -> int:
    """Reference model ``i`` at input ``u``: its derivatives y, y', ... (as ``_RefModel.derivs``: Dh x + du_h u)
    into its scratch, whose offset in ``buf`` it returns, then its state advanced (``_RefModel.advance``:
    x <- Ad x + Bd u). One product of the stacked [Dh; Ad] gives both (each row is the same dot product as
    in the separate products)."""
    j = 8 * i
    xo = lay[j]
    n = lay[j + 1]
    mo = lay[j + 2]
    k = lay[j + 3]
    do = lay[j + 4]
    bo = lay[j + 5]
    yo = lay[j + 6]
    if lay[j + 7]:
        _gemv_t(buf, mo, buf, xo, buf, yo, k + n, n)
    else:
        np.dot(buf[mo:mo + (k + n) * n].reshape((k + n, n)), buf[xo:xo + n], buf[yo:yo + k + n])
    for r in range(k):
        buf[yo + r] = buf[yo + r] + buf[do + r] * u
    for r in range(n):
        buf[xo + r] = buf[yo + k + r] + buf[bo + r] * u
    return yo


def _firmware(buf: Any, lay: Any, s: Any, cmd: Any, kc: Any, mix: Any, oc: Any) -> None:
    """One firmware tick (armed): reference models -> desired attitude and thrust -> 4 prop speed commands."""
    theta_in = cmd[0]
    phi_in = cmd[1]
    v_z_in = cmd[2]
    yaw_rate = cmd[3]
    px = _ref_derivs(buf, lay, 0, theta_in)  # offsets of each model's derivatives
    py = _ref_derivs(buf, lay, 1, phi_in)
    pz = _ref_derivs(buf, lay, 2, v_z_in)
    phi_b, theta_b, _ = _euler(s)
    pr = s[10]
    qr = s[11]
    rr = s[12]
    g = kc[G]
    tau = kc[TAU]
    cx = kc[CX]
    cy = kc[CY]
    Ixx = kc[IXX]
    Iyy = kc[IYY]
    Izz = kc[IZZ]
    Dp = kc[DP]
    Dq = kc[DQ]
    Dz = kc[DZ]
    kr = kc[KR]
    ka = kc[KA]
    tilt = kc[TILT]
    th0 = (buf[px + 1] + cx * buf[px]) / g
    th1 = (buf[px + 2] + cx * buf[px + 1]) / g
    th2 = (buf[px + 3] + cx * buf[px + 2]) / g
    th3 = (buf[px + 4] + cx * buf[px + 3]) / g
    ph0 = -(buf[py + 1] + cy * buf[py]) / g
    ph1 = -(buf[py + 2] + cy * buf[py + 1]) / g
    ph2 = -(buf[py + 3] + cy * buf[py + 2]) / g
    ph3 = -(buf[py + 4] + cy * buf[py + 3]) / g
    if abs(th0) > tilt:
        th0 = math.copysign(tilt, th0)
        th1 = th2 = th3 = 0.0
    if abs(ph0) > tilt:
        ph0 = math.copysign(tilt, ph0)
        ph1 = ph2 = ph3 = 0.0
    My = (Iyy * (th2 + tau * th3) + Dq * (th1 + tau * th2)
          + Iyy * kr * (ka * (th0 - theta_b) + th1 - qr))
    Mx = (Ixx * (ph2 + tau * ph3) + Dp * (ph1 + tau * ph2)
          + Ixx * kr * (ka * (ph0 - phi_b) + ph1 - pr))
    Mz = Izz * kc[YAWKP] * (yaw_rate - rr)
    m = kc[M]
    vz0 = buf[pz]
    vz1 = buf[pz + 1]
    vz2 = buf[pz + 2]
    T = m * g + m * (vz1 + tau * vz2) + Dz * (vz0 + tau * vz1) + m * kc[VZKP] * (vz0 - s[5])
    kf = kc[KF]
    om_min = kc[OMMIN]
    om_max = kc[OMMAX]
    for i in range(4):
        ti = mix[i, 0] * T + mix[i, 1] * Mx + mix[i, 2] * My + mix[i, 3] * Mz
        om = math.sqrt(ti / kf) if ti > 0.0 else 0.0
        oc[i] = min(om_max, max(om_min, om))


def _ground(s: Any, thr: Any, kc: Any) -> bool:
    """Ground contact after a substep; returns ``landed``. The thrusts are added left to right, as
    :func:`sitl.plant.nonlinear.thrust_total` adds them on the plain-float path."""
    if s[2] > 0.0:
        return False
    s[2] = 0.0
    if s[5] < 0.0:
        s[5] = 0.0
    R22 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])
    if (thr[0] + thr[1] + thr[2] + thr[3]) * R22 < kc[M] * kc[G]:
        _, _, psi = _euler(s)
        s[3] = 0.0
        s[4] = 0.0
        s[5] = 0.0
        s[10] = 0.0
        s[11] = 0.0
        s[12] = 0.0
        s[6] = math.cos(0.5 * psi)
        s[7] = 0.0
        s[8] = 0.0
        s[9] = math.sin(0.5 * psi)
        return True
    return False


def _truth(s: Any, thr: Any, kc: Any, tr: Any) -> None:
    """The truth of ``NonlinearPlant.truth_values`` without t and wind, from the state (same operations)."""
    phi_b, theta_b, psi = _euler(s)
    for j in range(6):
        tr[j] = s[j]
    tr[6] = -phi_b
    tr[7] = theta_b
    tr[8] = psi
    R22 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])
    ttot = thr[0] + thr[1] + thr[2] + thr[3]
    tr[9] = -ttot * (1.0 - R22) / kc[GDEN]


def _advance(buf: Any, lay: Any, n: int, h: float, decay: float, fw_every: int, sub: int, armed: bool,
             landed: bool, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float,
             w0: float, w1: float, w2: float) -> tuple[int, bool]:
    """``n`` substeps of ``h`` [s] with the command held: firmware every ``fw_every``, motor lag, Heun, ground.

    Updates the state parts of ``buf`` (state, prop speeds and their commands, inflow, thrusts, the
    reference-model states) in place and writes the truth after the step; returns the substep counter and
    ``landed``.
    """
    s = buf[S:S + 13]
    om = buf[OM:OM + 4]
    oc = buf[OC:OC + 4]
    lam = buf[LAM:LAM + 4]
    thr = buf[THR:THR + 4]
    cmd = buf[CMD:CMD + 4]
    wd = buf[WD:WD + 3]
    a = buf[K1S:K1S + 13]
    b = buf[K2S:K2S + 13]
    s1 = buf[S1:S1 + 13]
    om1 = buf[OM1:OM1 + 4]
    kc = buf[KC:KC + N_CONST]
    rot = buf[ROT:ROT + 16].reshape((4, 4))
    mix = buf[MIX:MIX + 16].reshape((4, 4))
    cmd[0] = theta_in
    cmd[1] = phi_in
    cmd[2] = v_z_in
    cmd[3] = yaw_rate
    wd[0] = w0
    wd[1] = w1
    wd[2] = w2
    hh = 0.5 * h
    for _ in range(n):
        if sub % fw_every == 0:
            if armed:
                _firmware(buf, lay, s, cmd, kc, mix, oc)
            else:
                for i in range(4):
                    oc[i] = 0.0
        sub += 1
        for i in range(4):
            om1[i] = oc[i] + (om[i] - oc[i]) * decay
        _deriv(s, om, wd, True, kc, rot, lam, thr, a)
        for j in range(13):
            s1[j] = s[j] + h * a[j]
        _deriv(s1, om1, wd, False, kc, rot, lam, thr, b)
        qw = s[6] + hh * (a[6] + b[6])
        qx = s[7] + hh * (a[7] + b[7])
        qy = s[8] + hh * (a[8] + b[8])
        qz = s[9] + hh * (a[9] + b[9])
        qn = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        for j in range(6):
            s[j] = s[j] + hh * (a[j] + b[j])
        s[6] = qw * qn
        s[7] = qx * qn
        s[8] = qy * qn
        s[9] = qz * qn
        for j in range(10, 13):
            s[j] = s[j] + hh * (a[j] + b[j])
        for i in range(4):
            om[i] = om1[i]
        if s[2] <= 0.0 or landed:
            landed = _ground(s, thr, kc)
    _truth(s, thr, kc, buf[TRUTH:TRUTH + 10])
    return sub, landed


_KERNEL: Any = None

COMPILE_AFTER_STEPS = 300
"""Plain-float steps a process takes (all its nonlinear plants together) before it loads the compiled kernel:
about a quarter of what loading numba costs, so a short run never pays for the load and a long one pays at
most that quarter more than with the kernel from its first step."""
_plain_steps = 0


def _after_steps() -> int:
    v = os.environ.get("SITL_NUMBA_AFTER")
    try:
        return COMPILE_AFTER_STEPS if v is None else max(0, int(v))
    except ValueError:
        return COMPILE_AFTER_STEPS


def wanted() -> bool:
    """False when the compiled kernel is off (``SITL_NUMBA=0``) or known to be missing (no numba)."""
    return os.environ.get("SITL_NUMBA", "1") != "0" and _KERNEL is not False


def advance_when_due(steps: int = 0) -> Any:
    """The compiled kernel once this process has taken ``SITL_NUMBA_AFTER`` plain-float steps (``steps`` more
    counted now) or has it loaded already; None before that (and without numba, or with ``SITL_NUMBA=0``)."""
    global _plain_steps
    if not wanted():
        return None
    if _KERNEL is None:
        _plain_steps += steps
        if _plain_steps < _after_steps():
            return None
    return compiled_advance()


def _fma_intrinsic() -> Any:
    """``_fma`` for compiled code: LLVM's fma, one rounding (the FMA instruction on the CPUs that have it)."""
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic  # type: ignore[misc]
    def fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.fma(*args)

        return sig, codegen

    return fma


def compiled_advance() -> Any:
    """``_advance`` compiled with numba (machine code cached on disk), or None: no numba, or ``SITL_NUMBA=0``.

    The environment is read on every call (a plant built after ``SITL_NUMBA=0`` takes the plain-float path);
    numba is imported and the kernel compiled (or loaded from the cache) once, on the first call that wants it.
    """
    global _KERNEL
    if os.environ.get("SITL_NUMBA", "1") == "0":
        return None
    if _KERNEL is None:
        try:
            import numba
        except ImportError:
            _KERNEL = False
            return None
        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        # the helpers inlined into the kernel (numba's IR inlining: no call per substep, no reference counting
        # of the array arguments): about a tenth of a step's time; the same operations, the same numbers
        inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
        glob = globals()
        if not hasattr(glob["_fma"], "_defn"):  # not the intrinsic yet (a test may clear _KERNEL)
            glob["_fma"] = _fma_intrinsic()
        for name in ("_deriv", "_euler", "_same", "_gemv_t", "_gemv_matches", "_ref_derivs", "_firmware",
                     "_ground", "_truth"):
            if not hasattr(glob[name], "py_func"):  # not jitted yet (a test may clear _KERNEL)
                glob[name] = inline(glob[name])
        _KERNEL = jit(_advance)
    return _KERNEL or None
