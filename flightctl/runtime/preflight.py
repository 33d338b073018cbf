"""The pre-flight checks: one list, run before every way a flight can start.

A standalone ``flightctl fly``, a ground station's ARM, TAKEOFF, AUTO.MISSION and MISSION_START, and
``flightctl preflight`` all call :func:`run_checks` with what the runtime knows at that moment
(:class:`PreflightInputs`); a start goes ahead only when every check passes. A refusal names its
check and the values, in the words the ground station shows ("Preflight fail: battery 9 % < 30 %"),
the way PX4's commander reports its arming checks.

The checks, in order:

==================  =======================================================================
``vehicle_state``   a vehicle state arrived within ``link_timeout`` (flight.toml [failsafe])
``battery``         the battery the vehicle reports >= ``[preflight] min_battery_pct``
``link``            the link is open and does not report itself lost
``position_source`` with ``--position``: the source delivers fixes and the fusion uses them
``geofence``        the vehicle is inside the geofence (``[geofence]`` and any uploaded fence)
``emergency``       neither the vehicle nor the supervisor is in emergency
``flat_trim``       on links that have it (the AR.Drone): flat trim was sent on the ground
==================  =======================================================================

``vehicle_state``, ``link``, ``position_source`` and ``flat_trim`` are *transient*: they may pass by
themselves a moment later (the first navdata, the first fix), so a standalone start waits for them up
to ``takeoff_timeout``; the others refuse at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightctl.geofence import Geofence
from flightctl.messages import VehicleState


@dataclass(frozen=True, slots=True)
class Check:
    """One check's outcome. ``value``/``limit``: what was measured and what it was held to (units in
    ``detail``); ``detail``: the sentence a pilot reads."""

    name: str
    ok: bool
    value: float | str | bool | None
    limit: float | str | bool | None
    detail: str
    transient: bool = False

    def as_dict(self) -> dict[str, object]:
        value = self.value
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        return {"name": self.name, "ok": self.ok, "value": value, "limit": self.limit, "detail": self.detail}

    @property
    def text(self) -> str:
        """The refusal as the ground station and the terminal show it."""
        return f"Preflight fail: {self.detail}"


@dataclass(frozen=True, slots=True)
class PreflightInputs:
    """What the checks look at. ``state_age``: [s] since the last vehicle state (inf: none yet);
    ``link_lost``: the link's own verdict; ``position``: (ok, detail) of the position source, None
    without ``--position``; ``flat_trim``: None on links without flat trim; ``in_emergency``: the
    supervisor's state is EMERGENCY; ``here``: [m] where the vehicle is in the geofence's frame (with a position
    source, by its fixes: :meth:`~flightctl.runtime.flight.FlightSupervisor.here`), None: the state's position."""

    state: VehicleState | None
    state_age: float
    link_open: bool
    link_lost: bool
    position: tuple[bool, str] | None
    geofence: Geofence
    flat_trim: bool | None
    in_emergency: bool
    min_battery_pct: float
    max_state_age: float
    here: tuple[float, float, float] | None = None


def _battery(inp: PreflightInputs) -> Check:
    lim = inp.min_battery_pct
    if inp.state is None:
        return Check("battery", False, None, lim, "battery unknown (no vehicle state)", transient=True)
    pct = inp.state.battery_pct
    if not math.isfinite(pct) or pct < 0:
        return Check("battery", False, None, lim, "battery not reported by the vehicle")
    ok = pct >= lim
    return Check("battery", ok, round(pct, 1), lim, f"battery {pct:.0f} % {'>=' if ok else '<'} {lim:.0f} %")


def _geofence(inp: PreflightInputs) -> Check:
    fence = inp.geofence
    if not fence.enabled:
        return Check("geofence", True, None, fence.describe(), "geofence off")
    if inp.state is None:
        return Check("geofence", False, None, fence.describe(), "position unknown (no vehicle state)",
                     transient=True)
    p = inp.here if inp.here is not None else inp.state.position
    breach = fence.breach(p)
    where = f"({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m"
    if breach is None:
        return Check("geofence", True, where, fence.describe(), f"inside the geofence at {where}")
    return Check("geofence", False, where, fence.describe(), f"outside the geofence ({breach}) at {where}")


def run_checks(inp: PreflightInputs) -> tuple[Check, ...]:
    """Every check, in the order of the module's table (all of them, passing or not)."""
    checks: list[Check] = []
    age, lim = inp.state_age, inp.max_state_age
    if inp.state is None or not math.isfinite(age):
        checks.append(Check("vehicle_state", False, None, lim, "no vehicle state yet", transient=True))
    else:
        ok = age <= lim
        checks.append(Check("vehicle_state", ok, round(age, 3), lim,
                            f"vehicle state {age:.2f} s old {'<=' if ok else '>'} {lim:g} s", transient=True))
    checks.append(_battery(inp))
    if not inp.link_open:
        checks.append(Check("link", False, "closed", "open", "link not open", transient=True))
    elif inp.link_lost:
        checks.append(Check("link", False, "lost", "healthy", "link reports the vehicle lost", transient=True))
    else:
        checks.append(Check("link", True, "healthy", "healthy", "link healthy", transient=True))
    if inp.position is not None:
        ok, detail = inp.position
        checks.append(Check("position_source", ok, "ok" if ok else "not ok", "ok", detail, transient=True))
    checks.append(_geofence(inp))
    vehicle_em = inp.state is not None and inp.state.emergency
    if vehicle_em or inp.in_emergency:
        checks.append(Check("emergency", False, True, False,
                            "vehicle in emergency (motors cut): reset it on the ground first"))
    else:
        checks.append(Check("emergency", True, False, False, "no emergency"))
    if inp.flat_trim is not None:
        checks.append(Check("flat_trim", inp.flat_trim, inp.flat_trim, True,
                            "flat trim sent on the ground" if inp.flat_trim else "flat trim not sent yet",
                            transient=True))
    return tuple(checks)


def first_failure(checks: tuple[Check, ...]) -> Check | None:
    """The first check that failed, or None when all passed."""
    return next((c for c in checks if not c.ok), None)


__all__ = ["Check", "PreflightInputs", "first_failure", "run_checks"]
