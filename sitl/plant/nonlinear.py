"""Nonlinear 6-DOF AR.Drone 2.0 plant (Sec. II-A, IV-E): rigid body, Glauert-inflow BET rotors, firmware.

Drop-in for :class:`sitl.plant.linear.LinearPlant`: same ``reset`` / ``step`` / ``truth`` /
``measure`` and the same SI inputs (theta_in, phi_in [rad], v_z_in [m/s], yaw_rate [rad/s]).

Frames and signs
----------------
World: x forward, y left, z up (the paper's frame). Body: FLU (x forward, y left, z up), origin at
the CG; the attitude is a unit quaternion q (body -> world), Euler ZYX angles (psi, theta_b, phi_b)
of it. A positive rotation about body +y (theta_b > 0) tips the nose *down* and tilts the thrust
toward +x, so the reported pitch ``theta = theta_b``. A positive rotation about body +x tilts the
thrust toward -y, so the reported roll is ``phi = -phi_b``: positive theta_in accelerates toward +x,
positive phi_in toward +y, as in the paper's TFs (2)-(3), and ``truth().attitude = (phi, theta, psi)``
carries that sign convention.

Physics (plain-float code: numpy per-call overhead would cost more than the arithmetic)
------------------------------------------------------------------------------------
The substep loop (Heun, motor lag, firmware ticks, ground contact) also exists compiled, in
:mod:`sitl.plant.nonlinear_kernel`: the same operations in the same order, bit-identical, about 20 times
faster. ``step`` takes it unless ``SITL_NUMBA`` is ``0`` (or numba is missing), once the process has taken
its first plain-float steps (see :data:`sitl.plant.nonlinear_kernel.COMPILE_AFTER_STEPS`: loading numba costs
more than a short run); numba is imported only when a nonlinear plant has stepped that far.

* Rigid body, Newton-Euler: m dv/dt = R F_b + D_parasitic + m g; J dw/dt = M - w x J w, with J
  symmetric about the xz plane (I_xy = I_yz = 0, I_xz allowed). States: world position and
  velocity, quaternion, body rates (13).
* Rotor i at hub r_i = (+-a, +-a, h) (FL, FR, RR, RL): hub air velocity u_i = R^T (v - w_wind) + w x r_i,
  split into V_n (along the thrust axis, + when climbing) and in-plane V_t. Thrust from eq. (1),
  T = rho a (Omega R)^2 A_b / 2 [theta_0 / 3 (1 + 3/2 mu^2) - lambda' / 2], with Glauert's uniform
  inflow C_T = 2 (lambda' - lambda_c) sqrt(mu^2 + lambda'^2) solved by Newton, warm-started from the
  previous evaluation (one Newton step per evaluation at 2 kHz; ``reset`` converges fully). In-plane
  H-force -k_h Omega V_t per body axis (the AR.Drone's linear rotor drag, c_x != c_y as the TFs imply), drag
  torque k_M Omega^2 against the spin. In forward flight the inflow falls (translational lift, the mu terms);
  ``rotor.translational_lift = false`` (diagnostic only) sets mu = 0 in the thrust and inflow.
* Motors: first-order lag of the prop speed toward the command, saturated to [omega_min, omega_max];
  integrated exactly over each 2 kHz substep (the command is held by the firmware between ticks).
* Integration: Heun (trapezoidal) at 2000 Hz; the quaternion is renormalized after each substep.
* Ground: z >= 0; on the ground with vertical thrust below the weight the vehicle is ``landed``
  (velocity and rates zero, attitude levelled to its heading).

Emulated firmware inner loop (``rate_hz``, 500 Hz): per axis a reference model G_ref = G_id (s) times
extra poles at ``prefilter_hz`` (to make it proper), giving the desired velocity and its derivatives;
from them the desired attitude theta_d = (v_d' + c v_d) / g and its derivatives (c: the plant's linear
drag on that axis, c = g / K from the TF's DC gain K, so that in steady state the achieved attitude
equals the commanded one, as the real firmware's attitude loop does, and the speed is the TF's), fed
forward through the inverse of the motor lag and the rotor aerodynamic damping, with PD
attitude feedback on top (rate loop inside an attitude loop). The vertical loop likewise feeds forward
m v_d' + d v_d (d: the inflow damping of the plant) through the motor lag, plus P feedback on v_z
with the hover thrust derived from the plant. Around hover the small-signal response therefore is
G_id(s) (the F(s) = G_id / G_cl prefilter of docs/physics.md, realised as model matching) while tilt,
saturation, inflow and drag stay physical. The thrust command is *not* divided by cos(theta)cos(phi):
the cross-coupling altitude drop comes out of the physics and the P loop only partly rejects it.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from protocols.units import unit_quaternion_to_euler
from sitl.integrators import tf2ss, zoh_discretize
from sitl.plant import nonlinear_kernel as nk
from sitl.plant.linear import (
    UNIT_SCALE,
    Gust,
    NormalStream,
    PlantState,
    add_measurement_noise,
    add_measurement_noise_values,
    plant_normals,
    steady_wind,
    truth_of,
)

PLANT_RATE_HZ = 2000.0
LINEAR_ONLY_OPTIONS = ("crosscoupling", "attitude_tau", "yaw_tau", "c_gamma")
_MIRRORED = (("s", nk.S, 13), ("omega", nk.OM, 4), ("omega_cmd", nk.OC, 4), ("lam", nk.LAM, 4),
             ("thrusts", nk.THR, 4))
"""The state lists of :class:`NonlinearPlant` and where the compiled kernel keeps them in the plant's buffer."""


