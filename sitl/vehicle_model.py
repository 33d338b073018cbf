"""The simulated vehicle's flight logic on the linear plant, shared by the MAVLink vehicle
(:mod:`sitl.mavlink_vehicle`) and the CAN vehicle (:mod:`sitl.can_vehicle`). Pure: time comes in as
``now_us``; no sockets, no clocks.

Life cycle::

    LANDED --arm + takeoff--> TAKEOFF (climb to the altitude) --reached--> HOLD (AUTO.LOITER)
    HOLD/TAKEOFF --control + fresh setpoints--> CONTROL (OFFBOARD)
    CONTROL --setpoint gap > offboard_loss_s--> HOLD
    airborne --land--> LANDING (0.7 m/s down) --z <= 2 cm--> LANDED, auto-disarm (like PX4)
    airborne --force disarm--> motors cut: the plant is put on the ground, LANDED, disarmed
    any --terminate (flight termination)--> EMERGENCY: motors cut, the plant is put on the ground,
        disarmed; latched (arming refused) until the vehicle restarts, like PX4's flight termination

Battery: the model of the emulated AR.Drone firmware (:class:`sitl.firmware.FirmwareConfig`, ``[firmware]``
of ``sitl.toml``): ``battery_start_pct`` at power-on, less ``battery_drain_pct_s`` per second airborne,
never below 0; an empty battery refuses take-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from sitl.plant.linear import LinearPlant, PlantState

__all__ = ["AttitudeTarget", "VehicleModel", "VehiclePhase"]


class VehiclePhase(IntEnum):
    """Same values as ``protocols.can.Phase``."""

    LANDED = 0
    TAKEOFF = 1
    HOLD = 2
    CONTROL = 3
    LANDING = 4
    EMERGENCY = 5


_AIRBORNE = (VehiclePhase.TAKEOFF, VehiclePhase.HOLD, VehiclePhase.CONTROL, VehiclePhase.LANDING)


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """A held command in the plant's terms (paper frame, SI) and when it arrived [us]."""

    theta_in: float
    phi_in: float
    v_z_in: float
    yaw_rate: float
    t_us: int


