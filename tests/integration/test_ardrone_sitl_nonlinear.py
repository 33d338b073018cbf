"""The emulated AR.Drone on the 6-DOF nonlinear plant: take-off, hover, fly, land over UDP on 127.0.0.1.

Same driver (flightctl's ardrone:// transport) and firmware (sitl.firmware.Firmware) as
test_ardrone_sitl.py; only the plant differs (``ArdroneServer(plant="nonlinear")``). Ephemeral ports,
servers stopped in finally; nothing is sent to the real drone's address.
"""

import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest
import test_ardrone_sitl as base

from flightctl.links.ardrone import ArdroneTransport
from flightctl.messages import Command
from sitl.firmware import Firmware, Phase
from sitl.plant.linear import LinearPlant
from sitl.plant.nonlinear import NonlinearPlant
from sitl.plant.protocol import SitlPlant
from sitl.server import ArdroneServer, default_nonlinear_params, default_plant_params

# the driver helpers of the linear-plant suite: the same link, flown the same way
HOVER, fly_for = base.HOVER, base.fly_for


@pytest.fixture
def server() -> Iterator[ArdroneServer]:
    srv = ArdroneServer("127.0.0.1", 0, 0, seed=3, plant="nonlinear").start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def link(server: ArdroneServer) -> Iterator[ArdroneTransport]:
    yield from base.opened_link(server)


def test_both_plants_satisfy_the_firmware_protocol():
    lin_params, _ = default_plant_params()
    nl_params, _ = default_nonlinear_params()
    assert isinstance(LinearPlant(lin_params), SitlPlant)
    assert isinstance(NonlinearPlant(nl_params), SitlPlant)
    with pytest.raises(ValueError):
        ArdroneServer("127.0.0.1", 0, 0, plant="quantum")
    with pytest.raises(TypeError):
        ArdroneServer("127.0.0.1", 0, 0, plant_params=lin_params, plant="nonlinear")


def test_firmware_on_nonlinear_plant_without_sockets():
    """Pure firmware clock: landed with motors stopped, take-off to ~1 m, hover, land, landed again."""
    params, fw_cfg = default_nonlinear_params()
    plant = NonlinearPlant(params, seed=1)
    fw = Firmware(plant, fw_cfg)
    assert plant.landed and not plant.armed and plant.truth().position[2] == 0.0
    now, seq = 0, 0

    def run(ref: int, steps: int) -> None:  # REF every 50 ms (keeps the AT watchdogs quiet)
        nonlocal now, seq
        for _ in range(steps):
            seq += 1
            fw.receive_at(f"AT*REF={seq},{ref}\r".encode(), now)
            now += 50_000
            fw.advance(now)

    run(290718208, 120)  # 6 s with the take-off bit 9
    assert fw.phase is Phase.HOVERING and plant.armed
    z = plant.truth().position[2]
    assert 0.9 <= z <= 1.15, z
    tr = plant.truth()
    assert max(abs(v) for v in tr.velocity) < 0.05 and max(abs(a) for a in tr.attitude[:2]) < 0.01
    run(290717696, 100)  # bit 9 down: land
    assert fw.phase is Phase.LANDED and plant.landed and not plant.armed
    assert plant.truth().position[2] == 0.0


def test_takeoff_hover_forward_land_over_udp(server: ArdroneServer, link: ArdroneTransport):
    assert server.plant_kind == "nonlinear" and isinstance(server.firmware.plant, NonlinearPlant)
    link.takeoff()
    st = fly_for(link, 8.0, until=lambda s: s.position[2] >= 0.9 and not s.landed)
    assert st is not None and st.flying and 0.9 <= st.position[2] <= 1.2, st
    st = fly_for(link, 1.0)  # hover
    assert st is not None and st.flying and 0.85 <= st.position[2] <= 1.2 and abs(st.velocity[0]) < 0.1
    x0 = st.position[0]
    st = fly_for(link, 1.5, Command(0, theta_in=0.1, phi_in=0.0, v_z_in=0.0))
    assert st is not None and st.position[0] - x0 > 0.2 and st.velocity[0] > 0.2  # +x in flightctl's frame
    assert st.attitude[1] > 0.05 and abs(st.position[1]) < 0.1
    with server.lock:
        assert server.firmware.plant.truth().attitude[1] > 0.05  # the physical airframe tilted
    link.land()
    st = fly_for(link, 8.0, until=lambda s: s.landed)
    assert st is not None and st.landed and not st.flying
    assert server.truth().position[2] == 0.0
    with server.lock:
        assert server.firmware.phase is Phase.LANDED and not server.firmware.plant.armed
    h = link.health()
    assert h.malformed == 0 and h.foreign == 0 and h.packets_rx > 50


def test_emergency_on_nonlinear_plant(server: ArdroneServer, link: ArdroneTransport):
    link.takeoff()
    fly_for(link, 5.0, until=lambda s: s.position[2] > 0.4)
    link.emergency()
    st = fly_for(link, 1.0, until=lambda s: s.emergency)
    assert st is not None and st.emergency and not st.flying
    assert server.truth().position[2] == 0.0
    with server.lock:
        assert not server.firmware.plant.armed


def test_server_main_plant_nonlinear_subprocess():
    """``python -m sitl.server --plant nonlinear`` serves and flies; SIGINT stops it with exit 0."""
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    at_port, nav_port = (s.getsockname()[1] for s in socks)
    for s in socks:
        s.close()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.server", "--ardrone", "--plant", "nonlinear", "--host", "127.0.0.1",
         "--at-port", str(at_port), "--navdata-port", str(nav_port)],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stderr.readline() if proc.stderr else ""
        assert "nonlinear plant" in line, line
        with ArdroneTransport(f"ardrone://127.0.0.1?at={at_port}&navdata={nav_port}", connect_timeout=5.0) as lk:
            lk.takeoff()
            st = fly_for(lk, 8.0, until=lambda s: s.position[2] >= 0.9 and not s.landed)
            assert st is not None and st.position[2] >= 0.9
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            assert proc.wait(timeout=5.0) == 0
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
