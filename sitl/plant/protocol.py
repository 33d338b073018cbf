"""What :class:`sitl.firmware.Firmware` needs from a plant: both SITL plants implement it.

:class:`sitl.plant.linear.LinearPlant` (the identified TFs) and
:class:`sitl.plant.nonlinear.NonlinearPlant` (6-DOF physics) play the airframe and the manufacturer's
inner loops; the firmware adds the flight state machine on top and touches the plant only through
this protocol (no plant internals).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from sitl.plant.linear import PlantState


@runtime_checkable
class SitlPlant(Protocol):
    """An SITL plant as the emulated firmware drives it. SI units, flightctl frame (x fwd, y left, z up)."""

    t: float
    """Plant time [s]; the firmware advances it directly while the drone sits on the ground."""

    def reset(self, position: tuple[float, float, float] = (0.0, 0.0, 0.0), t: float = 0.0) -> None:
        """Level and at rest at ``position`` [m], time ``t`` [s]."""

    def step(self, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float, dt: float) -> None:
        """Advance ``dt`` [s] with the inner-loop references held (rad, rad, m/s, rad/s)."""

    def truth(self) -> PlantState:
        """Noise-free state."""

    def measure(self) -> PlantState:
        """State plus measurement noise."""

    def measure_and_truth(self) -> tuple[PlantState, PlantState]:
        """``(measure(), truth())`` of one instant, the truth computed once (the lockstep reply)."""

    def arm(self, on: bool) -> None:
        """Motors on (take-off) or off (landed, emergency)."""

    def hold_on_ground(self) -> None:
        """On the ground below the vehicle, at rest, motors off; keeps x, y, yaw and time."""

    def clamp_to_ground(self) -> None:
        """Enforce z >= 0 after a step (a no-op for a plant with its own ground contact)."""
