"""Shared closed-loop rig of the control tests: an autopilot flying the linear plant of a scenario."""

from collections.abc import Callable

import pytest

from flightctl.control.hybrid import Autopilot
from flightctl.messages import Setpoint, StepResult, VehicleState


def fly_linear(ap: Autopilot, plant, setpoint: Callable[[int], Setpoint], steps: int, yaw: float = 0.0,
               on_step: Callable[[StepResult, object], None] | None = None) -> None:
    """``steps`` periods of 10 ms from hover at (0, 0, 1) m, the vehicle yawed by ``yaw`` [rad] from
    take-off; ``setpoint(k)`` is step k's set point, ``on_step(result, plant)`` sees each step."""
    plant.reset((0.0, 0.0, 1.0))
    plant.psi = yaw
    for k in range(steps):
        m = plant.measure()
        vs = VehicleState(k * 10_000, m.position, m.velocity, m.attitude)
        if k == 0:
            ap.reset(vs)
        ap.estimate(vs)
        res = ap.control(setpoint(k))
        c = res.command
        plant.step(c.theta_in, c.phi_in, c.v_z_in, 0.0, 0.01)
        if on_step is not None:
            on_step(res, plant)


@pytest.fixture(name="fly_linear")
def fly_linear_fixture():
    return fly_linear
