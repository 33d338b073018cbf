"""``inproc://``: the SITL plant in this process, in lockstep with the loop. No sockets.

Each ``send(cmd)`` holds the command for one loop period and advances the plant by that period,
so simulated time is exactly controller time; ``read_state`` returns the (noisy) measurement at the
current simulated time. Options: ``plant`` (a ``sitl.plant.linear.LinearPlant``), ``period`` [s],
``initial`` position.
"""

from __future__ import annotations

from typing import Any

from flightctl.links.base import LinkError, Transport
from flightctl.messages import Command, VehicleState
from sitl.plant.linear import LinearPlant, PlantState


class InprocTransport(Transport):
    scheme = "inproc"

    def __init__(self, uri: str = "inproc://", **options: Any) -> None:
        super().__init__(uri, **options)
        plant = options.get("plant")
        if plant is None:
            raise LinkError("inproc:// needs a plant= option (the sim builds it from the scenario)")
        self.plant: LinearPlant = plant
        self.period = float(options.get("period", 0.01))
        if not 0.0 < self.period <= 1.0:
            raise LinkError(f"inproc:// period {self.period} outside (0, 1] s")
        self._last_cmd = Command(0, 0.0, 0.0, 0.0)

    def _open_link(self) -> None:
        pass

    def _close_link(self) -> None:
        pass

    def _read_state(self, timeout: float) -> VehicleState | None:
        m = self.plant.measure()
        return VehicleState(
            t_us=round(m.t * 1e6),
            position=m.position,
            velocity=m.velocity,
            attitude=m.attitude,
        )

    def _send(self, cmd: Command) -> None:
        self._last_cmd = cmd
        self.plant.step(cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate, self.period)

    def truth(self) -> PlantState:
        """The plant's noise-free state (for metrics and plots; real links have none)."""
        return self.plant.truth()
