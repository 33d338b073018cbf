"""The kill on the lockstep SITL (``sitl://``'s far end) and on ``inproc://``, which it mirrors step for step:
the emergency event cuts the motors wherever the plant is, puts it on the ground below, at rest, and it
stays there reported landed and in emergency; the two give the same numbers throughout."""

from __future__ import annotations

import random

import pytest

from flightctl.links.inproc import InprocTransport
from flightctl.messages import Command
from protocols import hil
from protocols.mavlink import new_codec
from sitl.config import linear_plant_params
from sitl.lockstep import LockstepServer
from sitl.plant.linear import LinearPlant

ADDR = ("127.0.0.1", 40002)
OPTS = {"position_noise": [0.01, 0.01, 0.01], "velocity_noise": 0.02, "turbulence_std": [0.1, 0.1, 0.1]}
INITIAL = (0.2, -0.1, 1.0)
SEED = 5
PERIOD = 0.01
KILL_AT = 60


def _plant() -> LinearPlant:
    return LinearPlant(linear_plant_params(options=OPTS), seed=SEED)


def test_the_kill_puts_the_plant_down_and_matches_inproc_step_for_step() -> None:
    srv = LockstepServer(port=0, plant=_plant())  # sans socket: handle() only
    codec = new_codec()
    setup = {"v": 1, "initial": list(INITIAL), "seed": SEED, "period": PERIOD, "flying": True}
    first = hil.decode(codec, srv.handle(hil.encode_setup(codec, setup), ADDR) or b"")
    plant = _plant()
    plant.reset(INITIAL)
    link = InprocTransport(plant=plant, period=PERIOD, flying=True)
    link.open()
    st0 = link.read_state(0.0)
    assert first.state is not None and st0 is not None and first.state.position == st0.position
    rng = random.Random(3)
    xy_at_kill = None
    for k in range(KILL_AT + 40):
        ctl = (rng.gauss(0, 0.1), rng.gauss(0, 0.1), 0.2, rng.gauss(0, 0.1))
        flags = hil.FLAG_LOCKSTEP
        if k == KILL_AT:
            flags |= hil.EVT_EMERGENCY
            xy_at_kill = link.truth().position[:2]
            assert link.truth().position[2] > 0.9  # in the air
            link.emergency()
        assert srv.session is not None
        reply = srv.handle(hil.encode_command(codec, srv.session.t_us, ctl, flags), ADDR)
        d = hil.decode(codec, reply or b"")
        link.send(Command(0, *ctl))
        st = link.read_state(0.0)
        assert d.state is not None and d.truth is not None and st is not None
        assert d.state.position == st.position and d.state.velocity == st.velocity, k  # the same numbers
        assert tuple(d.truth.position) == tuple(link.truth().position), k
        if k >= KILL_AT:
            assert d.state.status & hil.STATUS_EMERGENCY and d.state.status & hil.STATUS_LANDED
            assert not d.state.status & hil.STATUS_FLYING
            assert st.emergency and st.landed and not st.flying
            assert d.truth.position[2] == 0.0 and tuple(d.truth.velocity) == (0.0, 0.0, 0.0)
            assert tuple(d.truth.position[:2]) == pytest.approx(tuple(xy_at_kill or ()))
        else:
            assert not d.state.status & hil.STATUS_EMERGENCY and st.flying
    # latched: a take-off event after the kill does not start the motors
    assert srv.session is not None
    reply = srv.handle(hil.encode_command(codec, srv.session.t_us, (0.0, 0.0, 1.0, 0.0),
                                          hil.FLAG_LOCKSTEP | hil.EVT_TAKEOFF), ADDR)
    d = hil.decode(codec, reply or b"")
    assert d.state is not None and d.state.status & hil.STATUS_EMERGENCY and d.truth is not None
    assert d.truth.position[2] == 0.0
    link.takeoff()
    link.send(Command(0, 0.0, 0.0, 1.0, 0.0))
    assert link.truth().position[2] == 0.0 and not link.flying


def test_a_kill_on_the_ground_moves_nothing() -> None:
    srv = LockstepServer(port=0, plant=_plant())
    codec = new_codec()
    srv.handle(hil.encode_setup(codec, {"v": 1, "initial": [1.0, 2.0, 0.0], "seed": SEED, "flying": False}), ADDR)
    assert srv.session is not None
    before = srv.session.plant.truth()
    d = hil.decode(codec, srv.handle(hil.encode_command(codec, srv.session.t_us, (0.0, 0.0, 0.0, 0.0),
                                                        hil.FLAG_LOCKSTEP | hil.EVT_EMERGENCY), ADDR) or b"")
    assert d.state is not None and d.state.status & hil.STATUS_EMERGENCY and d.truth is not None
    assert tuple(d.truth.position) == tuple(before.position)