@dataclass(frozen=True, slots=True)
class NonlinearParams:
    """Physical, firmware and disturbance parameters of the nonlinear plant (SI units)."""

    mass: float
    inertia: tuple[float, float, float]
    I_xz: float
    rotor_xy: float
    rotor_h: float
    gravity: float
    rho: float
    radius: float
    solidity: float
    lift_slope: float
    theta0: float  # [rad] resolved (trimmed) blade pitch
    omega_hover: float
    omega_max: float
    omega_min: float
    torque_ratio: float
    spin: tuple[int, int, int, int]
    motor_tau: float
    linear_c: tuple[float, float]  # [1/s] body x, body y rotor (H-force) drag per unit mass
    cd_area: float
    # firmware
    tfs: dict[str, tuple[tuple[float, ...], tuple[float, ...]]]  # per loop, SI input (rad, m/s)
    fw_rate_hz: float = 500.0
    att_kp: float = 6.0
    rate_kp: float = 12.0
    yaw_kp: float = 8.0
    vz_kp: float = 5.0
    tilt_max: float = 0.52
    prefilter_hz: tuple[float, float, float] = (12.0, 5.0, 15.0)  # [Hz] pitch, roll, vertical
    translational_lift: bool = True  # False (diagnostic only): mu = 0 in eq. (1) and the inflow
    # disturbances and sensors (same meaning as LinearPlantParams)
    gusts: tuple[Gust, ...] = ()
    turbulence_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_tau: float = 1.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s] steady wind, world (paper) frame
    position_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_noise: float = 0.0
    ignored_options: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def k_thrust_hover(self) -> float:
        """Static k_F = T_h / Omega_h^2 [N s^2] with T_h = m g / 4."""
        return self.mass * self.gravity / 4.0 / self.omega_hover**2


def thrust_total(thrusts: list[float]) -> float:
    """The four rotor thrusts added left to right, ``((T1 + T2) + T3) + T4`` [N], as the compiled kernel
    adds them. Not ``sum()``: from Python 3.12 on it rounds differently (compensated summation), and the
    ground check must take the same branch on both paths and on every Python."""
    return thrusts[0] + thrusts[1] + thrusts[2] + thrusts[3]


def _three(v: Any) -> tuple[float, float, float]:
    t = [float(c) for c in v] if isinstance(v, list | tuple) else [float(v)] * 3
    return t[0], t[1], t[2]


_PARSED: dict[tuple[int, int], tuple[tuple[int, int, int], dict[str, Any]]] = {}


