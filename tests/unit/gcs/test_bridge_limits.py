"""The bridge's live constraint-limit parameters and signing persistence, over inproc:// in lockstep."""

import math
import time

import pytest
from pymavlink.dialects.v20 import common as m

from flightctl.config import Section, configs_dir
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.fly import _inproc_options
from flightctl.gcs.bridge import GcsBridge, param_table
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import FlightSupervisor, read_flight_config
from flightctl.runtime.loop import Budgets, Loop
from flightctl.signing import load_key, load_state, state_path
from protocols.mavlink import new_codec, parse_datagram
from protocols.mavlink_signing import enable_signing, signing_timestamp

T = 0.01
KEY = bytes(range(1, 33))
KEY2 = bytes(range(101, 133))
ADDR = ("127.0.0.1", 14550)


def build(key=None, key_path=None):
    import tomllib

    fc = read_flight_config()
    with (configs_dir() / "paper.toml").open("rb") as fh:
        data = tomllib.load(fh)
    ap = Autopilot(read_autopilot_config(Section(data, configs_dir() / "paper.toml"), "hybrid", T=T))
    link = InprocTransport("inproc://", **_inproc_options(T))
    sup = FlightSupervisor(fc, None, autonomous_takeoff=False, gcs_mode=True)
    clk = LockstepClock(T)
    link.open()
    loop = Loop(link, ap, clk, sup, Budgets(send=math.inf), supervisor=sup)
    bridge = GcsBridge("udpin:127.0.0.1:0", sup, ap, loop, signing_key=key, key_path=key_path)
    sup.start(clk.now())
    return bridge, ap, loop, link


def gcs(key=None):
    c = new_codec(255, 190)
    if key is not None:
        enable_signing(c, key, timestamp_fn=lambda: signing_timestamp(time.time()))
    return c


def param_set(bridge, codec, name, value):
    face = bridge.face
    face.receive(codec.param_set_encode(1, 1, name.encode(), value, m.MAV_PARAM_TYPE_REAL32).pack(codec),
                 round(bridge.loop.clock.now() * 1e6), ADDR)
    bridge.loop.step()
    bridge.step(bridge.loop.clock.now())


@pytest.fixture
def rig():
    bridge, ap, loop, link = build()
    try:
        yield bridge, ap, loop
    finally:
        bridge.close()
        link.close()


def test_the_table_shows_the_configured_limits(rig):
    bridge, ap, _ = rig
    t = param_table(bridge.sup, ap)
    assert all(len(n) <= 16 for n in t)
    assert t["MPC_X_UMAX"].value == pytest.approx(math.pi / 6)
    assert t["MPC_Y_UMAX"].value == pytest.approx(math.pi / 3)
    assert t["MPC_Z_UMAX"].value == pytest.approx(25.0)
    assert t["MPC_X_DUMAX"].value == pytest.approx(math.pi / 4)
    assert t["MPC_Z_DUMAX"].value == 0.0  # inf in paper.toml: 0 = none
    assert t["MPC_X_PMAX"].value == t["MPC_Y_PMAX"].value == t["MPC_Z_PMAX"].value == 3.0


def test_umax_change_rebuilds_that_loop_between_steps_and_is_logged(rig):
    bridge, ap, loop = rig
    old_pitch, old_roll = ap.mpcs["pitch"], ap.mpcs["roll"]
    param_set(bridge, gcs(), "MPC_X_UMAX", 0.3)
    new = ap.mpcs["pitch"]
    assert new is not old_pitch and ap.mpcs["roll"] is old_roll
    assert new.cfg.u_max == pytest.approx(0.3) and new.cfg.N == old_pitch.cfg.N
    assert new.u_max_m == pytest.approx(0.3 * new.scale)
    assert bridge.face.param("MPC_X_UMAX") == pytest.approx(0.3)
    assert any(e.kind == "param" and e.detail.startswith("MPC_X_UMAX = 0.3") for e in loop.stats.events)
    for _ in range(5):
        loop.step()


def test_out_of_range_limits_are_refused(rig):
    bridge, ap, loop = rig
    old = ap.mpcs["pitch"]
    for name, value in (("MPC_X_UMAX", 2.0), ("MPC_X_UMAX", 0.0), ("MPC_Z_UMAX", 80.0), ("MPC_Y_DUMAX", -1.0),
                        ("MPC_X_PMAX", 200.0), ("MPC_Z_PMAX", float("nan"))):
        param_set(bridge, gcs(), name, value)
    assert ap.mpcs["pitch"] is old
    assert not any(e.kind == "param" for e in loop.stats.events)


