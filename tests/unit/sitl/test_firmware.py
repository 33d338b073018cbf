"""The emulated AR.Drone firmware, pure (simulated time, no sockets)."""

import math

import pytest

from protocols.ardrone.navdata import CtrlState, DroneState, HoveringState, decode_navdata
from sitl.config import CONFIGS
from sitl.firmware import Firmware, FirmwareConfig, Phase
from sitl.plant.linear import LinearPlant, load_params

MS = 1000
TAKEOFF = b"AT*REF=%d,290718208\r"
LAND = b"AT*REF=%d,290717696\r"
EMERG = b"AT*REF=%d,290717952\r"


def make(**cfg):
    params = load_params(CONFIGS / "paper.toml", {})
    return Firmware(LinearPlant(params, seed=1), FirmwareConfig(**cfg))


class Driver:
    """Sends numbered AT commands to the firmware every 30 ms of simulated time (like node)."""

    def __init__(self, fw: Firmware) -> None:
        self.fw, self.seq, self.t = fw, 0, 0

    def at(self, cmd: bytes) -> None:
        self.seq += 1
        self.fw.receive_at(cmd % self.seq if b"%d" in cmd else cmd, self.t)

    def run(self, seconds: float, *cmds: bytes, until=None) -> None:
        end = self.t + round(seconds * 1e6)
        while self.t < end:
            self.t += 30 * MS
            for c in cmds:
                self.at(c)
            self.fw.advance(self.t)
            if until is not None and until():
                return


def pcmd(roll=0.0, pitch=0.0, gaz=0.0, yaw=0.0, flag=1) -> bytes:
    import struct

    f = [struct.unpack("<i", struct.pack("<f", v))[0] for v in (roll, pitch, gaz, yaw)]
    return b"AT*PCMD=%%d,%d,%d,%d,%d,%d\r" % (flag, *f)


def fly(fw: Firmware) -> Driver:
    d = Driver(fw)
    d.at(TAKEOFF)
    d.run(8.0, pcmd(flag=0), until=lambda: fw.phase is Phase.HOVERING)
    assert fw.phase is Phase.HOVERING
    return d


def test_landed_plant_is_frozen_and_ftrim_optional():
    fw = make()
    d = Driver(fw)
    d.at(b"AT*FTRIM=%d\r")
    d.run(1.0, pcmd(gaz=1.0))
    assert fw.phase is Phase.LANDED and fw.truth().position[2] == 0.0 and fw.ftrims == 1
    fw2 = make()
    fly(fw2)  # no FTRIM needed


def test_takeoff_climbs_to_one_metre_then_hovers():
    fw = make()
    d = fly(fw)
    z = fw.truth().position[2]
    assert 0.9 <= z <= 1.1
    d.run(2.0, pcmd(flag=0))
    assert abs(fw.truth().position[2] - z) < 0.1 and fw.phase is Phase.HOVERING


def test_pcmd_scaling_and_signs_after_config():
    fw = make()
    d = fly(fw)
    for key, val in (("euler_angle_max", "0.4"), ("control_vz_max", "500"), ("control_yaw", "2.0")):
        d.at(b'AT*CONFIG=%%d,"control:%s","%s"\r' % (key.encode(), val.encode()))
        d.at(b"AT*CTRL=%d,5,0\r")
    assert (fw.euler_angle_max, fw.control_vz_max, fw.control_yaw) == (0.4, 500.0, 2.0)
    d.run(1.0, pcmd(roll=0.5, pitch=-0.5, gaz=0.2, yaw=0.25))
    assert fw.phase is Phase.FLYING
    u = fw.inputs
    assert (u.theta_in, u.phi_in, u.v_z_in, u.yaw_rate) == pytest.approx((0.2, -0.2, 0.1, -0.5))
    tr = fw.truth()
    assert tr.velocity[0] > 0.2 or tr.velocity[1] < 0  # pitch forward / roll right (yaw rotates the frame)
    d.run(0.1, pcmd(flag=0))
    assert fw.phase is Phase.HOVERING and fw.inputs.theta_in == 0.0