def read_toml_cached(path: str | Path) -> dict[str, Any]:
    """The parsed TOML file at ``path``, parsed again only when the file changed (its size, inode, mtime or
    ctime): a run's set-up reads the same physics and model files every time. The dict is shared: read it,
    never change it (merge into a copy, as :func:`load_nonlinear_params` does)."""
    st = os.stat(path)
    key = (st.st_dev, st.st_ino)  # the file, whatever path reaches it (no resolve(): its look-ups cost more)
    stamp = (st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    hit = _PARSED.get(key)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    if len(_PARSED) > 64:
        _PARSED.clear()
    _PARSED[key] = (stamp, data)
    return data


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def trim_theta0(mass: float, g: float, rho: float, radius: float, sigma: float, a: float, omega_h: float) -> float:
    """Blade pitch that gives T = m g / 4 per rotor in hover: theta0 = 3 (2 C_T / (sigma a) + lambda_h / 2)."""
    ct = mass * g / 4.0 / (rho * math.pi * radius**2 * (omega_h * radius) ** 2)
    lam_h = math.sqrt(ct / 2.0)
    return 3.0 * (2.0 * ct / (sigma * a) + lam_h / 2.0)


def tf_linear_drag(num: tuple[float, ...], den: tuple[float, ...], g: float) -> float:
    """Linear drag c [1/s] that makes an attitude step theta reach the TF's steady speed: c = g / K.

    In steady level flight at tilt theta the vertical loop holds T cos(theta) = m g, so the horizontal
    force m g tan(theta) ~ m g theta balances the drag m c v: v = g theta / c. A TF with DC gain K
    [m/s per rad] and an attitude loop that achieves the commanded angle therefore needs c = g / K
    (pitch (2): K = 0.1119 m/s/deg = 6.41 m/s/rad -> c_x = 1.53 /s; roll (3): 0.2232 m/s/deg -> 0.77 /s).
    """
    k = float(num[-1]) / float(den[-1])
    return g / k


def _linear_drag(
    value: Any, tfs: dict[str, tuple[tuple[float, ...], tuple[float, ...]]], g: float
) -> tuple[float, float]:
    """``linear_c`` of the physics file: "tf" (per axis from the TF DC gains), a number, or [c_x, c_y]."""
    if value == "tf":
        return tf_linear_drag(*tfs["pitch"], g), tf_linear_drag(*tfs["roll"], g)
    if isinstance(value, list | tuple):
        return float(value[0]), float(value[1])
    return float(value), float(value)


def load_nonlinear_params(
    physics_file: str | Path, model_file: str | Path, overrides: dict[str, Any] | None = None
) -> NonlinearParams:
    """Physics from ``physics_file`` (configs/ardrone2_physics.toml), TFs from ``model_file`` (paper.toml).

    ``overrides`` takes the linear plant's option names (gusts, turbulence_std, turbulence_tau,
    position_noise, velocity_noise, attitude_noise); its linear-model-only options (crosscoupling,
    attitude_tau, yaw_tau, c_gamma) are accepted and ignored (listed in ``ignored_options``: here the
    drop and the lags come from physics); ``pole_shift`` other than 0 is an error. A ``physics`` key
    holds a nested dict merged over the physics file (e.g. ``{"drag": {"linear_c": 0.0}}``).
    """
    opts = dict(overrides or {})
    phys = read_toml_cached(physics_file)  # shared: only read (the merge below makes new dicts)
    if "physics" in opts:
        phys = _deep_merge(phys, opts.pop("physics"))
    model = read_toml_cached(model_file)["model"]
    af, ro, dr, fw = phys["airframe"], phys["rotor"], phys["drag"], phys.get("firmware", {})
    m, g, rho = float(af["mass"]), float(af["gravity"]), float(af["rho"])
    R, sig, a = float(ro["radius"]), float(ro["solidity"]), float(ro["lift_slope"])
    om_h = float(ro["omega_hover"])
    th0 = ro.get("theta0", "trim")
    theta0 = trim_theta0(m, g, rho, R, sig, a, om_h) if th0 == "trim" else float(th0)
    omega_max = float(ro.get("omega_max", om_h * math.sqrt(float(ro["thrust_max"]) / (m * g / 4.0))))
    tfs: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {}
    for loop in ("pitch", "roll", "vertical"):
        sc = UNIT_SCALE[str(model[loop]["input_unit"])]
        tfs[loop] = (tuple(float(c) * sc for c in model[loop]["num"]), tuple(float(c) for c in model[loop]["den"]))
    spin = tuple(int(s) for s in ro["spin"])
    linear_c = _linear_drag(dr["linear_c"], tfs, g)
    params = NonlinearParams(
        mass=m,
        inertia=(float(af["inertia"][0]), float(af["inertia"][1]), float(af["inertia"][2])),
        I_xz=float(af.get("I_xz", 0.0)),
        rotor_xy=float(af["rotor_xy"]),
        rotor_h=float(af.get("rotor_h", 0.0)),
        gravity=g,
        rho=rho,
        radius=R,
        solidity=sig,
        lift_slope=a,
        theta0=theta0,
        omega_hover=om_h,
        omega_max=omega_max,
        omega_min=float(ro.get("omega_min", 0.0)),
        torque_ratio=float(ro["torque_ratio"]),
        spin=(spin[0], spin[1], spin[2], spin[3]),
        motor_tau=float(ro["motor_tau"]),
        linear_c=linear_c,
        cd_area=float(dr["cd_area"]),
        translational_lift=bool(ro.get("translational_lift", True)),
        tfs=tfs,
        fw_rate_hz=float(fw.get("rate_hz", 500.0)),
        att_kp=float(fw.get("att_kp", 6.0)),
        rate_kp=float(fw.get("rate_kp", 12.0)),
        yaw_kp=float(fw.get("yaw_kp", 8.0)),
        vz_kp=float(fw.get("vz_kp", 5.0)),
        tilt_max=float(fw.get("tilt_max", 0.52)),
        prefilter_hz=_three(fw.get("prefilter_hz", [12.0, 5.0, 15.0])),
    )
    return apply_nonlinear_options(params, opts)


def apply_nonlinear_options(params: NonlinearParams, opts: dict[str, Any]) -> NonlinearParams:
    """Apply a ``[plant]`` table with the linear plant's option names; unknown keys are errors."""
    kw: dict[str, Any] = {}
    ignored = list(params.ignored_options)
    for key, value in opts.items():
        if key == "gusts":
            kw["gusts"] = tuple(
                Gust(str(gg["axis"]), float(gg["start_s"]), float(gg["length_s"]), float(gg["amplitude"]))
                for gg in value
            )
        elif key in ("turbulence_std", "position_noise", "velocity_noise"):
            v = value if isinstance(value, list | tuple) else [value] * 3
            kw[key] = tuple(float(c) for c in v)
        elif key in ("turbulence_tau", "attitude_noise"):
            kw[key] = float(value)
        elif key == "wind":
            kw[key] = steady_wind(value)
        elif key in LINEAR_ONLY_OPTIONS:
            ignored.append(key)
        elif key == "pole_shift":
            if float(value) != 0.0:
                raise ValueError("plant.pole_shift applies to the linear plant only (the nonlinear one has physics)")
        else:
            raise ValueError(f"unknown plant option {key!r}")
    kw["ignored_options"] = tuple(ignored)
    return replace(params, **kw)


class _RefModel:
    """Reference model G_ref(s) in state space, discretized at the firmware period; gives y, y', ..., y^(k)."""

    D: np.ndarray
    du: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Dh: np.ndarray
    du_h: np.ndarray
    dc_gain: float
    _built: dict[tuple[Any, ...], tuple[Any, ...]] = {}
    """(num, den, n_deriv, wf, dt) -> the matrices (shared by the models built alike: only read, never written)."""

    def __init__(self, num: tuple[float, ...], den: tuple[float, ...], n_deriv: int, wf: float, dt: float) -> None:
        key = (tuple(num), tuple(den), n_deriv, wf, dt)
        hit = self._built.get(key)
        if hit is None:
            self._build(num, den, n_deriv, wf, dt)
            if len(self._built) > 256:
                self._built.clear()
            self._built[key] = (self.D, self.du, self.Ad, self.Bd, self.Dh, self.du_h, self.dc_gain)
        else:
            self.D, self.du, self.Ad, self.Bd, self.Dh, self.du_h, self.dc_gain = hit
        self.x = np.zeros(self.Ad.shape[0])

    def _build(self, num: tuple[float, ...], den: tuple[float, ...], n_deriv: int, wf: float, dt: float) -> None:
        num_a = np.trim_zeros(np.asarray(num, dtype=float), "f")
        den_a = np.asarray(den, dtype=float)
        reldeg = len(den_a) - len(num_a)
        n_extra = max(0, n_deriv - reldeg)
        for _ in range(n_extra):
            num_a = num_a * wf
            den_a = np.polymul(den_a, [1.0, wf])
        A, B, C, _ = tf2ss(num_a, den_a)
        rows = [C[0]]
        for _ in range(n_deriv):
            rows.append(rows[-1] @ A)
        self.D = np.array(rows)  # derivative k = D[k] x, plus ``du`` u for k == relative degree
        self.du = np.zeros(n_deriv + 1)
        r = len(den_a) - len(num_a)
        if r <= n_deriv:
            self.du[r] = float(rows[r - 1] @ B[:, 0])
        Ad, Bd = zoh_discretize(A, B, dt)
        self.Ad, self.Bd = np.ascontiguousarray(Ad), np.ascontiguousarray(Bd[:, 0])  # contiguous for the kernel
        # the firmware holds what ``derivs`` returns over a tick: evaluate it at mid-tick (no half-tick lag)
        Ah, Bh = zoh_discretize(A, B, 0.5 * dt)
        self.Dh = np.ascontiguousarray(self.D @ Ah)
        self.du_h = np.ascontiguousarray(self.D @ Bh[:, 0] + self.du)
        self.dc_gain = float(num_a[-1] / den_a[-1])

    # ndarray.dot: the same BLAS product as ``@``, for half the call's cost on these small matrices
    def derivs(self, u: float) -> list[float]:
        return (self.Dh.dot(self.x) + self.du_h * u).tolist()  # type: ignore[no-any-return]

    def advance(self, u: float) -> None:
        self.x[:] = self.Ad.dot(self.x) + self.Bd * u


_HOVER: dict[tuple[float, ...], tuple[tuple[float, float, float], float]] = {}
"""(omega_hover, radius, theta0, rotor_xy, sigma a, disk area) -> (small-signal damping, hover inflow)."""


class NonlinearPlant:
    """The nonlinear SITL plant. Inputs in SI: theta_in, phi_in [rad], v_z_in [m/s], yaw_rate [rad/s].

    The state is the lists ``s`` (position [m], velocity [m/s], quaternion w, x, y, z, body rates [rad/s]),
    ``omega`` and ``omega_cmd`` (prop speeds and their commands [rad/s]), ``lam`` (inflow ratios) and
    ``thrusts`` [N]. On the compiled path the kernel keeps them in the plant's float buffer between steps:
    the lists are made from it when read (and written back before the next step), not every step.
    """

    s: list[float]
    omega: list[float]
    omega_cmd: list[float]
    lam: list[float]
    thrusts: list[float]

    def __init__(self, params: NonlinearParams, seed: int = 0, compile_later: bool = False) -> None:
        """``compile_later``: a plant of a lockstep run (no wall-clock deadline) built before this process has
        the compiled kernel loaded steps in plain floats until it is due (see
        :data:`sitl.plant.nonlinear_kernel.COMPILE_AFTER_STEPS`), then loads it mid-run; otherwise the kernel is
        loaded now (a paced flight does not stall for it later)."""
        p = self.params = params
        self.rng = np.random.default_rng(seed)
        self._normals: NormalStream | None = None  # the draws of rng (plant_normals)
        self.h = 1.0 / PLANT_RATE_HZ
        self.fw_every = max(1, round(PLANT_RATE_HZ / p.fw_rate_hz))
        a, hh = p.rotor_xy, p.rotor_h
        self.hubs = ((a, a, hh), (a, -a, hh), (-a, -a, hh), (-a, a, hh))  # FL, FR, RR, RL
        self.k_f = p.k_thrust_hover
        self.k_m = p.torque_ratio * self.k_f
        # H = -k_h Omega V_t per body axis [N s / m], so that 4 k_h Omega_h = m c at hover
        self.k_h = (p.mass * p.linear_c[0] / (4.0 * p.omega_hover), p.mass * p.linear_c[1] / (4.0 * p.omega_hover))
        self.disk = p.rho * math.pi * p.radius**2
        self.sa = p.solidity * p.lift_slope
        Ixx, Iyy, Izz = p.inertia
        J = np.array([[Ixx, 0.0, -p.I_xz], [0.0, Iyy, 0.0], [-p.I_xz, 0.0, Izz]])
        self.J = J
        self._Jf = (float(J[0, 0]), float(J[1, 1]), float(J[2, 2]), float(J[0, 2]))
        self.Jinv = tuple(float(v) for v in np.linalg.inv(J).ravel())
        # mixer: [T, Mx, My, Mz] = M [T1..T4]; Mz is the reaction of the drag torques (-spin k_M / k_F)
        Mmix = np.array(
            [[1.0] * 4, [hub[1] for hub in self.hubs], [-hub[0] for hub in self.hubs],
             [-s * p.torque_ratio for s in p.spin]]
        )
        self.mix_inv = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(Mmix))
        self.damping = self._small_signal_damping()
        self.lam = [0.0, 0.0, 0.0, 0.0]
        self.thrusts = [0.0, 0.0, 0.0, 0.0]
        self._substep = _make_substep(self)  # (roll, pitch, vertical) aero damping from the plant
        fw_dt = self.fw_every * self.h
        wf = [2.0 * math.pi * f for f in p.prefilter_hz]
        self.ref = {
            "pitch": _RefModel(p.tfs["pitch"][0], p.tfs["pitch"][1], 4, wf[0], fw_dt),
            "roll": _RefModel(p.tfs["roll"][0], p.tfs["roll"][1], 4, wf[1], fw_dt),
            "vertical": _RefModel(p.tfs["vertical"][0], p.tfs["vertical"][1], 2, wf[2], fw_dt),
        }
        # the compiled kernel's buffer; the reference models' states live in it on both paths
        self._buf, self._lay = _kernel_buffer(self)
        self._truth_view = self._buf[nk.TRUTH:nk.TRUTH + 10]
        self._kernel = _compiled_kernel(due=not compile_later)
        self._want_kernel = self._kernel is None and _kernel_wanted()  # plain-float steps first (see there)
        if self._kernel is not None:
            self._choose_products()
        self.t = 0.0
        self.landed = False
        self.armed = True
        self.wind = [0.0, 0.0, 0.0]
        self.turb = np.zeros(3)
        self._steady = any(c != 0.0 for c in params.wind)
        self._turbulent = any(sd > 0 for sd in params.turbulence_std)
        self._per_dt: dict[float, tuple[int, float, float]] = {}  # dt -> substeps n, h = dt / n, motor-lag decay
        self.reset()

    # ---- rotor aerodynamics ---------------------------------------------------------------------
    def rotor_thrust(self, omega: float, v_n: float, v_t: float, lam: float | None = None, iters: int = 30) -> tuple:
        """Eq. (1) with Glauert's inflow solved by Newton: (thrust [N], lambda')."""
        OR = omega * self.params.radius
        if OR < 1.0:
            return 0.0, 0.0
        mu, lc = v_t / OR, v_n / OR
        k1, th3 = 0.5 * self.sa, self.params.theta0 / 3.0 * (1.0 + 1.5 * mu * mu)
        x = lam if lam is not None else lc + 0.1
        for _ in range(iters):
            sq = math.sqrt(mu * mu + x * x + 1e-12)
            F = 2.0 * (x - lc) * sq - k1 * (th3 - 0.5 * x)
            dF = 2.0 * sq + 2.0 * (x - lc) * x / sq + 0.5 * k1
            x -= F / dF
        ct = k1 * (th3 - 0.5 * x)
        return max(ct, 0.0) * self.disk * OR * OR, x

    def _small_signal_damping(self) -> tuple[float, float, float]:
        """-dT/dV_n at hover per rotor (central difference) -> roll, pitch [N m s] and vertical [N s/m] damping;
        also the hover inflow ``reset`` starts from. Both depend on a few parameters only: computed once per
        process for each set of their values (each is 30 Newton iterations)."""
        p = self.params
        key = (p.omega_hover, p.radius, p.theta0, p.rotor_xy, self.sa, self.disk)
        hit = _HOVER.get(key)
        if hit is None:
            om, dv = p.omega_hover, 1e-4
            dTdV = (self.rotor_thrust(om, dv, 0.0)[0] - self.rotor_thrust(om, -dv, 0.0)[0]) / (2 * dv)
            a = p.rotor_xy
            hit = ((-4.0 * dTdV * a * a, -4.0 * dTdV * a * a, -4.0 * dTdV), self.rotor_thrust(om, 0.0, 0.0)[1])
            if len(_HOVER) > 64:
                _HOVER.clear()
            _HOVER[key] = hit
        self._lam_hover = hit[1]
        return hit[0]

    # ---- interface --------------------------------------------------------------------------------
    def reset(self, position: tuple[float, float, float] = (0.0, 0.0, 0.0), t: float = 0.0, armed: bool = True) -> None:
        """Level at ``position`` [m], at rest, motors at hover speed (``armed``) or stopped."""
        p = self.params
        z = max(0.0, float(position[2]))
        self.s = [float(position[0]), float(position[1]), z, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.t = t
        self.armed = armed
        om = p.omega_hover if armed else 0.0
        self.omega = [om, om, om, om]
        self.omega_cmd = [om, om, om, om]
        lam = self._lam_hover  # rotor_thrust(omega_hover, 0, 0)'s inflow
        self.lam[:] = [lam, lam, lam, lam]
        self.thrusts[:] = [p.mass * p.gravity / 4.0 if armed else 0.0] * 4
        for rm in self.ref.values():
            rm.x[:] = 0.0
        self.turb = np.zeros(3)
        self.wind = [0.0, 0.0, 0.0]
        self._sub = 0
        self.cmd = (0.0, 0.0, 0.0, 0.0)
        self.landed = False
        self._ground()

    def arm(self, on: bool) -> None:
        """Motors on (firmware flying) or off (commanded speed 0, props spin down with the motor lag)."""
        self.armed = on

    # ---- the SITL firmware's plant protocol (sitl.plant.protocol.SitlPlant) -------------------------
    def hold_on_ground(self) -> None:
        """On the ground below the vehicle, at rest, motors stopped, level at its heading (keeps x, y, yaw, t)."""
        x, y = self.s[0], self.s[1]
        _, _, psi = self.euler()
        self.reset((x, y, 0.0), t=self.t, armed=False)
        self.s[6], self.s[7], self.s[8], self.s[9] = math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)

    def clamp_to_ground(self) -> None:
        """Nothing to do: the ground contact is part of every substep (``landed``)."""

    def step(self, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float, dt: float) -> None:
        """Advance the plant by ``dt`` [s] with the command held (zero-order hold), 2 kHz substeps."""
        p = self.params
        per_dt = self._per_dt.get(dt)
        if per_dt is None:
            n = max(1, round(dt * PLANT_RATE_HZ))
            h = dt / n
            per_dt = self._per_dt[dt] = (n, h, math.exp(-h / p.motor_tau))
        n, h, decay = per_dt
        self.cmd = (theta_in, phi_in, v_z_in, yaw_rate)
        # wind: gusts + AR(1) turbulence [m/s], held over dt like the linear plant
        if self._turbulent:
            a = math.exp(-dt / p.turbulence_tau)
            std = np.array(p.turbulence_std)
            self.turb = a * self.turb + std * math.sqrt(1.0 - a * a) * np.array(plant_normals(self).take(3))
            wind: list[float] = self.turb.tolist()  # the same Python floats as float() of each
        else:
            wind = [0.0, 0.0, 0.0]  # what tolist() of the zeros turb stays without turbulence gives
        for gst in p.gusts:
            wind["xyz".index(gst.axis)] += gst.value(self.t)
        if self._steady:  # the steady wind [m/s, world frame]: airspeed in the inflow and drag
            wind = [wind[0] + p.wind[0], wind[1] + p.wind[1], wind[2] + p.wind[2]]
        self.wind = wind
        if self._want_kernel:
            self._kernel = _compiled_kernel(1)
            self._want_kernel = self._kernel is None and _kernel_wanted()
            if self._kernel is not None:
                self._choose_products()
        kernel = self._kernel
        if kernel is not None:
            d = self.__dict__
            if "s" in d or "omega" in d or "omega_cmd" in d or "lam" in d or "thrusts" in d:
                self._to_buffer()  # lists read or set since the last step: they are the state
            self._sub, self.landed = kernel(self._buf, self._lay, n, h, decay, self.fw_every, self._sub, self.armed,
                                            self.landed, theta_in, phi_in, v_z_in, yaw_rate,
                                            wind[0], wind[1], wind[2])
            self.t += dt
            return
        substep = self._substep
        fw_every = self.fw_every
        for _ in range(n):
            if self._sub % fw_every == 0:
                self._firmware()
            self._sub += 1
            om0 = self.omega
            oc = self.omega_cmd
            om1 = [oc[0] + (om0[0] - oc[0]) * decay, oc[1] + (om0[1] - oc[1]) * decay,
                   oc[2] + (om0[2] - oc[2]) * decay, oc[3] + (om0[3] - oc[3]) * decay]
            self.s = substep(self.s, om0, om1, h, wind)
            self.omega = om1
            if self.s[2] <= 0.0 or self.landed:
                self._ground()
        self.t += dt

    def _choose_products(self) -> None:
        """Per reference model, whether the kernel computes its product itself (rounded as this machine's BLAS,
        :func:`sitl.plant.nonlinear_kernel.blas_order_holds`) or calls the BLAS."""
        lay = self._lay
        for i in range(3):
            n, k = int(lay[8 * i + 1]), int(lay[8 * i + 3])
            lay[8 * i + 7] = 1 if nk.blas_order_holds((k + n, n)) else 0

    def _to_buffer(self) -> None:
        """Move the state lists into the kernel's buffer (the compiled path keeps the state there)."""
        d = self.__dict__
        buf = self._buf
        for name, o, k in _MIRRORED:
            v = d.pop(name, None)
            if v is not None:
                buf[o:o + k] = v

    def __getattr__(self, name: str) -> Any:
        """Only called for a missing attribute: on the compiled path, a state list made from the buffer when
        read (all of them, kept until the next step writes them back, so changes to them count)."""
        d = self.__dict__
        if name not in ("s", "omega", "omega_cmd", "lam", "thrusts") or "_buf" not in d:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        w = d["_buf"][:nk.THR + 4].tolist()
        for nm, o, k in _MIRRORED:
            if nm not in d:
                d[nm] = w[o:o + k]
        return d[name]

    def truth(self) -> PlantState:
        return truth_of(self.truth_values())

    def truth_values(self) -> list[float]:
        """:meth:`truth` as one flat list (the layout of ``sitl.plant.linear.LinearPlant.truth_values``): the
        same floats, without the tuples and the dataclass."""
        d = self.__dict__
        if self._kernel is not None and "s" not in d and "thrusts" not in d:  # the kernel's truth of its step
            v = self._truth_view.tolist()
            w = self.wind
            return [self.t, *v, w[0], w[1], w[2]]
        s = self.s
        phi_b, theta_b, psi = self.euler()
        R22 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])
        p = self.params
        ttot = thrust_total(self.thrusts)
        kz = self.ref["vertical"].dc_gain
        gamma = -ttot * (1.0 - R22) / ((p.mass * p.vz_kp + self.damping[2]) * kz)
        w = self.wind
        return [self.t, s[0], s[1], s[2], s[3], s[4], s[5], -phi_b, theta_b, psi, gamma, w[0], w[1], w[2]]

    def measure_and_truth_values(self) -> tuple[list[float], list[float]]:
        """``(measure(), truth())`` as flat lists with the truth computed once: the same numbers and the same
        noise draws (what ``inproc://`` and the lockstep SITL read each step)."""
        tr = self.truth_values()
        return add_measurement_noise_values(tr, self.params, plant_normals(self)), tr

    def measure(self) -> PlantState:
        """The truth plus white measurement noise (seeded), exactly as the linear plant draws it."""
        return add_measurement_noise(self.truth(), self.params, plant_normals(self))

    def measure_and_truth(self) -> tuple[PlantState, PlantState]:
        """``(measure(), truth())`` with the truth computed once."""
        tr = self.truth()
        return add_measurement_noise(tr, self.params, plant_normals(self)), tr

    # ---- helpers ------------------------------------------------------------------------------
    def euler(self) -> tuple[float, float, float]:
        """ZYX Euler angles of the body (FLU) attitude: (phi_b, theta_b, psi) [rad]."""
        _, _, _, _, _, _, w, x, y, z, _, _, _ = self.s
        return unit_quaternion_to_euler(w, x, y, z)

    @property
    def body_rates(self) -> tuple[float, float, float]:
        return self.s[10], self.s[11], self.s[12]

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return self.s[6], self.s[7], self.s[8], self.s[9]

    def _ground(self) -> None:
        s = self.s
        if s[2] > 0.0:
            self.landed = False
            return
        s[2] = 0.0
        if s[5] < 0.0:
            s[5] = 0.0
        R22 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])
        if thrust_total(self.thrusts) * R22 < self.params.mass * self.params.gravity:
            self.landed = True
            _, _, psi = self.euler()
            s[3] = s[4] = s[5] = 0.0
            s[10] = s[11] = s[12] = 0.0
            s[6], s[7], s[8], s[9] = math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)
        else:
            self.landed = False

    def _firmware(self) -> None:
        """One tick of the emulated inner loop: reference models -> attitude/thrust -> 4 prop speeds."""
        p = self.params
        if not self.armed:
            self.omega_cmd = [0.0, 0.0, 0.0, 0.0]
            return
        theta_in, phi_in, v_z_in, yaw_rate = self.cmd
        g, tau = p.gravity, p.motor_tau
        cx, cy = p.linear_c
        vx = self.ref["pitch"].derivs(theta_in)
        vy = self.ref["roll"].derivs(phi_in)
        vz = self.ref["vertical"].derivs(v_z_in)
        for name, u in (("pitch", theta_in), ("roll", phi_in), ("vertical", v_z_in)):
            self.ref[name].advance(u)
        phi_b, theta_b, _ = self.euler()
        s = self.s
        pr, qr, rr = s[10], s[11], s[12]
        Ixx, Iyy, Izz = p.inertia
        Dp, Dq, Dz = self.damping
        kr, ka = p.rate_kp, p.att_kp
        # desired pitch from v_x: theta_d = (v' + c v) / g and derivatives up to the third
        th = [(vx[k + 1] + cx * vx[k]) / g for k in range(4)]
        ph = [-(vy[k + 1] + cy * vy[k]) / g for k in range(4)]  # body roll phi_b = -phi
        if abs(th[0]) > p.tilt_max:
            th = [math.copysign(p.tilt_max, th[0]), 0.0, 0.0, 0.0]
        if abs(ph[0]) > p.tilt_max:
            ph = [math.copysign(p.tilt_max, ph[0]), 0.0, 0.0, 0.0]
        # torque = (1 + tau s)(J theta_d'' + D theta_d') + J (kr ka e + kr e')
        My = (Iyy * (th[2] + tau * th[3]) + Dq * (th[1] + tau * th[2])
              + Iyy * kr * (ka * (th[0] - theta_b) + th[1] - qr))
        Mx = (Ixx * (ph[2] + tau * ph[3]) + Dp * (ph[1] + tau * ph[2])
              + Ixx * kr * (ka * (ph[0] - phi_b) + ph[1] - pr))
        Mz = Izz * p.yaw_kp * (yaw_rate - rr)
        m = p.mass
        T = m * g + m * (vz[1] + tau * vz[2]) + Dz * (vz[0] + tau * vz[1]) + m * p.vz_kp * (vz[0] - s[5])
        mi = self.mix_inv
        kf, om_min, om_max = self.k_f, p.omega_min, p.omega_max
        cmd = []
        for i in range(4):
            r = mi[i]
            ti = r[0] * T + r[1] * Mx + r[2] * My + r[3] * Mz
            om = math.sqrt(ti / kf) if ti > 0.0 else 0.0
            cmd.append(min(om_max, max(om_min, om)))
        self.omega_cmd = cmd


