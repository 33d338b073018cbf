"""``inproc://``: the SITL plant in this process, in lockstep with the loop. No sockets.

Each ``send(cmd)`` holds the command for one loop period and advances the plant by that period,
so simulated time is exactly controller time; ``read_state`` returns the (noisy) measurement at the
current simulated time. Options: ``plant`` (a ``sitl.plant.linear.LinearPlant``), ``period`` [s],
``initial`` position.

Flight actions act like a minimal firmware: ``takeoff()`` arms the plant (the autopilot climbs it),
``land()`` overrides commands with a 0.5 m/s descent until touch-down (z <= 2 cm), then the plant
is frozen and reported landed; ``emergency()`` is the kill: the motors cut wherever the plant is, it is
put on the ground below, at rest, and reported landed with the emergency flag from then on (take-off
refused), as ``sitl://`` does. Before take-off the plant is on the ground only if it starts there
(``flying`` defaults to True for the ``sim`` scenarios, which start in the air).

Option ``battery`` [%] (or ``inproc://?battery=10``; default 100): the charge every state reports
(``battery_pct``; also the :attr:`InprocTransport.battery` attribute, which may be changed between
steps), so an in-process flight can try its low-battery paths; nothing drains it.
"""

from __future__ import annotations

from typing import Any

from flightctl.links.base import FlightAction, LinkError, Transport
from flightctl.messages import Command, Truth, VehicleState
from sitl.plant.linear import LinearPlant, truth_of


class InprocTransport(Transport):
    scheme = "inproc"

    def __init__(self, uri: str = "inproc://", **options: Any) -> None:
        super().__init__(uri, **options)
        plant = options.get("plant")
        if plant is None:
            raise LinkError(f"{uri!r}: inproc:// needs a plant= option (the sim builds it from the scenario)")
        self.plant: LinearPlant = plant
        self.period = float(options.get("period", 0.01))
        if not 0.0 < self.period <= 1.0:
            raise LinkError(f"{uri!r}: period {self.period} outside (0, 1] s")
        try:
            raw = options.get("battery", self.query.get("battery", 100.0))
            battery = float(raw)
        except (TypeError, ValueError):
            raise LinkError(f"{uri!r}: battery {raw!r} is not a number of percent") from None
        if not 0.0 <= battery <= 100.0:
            raise LinkError(f"{uri!r}: battery {battery:g} % outside [0, 100]")
        self.battery = battery
        """[%] the charge the states report (``battery`` option; change it to drain the battery)."""
        self._last_cmd = Command(0, 0.0, 0.0, 0.0)
        self.flying = bool(options.get("flying", True))
        self.landing = False
        self.emergency_cut = False
        # the plant's (measured, truth) flat lists in one call when it has them: the truth of a read is computed
        # once, and truth() of the same step turns it into its PlantState (same numbers, same noise draws)
        self._values = getattr(plant, "measure_and_truth_values", None)
        self._truth_values: list[float] | None = None  # the truth of the last read, until the plant moves
        self._truth_at = -1.0

    def _open_link(self) -> None:
        pass

    def _close_link(self) -> None:
        pass

    def _read_state(self, timeout: float) -> VehicleState | None:
        values = self._values
        if values is None:
            m = self.plant.measure()
            return VehicleState(round(m.t * 1e6), m.position, m.velocity, m.attitude, self.battery,
                                not self.flying, 0, self.flying, self.emergency_cut)
        v, self._truth_values = values()
        self._truth_at = self.plant.t
        return VehicleState(round(v[0] * 1e6), (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]),
                            self.battery, not self.flying, 0, self.flying, self.emergency_cut)

    def _action(self, name: FlightAction) -> None:
        self._truth_values = None
        if name == "takeoff" and not self.emergency_cut:
            self.flying, self.landing = True, False
        elif name == "land":
            self.landing = True
        elif name == "emergency":
            if self.flying:
                self.plant.hold_on_ground()  # the motors cut: it falls and lies on the ground below
            self.emergency_cut, self.flying, self.landing = True, False, False

    def _send(self, cmd: Command) -> None:
        self._last_cmd = cmd
        self._truth_values = None  # the plant moves
        if not self.flying:
            self.plant.t += self.period  # on the ground: time passes, nothing moves
            return
        if self.landing:
            self.plant.step(0.0, 0.0, -0.5, 0.0, self.period)
            if self.plant.truth().position[2] <= 0.02:
                self.flying, self.landing = False, False
            return
        self.plant.step(cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate, self.period)

    def truth(self) -> Truth:
        """The plant's noise-free state (for metrics and plots; real links have none)."""
        v = self._truth_values
        if v is not None and self.plant.t == self._truth_at:  # the truth the last read computed
            return truth_of(v)
        return self.plant.truth()
