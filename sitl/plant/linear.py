"""Linear SITL plant: the paper's identified TFs (2)-(4) plus what the controller does not know.

Per axis the inner-loop reference drives a velocity TF; position is its integral. The TFs take
theta_in/phi_in in degrees and v_z_in in m/s (see ``flightctl.model.tf`` for why); commands arrive
in SI (rad, m/s) and are converted here with the unit named in the config. The velocity TFs act in
the body-yaw frame and are rotated into the world frame by the yaw angle.

Unknown to the controller:

* **Cross-coupling altitude drop** gamma (Fig. 3, 7): tilting by (theta, phi) tilts the thrust
  vector, so its vertical component falls by the factor cos(theta) cos(phi). The AR.Drone's
  vertical-speed loop sees that as a loss of climb acceleration g (1 - cos theta cos phi), which
  it only partly rejects. Referred to the v_z_in input it is
  ``gamma = -c_gamma (1 - cos theta cos phi)`` [m/s] with ``c_gamma = g / (omega_z K_z)``: omega_z
  ~ 5 rad/s the bandwidth and K_z = 0.614 the DC gain of (4), so c_gamma ~ 3.2 m/s. theta, phi are
  the *achieved* attitudes: first-order lags (``attitude_tau``) of the commands.
* **Wind** d_1..d_3 at the plant input, each expressed as the wind speed [m/s] it adds in steady
  state (divided by the DC gain of its TF): 1-cosine discrete gusts and Dryden-like first-order
  turbulence (AR(1) of seeded white noise), and a steady wind ``wind`` = (wx, wy, wz) [m/s] in the
  world (paper) frame, rotated into the body-yaw frame of the velocity TFs.
* **Perturbed dynamics**: each pole pair's natural frequency and damping scaled by (1 + shift),
  real poles by (1 + shift), numerators kept (Sec. IV-C, +-20 %).
* **Measurement noise**: white Gaussian noise on the measured position, velocity, attitude.

Everything random comes from one ``numpy.random.Generator`` seeded at construction.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from sitl.integrators import tf2ss, zoh_discretize

AXES = ("x", "y", "z")
LOOP_OF_AXIS = {"x": "pitch", "y": "roll", "z": "vertical"}
UNIT_SCALE = {"deg": 180.0 / math.pi, "rad": 1.0, "m/s": 1.0}  # model units per SI unit


@dataclass(frozen=True, slots=True)
class Gust:
    """A 1-cosine gust on one axis: peak ``amplitude`` [m/s] over ``length_s`` from ``start_s``."""

    axis: str
    start_s: float
    length_s: float
    amplitude: float

    def value(self, t: float) -> float:
        if t < self.start_s or t > self.start_s + self.length_s:
            return 0.0
        return 0.5 * self.amplitude * (1.0 - math.cos(2.0 * math.pi * (t - self.start_s) / self.length_s))


@dataclass(frozen=True, slots=True)
class LinearPlantParams:
    """Everything the linear plant needs; TFs as (num, den) highest power first."""

    tfs: dict[str, tuple[tuple[float, ...], tuple[float, ...]]]
    units: dict[str, str]
    attitude_tau: float = 0.1  # [s] achieved attitude lag behind theta_in / phi_in
    yaw_tau: float = 0.1  # [s] yaw-rate lag
    crosscoupling: bool = True
    c_gamma: float = 3.2  # [m/s] see module docstring
    pole_shift: float = 0.0  # relative shift of the poles (Sec. IV-C)
    pole_shift_axes: tuple[str, ...] = ("x", "y", "z")  # which TFs it shifts; the paper: attitude loops x, y
    gusts: tuple[Gust, ...] = ()
    turbulence_std: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s] per axis
    turbulence_tau: float = 1.0  # [s] correlation time of the turbulence
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s] steady wind, world (paper) frame
    position_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] std
    velocity_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s] std
    attitude_noise: float = 0.0  # [rad] std
    extra: dict[str, Any] = field(default_factory=dict)


def load_params(model_file: str | Path, overrides: dict[str, Any] | None = None) -> LinearPlantParams:
    """Read the TFs from a paper.toml-style file and apply plant option overrides (a dict)."""
    with Path(model_file).open("rb") as fh:
        data = tomllib.load(fh)
    return params_from_data(data, overrides)


def params_from_data(data: dict[str, Any], overrides: dict[str, Any] | None = None) -> LinearPlantParams:
    """The same from already-parsed TOML data (a ``[model]`` table as in paper.toml)."""
    model = data["model"]
    tfs = {}
    units = {}
    for axis in AXES:
        loop = model[LOOP_OF_AXIS[axis]]
        tfs[axis] = (tuple(float(c) for c in loop["num"]), tuple(float(c) for c in loop["den"]))
        units[axis] = str(loop["input_unit"])
    params = LinearPlantParams(tfs=tfs, units=units)
    return apply_options(params, overrides or {})


PLANT_OPTIONS = ("crosscoupling", "c_gamma", "attitude_tau", "yaw_tau", "pole_shift", "pole_shift_axes",
                 "turbulence_std", "turbulence_tau", "position_noise", "velocity_noise", "attitude_noise", "gusts",
                 "wind")
"""The keys of a ``[plant]`` table (:func:`apply_options`; the 6-DOF plant takes the same names)."""


def apply_options(params: LinearPlantParams, opts: dict[str, Any]) -> LinearPlantParams:
    """Apply a ``[plant]`` table (scenario or sitl.toml) to the params; unknown keys are errors."""
    kw: dict[str, Any] = {}
    for key, value in opts.items():
        if key == "gusts":
            kw["gusts"] = tuple(
                Gust(str(g["axis"]), float(g["start_s"]), float(g["length_s"]), float(g["amplitude"]))
                for g in value
            )
        elif key in ("turbulence_std", "position_noise", "velocity_noise"):
            v = value if isinstance(value, list) else [value] * 3
            kw[key] = tuple(float(c) for c in v)
        elif key == "wind":
            kw[key] = steady_wind(value)
        elif key in ("attitude_tau", "yaw_tau", "c_gamma", "pole_shift", "turbulence_tau", "attitude_noise"):
            kw[key] = float(value)
        elif key == "crosscoupling":
            kw[key] = bool(value)
        elif key == "pole_shift_axes":
            axes = tuple(str(a) for a in (value if isinstance(value, list) else [value]))
            if not set(axes) <= set(AXES):
                raise ValueError(f"plant.pole_shift_axes {list(axes)} must be a subset of {list(AXES)}")
            kw[key] = axes
        else:
            raise ValueError(f"unknown plant option {key!r}")
    if "pole_shift" in kw and not -0.9 < kw["pole_shift"] < 5.0:
        raise ValueError(f"plant.pole_shift {kw['pole_shift']} outside (-0.9, 5)")
    return replace(params, **kw)


def steady_wind(value: Any) -> tuple[float, float, float]:
    """``plant.wind`` = [wx, wy, wz] [m/s] (paper frame: x forward, y left, z up) as a checked tuple."""
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ValueError(f"plant.wind {value!r} must be [wx, wy, wz] in m/s")
    w = tuple(float(c) for c in value)
    if not all(math.isfinite(c) and abs(c) <= 30.0 for c in w):
        raise ValueError(f"plant.wind {list(w)} must be finite, each |w| <= 30 m/s")
    return (w[0], w[1], w[2])


def shift_poles(den: tuple[float, ...], shift: float) -> tuple[float, ...]:
    """Scale natural frequency and damping of every pole pair (and real poles) by 1 + shift. A pair whose damping
    reaches 1 or more becomes the two real poles of that damping and natural frequency."""
    if shift == 0.0:
        return den
    roots = np.roots(den)
    new: list[complex] = []
    done = np.zeros(len(roots), dtype=bool)
    for i, r in enumerate(roots):
        if done[i]:
            continue
        done[i] = True
        if abs(r.imag) < 1e-12:
            new.append(r.real * (1.0 + shift))
            continue
        j = int(np.argmin(np.abs(roots - np.conj(r)) + done * 1e9))
        done[j] = True
        wn = abs(r) * (1.0 + shift)
        zeta = -r.real / abs(r) * (1.0 + shift)
        if zeta >= 1.0:  # over-damped: -zeta wn -+ wn sqrt(zeta^2 - 1)
            d = wn * math.sqrt(zeta * zeta - 1.0)
            new.extend([-zeta * wn - d, -zeta * wn + d])
            continue
        re = -zeta * wn
        im = wn * math.sqrt(1.0 - zeta * zeta)
        new.extend([complex(re, im), complex(re, -im)])
    poly = np.real(np.poly(new)) * den[0]
    return tuple(float(c) for c in poly)


@dataclass(frozen=True, slots=True)
class PlantState:
    """Plant output at time ``t`` [s]: world-frame position [m], velocity [m/s], attitude [rad]."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    attitude: tuple[float, float, float]  # (phi, theta, psi)
    gamma: float = 0.0  # [m/s] cross-coupling at the v_z_in input
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _plant_state_builder() -> Any:
    """``PlantState(t, position, velocity, attitude, gamma, wind)``, the same value built by setting its slots
    (what the dataclass ``__init__`` does, without its per-field ``object.__setattr__`` look-ups): the truth of
    every step is one."""
    names = ("t", "position", "velocity", "attitude", "gamma", "wind")
    if tuple(f.name for f in fields(PlantState)) != names or PlantState.__slots__ != names:
        return PlantState  # the class changed shape: its own constructor
    new = object.__new__
    s_t, s_pos, s_vel, s_att, s_gamma, s_wind = (PlantState.__dict__[n].__set__ for n in names)

    def build(t: float, position: tuple[float, float, float], velocity: tuple[float, float, float],
              attitude: tuple[float, float, float], gamma: float, wind: tuple[float, float, float]) -> PlantState:
        o: PlantState = new(PlantState)
        s_t(o, t)
        s_pos(o, position)
        s_vel(o, velocity)
        s_att(o, attitude)
        s_gamma(o, gamma)
        s_wind(o, wind)
        return o

    return build