def _kernel_wanted() -> bool:
    return nk.wanted()


def _compiled_kernel(steps: int = 0, due: bool = False) -> Any:
    """The compiled substep loop, or None (plain-float path: numba off or missing, or not yet ``due``:
    ``steps`` plain-float steps more counted toward the process's first)."""
    return nk.compiled_advance() if due else nk.advance_when_due(steps)


def _kernel_buffer(plant: NonlinearPlant) -> tuple[np.ndarray, np.ndarray]:
    """The float buffer and int layout of :mod:`sitl.plant.nonlinear_kernel` for ``plant``: constants, tables
    and the reference models' matrices filled in; each reference model's state ``x`` becomes a view of it."""
    p = plant.params
    models = (plant.ref["pitch"], plant.ref["roll"], plant.ref["vertical"])
    size = nk.FIXED
    lay: list[int] = []
    for rm in models:
        k, n = rm.Dh.shape
        xo = size
        mo = xo + n
        do = mo + (k + n) * n
        bo = do + k
        yo = bo + n
        size = yo + k + n
        lay += [xo, n, mo, k, do, bo, yo, 0]
    buf = np.zeros(size)
    kc = buf[nk.KC:nk.KC + nk.N_CONST]
    kc[nk.M], kc[nk.G], kc[nk.RR] = p.mass, p.gravity, p.radius
    kc[nk.K1], kc[nk.TH0] = 0.5 * plant.sa, p.theta0 / 3.0
    kc[nk.K1H] = 0.5 * kc[nk.K1]
    kc[nk.KHX], kc[nk.KHY] = plant.k_h
    kc[nk.DISK] = plant.disk
    kc[nk.ETL] = 1.0 if p.translational_lift else 0.0
    kc[nk.CQ] = 0.5 * p.rho * p.cd_area / p.mass
    kc[nk.JXX:nk.JXZ + 1] = plant._Jf
    kc[nk.JI:nk.JI + 9] = plant.Jinv
    kc[nk.TAU] = p.motor_tau
    kc[nk.CX], kc[nk.CY] = p.linear_c
    kc[nk.IXX], kc[nk.IYY], kc[nk.IZZ] = p.inertia
    kc[nk.DP], kc[nk.DQ], kc[nk.DZ] = plant.damping
    kc[nk.KR], kc[nk.KA], kc[nk.YAWKP], kc[nk.VZKP] = p.rate_kp, p.att_kp, p.yaw_kp, p.vz_kp
    kc[nk.TILT], kc[nk.KF], kc[nk.OMMIN], kc[nk.OMMAX] = p.tilt_max, plant.k_f, p.omega_min, p.omega_max
    kc[nk.GDEN] = (p.mass * p.vz_kp + plant.damping[2]) * plant.ref["vertical"].dc_gain  # as truth_values
    buf[nk.ROT:nk.ROT + 16] = [c for i, hub in enumerate(plant.hubs) for c in (*hub, p.spin[i] * plant.k_m)]
    buf[nk.MIX:nk.MIX + 16] = [c for row in plant.mix_inv for c in row]
    for i, rm in enumerate(models):
        xo, n, mo, k, do, bo, _, _ = lay[8 * i:8 * i + 8]
        buf[xo:xo + n] = rm.x
        rm.x = buf[xo:xo + n]
        buf[mo:mo + k * n] = rm.Dh.ravel()
        buf[mo + k * n:do] = rm.Ad.ravel()
        buf[do:do + k] = rm.du_h
        buf[bo:bo + n] = rm.Bd
    return buf, np.array(lay, dtype=np.int64)


