"""The AR.Drone driver's unit/sign mapping, both ways, against the SITL firmware's inverse."""

import math

import pytest

from flightctl.links.ardrone import Scaling, command_to_pcmd, demo_to_si, navdata_to_state
from flightctl.messages import Command
from protocols.ardrone.at import PcmdFlag, parse_command
from protocols.ardrone.events import Move
from protocols.ardrone.navdata import DroneState, NavdataDemo, decode_navdata, encode_navdata
from sitl.firmware import move_to_inputs, plant_to_demo
from sitl.plant.linear import PlantState

SC = Scaling(euler_angle_max=0.5, control_vz_max=1000.0, control_yaw=2.0)


def test_signs_forward_left_up_ccw():
    p = command_to_pcmd(Command(0, theta_in=0.25, phi_in=0.1, v_z_in=0.5, yaw_rate=1.0), SC)
    assert p.progressive
    assert p.pitch == pytest.approx(-0.5)  # nose down = forward (+x)
    assert p.roll == pytest.approx(-0.2)  # roll left = +y
    assert p.gaz == pytest.approx(0.5)  # up
    assert p.yaw == pytest.approx(-0.5)  # CCW = negative (PCMD yaw > 0 is clockwise)


def test_clipping_hover_and_nan():
    p = command_to_pcmd(Command(0, theta_in=5.0, phi_in=-5.0, v_z_in=-9.0, yaw_rate=99.0), SC)
    assert (p.pitch, p.roll, p.gaz, p.yaw) == (-1.0, 1.0, -1.0, -1.0)
    h = command_to_pcmd(Command(0, 0.3, 0.3, 0.3, hover=True), SC)
    assert h.flags == PcmdFlag.NONE and (h.roll, h.pitch, h.gaz, h.yaw) == (0.0, 0.0, 0.0, 0.0)
    n = command_to_pcmd(Command(0, math.nan, 0.0, 0.0), SC)
    assert not n.progressive
    zero = command_to_pcmd(Command(0, 0.0, 0.0, 0.0), SC)
    assert zero.progressive  # zero tilt is a command, not "hover"


@pytest.mark.parametrize(
    "theta,phi,vz,yaw",
    [(0.1, 0.0, 0.0, 0.0), (-0.2, 0.3, -0.4, 0.7), (0.0, -0.45, 0.9, -1.9), (0.05, 0.05, 0.05, 0.05)],
)
def test_command_round_trip_through_the_wire_and_the_firmware(theta, phi, vz, yaw):
    cmd = Command(0, theta_in=theta, phi_in=phi, v_z_in=vz, yaw_rate=yaw)
    wire = command_to_pcmd(cmd, SC).encode()
    move = Move.from_command(parse_command(wire.rstrip(b"\r")))  # type: ignore[arg-type]
    u = move_to_inputs(move.roll, move.pitch, move.gaz, move.yaw, SC.euler_angle_max, SC.control_vz_max, SC.control_yaw)
    assert (u.theta_in, u.phi_in, u.v_z_in, u.yaw_rate) == pytest.approx((theta, phi, vz, yaw), abs=1e-6)


def test_node_ar_drone_forward_pcmd_means_plus_x():
    move = Move.from_command(parse_command(b"AT*PCMD=2,1,0,-1085485875,0,0"))  # type: ignore[arg-type]
    u = move_to_inputs(move.roll, move.pitch, move.gaz, move.yaw, 0.5, 1000.0, 2.0)
    assert u.theta_in == pytest.approx(0.4)  # pitch -0.8 * 0.5 rad, positive = toward +x


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0, math.pi - 0.01, 3.0])
def test_navdata_round_trip_from_plant_to_vehicle_state(psi):
    vel = (0.3 * math.cos(psi) - 0.2 * math.sin(psi), 0.3 * math.sin(psi) + 0.2 * math.cos(psi), -0.1)
    ps = PlantState(t=1.0, position=(5.0, 6.0, 1.234), velocity=vel, attitude=(0.05, -0.1, psi))
    demo = plant_to_demo(ps, battery_pct=87.0)
    assert -180000.0 < demo.psi <= 180000.0
    assert demo.vx == pytest.approx(300.0, abs=1e-3) and demo.vy == pytest.approx(-200.0, abs=1e-3)  # vy right
    assert demo.vz == pytest.approx(100.0, abs=1e-3)  # vz down
    assert demo.theta == pytest.approx(math.degrees(0.1) * 1000, rel=1e-5)  # nose up positive
    raw = encode_navdata(DroneState.FLY | DroneState.NAVDATA_DEMO, 7, [demo])
    st = navdata_to_state(decode_navdata(raw, require_checksum=True), 123, (1.0, 2.0), psi0=0.0)
    assert st is not None
    assert st.position == pytest.approx((1.0, 2.0, 1.234), abs=1e-3)
    assert st.velocity == pytest.approx(vel, abs=1e-5)
    assert st.attitude[:2] == pytest.approx((0.05, -0.1), abs=1e-6)
    assert math.remainder(st.attitude[2] - psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert st.battery_pct == 87.0 and st.flying and not st.emergency
    assert st.flags & DroneState.FLY


def test_demo_to_si_units():
    si = demo_to_si(NavdataDemo(theta=1000.0, phi=-2000.0, psi=90000.0, altitude=1500, vx=100.0, vy=50.0, vz=-20.0))
    assert si.attitude == pytest.approx((math.radians(2), math.radians(-1), math.radians(-90)))
    assert si.body_velocity == pytest.approx((0.1, -0.05, 0.02))
    assert si.altitude == 1.5


def test_scaling_rejects_nonsense():
    with pytest.raises(ValueError):
        Scaling(euler_angle_max=0.0)