class VehicleModel:
    """The vehicle's flight logic on the linear plant. Pure: time comes in as ``now_us``.

    Results of requests: "" = accepted, else the reason it was denied.
    """

    def __init__(self, plant: LinearPlant, *, substep_us: int = 5_000, default_alt: float = 1.0,
                 offboard_loss_s: float = 1.0, proof_of_life_s: float = 0.5, landing_vz: float = 0.7,
                 takeoff_vz_max: float = 1.0, battery_start_pct: float = 100.0,
                 battery_drain_pct_s: float = 0.12) -> None:
        self.plant = plant
        self.substep_us = substep_us
        self.default_alt = default_alt
        self.offboard_loss_us = int(offboard_loss_s * 1e6)
        self.proof_of_life_us = int(proof_of_life_s * 1e6)
        self.landing_vz = landing_vz
        self.takeoff_vz_max = takeoff_vz_max
        self.battery_drain = battery_drain_pct_s
        self.phase = VehiclePhase.LANDED
        self.armed = False
        self.takeoff_alt = default_alt
        self.battery_pct = float(battery_start_pct)
        """[%] remaining charge (drains while airborne)."""
        self.target: AttitudeTarget | None = None
        self.events: list[str] = []
        self._t_us: int | None = None
        pos = plant.position
        plant.reset((float(pos[0]), float(pos[1]), 0.0), t=plant.t)

    # ---- state
    @property
    def airborne(self) -> bool:
        return self.phase in _AIRBORNE

    def truth(self) -> PlantState:
        return self.plant.truth()

    def measure(self) -> PlantState:
        """Noisy measurement in the air; at rest, exact, on the ground."""
        return self.plant.measure() if self.airborne else self.plant.truth()

    def _event(self, text: str) -> None:
        self.events.append(text)
        if len(self.events) > 1000:
            del self.events[:500]

    # ---- requests
    def arm(self, now_us: int) -> str:
        self.advance(now_us)
        if self.phase == VehiclePhase.EMERGENCY:
            return "emergency"
        if not self.armed:
            if self.phase != VehiclePhase.LANDED:
                return "not on the ground"
            self.armed = True
            self._event("armed")
        return ""

    def disarm(self, now_us: int, force: bool = False) -> str:
        self.advance(now_us)
        if self.airborne:
            if not force:
                return "in the air (force = 21196 cuts the motors)"
            self._cut()
            return ""
        if self.armed:
            self.armed = False
            self._event("disarmed")
        return ""

    def takeoff(self, now_us: int, altitude: float | None = None) -> str:
        self.advance(now_us)
        if self.phase in (VehiclePhase.TAKEOFF, VehiclePhase.HOLD, VehiclePhase.CONTROL):
            return ""  # a retry: already going up / up
        if self.phase != VehiclePhase.LANDED:
            return f"busy ({self.phase.name})"
        if not self.armed:
            return "not armed"
        if self.battery_pct <= 0.0:
            return "battery empty"
        alt = altitude if altitude is not None and math.isfinite(altitude) and altitude > 0 else self.default_alt
        if alt > 10.0:
            return f"altitude {alt:g} m above 10 m"
        self.takeoff_alt = alt
        self.phase = VehiclePhase.TAKEOFF
        self._event(f"takeoff to {alt:.2f} m")
        return ""

    def terminate(self, now_us: int) -> str:
        """Flight termination: motors off at once wherever the vehicle is (the plant is put on the ground
        below it), disarmed, phase EMERGENCY, latched. Idempotent; always accepted."""
        self.advance(now_us)
        if self.phase != VehiclePhase.EMERGENCY:
            was = self.phase
            if self.airborne or self.armed:
                self._cut()  # "motors cut"
            self.target = None
            self.phase = VehiclePhase.EMERGENCY
            self._event(f"flight termination ({was.name})")
        return ""

    def land(self, now_us: int) -> str:
        self.advance(now_us)
        if self.phase in (VehiclePhase.TAKEOFF, VehiclePhase.HOLD, VehiclePhase.CONTROL):
            self.phase = VehiclePhase.LANDING
            self._event("landing")
        return ""

    def set_control(self, now_us: int) -> str:
        """Enter CONTROL (OFFBOARD): armed, airborne and a setpoint within the proof-of-life window."""
        self.advance(now_us)
        if self.phase == VehiclePhase.CONTROL:
            return ""
        if self.phase not in (VehiclePhase.TAKEOFF, VehiclePhase.HOLD):
            return f"not in the air ({self.phase.name})"
        tg = self.target
        if tg is None or now_us - tg.t_us > self.proof_of_life_us:
            return "no setpoint stream (stream first, then switch)"
        self.phase = VehiclePhase.CONTROL
        self._event("offboard")
        return ""

    def set_hold(self, now_us: int) -> str:
        self.advance(now_us)
        if self.phase == VehiclePhase.CONTROL:
            self.phase = VehiclePhase.HOLD
            self._event("hold")
        return ""

    def setpoint(self, now_us: int, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float) -> None:
        self.advance(now_us)
        vals = (theta_in, phi_in, v_z_in, yaw_rate)
        if all(math.isfinite(v) for v in vals):
            self.target = AttitudeTarget(theta_in, phi_in, v_z_in, yaw_rate, now_us)

    def command_fresh(self, now_us: int) -> bool:
        tg = self.target
        return tg is not None and now_us - tg.t_us <= self.offboard_loss_us

    # ---- time
    def advance(self, now_us: int) -> None:
        """Integrate the plant up to ``now_us`` in ``substep_us`` steps (times never go back)."""
        if self._t_us is None:
            self._t_us = now_us
            return
        sub = self.substep_us
        while self._t_us + sub <= now_us:
            self._t_us += sub
            self._step(sub / 1e6, self._t_us)

    def _cut(self) -> None:
        self.phase = VehiclePhase.LANDED
        self.armed = False
        self.target = None
        self._to_ground()
        self._event("motors cut")

    def _to_ground(self) -> None:
        psi, t = self.plant.psi, self.plant.t
        pos = self.plant.position
        self.plant.reset((float(pos[0]), float(pos[1]), 0.0), t=t)
        self.plant.psi = psi

    def _inputs(self, now_us: int) -> tuple[float, float, float, float]:
        z = float(self.plant.position[2])
        p = self.phase
        if p == VehiclePhase.TAKEOFF:
            return 0.0, 0.0, min(self.takeoff_vz_max, max(0.2, 3.0 * (self.takeoff_alt - z))), 0.0
        if p == VehiclePhase.LANDING:
            return 0.0, 0.0, -self.landing_vz, 0.0
        if p == VehiclePhase.CONTROL:
            if not self.command_fresh(now_us):
                self.phase = VehiclePhase.HOLD
                self._event("offboard setpoint lost: hold")
                return 0.0, 0.0, 0.0, 0.0
            tg = self.target
            assert tg is not None
            return tg.theta_in, tg.phi_in, tg.v_z_in, tg.yaw_rate
        return 0.0, 0.0, 0.0, 0.0

    def _step(self, dt: float, now_us: int) -> None:
        if not self.airborne:
            self.plant.t += dt
            return
        u = self._inputs(now_us)
        self.plant.step(u[0], u[1], u[2], u[3], dt)
        self.battery_pct = max(0.0, self.battery_pct - self.battery_drain * dt)
        z = float(self.plant.position[2])
        if z < 0.0:
            self.plant.position[2] = 0.0
            zax = self.plant.axes["z"]
            zax.w = np.zeros(zax.n)
        if self.phase == VehiclePhase.TAKEOFF and z >= self.takeoff_alt - 0.05:
            self.phase = VehiclePhase.HOLD
            self._event("takeoff complete: hold")
        elif self.phase == VehiclePhase.LANDING and z <= 0.02:
            self.phase = VehiclePhase.LANDED
            self.armed = False
            self.target = None
            self._to_ground()
            self._event("landed, disarmed")