def kernel_tables(plant: NonlinearPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(kc, rot, mix)`` of :mod:`sitl.plant.nonlinear_kernel` for ``plant``: views of its kernel buffer."""
    buf = plant._buf
    return (buf[nk.KC:nk.KC + nk.N_CONST], buf[nk.ROT:nk.ROT + 16].reshape(4, 4),
            buf[nk.MIX:nk.MIX + 16].reshape(4, 4))


def _make_substep(plant: NonlinearPlant) -> Any:
    """Build the Heun substep as a closure over plain-float constants (no attribute look-ups inside)."""
    p = plant.params
    m, g = p.mass, p.gravity
    Rr, k1, th0 = p.radius, 0.5 * plant.sa, p.theta0 / 3.0
    k1h = 0.5 * k1
    (khx, khy), disk = plant.k_h, plant.disk
    rotors = tuple((hub[0], hub[1], hub[2], p.spin[i] * plant.k_m) for i, hub in enumerate(plant.hubs))
    etl = 1.0 if p.translational_lift else 0.0
    cq = 0.5 * p.rho * p.cd_area / m
    Jxx, Jyy, Jzz, Jxz = plant._Jf
    J0, J1, J2, J3, J4, J5, J6, J7, J8 = plant.Jinv
    lam = plant.lam  # warm-started inflow, updated in place
    thr = plant.thrusts
    sqrt = math.sqrt

    def deriv(s: Any, om: list[float], wd: list[float], newton: bool) -> tuple[float, ...]:
        _, _, _, vx, vy, vz, w, x, y, z, pr, qr, rr = s
        R00 = 1.0 - 2.0 * (y * y + z * z)
        R01 = 2.0 * (x * y - w * z)
        R02 = 2.0 * (x * z + w * y)
        R10 = 2.0 * (x * y + w * z)
        R11 = 1.0 - 2.0 * (x * x + z * z)
        R12 = 2.0 * (y * z - w * x)
        R20 = 2.0 * (x * z - w * y)
        R21 = 2.0 * (y * z + w * x)
        R22 = 1.0 - 2.0 * (x * x + y * y)
        ax, ay, az = vx - wd[0], vy - wd[1], vz - wd[2]
        ubx = R00 * ax + R10 * ay + R20 * az
        uby = R01 * ax + R11 * ay + R21 * az
        ubz = R02 * ax + R12 * ay + R22 * az
        Fx = Fy = Fz = Mx = My = Mz = 0.0
        i = 0
        for hx, hy, hz, skm in rotors:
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
                    sq = sqrt(mu2 + lp * lp + 1e-12)
                    d = lp - lc
                    lp -= (2.0 * d * sq - k1 * th3 + k1h * lp) / (2.0 * sq + 2.0 * d * lp / sq + k1h)
                    lam[i] = lp
                T = k1 * (th3 - 0.5 * lp) * disk * OR * OR
                if T < 0.0:
                    T = 0.0
                Hx, Hy = -khx * o * ux, -khy * o * uy
                Fx += Hx
                Fy += Hy
                Fz += T
                Mx += hy * T - hz * Hy
                My += hz * Hx - hx * T
                Mz += hx * Hy - hy * Hx - skm * o * o
            else:
                T = 0.0
            thr[i] = T
            i += 1
        dq = -cq * sqrt(ax * ax + ay * ay + az * az)
        hxa = Jxx * pr + Jxz * rr
        hya = Jyy * qr
        hza = Jxz * pr + Jzz * rr
        ex = Mx - (qr * hza - rr * hya)
        ey = My - (rr * hxa - pr * hza)
        ez = Mz - (pr * hya - qr * hxa)
        return (
            vx, vy, vz,
            (R00 * Fx + R01 * Fy + R02 * Fz) / m + dq * ax,
            (R10 * Fx + R11 * Fy + R12 * Fz) / m + dq * ay,
            (R20 * Fx + R21 * Fy + R22 * Fz) / m + dq * az - g,
            0.5 * (-x * pr - y * qr - z * rr),
            0.5 * (w * pr + y * rr - z * qr),
            0.5 * (w * qr + z * pr - x * rr),
            0.5 * (w * rr + x * qr - y * pr),
            J0 * ex + J1 * ey + J2 * ez,
            J3 * ex + J4 * ey + J5 * ez,
            J6 * ex + J7 * ey + J8 * ez,
        )

    def substep(s: list[float], om0: list[float], om1: list[float], h: float, wd: list[float]) -> list[float]:
        """Heun: k1 = f(s, om0); k2 = f(s + h k1, om1); s + h/2 (k1 + k2); quaternion renormalized."""
        s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12 = s
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = deriv(s, om0, wd, True)
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = deriv(
            (s0 + h * a0, s1 + h * a1, s2 + h * a2, s3 + h * a3, s4 + h * a4, s5 + h * a5, s6 + h * a6,
             s7 + h * a7, s8 + h * a8, s9 + h * a9, s10 + h * a10, s11 + h * a11, s12 + h * a12),
            om1, wd, False)
        hh = 0.5 * h
        w = s6 + hh * (a6 + b6)
        x = s7 + hh * (a7 + b7)
        y = s8 + hh * (a8 + b8)
        z = s9 + hh * (a9 + b9)
        qn = 1.0 / sqrt(w * w + x * x + y * y + z * z)
        return [s0 + hh * (a0 + b0), s1 + hh * (a1 + b1), s2 + hh * (a2 + b2), s3 + hh * (a3 + b3),
                s4 + hh * (a4 + b4), s5 + hh * (a5 + b5), w * qn, x * qn, y * qn, z * qn,
                s10 + hh * (a10 + b10), s11 + hh * (a11 + b11), s12 + hh * (a12 + b12)]

    return substep