plant_state = _plant_state_builder()
"""Build a :class:`PlantState` from all six fields, positionally (the plants' and links' per-step truths)."""


def truth_of(v: list[float]) -> PlantState:
    """The :class:`PlantState` of a flat truth list (:meth:`LinearPlant.truth_values`' layout: t, position,
    velocity, attitude, gamma, wind)."""
    return plant_state(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), v[10], (v[11], v[12], v[13]))


class NormalStream:
    """The standard normal draws of one ``numpy.random.Generator``, in order, taken from a buffer refilled
    :attr:`BLOCK` at a time: ``take(k)`` returns the very numbers ``rng.standard_normal(k)`` would (the
    generator's normals do not depend on how many are drawn per call), for a fraction of a call's cost.
    Every draw of a plant goes through its stream (:meth:`LinearPlant.normals`), so the order is kept; the
    generator itself runs up to a block ahead."""

    BLOCK = 240
    __slots__ = ("rng", "_buf", "_i")

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._buf: list[float] = []
        self._i = 0

    def take(self, k: int) -> list[float]:
        """The next ``k`` (<= :attr:`BLOCK`) standard normals."""
        i = self._i
        j = i + k
        buf = self._buf
        if j > len(buf):
            buf = self._buf = buf[i:] + self.rng.standard_normal(self.BLOCK).tolist()
            i, j = 0, k
        self._i = j
        return buf[i:j]


