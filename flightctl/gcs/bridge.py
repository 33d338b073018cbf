"""Glue between the MAVLink face and the runtime: telemetry out, requests in, parameters live.

Once per loop iteration (outside the control stages) :meth:`GcsBridge.step` builds a
:class:`Telemetry` from the supervisor and the last vehicle state, lets :class:`GcsServer` move
bytes, and applies what the ground station asked for through the supervisor's ``gcs_*`` methods.

Live parameters (range-checked by the face, applied here at the next step, each change an event):
FUZZY_GAIN (G_F), MPC_{X,Y,Z}_N (horizon: that loop's MPC is rebuilt between two steps, never
inside one), MPC_{X,Y,Z}_Q (weight, same), FS_LINK_TO / FS_LAND_TO (link-loss hover / land
[s]), COM_OF_LOSS_T (offboard stream loss [s], PX4's name), COM_DL_LOSS_T and NAV_DLL_ACT (GCS
heartbeat loss [s] and action: 0 continue, 1 hold, 2 land — PX4's names and meanings).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from flightctl.config import LOOPS, configs_dir, load_toml
from flightctl.control.mpc import LoopMPC
from flightctl.gcs.face import (
    Arm,
    GcsFace,
    Land,
    ParamSet,
    ParamSpec,
    SetMode,
    SetPosition,
    Severity,
    Takeoff,
    Telemetry,
)
from flightctl.gcs.server import GcsServer
from flightctl.messages import FlightState, Setpoint
from flightctl.runtime.flight import FlightSupervisor

AXIS_LOOP = {"X": "pitch", "Y": "roll", "Z": "vertical"}


def param_table(sup: FlightSupervisor, autopilot: Any) -> dict[str, ParamSpec]:
    t: dict[str, ParamSpec] = {"FUZZY_GAIN": ParamSpec(autopilot.gain, 0.0, 2.0)}
    for ax, loop in AXIS_LOOP.items():
        m = autopilot.mpcs[loop]
        t[f"MPC_{ax}_N"] = ParamSpec(float(m.cfg.N), 2.0, 50.0, integer=True)
        t[f"MPC_{ax}_Q"] = ParamSpec(m.cfg.Q, 0.01, 10000.0)
    t["FS_LINK_TO"] = ParamSpec(sup.cfg.link_timeout, 0.05, 10.0)
    t["FS_LAND_TO"] = ParamSpec(sup.cfg.land_timeout, 0.1, 60.0)
    t["COM_OF_LOSS_T"] = ParamSpec(1.0, 0.1, 60.0)
    t["COM_DL_LOSS_T"] = ParamSpec(10.0, 1.0, 300.0)
    t["NAV_DLL_ACT"] = ParamSpec(1.0, 0.0, 2.0, integer=True)
    return t


class GcsBridge:
    def __init__(self, connstr: str, sup: FlightSupervisor, autopilot: Any, loop: Any,
                 signing_key: bytes | None = None) -> None:
        root = load_toml(configs_dir() / "flight.toml").sub("gcs", required=False)
        self.home = (root.number("home_lat", 47.397742, -90, 90), root.number("home_lon", 8.545594, -180, 180),
                     root.number("home_alt", 488.0, -500, 9000))
        self.sup = sup
        self.autopilot = autopilot
        self.loop = loop
        ids = root.raw().get("gcs_sysid", [255, 245])
        ids = [ids] if isinstance(ids, int) else ids
        if not ids or not all(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 255 for i in ids):
            from flightctl.config import ConfigError

            raise ConfigError(configs_dir() / "flight.toml", "gcs.gcs_sysid", "an id or a list of ids in [1, 255]")
        self.face = GcsFace(param_table(sup, autopilot), gcs_sysid=ids, announce_states=True)
        if signing_key is not None:
            self.face.enable_signing(signing_key)
        self.server = GcsServer(connstr, self.face)
        self._offboard_held = False
        self._gcs_lost_acted = False
        self._offboard_stale_since: float | None = None

    def close(self) -> None:
        self.server.close()

    def telemetry(self, t: float) -> Telemetry:
        sup = self.sup
        m = sup.last_meas
        sp = sup.at(t) if sup.state in (FlightState.HOVERING, FlightState.MISSION, FlightState.TAKING_OFF) else None
        c = self.loop.stats.compute_us[-1] if self.loop.stats.compute_us else 0.0
        return Telemetry(
            t_us=round(t * 1e6), flight_state=sup.state.value, armed=sup.armed,
            position=m.position if m is not None else (0.0, 0.0, 0.0),
            velocity=m.velocity if m is not None else (0.0, 0.0, 0.0),
            attitude=m.attitude if m is not None else (0.0, 0.0, 0.0),
            battery_pct=m.battery_pct if m is not None else 100.0,
            load_pct=100.0 * c * 1e-6 / self.loop.clock.period,
            setpoint=(sp.x, sp.y, sp.z) if sp is not None else None,
            home=self.home, landed=sup.state == FlightState.LANDED,
            offboard=sup.offboard, mission_loaded=sup.mission is not None,
        )

    def step(self, t: float) -> None:
        now_us = round(t * 1e6)
        for req in self.server.poll(now_us, self.telemetry(t)):
            self.apply(t, req)
        face, sup = self.face, self.sup
        # offboard stream loss -> hold, then land after FS_LAND_TO more seconds
        if sup.offboard and face.offboard_stale(now_us):
            if self._offboard_stale_since is None:
                self._offboard_stale_since = t
                sup.failsafes.append("offboard_loss_hold")
                self.loop.event("failsafe", "offboard_loss_hold: setpoint stream lost")
                sup.gcs_hold(t, "offboard setpoint stream lost")
                face.statustext(Severity.WARNING, "Offboard lost: holding")
                sup.offboard = True  # still waiting for the stream (cleared by land or a new setpoint)
            elif t - self._offboard_stale_since >= sup.cfg.land_timeout:
                sup.failsafes.append("offboard_loss_land")
                self.loop.event("failsafe", "offboard_loss_land")
                face.statustext(Severity.WARNING, "Offboard lost: landing")
                sup.offboard = False
                face.reset_offboard()
                sup.gcs_land(t)
        elif not face.offboard_stale(now_us):
            self._offboard_stale_since = None
        # GCS heartbeat loss -> NAV_DLL_ACT
        if face.gcs_lost(now_us):
            if not self._gcs_lost_acted:
                self._gcs_lost_acted = True
                act = int(face.param("NAV_DLL_ACT"))
                sup.failsafes.append(f"gcs_lost_{('continue', 'hold', 'land')[act]}")
                self.loop.event("failsafe", f"gcs heartbeat lost: action {('continue', 'hold', 'land')[act]}")
                if act == 1:
                    sup.gcs_hold(t, "ground station lost")
                elif act == 2:
                    sup.gcs_land(t)
        else:
            self._gcs_lost_acted = False

    def apply(self, t: float, req: Any) -> None:
        sup, face = self.sup, self.face
        if isinstance(req, Arm):
            why = sup.gcs_arm(t, req.arm)
            if why:
                face.statustext(Severity.WARNING, f"{'Arm' if req.arm else 'Disarm'} refused: {why}")
        elif isinstance(req, Takeoff):
            why = sup.gcs_takeoff(t, req.altitude)
            if why:
                face.statustext(Severity.WARNING, f"Takeoff refused: {why}")
        elif isinstance(req, Land):
            sup.gcs_land(t)
        elif isinstance(req, SetPosition):
            yaw = req.yaw if req.yaw is not None else (sup.hold.yaw if sup.hold is not None else 0.0)
            why = sup.gcs_setpoint(t, Setpoint(round(t * 1e6), req.x, req.y, req.z, yaw))
            if why:
                face.statustext(Severity.INFO, why)
        elif isinstance(req, SetMode):
            name = req.name
            if name == "AUTO.LAND":
                sup.gcs_land(t)
            elif name in ("AUTO.LOITER", "POSCTL"):
                sup.gcs_hold(t, f"mode {name}")
            elif name == "AUTO.TAKEOFF":
                sup.gcs_takeoff(t, None)
            elif name == "AUTO.MISSION" and sup.mission is not None and sup.state == FlightState.HOVERING:
                sup.mission.t0 = t
                sup.transition(t, FlightState.MISSION, "mission (re)started by the ground station")
        elif isinstance(req, ParamSet):
            self.set_param(t, req.name, req.value)

    def set_param(self, t: float, name: str, value: float) -> None:
        ap, sup = self.autopilot, self.sup
        if name == "FUZZY_GAIN":
            ap.set_fuzzy_gain(value)
        elif name.startswith("MPC_") and name[4] in AXIS_LOOP:
            loop = AXIS_LOOP[name[4]]
            old = ap.mpcs[loop]
            cfg = replace(old.cfg, N=int(value)) if name.endswith("_N") else replace(old.cfg, Q=float(value))
            new = LoopMPC(old.model, cfg)  # built between two steps: never inside the hot path
            new.reset(old.u_prev_m / old.scale)
            ap.mpcs[loop] = new
        elif name == "FS_LINK_TO":
            sup.cfg = replace(sup.cfg, link_timeout=value)
        elif name == "FS_LAND_TO":
            sup.cfg = replace(sup.cfg, land_timeout=value)
        self.loop.event("param", f"{name} = {value:g}")


__all__ = ["GcsBridge", "LOOPS", "param_table"]
