"""The nonlinear plant's plain-float path adds its four rotor thrusts as the compiled kernel does, left to
right, on every Python: CPython 3.12 made the built-in ``sum`` of floats compensated (Neumaier), which
gives another last bit than ``t0 + t1 + t2 + t3`` and could take the other branch of the ground check.

``sum_312`` below is that compensated sum; patched in as the plant module's ``sum`` it runs the plain
path as Python 3.12+ would, on this Python too."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sitl.plant.nonlinear as nl
from flightctl.config import configs_dir
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params

PHYS = configs_dir() / "ardrone2_physics.toml"
PAPER = configs_dir() / "paper.toml"


def sum_312(values, start=0.0):
    """CPython 3.12's ``sum`` of floats: Neumaier's compensated summation."""
    s, c = float(start), 0.0
    for x in values:
        t = s + x
        c += (s - t) + x if abs(s) >= abs(x) else (x - t) + s
        s = t
    return s + c


@pytest.fixture(params=["this_python", "python_3_12"])
def builtin_sum(request, monkeypatch):
    """The plain path run with this Python's ``sum`` and with Python 3.12's."""
    if request.param == "python_3_12":
        monkeypatch.setattr(nl, "sum", sum_312, raising=False)
    return request.param


def make(opts=None, seed=0):
    return NonlinearPlant(load_nonlinear_params(PHYS, PAPER, opts or {}), seed)


def test_the_emulated_sum_is_compensated():
    assert sum_312([1e16, 1.0, -1e16]) == math.fsum([1e16, 1.0, -1e16]) == 1.0
    assert 1e16 + 1.0 + -1e16 == 0.0


def test_thrust_total_is_the_left_to_right_sum(builtin_sum):
    assert nl.thrust_total([1e16, 1.0, -1e16, 0.0]) == 0.0  # fsum: 1.0
    assert nl.thrust_total([0.1, 0.2, 0.3, 0.4]) == ((0.1 + 0.2) + 0.3) + 0.4


def test_ground_check_takes_the_kernels_branch_where_fsum_differs(builtin_sum, monkeypatch):
    """Thrusts whose left-to-right total (0) is below the weight and whose exact total (2 m g) is above:
    the plain path must call the vehicle landed, as the kernel does."""
    from sitl.plant import nonlinear_kernel as nk
    from sitl.plant.nonlinear import kernel_tables

    monkeypatch.setenv("SITL_NUMBA", "0")
    pl = make()
    pl.reset((0.0, 0.0, 0.0))
    mg = pl.params.mass * pl.params.gravity
    thr = [1e20, 2.0 * mg, -1e20, 0.0]
    pl.s[2], pl.s[3], pl.s[5] = 0.0, 0.3, -0.2
    pl.thrusts[:] = thr
    s_k, thr_k = np.array(pl.s), np.array(thr)
    kc = kernel_tables(pl)[0]
    landed_k = nk._ground(s_k, thr_k, kc)
    pl._ground()
    assert landed_k and pl.landed
    assert pl.s == s_k.tolist()


def test_truth_gamma_uses_the_left_to_right_total(builtin_sum, monkeypatch):
    monkeypatch.setenv("SITL_NUMBA", "0")
    pl = make()
    pl.reset((0.0, 0.0, 1.0))
    a = 0.2  # rolled: gamma = -T_total (1 - R22) / ..., non-zero for any non-zero total
    pl.s[6], pl.s[7] = math.cos(a / 2), math.sin(a / 2)
    pl.thrusts[:] = [1e16, 1.0, -1e16, 0.0]
    assert pl.truth().gamma == 0.0


def _ground_flight(pl):
    """Take off from the ground, fly with turbulence, descend onto the ground, sit there armed with the
    thrust near the weight, disarm, re-arm, climb off again: the full state after every step."""
    pl.reset((0.0, 0.0, 0.0))
    out = []
    for k in range(900):
        if k == 600:
            pl.arm(False)
        if k == 680:
            pl.arm(True)
        if k < 250:
            c = (0.2 * math.sin(0.05 * k), 0.2 * math.cos(0.07 * k), 0.6, 0.5 * math.sin(0.02 * k))
        elif k < 500:
            c = (0.05, -0.05, -0.7, 0.0)  # down onto the floor and pressed against it
        elif k < 600:
            c = (0.0, 0.0, 0.0, 0.0)  # armed on the ground: thrust about the weight
        else:
            c = (0.0, 0.0, 0.5, 0.0)
        pl.step(*c, 0.01)
        out.append((pl.s, pl.lam[:], pl.thrusts[:], pl.omega, pl.omega_cmd, pl.landed, pl.measure()))
    return out


def test_plain_and_compiled_paths_bit_identical_through_ground_contact(builtin_sum, monkeypatch):
    pytest.importorskip("numba", reason="numba is not installed: there is no compiled path to compare")
    from sitl.plant import nonlinear_kernel as nk

    opts = {"turbulence_std": [0.2, 0.2, 0.1], "position_noise": 0.01}
    monkeypatch.delenv("SITL_NUMBA", raising=False)
    fast = make(opts, seed=3)
    assert fast._kernel is not None and nk.compiled_advance() is not None
    monkeypatch.setenv("SITL_NUMBA", "0")
    plain = make(opts, seed=3)
    assert plain._kernel is None
    a, b = _ground_flight(fast), _ground_flight(plain)
    landed = [row[5] for row in b]
    assert any(landed[250:500]) and any(landed[600:680])  # it came down, and sat on the ground
    assert not landed[-1] and b[-1][0][2] > 0.2  # and took off again
    for k, (ra, rb) in enumerate(zip(a, b, strict=True)):
        assert ra == rb, f"step {k}: the paths differ"