def plant_normals(plant: Any) -> NormalStream:
    """``plant``'s :class:`NormalStream` of its ``rng`` (a new one when ``rng`` was replaced, e.g. reseeded)."""
    s: NormalStream | None = getattr(plant, "_normals", None)
    if s is None or s.rng is not plant.rng:
        s = plant._normals = NormalStream(plant.rng)
    return s


def add_measurement_noise(tr: PlantState, p: Any, rng: np.random.Generator | NormalStream) -> PlantState:
    """White Gaussian noise on position, velocity and attitude, with the std of ``p`` (any plant's
    params with ``position_noise``, ``velocity_noise``, ``attitude_noise``). The draws are made in
    the same order whatever the stds (position, velocity, then attitude when its std is > 0), so the
    same seed gives the same numbers on every plant/link. (:func:`add_measurement_noise_values` on the
    state's values.)"""
    m = add_measurement_noise_values([tr.t, *tr.position, *tr.velocity, *tr.attitude], p, rng)
    return plant_state(tr.t, (m[1], m[2], m[3]), (m[4], m[5], m[6]), (m[7], m[8], m[9]), tr.gamma, tr.wind)


def add_measurement_noise_values(tr: list[float], p: Any, rng: np.random.Generator | NormalStream) -> list[float]:
    """The measurement noise on flat values: ``tr`` = (t, x, y, z, vx, vy, vz, phi, theta, psi, ...)
    [s, m, m/s, rad] (a :meth:`LinearPlant.truth_values` list; items past psi are ignored) -> the measured
    (t, x, y, z, vx, vy, vz, phi, theta, psi); draws as :func:`add_measurement_noise` says."""
    n = 9 if p.attitude_noise > 0 else 6
    z = rng.take(n) if isinstance(rng, NormalStream) else rng.standard_normal(n).tolist()
    sp, sv, sa = p.position_noise, p.velocity_noise, p.attitude_noise
    if len(z) == 9:
        a0, a1, a2 = tr[7] + sa * z[6], tr[8] + sa * z[7], tr[9] + sa * z[8]
    else:  # + 0.0 as the zero noise it replaces: -0.0 becomes 0.0, so the numbers stay the same
        a0, a1, a2 = tr[7] + 0.0, tr[8] + 0.0, tr[9] + 0.0
    return [tr[0], tr[1] + sp[0] * z[0], tr[2] + sp[1] * z[1], tr[3] + sp[2] * z[2],
            tr[4] + sv[0] * z[3], tr[5] + sv[1] * z[4], tr[6] + sv[2] * z[5], a0, a1, a2]