def test_rate_and_position_limits_zero_means_none(rig):
    bridge, ap, _ = rig
    c = gcs()
    param_set(bridge, c, "MPC_Z_DUMAX", 5.0)
    assert ap.mpcs["vertical"].cfg.du_max == pytest.approx(5.0)
    param_set(bridge, c, "MPC_Z_DUMAX", 0.0)
    assert ap.mpcs["vertical"].cfg.du_max == math.inf
    param_set(bridge, c, "MPC_Y_PMAX", 1.5)
    cfg = ap.mpcs["roll"].cfg
    assert (cfg.p_min, cfg.p_max) == (-1.5, 1.5)
    param_set(bridge, c, "MPC_X_PMAX", 0.0)
    cfg = ap.mpcs["pitch"].cfg
    assert (cfg.p_min, cfg.p_max) == (-math.inf, math.inf)
    vmin = ap.mpcs["vertical"].cfg.p_min
    param_set(bridge, c, "MPC_Z_PMAX", 2.0)
    assert ap.mpcs["vertical"].cfg.p_max == 2.0 and ap.mpcs["vertical"].cfg.p_min == vmin


def test_no_key_logs_an_unauthenticated_event(rig):
    _, _, loop = rig
    assert any(e.kind == "security" and "unauthenticated" in e.detail for e in loop.stats.events)


def test_signing_state_is_saved_on_close_and_reloaded(tmp_path):
    key_path = tmp_path / "key"
    key_path.write_text(KEY.hex() + "\n")
    frame_codec = gcs(KEY)
    arm = frame_codec.command_long_encode(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    frame = arm.pack(frame_codec)
    bridge, _, loop, link = build(KEY, key_path)
    try:
        assert any(e.kind == "security" and "signing on" in e.detail for e in loop.stats.events)
        bridge.face.receive(frame, 0, ADDR)
        loop.step()
        bridge.step(loop.clock.now())
        assert bridge.sup.armed
    finally:
        bridge.close()
        link.close()
    st = load_state(state_path(key_path))
    assert st.streams and st.timestamp > 0
    bridge, _, loop, link = build(KEY, key_path)
    try:
        bridge.face.receive(frame, 0, ADDR)  # the captured frame, replayed after the restart
        loop.step()
        bridge.step(loop.clock.now())
        assert not bridge.sup.armed and bridge.face.signing_rejected() == 1
    finally:
        bridge.close()
        link.close()


def test_setup_signing_when_disarmed_persists_the_new_key(tmp_path):
    key_path = tmp_path / "key"
    key_path.write_text(KEY.hex() + "\n")
    bridge, _, loop, link = build(KEY, key_path)
    try:
        c = gcs(KEY)
        msg = c.setup_signing_encode(1, 1, list(KEY2), 0)
        bridge.face.receive(msg.pack(c), 0, ADDR)
        loop.step()
        bridge.step(loop.clock.now())
        assert load_key(key_path) == KEY2
        assert (key_path.stat().st_mode & 0o777) == 0o600
        assert any(e.kind == "security" and "new key written" in e.detail for e in loop.stats.events)
        # what the face sends now is signed with the new key
        out = bridge.face.tick(round(loop.clock.now() * 1e6) + 1_000_000)
        dec = gcs(KEY2)
        assert all(x.get_signed() for d, _ in out for x in parse_datagram(dec, d)[0])
        assert parse_datagram(dec, out[0][0])[0]
    finally:
        bridge.close()
        link.close()


def test_failsafe_timeouts_that_would_skip_the_hover_stage_are_denied():
    bridge, ap, loop, link = build()
    try:
        sup = bridge.sup
        bridge.set_param(0.0, "FS_LINK_TO", 8.0)  # > FS_LAND_TO (5 s): hover stage would vanish
        assert sup.cfg.link_timeout == pytest.approx(0.5)
        assert bridge.face.param("FS_LINK_TO") == pytest.approx(0.5)
        assert any(e.kind == "param_denied" for e in loop.stats.events)
        bridge.set_param(0.0, "FS_LINK_TO", 1.0)
        assert sup.cfg.link_timeout == pytest.approx(1.0)
    finally:
        bridge.close()
        link.close()


def test_a_ground_station_cannot_widen_a_bound_past_the_vehicles_own() -> None:
    import tomllib

    from flightctl.messages import VehicleLimits

    with (configs_dir() / "paper.toml").open("rb") as fh:
        data = tomllib.load(fh)
    ap = Autopilot(read_autopilot_config(Section(data, configs_dir() / "paper.toml"), "hybrid", T=T))
    ap.fly_vehicle(VehicleLimits(theta=0.3, phi=0.3, climb=1.0, descent=1.0))
    sup = FlightSupervisor(read_flight_config(), None, autonomous_takeoff=False, gcs_mode=True)
    table = param_table(sup, ap)
    assert (table["MPC_X_UMAX"].value, table["MPC_X_UMAX"].hi) == (pytest.approx(0.3), pytest.approx(0.3))
    assert table["MPC_Y_UMAX"].hi == pytest.approx(0.3) and table["MPC_Z_UMAX"].hi == pytest.approx(1.0)