def test_config_values_are_clamped_to_sdk_ranges():
    fw = make()
    d = Driver(fw)
    d.at(b'AT*CONFIG=%d,"control:euler_angle_max","3.0"\r')
    d.at(b'AT*CONFIG=%d,"control:control_vz_max","nonsense"\r')
    assert fw.euler_angle_max == 0.52 and fw.control_vz_max == 700.0


def test_land_descends_to_ground():
    fw = make()
    d = fly(fw)
    d.at(LAND)
    d.run(6.0, pcmd(flag=0), until=lambda: fw.phase is Phase.LANDED)
    assert fw.phase is Phase.LANDED and fw.truth().position[2] == 0.0


def test_emergency_cuts_motors_and_toggles_back():
    fw = make()
    d = fly(fw)
    d.at(EMERG)
    assert fw.phase is Phase.EMERGENCY and fw.truth().position[2] == 0.0
    fw.receive_wakeup(b"\x01", d.t)
    nav = decode_navdata(fw.build_navdata(d.t))
    assert DroneState.EMERGENCY in nav.state and DroneState.FLY not in nav.state
    d.at(TAKEOFF)  # latched bit 9 but in emergency: no take-off
    d.run(0.5)
    assert fw.phase is Phase.EMERGENCY
    d.at(LAND)
    d.at(EMERG)  # bit 8 rising again: reset
    assert fw.phase is Phase.LANDED


def test_com_watchdog_bit_then_hover_then_land():
    fw = make(com_lost_us=500_000, com_watchdog_s=0.5)
    d = fly(fw)
    fw.receive_wakeup(b"\x01", d.t)
    d.at(b'AT*CONFIG=%d,"general:navdata_demo","TRUE"\r')
    d.at(b"AT*COMWDG=%d\r")
    d.run(0.3, pcmd(pitch=-0.5))
    assert fw.phase is Phase.FLYING
    t0 = d.t
    assert DroneState.COM_WATCHDOG not in decode_navdata(fw.build_navdata(t0)).state
    fw.advance(t0 + 60 * MS)
    assert DroneState.COM_WATCHDOG in decode_navdata(fw.build_navdata(t0 + 60 * MS)).state
    fw.advance(t0 + 510 * MS)
    nav = decode_navdata(fw.build_navdata(t0 + 510 * MS))
    assert fw.phase is Phase.HOVERING and fw.inputs.theta_in == 0.0
    assert nav.demo is not None and nav.demo.major == CtrlState.HOVERING and nav.demo.minor == HoveringState.LOST_COM
    assert DroneState.COM_LOST in nav.state
    fw.advance(t0 + 1_020 * MS)
    assert fw.phase is Phase.LANDING
    fw.advance(t0 + 6_000 * MS)
    assert fw.phase is Phase.LANDED


def test_navdata_rates_demo_and_full():
    fw = make()
    fw.receive_wakeup(b"\x01\x00\x00\x00", 0)
    n = sum(fw.navdata(t * MS) is not None for t in range(0, 1000))
    assert 14 <= n <= 16
    first = decode_navdata(fw.build_navdata(1_000 * MS))
    assert first.bootstrap
    fw.receive_at(b'AT*CONFIG=1,"general:navdata_demo","FALSE"\r', 1_000 * MS)
    n = sum(fw.navdata(t * MS) is not None for t in range(1_001, 2_001))
    assert 195 <= n <= 205


def test_a_late_navdata_call_counts_the_periods_missed_in_the_sequence():
    fw = make()
    fw.receive_wakeup(b"\x01\x00\x00\x00", 0)
    fw.receive_at(b'AT*CONFIG=1,"general:navdata_demo","FALSE"\r', 0)
    seqs = [decode_navdata(p).sequence for t in range(0, 100) if (p := fw.navdata(t * MS)) is not None]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and len(seqs) == 20  # every 5 ms, one number each
    last, due = seqs[-1], fw.next_navdata_us
    assert due is not None
    late = fw.navdata(due + 300 * MS)  # the emulator stalled for 0.3 s while the plant flew on
    assert late is not None
    assert decode_navdata(late).sequence == last + 61  # the 60 periods missed count as lost packets
    assert fw.next_navdata_us == due + 305 * MS
    nxt = fw.navdata(due + 305 * MS)
    assert nxt is not None and decode_navdata(nxt).sequence == last + 62  # on time again: one more


