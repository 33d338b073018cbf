"""``Transport.vehicle_limits``: the largest commands the vehicle follows, as each link knows them (the
AR.Drone's configured maxima, a MAVLink vehicle's climb and descent maxima), None where it does not; and
the AR.Drone's firmware flies its own take-off."""

from __future__ import annotations

import math

import pytest

from flightctl.config import paper_data
from flightctl.links.ardrone import ArdroneTransport
from flightctl.links.base import Transport
from flightctl.links.can import CanTransport
from flightctl.links.inproc import InprocTransport
from flightctl.links.mavlink import MavlinkTransport
from flightctl.links.sitl import SitlTransport
from flightctl.messages import VehicleLimits
from sitl.plant.linear import LinearPlant, params_from_data


def test_limits_are_positive_maxima_or_unknown() -> None:
    assert VehicleLimits().v_z is None
    assert VehicleLimits(climb=2.5, descent=1.5).v_z == 1.5
    assert VehicleLimits(descent=0.7).v_z == 0.7
    assert VehicleLimits().describe() == "none known"
    assert VehicleLimits(climb=2.5, descent=1.5).describe() == "climb 2.5 m/s, descent 1.5 m/s"
    for bad in (0.0, -1.0, math.nan, math.inf, True, "1"):
        with pytest.raises(ValueError, match="theta"):
            VehicleLimits(theta=bad)  # type: ignore[arg-type]
    with pytest.raises(AttributeError):
        VehicleLimits().theta = 1.0  # type: ignore[misc]  # frozen


def test_the_ardrone_reports_its_configured_maxima() -> None:
    link = ArdroneTransport("ardrone://127.0.0.1", vehicle={"euler_angle_max": 0.3, "control_vz_max": 700.0,
                                                             "control_yaw": 2.0})
    assert link.vehicle_limits == VehicleLimits(theta=0.3, phi=0.3, climb=0.7, descent=0.7, yaw_rate=2.0)
    shipped = ArdroneTransport("ardrone://127.0.0.1").vehicle_limits  # ardrone2.toml
    assert (shipped.theta, shipped.phi, shipped.v_z, shipped.yaw_rate) == (0.52, 0.52, 1.0, 1.745)
    assert shipped.theta_rate is None and shipped.phi_rate is None and shipped.v_z_rate is None


def test_the_ardrone_firmware_climbs_by_itself() -> None:
    # the take-off REF: TRANS_TAKEOFF to about 1 m, PCMD ignored; the controller takes over after it
    assert ArdroneTransport.autonomous_takeoff is True


def test_a_mavlink_vehicle_reports_its_climb_and_descent_maxima() -> None:
    link = MavlinkTransport("mavlink://udpin:127.0.0.1:0?climb_max=2&descent_max=0.8")
    assert link.vehicle_limits == VehicleLimits(climb=2.0, descent=0.8)
    assert link.vehicle_limits.v_z == 0.8
    assert MavlinkTransport("mavlink://udpin:127.0.0.1:0").vehicle_limits == VehicleLimits(climb=2.5, descent=1.5)


@pytest.mark.parametrize("make", [
    lambda: InprocTransport("inproc://", plant=LinearPlant(params_from_data(paper_data()))),
    lambda: SitlTransport("sitl://127.0.0.1:14999"),
    lambda: CanTransport("can://virtual/limits"),
], ids=["inproc", "sitl", "can"])
def test_links_that_know_no_limits_say_none(make: object) -> None:
    link = make()  # type: ignore[operator]
    assert isinstance(link, Transport)
    assert link.vehicle_limits == VehicleLimits()