class _Axis:
    """One axis: velocity TF states w (body frame) and the position increment map."""

    def __init__(self, num: tuple[float, ...], den: tuple[float, ...], unit_scale: float,
                 wu: np.ndarray | None = None) -> None:
        A, B, C, _ = tf2ss(np.array(num), np.array(den))
        n = A.shape[0]
        self.Ac = np.zeros((n + 1, n + 1))
        self.Ac[0, 1:] = C[0]
        self.Ac[1:, 1:] = A
        self.Bc = np.zeros((n + 1, 1))
        self.Bc[1:, 0] = B[:, 0]
        self.Cv = C[0].copy()
        self.n = n
        self.scale = unit_scale
        self.dc_gain = float(num[-1] / den[-1])
        # [w; u]: the TF states and, in the last slot, the held input (a view into the plant's stacked
        # buffer when given, so that the plant can step all axes in one matvec)
        self._wu = np.zeros(n + 1) if wu is None else wu
        self._cache: dict[float, np.ndarray] = {}
        self._key = (tuple(num), tuple(den))  # what Ac and Bc are made of (the process-wide transition cache's key)

    @property
    def w(self) -> np.ndarray:
        """The TF states (a view; assign to set them)."""
        return self._wu[: self.n]

    @w.setter
    def w(self, value: np.ndarray) -> None:
        self._wu[: self.n] = value

    def transition(self, dt: float) -> np.ndarray:
        """[dp; w+] = M [w; u]: the ZOH of [position increment; w] from a zero increment over ``dt``."""
        M = self._cache.get(dt)
        if M is None:
            key = (self._key, dt)
            M = _TRANSITIONS.get(key)
            if M is None:  # a matrix exponential: once per TF and dt in a process (a campaign builds many plants)
                Ad, Bd = zoh_discretize(self.Ac, self.Bc, dt)
                M = np.hstack([Ad[:, 1:], Bd])
                M.flags.writeable = False  # shared by every plant of this TF
                if len(_TRANSITIONS) >= 256:
                    _TRANSITIONS.clear()
                _TRANSITIONS[key] = M
            self._cache[dt] = M
        return M


_TRANSITIONS: dict[tuple[tuple[tuple[float, ...], tuple[float, ...]], float], np.ndarray] = {}
"""(num, den), dt -> the transition of :meth:`_Axis.transition`, for every plant of the process."""
_STACKED: dict[tuple[tuple[Any, ...], float], np.ndarray] = {}
"""The axes' keys, dt -> :meth:`LinearPlant._transition`, for every plant of the process."""


