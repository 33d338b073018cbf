"""The lockstep SITL's state replies: from the plant's flat values (the linear plant) or from its
PlantStates (any other plant), byte for byte the same datagrams."""

import random

import pytest

from flightctl.config import configs_dir
from protocols import hil
from protocols.mavlink import new_codec
from sitl.lockstep import LockstepServer
from sitl.plant.linear import LinearPlant, load_params

ADDR = ("127.0.0.1", 40001)


class StatesOnly:
    """A plant without ``measure_and_truth_values``: everything else forwarded to the wrapped one."""

    def __init__(self, plant):
        object.__setattr__(self, "_plant", plant)

    def __getattr__(self, name):
        if name == "measure_and_truth_values":
            raise AttributeError(name)
        return getattr(self._plant, name)

    def __setattr__(self, name, value):
        setattr(self._plant, name, value)


def _plant():
    opts = {"position_noise": [0.01, 0.02, 0.03], "velocity_noise": 0.05, "attitude_noise": 0.001,
            "turbulence_std": [0.1, 0.1, 0.1]}
    return LinearPlant(load_params(configs_dir() / "paper.toml", opts), seed=1)


@pytest.mark.parametrize("standard", [True, False])
def test_replies_from_flat_values_equal_replies_from_plant_states(standard):
    fast, ref = LockstepServer(port=0, plant=_plant()), LockstepServer(port=0, plant=StatesOnly(_plant()))
    setup = {"v": 1, "initial": [0.2, 0.1, 1.0], "seed": 8, "standard": standard}
    ca, cb = new_codec(), new_codec()
    a, b = fast.handle(hil.encode_setup(ca, setup), ADDR), ref.handle(hil.encode_setup(cb, setup), ADDR)
    assert a == b
    assert fast.session._values is not None and ref.session._values is None  # both ways really taken
    rng = random.Random(2)
    for k in range(150):
        ctl = tuple(rng.gauss(0, 0.2) for _ in range(4))
        flags = hil.FLAG_LOCKSTEP | (hil.EVT_LAND if k == 100 else 0) | (hil.EVT_EMERGENCY if k == 140 else 0)
        t_us = fast.session.t_us
        a = fast.handle(hil.encode_command(ca, t_us, ctl, flags), ADDR)
        b = ref.handle(hil.encode_command(cb, t_us, ctl, flags), ADDR)
        assert a == b, k
    assert hil.decode(ca, a).state.status & hil.STATUS_EMERGENCY
    assert fast.stats == ref.stats and fast.stats["steps"] == 150
