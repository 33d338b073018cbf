"""can:// against the SITL's CAN vehicle on python-can's virtual bus (two Bus objects on one channel,
python-can's back2back style): take-off, waypoints, land through ``run_fly``; malformed frames are
counted and dropped."""

import uuid

import can
import pytest

from flightctl.fly import run_fly
from flightctl.links.can import CanTransport
from protocols.can import FrameId, StateFrame, encode
from sitl.can_vehicle import CanVehicleServer

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.8
y = 0.0
z = 1.0
hold_s = 3.0
[[leg]]
x = 0.8
y = 0.5
z = 1.0
hold_s = 3.0
"""


@pytest.fixture()
def channel():
    return f"flightctl-{uuid.uuid4().hex[:8]}"  # a private virtual channel per test


def test_flies_over_virtual_can_and_drops_malformed_frames(tmp_path, channel):
    m = tmp_path / "short.toml"
    m.write_text(MISSION)
    srv = CanVehicleServer(f"virtual/{channel}", seed=1).start()
    rogue = can.Bus(interface="virtual", channel=channel)
    sent = {"n": 0}

    def inject():
        if sent["n"] == 0 and srv.truth().position[2] > 0.8:
            sent["n"] = 1
            good = encode(StateFrame(FrameId.POSITION, (5.0, 5.0, 5.0), 0))
            bad_crc = bytearray(good.data)
            bad_crc[1] ^= 0xFF
            rogue.send(can.Message(arbitration_id=0x200, data=bytes(good.data[:6]), is_extended_id=False))  # DLC 6
            rogue.send(can.Message(arbitration_id=0x200, data=bytes(bad_crc), is_extended_id=False))  # bad CRC
            rogue.send(can.Message(arbitration_id=0x100, data=bytes(3), is_extended_id=False))  # short command
        return False

    try:
        doc = run_fly(f"can://virtual/{channel}", m, install_signals=False, max_duration=30, stop=inject)
        truth = srv.truth()
        vstats = dict(srv.vehicle.stats)
    finally:
        rogue.shutdown()
        srv.stop()
    states = [e["detail"].split(" (")[0] for e in doc["events"] if e["kind"] == "state"]
    assert states == ["LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION",
                      "MISSION -> LANDING", "LANDING -> LANDED"]
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    assert doc["metrics"]["final_abs_error"]["x"] < 0.15 and doc["metrics"]["final_abs_error"]["z"] < 0.1
    assert sent["n"] == 1
    assert doc["link_health"]["malformed"] == 3  # DLC 6 + bad CRC on 0x200, the short 0x100 too: all dropped
    assert vstats["malformed"] == 3  # the vehicle sees (and drops) all three too
    assert truth.position[2] < 0.05 and abs(truth.position[0] - 0.8) < 0.15 and abs(truth.position[1] - 0.5) < 0.15


def test_link_counts_stale_and_foreign_frames(channel):
    link = CanTransport(f"can://virtual/{channel}")
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        link.open()
        from protocols.can import Phase, StatusFlags, StatusFrame

        def sample(seq):
            for fid in (FrameId.POSITION, FrameId.VELOCITY, FrameId.ATTITUDE):
                peer.send(encode(StateFrame(fid, (0.1, 0.2, 0.3), seq)))
            peer.send(encode(StatusFrame(seq, Phase.LANDED, StatusFlags.LANDED, 90, 0)))

        sample(10)
        st = link.read_state(0.5)
        assert st is not None and st.position == pytest.approx((0.1, 0.2, 0.3)) and st.landed
        sample(9)  # older sequence number: stale
        peer.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
        assert link.read_state(0.2) is None
        h = link.health()
        assert h.stale == 4 and h.foreign == 1 and h.malformed == 0
    finally:
        link.close()
        peer.shutdown()
    with pytest.raises(Exception, match="INTERFACE/CHANNEL"):
        CanTransport("can://virtual")
