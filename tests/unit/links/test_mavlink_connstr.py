"""The three users of protocols.connstr: mavlink:// (every kind, LinkError naming the URI), the GCS face's
server (udpin/udpout, ValueError) and the SITL's MAVLink vehicle (udpin/udpout, ValueError)."""

import pytest

from flightctl.gcs.server import GcsServer, parse_connstr
from flightctl.links.base import LinkError
from flightctl.links.mavlink import MavlinkTransport
from protocols.connstr import ConnStr, ConnStrError
from sitl.mavlink_vehicle import MavlinkVehicleServer


@pytest.mark.parametrize(
    ("connstr", "want"),
    [
        ("udpin:127.0.0.1:14560", ("udpin", "127.0.0.1", 14560)),
        ("udp::14560", ("udpin", "0.0.0.0", 14560)),
        ("udpout::14540", ("udpout", "127.0.0.1", 14540)),
        ("tcp:127.0.0.1:5760", ("tcp", "127.0.0.1", 5760)),
        ("serial:/dev/ttyACM0:115200", ("serial", "/dev/ttyACM0", 115200)),
        ("/dev/ttyACM0,57600", ("serial", "/dev/ttyACM0", 57600)),
    ],
)
def test_mavlink_link_takes_every_kind(connstr: str, want: tuple[str, str, int]) -> None:
    link = MavlinkTransport(f"mavlink://{connstr}?rate=20")  # parsing only: nothing opened
    assert (link.kind, link.addr_host, link.addr_port) == want


@pytest.mark.parametrize("connstr", ["", "udpin:127.0.0.1", "udpout:127.0.0.1:0", "tcp:h:p", "bogus:1:2"])
def test_mavlink_link_bad_connstr_is_link_error_naming_the_uri(connstr: str) -> None:
    uri = f"mavlink://{connstr}"
    with pytest.raises(LinkError) as info:
        MavlinkTransport(uri)
    assert repr(uri) in str(info.value) and isinstance(info.value.__cause__, ConnStrError)


def test_gcs_server_serves_udp_only() -> None:
    assert parse_connstr("udpout::14550") == ConnStr("udpout", "127.0.0.1", 14550)
    assert parse_connstr("udp:127.0.0.1:0") == ConnStr("udpin", "127.0.0.1", 0)
    for bad in ("tcp:127.0.0.1:5760", "udpout:127.0.0.1:0", "udpin:127.0.0.1:x", "serial:/dev/ttyACM0"):
        with pytest.raises(ValueError, match="udpout:HOST:PORT|want"):
            GcsServer(bad)


def test_gcs_server_binds_the_parsed_address() -> None:
    server = GcsServer("udpin:127.0.0.1:0")
    try:
        host, port = server.local_address
        assert host == "127.0.0.1" and port > 0
    finally:
        server.close()


def test_mavlink_vehicle_serves_udp_only() -> None:
    srv = MavlinkVehicleServer("udpout::14599")
    assert (srv.kind, srv.host, srv.port) == ("udpout", "127.0.0.1", 14599)
    for bad in ("tcp:127.0.0.1:5760", "udpin:127.0.0.1", "serial:/dev/ttyACM0:57600"):
        with pytest.raises(ConnStrError):
            MavlinkVehicleServer(bad)