class LinearPlant:
    """The linear SITL plant. Inputs in SI: theta_in, phi_in [rad], v_z_in [m/s], yaw_rate [rad/s]."""

    def __init__(self, params: LinearPlantParams, seed: int = 0) -> None:
        self.params = params
        self.rng = np.random.default_rng(seed)
        self._normals: NormalStream | None = None  # the draws of rng (plant_normals)
        dens = {a: shift_poles(params.tfs[a][1], params.pole_shift if a in params.pole_shift_axes else 0.0)
                for a in AXES}
        # the axes' [w; u] buffers side by side in one array: step() advances all three in one matvec
        sizes = [len(dens[a]) for a in AXES]  # n + 1 per axis (n = the TF order)
        self._wu = np.zeros(sum(sizes))
        offs = np.cumsum([0, *sizes]).tolist()
        self.axes = {
            a: _Axis(params.tfs[a][0], dens[a], UNIT_SCALE[params.units[a]], self._wu[offs[i]:offs[i + 1]])
            for i, a in enumerate(AXES)
        }
        for i, a in enumerate(AXES):
            if self.axes[a].n + 1 != sizes[i]:
                raise ValueError(f"axis {a}: TF order {self.axes[a].n} != len(den) - 1")
        self._offs = offs
        self._u_slots = [offs[i + 1] - 1 for i in range(3)]  # where each axis holds u (and gets dp back)
        self._stacked: dict[float, np.ndarray] = {}
        self._Cv = np.zeros((3, len(self._wu)))  # body velocities of the three axes from the buffer
        for i, a in enumerate(AXES):
            self._Cv[i, offs[i]:offs[i + 1] - 1] = self.axes[a].Cv
        self.t = 0.0
        self.position = np.zeros(3)
        self.theta = 0.0
        self.phi = 0.0
        self.psi = 0.0
        self.yaw_rate = 0.0
        self.gamma = 0.0
        self.turb = np.zeros(3)
        self.wind = np.zeros(3)
        self._turbulent = any(v > 0 for v in params.turbulence_std)
        self._steady = any(c != 0.0 for c in params.wind)  # a steady wind (world frame) to add
        # dt -> (attitude lag factor, yaw-rate lag factor, stacked transition)
        self._per_dt: dict[float, tuple[float, float, np.ndarray]] = {}
        self._axes_xyz = (self.axes["x"], self.axes["y"], self.axes["z"])

    def reset(self, position: tuple[float, float, float] = (0.0, 0.0, 0.0), t: float = 0.0) -> None:
        self.position = np.array(position, dtype=float)
        for ax in self.axes.values():
            ax.w = np.zeros(ax.n)
        self.t = t
        self.theta = self.phi = self.psi = self.yaw_rate = self.gamma = 0.0
        self.turb = np.zeros(3)
        self.wind = np.zeros(3)

    def step(self, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float, dt: float) -> None:
        """Advance the plant by ``dt`` [s] with the command held (zero-order hold)."""
        p = self.params
        per_dt = self._per_dt.get(dt)
        if per_dt is None:  # what depends on dt only: the lag factors and the stacked transition
            per_dt = self._per_dt[dt] = (math.exp(-dt / p.attitude_tau) if p.attitude_tau > 0 else 0.0,
                                         math.exp(-dt / p.yaw_tau) if p.yaw_tau > 0 else 0.0, self._transition(dt))
        a_att, a_yaw, M = per_dt
        # the same operations as ever, on locals: each attribute of self is read once and written once
        theta = self.theta = a_att * self.theta + (1.0 - a_att) * theta_in
        phi = self.phi = a_att * self.phi + (1.0 - a_att) * phi_in
        yr = self.yaw_rate = a_yaw * self.yaw_rate + (1.0 - a_yaw) * yaw_rate
        psi = self.psi = self.psi + yr * dt
        if p.crosscoupling:
            gamma = self.gamma = -p.c_gamma * (1.0 - math.cos(theta) * math.cos(phi))
        else:
            gamma = self.gamma = 0.0
        # wind: gusts + AR(1) turbulence, as the steady-state speed each adds [m/s]
        if self._turbulent:
            a = math.exp(-dt / p.turbulence_tau)
            std = np.array(p.turbulence_std)
            self.turb = a * self.turb + std * math.sqrt(1.0 - a * a) * np.array(plant_normals(self).take(3))
        if self._turbulent or p.gusts:
            wind = self.turb.copy()
            for g in p.gusts:
                wind[AXES.index(g.axis)] += g.value(self.t)
            self.wind = wind
            w0, w1, w2 = wind.tolist()
        else:
            w0 = w1 = w2 = 0.0  # self.wind stays the zeros it was reset to
        if self._steady:  # the steady wind: world frame, into the body-yaw frame of the TFs
            sx, sy, sz = p.wind
            cw, sw = math.cos(psi), math.sin(psi)
            self.wind = np.array([w0 + sx, w1 + sy, w2 + sz])
            w0 += cw * sx + sw * sy
            w1 += -sw * sx + cw * sy
            w2 += sz
        ax, ay, az = self._axes_xyz
        wu = self._wu
        ix, iy, iz = self._u_slots
        wu[ix] = theta_in * ax.scale + w0 / ax.dc_gain
        wu[iy] = phi_in * ay.scale + w1 / ay.dc_gain
        wu[iz] = (v_z_in + gamma) * az.scale + w2 / az.dc_gain
        z = M.dot(wu)  # every axis's [w+; dp] in its [w; u] slots (.dot: as ``@``, a cheaper call)
        wu[:] = z
        zl = z.tolist()
        dx_b, dy_b, dz = zl[ix], zl[iy], zl[iz]
        c, s = math.cos(psi), math.sin(psi)
        pos = self.position
        x, y, h = pos.tolist()  # float64 + float64 in Python: the sums numpy made in place before
        pos[0] = x + (c * dx_b - s * dy_b)
        pos[1] = y + (s * dx_b + c * dy_b)
        pos[2] = h + dz
        self.t += dt

    def _transition(self, dt: float) -> np.ndarray:
        """The axes' transitions over ``dt`` as one block-diagonal matrix on the stacked buffer, each
        block's rows reordered so that w+ lands on w and the position increment on u's slot."""
        M = self._stacked.get(dt)
        if M is None:
            key = (tuple(ax._key for ax in self._axes_xyz), dt)
            M = _STACKED.get(key)
            if M is None:
                M = np.zeros((len(self._wu), len(self._wu)))
                for i, a in enumerate(AXES):
                    o, e = self._offs[i], self._offs[i + 1]
                    Ma = self.axes[a].transition(dt)  # rows [dp; w+]
                    M[o:e - 1, o:e] = Ma[1:]
                    M[e - 1, o:e] = Ma[0]
                M.flags.writeable = False  # shared by the process's plants of these TFs
                if len(_STACKED) >= 256:
                    _STACKED.clear()
                _STACKED[key] = M
            self._stacked[dt] = M
        return M

    def truth(self) -> PlantState:
        return truth_of(self.truth_values())

    def truth_values(self) -> list[float]:
        """:meth:`truth` as one flat list: t [s], position x, y, z [m], velocity x, y, z [m/s], attitude
        phi, theta, psi [rad], gamma [m/s], wind x, y, z [m/s] (world frame; the PT_TRUTH64 layout of
        ``protocols.hil``): the same floats, without the tuples and the dataclass."""
        vxb, vyb, vz = self._Cv.dot(self._wu).tolist()
        c, s = math.cos(self.psi), math.sin(self.psi)
        x, y, z = self.position.tolist()
        w0, w1, w2 = self.wind.tolist()
        return [self.t, x, y, z, c * vxb - s * vyb, s * vxb + c * vyb, vz, self.phi, self.theta, self.psi,
                self.gamma, w0, w1, w2]

    def measure_and_truth_values(self) -> tuple[list[float], list[float]]:
        """``(measure(), truth())`` as flat lists (:func:`add_measurement_noise_values`,
        :meth:`truth_values`): the same numbers and the same noise draws, for the lockstep SITL's reply."""
        tr = self.truth_values()
        return add_measurement_noise_values(tr, self.params, plant_normals(self)), tr

    def measure(self) -> PlantState:
        """The truth plus white measurement noise (seeded)."""
        return add_measurement_noise(self.truth(), self.params, plant_normals(self))

    def measure_and_truth(self) -> tuple[PlantState, PlantState]:
        """``(measure(), truth())`` with the truth computed once."""
        tr = self.truth()
        return add_measurement_noise(tr, self.params, plant_normals(self)), tr

    # ---- the SITL firmware's plant protocol (sitl.plant.protocol.SitlPlant) -------------------------
    def arm(self, on: bool) -> None:
        """Motors on/off: nothing to do here (the TFs have no motors; the firmware stops stepping)."""

    def hold_on_ground(self) -> None:
        """Put the plant on the ground below it, at rest (keeps x, y, yaw and time)."""
        psi, t = self.psi, self.t
        self.reset((float(self.position[0]), float(self.position[1]), 0.0), t=t)
        self.psi = psi

    def clamp_to_ground(self) -> None:
        """No falling through the floor: below z = 0, stop there (z = 0, vertical TF states zeroed)."""
        if self.position[2] < 0.0:
            self.position[2] = 0.0
            zax = self.axes["z"]
            zax.w = np.zeros(zax.n)
