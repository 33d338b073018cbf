"""The peers of the link contract suite: for every scheme in ``flightctl.links.REGISTRY``, the real
vehicle on the other side (python-can's back2back tests are the model: the same cases, every bus).

A new link is in the registry, hence parametrized here automatically; its test fails until it has a
peer in :data:`PEERS`. Everything is on 127.0.0.1 (free ports) or a private python-can ``virtual``
channel; every server a peer starts is stopped, bounded in time, when the test ends.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from flightctl import links
from flightctl.links.base import Transport

STOP_TIMEOUT_S = 3.0
"""Each server's ``stop()`` joins its thread at most this long."""


@dataclass
class Peer:
    """One scheme's vehicle, running for one test.

    uri, options: what builds a link to it (through the registry, as ``fly`` does); ``options()``
        gives fresh ones for every link.
    lockstep: time moves only with ``send`` (a read without a send gives the same instant again).
    simulated: ``truth()`` has the plant's state (else None: a vehicle link).
    quiet: makes the vehicle stop answering (None: nothing to silence, the plant is in this process).
    bad_uris: URIs of this scheme the link must refuse (besides the ones every scheme refuses).
    """

    scheme: str
    uri: str
    options: Callable[[], dict[str, Any]] = dict
    lockstep: bool = False
    simulated: bool = False
    quiet: Callable[[], None] | None = None
    bad_uris: tuple[str, ...] = ()

    def link(self, uri: str | None = None) -> Transport:
        return links.open_link(self.uri if uri is None else uri, **self.options())


def _inproc() -> Iterator[Peer]:
    from flightctl.fly import _inproc_options

    # the plant is the peer, in this process: a fresh one on the ground for every link
    yield Peer("inproc", "inproc://", lambda: _inproc_options(0.01), lockstep=True, simulated=True)


def _ardrone() -> Iterator[Peer]:
    from sitl.server import ArdroneServer

    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=1).start()
    try:
        at, nav = srv.at_address[1], srv.navdata_address[1]

        def quiet() -> None:
            srv.navdata_enabled = False

        yield Peer("ardrone", f"ardrone://127.0.0.1?at={at}&navdata={nav}", lambda: {"connect_timeout": 5.0},
                   quiet=quiet,
                   bad_uris=("ardrone://", "ardrone://127.0.0.1?at=x", "ardrone://127.0.0.1?navdata=70000",
                             "ardrone://127.0.0.1?at=0"))
    finally:
        srv.stop(timeout=STOP_TIMEOUT_S)


def _sitl() -> Iterator[Peer]:
    from sitl.lockstep import LockstepServer

    srv = LockstepServer(port=0).start()
    try:
        yield Peer("sitl", srv.uri, lockstep=True, simulated=True, quiet=lambda: srv.stop(timeout=STOP_TIMEOUT_S),
                   bad_uris=(f"{srv.uri}?timeout=0", f"{srv.uri}?timeout=soon", f"{srv.uri}?spin=fast",
                             f"{srv.uri}?retry=-1"))
    finally:
        srv.stop(timeout=STOP_TIMEOUT_S)


def _mavlink() -> Iterator[Peer]:
    from sitl.mavlink_vehicle import MavlinkVehicleServer

    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    try:
        port = srv.address[1]

        def quiet() -> None:
            srv.send_enabled = False

        yield Peer("mavlink", f"mavlink://udpout:127.0.0.1:{port}", quiet=quiet,
                   bad_uris=("mavlink://", "mavlink://udpout:127.0.0.1", "mavlink://carrier-pigeon",
                             f"mavlink://udpout:127.0.0.1:{port}?rate=fast",
                             f"mavlink://udpout:127.0.0.1:{port}?sysid=0",
                             f"mavlink://udpout:127.0.0.1:{port}?target=abc"))
    finally:
        srv.stop(timeout=STOP_TIMEOUT_S)


def _can() -> Iterator[Peer]:
    from sitl.can_vehicle import CanVehicleServer

    channel = f"flightctl-contract-{uuid.uuid4().hex[:8]}"  # a private virtual channel per test
    srv = CanVehicleServer(f"virtual/{channel}", seed=1).start()
    try:
        def quiet() -> None:
            srv.send_enabled = False

        yield Peer("can", f"can://virtual/{channel}", quiet=quiet,
                   bad_uris=("can://virtual", "can:///vcan0", f"can://virtual/{channel}?takeoff_alt=-1",
                             f"can://virtual/{channel}?heartbeat=often"))
    finally:
        srv.stop(timeout=STOP_TIMEOUT_S)


PEERS: dict[str, Callable[[], Iterator[Peer]]] = {
    "inproc": _inproc,
    "ardrone": _ardrone,
    "sitl": _sitl,
    "mavlink": _mavlink,
    "can": _can,
}


@pytest.fixture(params=list(links.REGISTRY))
def peer(request: pytest.FixtureRequest) -> Iterator[Peer]:
    scheme = request.param
    if scheme not in PEERS:
        pytest.fail(f"link {scheme}:// has no peer in tests/contract/conftest.py: add one so the contract covers it")
    with contextlib.contextmanager(PEERS[scheme])() as p:
        yield p
