"""Signing leftovers of the GCS face: the unauthenticated warning, SETUP_SIGNING, replays, restarts."""

import time

from pymavlink.dialects.v20 import common as m

from flightctl.gcs import Arm, GcsFace, Telemetry
from flightctl.gcs.face import UNAUTHENTICATED_TEXT
from flightctl.signing import SigningStateStore, load_state, save_state, state_path
from protocols.mavlink import new_codec, parse_datagram
from protocols.mavlink_signing import SigningState, enable_signing, signing_timestamp

KEY = bytes(range(1, 33))
KEY2 = bytes(range(101, 133))
ADDR = ("127.0.0.1", 14550)


def wall() -> int:
    return signing_timestamp(time.time())


def gcs(key=KEY, fn=wall):
    c = new_codec(255, 190)
    if key is not None:
        enable_signing(c, key, timestamp_fn=fn)
    return c


def arm_cmd(codec):
    return codec.command_long_encode(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec)


def heartbeat(codec):
    return codec.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(codec)


def setup_signing(codec, key, ts=0):
    return codec.setup_signing_encode(1, 1, list(key), ts).pack(codec)


def requests(face):
    out = []
    while (r := face.next_request()) is not None:
        out.append(r)
    return out


def texts(out, key=None):
    dec = new_codec(255, 191)
    if key is not None:
        enable_signing(dec, key, timestamp_fn=wall)
    return [x.text for data, _ in out for x in parse_datagram(dec, data)[0] if x.get_type() == "STATUSTEXT"]


def test_without_a_key_the_first_gcs_heartbeat_gets_one_unauthenticated_warning():
    face = GcsFace(signing_clock=wall)
    assert face.unauthenticated and not face.signing
    out = face.tick(0, Telemetry(t_us=0))
    assert UNAUTHENTICATED_TEXT not in texts(out)  # nobody spoke yet
    c = gcs(None)
    face.receive(heartbeat(c), 1000, ADDR)
    assert texts(face.tick(1000, Telemetry(t_us=1000))).count(UNAUTHENTICATED_TEXT) == 1
    face.receive(arm_cmd(c), 2000, ADDR)
    face.receive(heartbeat(c), 2000, ADDR)  # once only
    assert UNAUTHENTICATED_TEXT not in texts(face.tick(2000, Telemetry(t_us=2000)))
    assert requests(face) == [Arm(True)]  # unsigned commands still work without a key


def test_with_a_key_there_is_no_unauthenticated_warning():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    assert not face.unauthenticated and face.signing
    face.receive(heartbeat(gcs()), 0, ADDR)
    assert UNAUTHENTICATED_TEXT not in texts(face.tick(0, Telemetry(t_us=0)), KEY)