def test_navdata_values_in_protocol_units():
    fw = make()
    d = fly(fw)
    fw.receive_wakeup(b"\x01", d.t)
    d.at(b'AT*CONFIG=%d,"general:navdata_demo","TRUE"\r')
    nav = decode_navdata(fw.build_navdata(d.t), require_checksum=True)
    demo = nav.demo
    assert demo is not None
    assert DroneState.FLY in nav.state and DroneState.NAVDATA_DEMO in nav.state and DroneState.COMMAND in nav.state
    assert abs(demo.altitude - fw.truth().position[2] * 1000) < 50  # mm (noise ~5 mm)
    assert demo.battery_percent <= 100 and demo.major == CtrlState.HOVERING


def test_battery_drains_and_low_battery_bit():
    fw = make(battery_start_pct=20.5, battery_drain_pct_s=1.0)
    d = fly(fw)
    d.run(2.0, pcmd(flag=0))
    assert fw.battery_pct < 20.0
    assert DroneState.VBAT_LOW in fw.state_bits()


def test_psi_wraps_within_180_degrees():
    fw = make()
    d = fly(fw)
    d.run(3.0, pcmd(yaw=-1.0))  # CCW at 1.745 rad/s: more than half a turn
    assert fw.truth().attitude[2] > math.pi
    fw.receive_wakeup(b"\x01", d.t)
    d.at(b'AT*CONFIG=%d,"general:navdata_demo","TRUE"\r')
    demo = decode_navdata(fw.build_navdata(d.t)).demo
    assert demo is not None and -180000.0 < demo.psi <= 180000.0


def test_garbage_never_raises():
    fw = make()
    for junk in (b"", b"\xff" * 2000, b"AT*REF=", b"AT*PCMD=1,1,x,y\r\n", bytes(range(256))):
        fw.receive_at(junk, 0)
    assert fw.phase is Phase.LANDED and fw.session.malformed >= 4


def test_velocity_bias_is_added_to_navdata_velocities_in_the_body_frame_while_airborne():
    clean, biased = make(), make(velocity_bias_x=0.03, velocity_bias_y=-0.02)
    for fw in (clean, biased):
        fw.receive_wakeup(b"\x01", 0)
        fw.receive_at(b'AT*CONFIG=1,"general:navdata_demo","TRUE"\r', 0)
        demo = decode_navdata(fw.build_navdata(0)).demo
        assert demo is not None and demo.vx == 0.0 and demo.vy == 0.0  # on the ground: at rest, no bias
    d0, d1 = Driver(clean), Driver(biased)
    for fw, d in ((clean, d0), (biased, d1)):  # same seed, same commands: the same plant and the same noise
        d.seq = 1
        d.at(TAKEOFF)
        d.run(8.0, pcmd(flag=0), until=lambda fw=fw: fw.phase is Phase.HOVERING)
    assert d0.t == d1.t and biased.phase is Phase.HOVERING
    a, b = decode_navdata(clean.build_navdata(d0.t)).demo, decode_navdata(biased.build_navdata(d1.t)).demo
    assert a is not None and b is not None
    assert b.vx - a.vx == pytest.approx(30.0, abs=1e-3)  # mm/s, forward
    assert b.vy - a.vy == pytest.approx(20.0, abs=1e-3)  # navdata vy points right: y-left bias -0.02 -> +20
    assert b.vz == a.vz and b.altitude == a.altitude
    assert clean.truth().velocity == biased.truth().velocity  # the bias is in the sensor, not the airframe


def test_velocity_bias_from_the_firmware_table():
    cfg = FirmwareConfig.from_table({"velocity_bias_x": 0.05, "velocity_bias_y": 0})
    assert (cfg.velocity_bias_x, cfg.velocity_bias_y) == (0.05, 0.0)
