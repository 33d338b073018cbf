"""Sans-IO lockstep HIL codec (protocols.hil) and the SITL's datagram handler, no sockets."""

import math
import random
import struct

import numpy as np
import pytest

from flightctl.links.base import LinkError
from flightctl.links.sitl import SitlTransport, sim_setup
from protocols import hil
from protocols.mavlink import new_codec
from sitl.lockstep import LockstepServer

ADDR = ("127.0.0.1", 40000)
CTL = (0.1234567890123, -0.0987654321987, 0.333333333333333, 1e-9 + 0.5)


def f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


def test_command_exact_round_trip_is_bit_exact():
    c = new_codec()
    d = hil.decode(c, hil.encode_command(c, 1_230_000, CTL, hil.FLAG_LOCKSTEP | hil.EVT_LAND, mode=128))
    assert d.bad == 0 and d.command is not None
    assert d.command.time_usec == 1_230_000 and d.command.exact
    assert d.command.controls == CTL
    assert d.command.flags == hil.FLAG_LOCKSTEP | hil.EVT_LAND and d.command.mode == 128


def test_command_without_companion_is_float32():
    c = new_codec()
    for data, exact in ((hil.encode_command(c, 5, CTL, exact=False), True), (hil.encode_command(c, 5, CTL), False)):
        cmd = hil.decode(c, data, exact=exact).command
        assert cmd is not None and not cmd.exact
        assert cmd.controls == tuple(f32(v) for v in CTL)
        assert cmd.flags & hil.FLAG_LOCKSTEP


def _state():
    meas = hil.HilState(1.23, (0.1, -0.2, 1.1), (0.01, 0.02, -0.03), (0.05, -0.04, 3.5), hil.STATUS_FLYING)
    truth = hil.HilTruth(1.23, (0.11, -0.21, 1.09), (0.015, 0.025, -0.035), (0.051, -0.041, 3.49), -0.01,
                         (0.3, 0.0, -0.1))
    return meas, truth


def test_state_exact_and_float32_fallback():
    c = new_codec()
    meas, truth = _state()
    data = hil.encode_state(c, meas, truth)
    d = hil.decode(c, data)
    assert d.bad == 0 and d.state == meas and d.truth == truth and d.state.t_us == 1_230_000
    d32 = hil.decode(c, data, exact=False)  # LOCAL_POSITION_NED + ATTITUDE, NED converted back
    s = d32.state
    assert s is not None and not s.exact and s.t_us == 1_230_000 and s.status == hil.STATUS_FLYING
    np.testing.assert_allclose(s.position, meas.position, rtol=1e-6)
    np.testing.assert_allclose(s.velocity, meas.velocity, rtol=1e-6)
    np.testing.assert_allclose(s.attitude[:2], meas.attitude[:2], rtol=1e-6)
    assert math.isclose(s.attitude[2], meas.attitude[2] - 2 * math.pi, rel_tol=1e-6)  # yaw wrapped at the boundary
    # the lean reply (an exact client's) has no float32 duplicates, so no fallback state
    lean = hil.encode_state(c, meas, truth, standard=False)
    assert len(lean) < len(data)
    assert hil.decode(c, lean).state == meas and hil.decode(c, lean, exact=False).state is None


def test_landed_status_in_both_encodings():
    c = new_codec()
    meas, truth = _state()
    meas = hil.HilState(meas.t, meas.position, meas.velocity, meas.attitude, hil.STATUS_LANDED | hil.STATUS_EMERGENCY)
    data = hil.encode_state(c, meas, truth)
    assert hil.decode(c, data).state.status == hil.STATUS_LANDED | hil.STATUS_EMERGENCY
    assert hil.decode(c, data, exact=False).state.status == hil.STATUS_LANDED


def test_setup_multi_chunk_round_trip_and_missing_chunk():
    c = new_codec()
    setup = {"plant": "linear", "blob": "x" * 1000, "initial": [0.0, 0.0, 1.0], "seed": 3}
    data = hil.encode_setup(c, setup)
    d = hil.decode(c, data)
    assert d.setup == setup and d.bad == 0
    first_frame_len = len(hil.encode_setup(c, {"a": 1}))  # one chunk = one TUNNEL frame
    d2 = hil.decode(c, data[: 2 * first_frame_len])  # 2 of 9 chunks arrive
    assert d2.setup is None and d2.bad >= 1


def test_error_text_round_trip():
    c = new_codec()
    assert hil.decode(c, hil.encode_error(c, "lockstep: no session")).error == "lockstep: no session"


def test_random_bytes_never_raise():
    c = new_codec()
    rng = random.Random(4)
    good = hil.encode_command(c, 7, CTL)
    for _ in range(300):
        n = rng.randrange(0, 300)
        junk = bytes(rng.randrange(256) for _ in range(n))
        if rng.random() < 0.3:  # corrupt a real frame
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            junk = bytes(b)
        hil.decode(c, junk)
        hil.decode(c, junk, exact=False)


# -- the SITL's handler, without sockets ------------------------------------------------------------


def _server():
    return LockstepServer(port=0)