def test_a_replayed_signed_command_is_rejected_by_the_face():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    frame = arm_cmd(gcs())
    face.receive(frame, 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert requests(face) == [Arm(True)]
    before = face.signing_rejected()
    face.receive(frame, 2_000_000, ADDR)  # the same bytes again, after the 1 s retry window
    face.tick(2_000_000, Telemetry(t_us=2_000_000))
    assert requests(face) == []
    assert face.signing_rejected() == before + 1


def test_a_forged_high_timestamp_does_not_lock_out_the_genuine_station():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    forger = gcs(bytes(32 * [9]), fn=lambda: wall() + 10**9)
    face.receive(arm_cmd(forger), 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert requests(face) == []
    face.receive(arm_cmd(gcs()), 1000, ADDR)
    face.tick(1000, Telemetry(t_us=1000))
    assert requests(face) == [Arm(True)]


def test_a_restart_with_the_saved_state_rejects_the_last_runs_frames(tmp_path):
    frame = arm_cmd(gcs())
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    face.receive(frame, 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert requests(face) == [Arm(True)]
    path = state_path(tmp_path / "key")
    assert path.name == "key.timestamp"
    save_state(path, face.signing_state())
    # without the saved state a fresh face accepts the captured frame (it is < 60 s old): the window
    fresh = GcsFace(signing_clock=wall)
    fresh.enable_signing(KEY)
    fresh.receive(frame, 0, ADDR)
    fresh.tick(0, Telemetry(t_us=0))
    assert requests(fresh) == [Arm(True)]
    # with it the replay is rejected, and a new genuine frame passes
    restarted = GcsFace(signing_clock=wall)
    restarted.enable_signing(KEY, state=load_state(path))
    restarted.receive(frame, 0, ADDR)
    restarted.tick(0, Telemetry(t_us=0))
    assert requests(restarted) == [] and restarted.signing_rejected() == 1
    restarted.receive(arm_cmd(gcs()), 1000, ADDR)
    restarted.tick(1000, Telemetry(t_us=1000))
    assert requests(restarted) == [Arm(True)]


def test_our_timestamps_start_above_the_saved_ones_even_without_a_clock():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY, timestamp_fn=lambda: 0)
    face.tick(0, Telemetry(t_us=0))
    first = face.signing_state().timestamp
    assert first > 0  # one per signed frame sent
    again = GcsFace(signing_clock=wall)
    again.enable_signing(KEY, state=SigningState(first), timestamp_fn=lambda: 0)
    out = again.tick(0, Telemetry(t_us=0))
    data = out[0][0]
    ts = int.from_bytes(data[-12:-6], "little")
    assert ts > first


def test_setup_signing_is_refused_while_armed_and_for_the_zero_key():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    c = gcs()
    face.receive(setup_signing(c, KEY2), 0, ADDR)
    assert "SETUP_SIGNING refused: armed (disarm first)" in texts(face.tick(0, Telemetry(t_us=0, armed=True)), KEY)
    assert face.take_new_key() is None
    face.receive(setup_signing(c, bytes(32)), 1000, ADDR)
    assert any("zero key" in t for t in texts(face.tick(1000, Telemetry(t_us=1000)), KEY))
    assert face.take_new_key() is None
    assert face.counters.extra["setup_signing_refused"] == 2
    # still the old key
    face.receive(arm_cmd(c), 2000, ADDR)
    face.tick(2000, Telemetry(t_us=2000))
    assert requests(face) == [Arm(True)]


def test_setup_signing_when_disarmed_switches_the_key_and_hands_it_over():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    face.receive(setup_signing(gcs(), KEY2, wall()), 0, ADDR)
    out = face.tick(0, Telemetry(t_us=0))
    assert "Signing key updated" in texts(out, KEY2)
    assert face.take_new_key() == KEY2 and face.take_new_key() is None
    face.receive(arm_cmd(gcs(KEY)), 1000, ADDR)  # the old key no longer works
    face.tick(1000, Telemetry(t_us=1000))
    assert requests(face) == []
    face.receive(arm_cmd(gcs(KEY2)), 2000, ADDR)
    face.tick(2000, Telemetry(t_us=2000))
    assert requests(face) == [Arm(True)]


def test_unsigned_setup_signing_is_rejected_when_signing_is_on():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    face.receive(setup_signing(gcs(None), KEY2), 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert face.take_new_key() is None and face.signing_rejected() == 1


def test_setup_signing_without_a_key_turns_signing_on():
    face = GcsFace(signing_clock=wall)
    face.receive(setup_signing(gcs(None), KEY2), 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert face.take_new_key() == KEY2 and face.signing
    face.receive(arm_cmd(gcs(None)), 1000, ADDR)
    face.tick(1000, Telemetry(t_us=1000))
    assert requests(face) == []


def test_state_store_writes_at_most_every_interval_and_merges(tmp_path):
    path = tmp_path / "k.timestamp"
    store = SigningStateStore(path, min_interval_s=5.0)
    assert store.load() == SigningState()
    assert store.maybe_save(SigningState(10, {(0, 255, 190): 7}), 0.0)
    assert not store.maybe_save(SigningState(20), 1.0)  # too soon
    assert load_state(path).timestamp == 10
    assert store.maybe_save(SigningState(20), 6.0)
    st = load_state(path)
    assert st.timestamp == 20 and st.streams == {(0, 255, 190): 7}  # streams kept across saves
    assert (path.stat().st_mode & 0o777) == 0o600
    assert not store.save(SigningState(5))  # nothing newer: no write
    path.write_text("garbage")
    assert load_state(path) == SigningState()