def _setup(**kw):
    s = {"v": 1, "initial": [0.0, 0.0, 1.0], "options": {"velocity_noise": [0.01, 0.01, 0.01]}, "seed": 5,
         "period": 0.01, "standard": False}
    s.update(kw)
    return s


def test_handler_setup_step_duplicate_and_sequence():
    srv, c = _server(), new_codec()
    assert hil.decode(c, srv.handle(hil.encode_command(c, 0, CTL), ADDR)).error  # no session yet
    d0 = hil.decode(c, srv.handle(hil.encode_setup(c, _setup()), ADDR))
    assert d0.state is not None and d0.state.t_us == 0 and d0.truth.position == (0.0, 0.0, 1.0)
    r1 = srv.handle(hil.encode_command(c, 0, CTL), ADDR)
    d1 = hil.decode(c, r1)
    assert d1.state.t_us == 10_000 and srv.stats["steps"] == 1
    assert srv.handle(hil.encode_command(c, 0, CTL), ADDR) == r1  # a retry: cached, no second step
    assert srv.stats["steps"] == 1 and srv.stats["duplicates"] == 1
    r2 = srv.handle(hil.encode_command(c, 10_000, CTL), ADDR)
    assert hil.decode(c, r2).state.t_us == 20_000
    assert srv.handle(hil.encode_command(c, 0, CTL), ADDR) is None  # very late retry: silence
    assert "time_usec" in hil.decode(c, srv.handle(hil.encode_command(c, 90_000, CTL), ADDR)).error
    assert hil.decode(c, srv.handle(hil.encode_command(c, 20_000, CTL), ("127.0.0.1", 1))).error  # foreign
    st = srv.stats
    assert st["out_of_sequence"] == 2 and st["foreign"] == 1 and st["no_session"] == 1


def test_handler_matches_the_plant_stepped_directly():
    """One SITL step = one inproc step: same plant, same seed, same noise draws."""
    from flightctl.config import configs_dir
    from sitl.plant.linear import LinearPlant, load_params

    srv, c = _server(), new_codec()
    setup = _setup()
    srv.handle(hil.encode_setup(c, setup), ADDR)
    ref = LinearPlant(load_params(configs_dir() / "paper.toml", setup["options"]), seed=5)
    ref.reset((0.0, 0.0, 1.0))
    ref.measure()
    t_us = 0
    for _ in range(20):
        d = hil.decode(c, srv.handle(hil.encode_command(c, t_us, CTL), ADDR))
        ref.step(*CTL, 0.01)
        m = ref.measure()
        assert d.state.position == m.position and d.state.velocity == m.velocity
        assert d.truth.position == ref.truth().position
        t_us = d.state.t_us


def test_handler_events_land_and_emergency():
    srv, c = _server(), new_codec()
    srv.handle(hil.encode_setup(c, _setup(initial=[0.0, 0.0, 0.1])), ADDR)
    t_us, z = 0, []
    for i in range(100):
        flags = hil.FLAG_LOCKSTEP | (hil.EVT_LAND if i == 0 else 0)
        d = hil.decode(c, srv.handle(hil.encode_command(c, t_us, CTL, flags), ADDR))
        t_us = d.state.t_us
        z.append(d.truth.position[2])
    assert d.state.status & hil.STATUS_LANDED and z[-1] <= 0.02 and t_us == 1_000_000
    d = hil.decode(c, srv.handle(hil.encode_command(c, t_us, CTL, hil.FLAG_LOCKSTEP | hil.EVT_EMERGENCY), ADDR))
    assert d.state.status & hil.STATUS_EMERGENCY


def test_handler_bad_setup_and_garbage_are_counted():
    srv, c = _server(), new_codec()
    d = hil.decode(c, srv.handle(hil.encode_setup(c, _setup(options={"no_such_option": 1})), ADDR))
    assert d.error and "setup" in d.error
    assert srv.handle(b"\xfd\x09\x00garbage", ADDR) is None
    st = srv.stats
    assert st["bad_setups"] == 1 and st["malformed"] == 1


def test_sim_setup_carries_the_model_tfs_only():
    data = {"model": {"T": 0.01, "pitch": {"num": [1.0], "den": [1.0, 2.0], "input_unit": "deg", "paper_discrete": {}}}}
    s = sim_setup("linear", data, {"position_noise": 0.1}, (0.0, 0.0, 1.0), 3, 0.01)
    assert s["model"] == {"pitch": {"num": [1.0], "den": [1.0, 2.0], "input_unit": "deg"}}
    assert s["initial"] == [0.0, 0.0, 1.0] and s["seed"] == 3 and s["flying"] is True


def test_transport_uri_defaults_and_options():
    t = SitlTransport("sitl://")
    assert (t.host, t.port, t.timeout, t.exact, t.setup["standard"]) == ("127.0.0.1", 4560, 1.0, True, False)
    t = SitlTransport("sitl://127.0.0.1:4999?timeout=0.3&exact=0", period=0.02)
    assert (t.port, t.timeout, t.exact, t.period, t.setup["standard"]) == (4999, 0.3, False, 0.02, True)
    with pytest.raises(LinkError):
        SitlTransport("inproc://")
    with pytest.raises(LinkError):
        SitlTransport("sitl://127.0.0.1:1?timeout=0")
