"""protocols.connstr: the one MAVLink connection-string parser (vehicle link, GCS face, MAVLink vehicle)."""

import pytest

from protocols.connstr import DEFAULT_BAUD, KINDS, ConnStr, ConnStrError, parse_connstr


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("udpin:127.0.0.1:14550", ConnStr("udpin", "127.0.0.1", 14550)),
        ("udp:127.0.0.1:14550", ConnStr("udpin", "127.0.0.1", 14550)),  # pymavlink's alias
        ("udpout:127.0.0.1:14540", ConnStr("udpout", "127.0.0.1", 14540)),
        ("udpout:localhost:14550", ConnStr("udpout", "localhost", 14550)),
        ("tcp:127.0.0.1:5760", ConnStr("tcp", "127.0.0.1", 5760)),
        ("udpin:127.0.0.1:0", ConnStr("udpin", "127.0.0.1", 0)),  # ephemeral port, read back after bind
        ("udpin:0.0.0.0:65535", ConnStr("udpin", "0.0.0.0", 65535)),
        ("  udpout:127.0.0.1:14550\n", ConnStr("udpout", "127.0.0.1", 14550)),
    ],
)
def test_network_forms(text: str, want: ConnStr) -> None:
    assert parse_connstr(text) == want


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("udpin::14550", ConnStr("udpin", "0.0.0.0", 14550)),  # empty host: every interface
        ("udp::14550", ConnStr("udpin", "0.0.0.0", 14550)),
        ("udpout::14550", ConnStr("udpout", "127.0.0.1", 14550)),  # empty host: this machine
        ("tcp::5760", ConnStr("tcp", "127.0.0.1", 5760)),
    ],
)
def test_empty_host_rule(text: str, want: ConnStr) -> None:
    assert parse_connstr(text) == want


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("serial:/dev/ttyACM0:115200", ConnStr("serial", "/dev/ttyACM0", 115200)),
        ("serial:/dev/ttyACM0", ConnStr("serial", "/dev/ttyACM0", DEFAULT_BAUD)),
        ("serial:COM3:921600", ConnStr("serial", "COM3", 921600)),
        ("/dev/ttyUSB0,57600", ConnStr("serial", "/dev/ttyUSB0", 57600)),
        ("/dev/ttyUSB0", ConnStr("serial", "/dev/ttyUSB0", DEFAULT_BAUD)),
        ("COM4,115200", ConnStr("serial", "COM4", 115200)),
    ],
)
def test_serial_forms(text: str, want: ConnStr) -> None:
    assert parse_connstr(text) == want


@pytest.mark.parametrize(
    "text",
    [
        "",
        "udpin",
        "udpin:",
        "udpin:127.0.0.1",
        "udpin:127.0.0.1:",
        "udpin:127.0.0.1:port",
        "udpin:127.0.0.1:-1",
        "udpin:127.0.0.1:+5",
        "udpin:127.0.0.1:65536",
        "udpin:127.0.0.1:\u0665",  # a non-ASCII digit: int() would take it, a port is ASCII decimal
        "udpin:a:b:14550",  # HOST:PORT is two fields, as pymavlink splits it
        "udpout:127.0.0.1:0",  # nothing can be sent to port 0
        "tcp:127.0.0.1:0",
        "udpbcast:127.0.0.1:14550",
        "tcpin:127.0.0.1:5760",
        "127.0.0.1:14550",
        "serial:",
        "serial:/dev/ttyACM0:fast",
        "serial:/dev/ttyACM0:0",
        "/dev/ttyUSB0,fast",
        "/dev/ttyUSB0,",
        ",57600",
        "http://127.0.0.1:80",
    ],
)
def test_malformed_raises_one_error_type_naming_the_string(text: str) -> None:
    with pytest.raises(ConnStrError) as info:
        parse_connstr(text)
    assert repr(text.strip()) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_kinds_restrict_what_a_caller_serves() -> None:
    served = ("udpin", "udpout")
    assert parse_connstr("udp:127.0.0.1:1", served).kind == "udpin"
    for text in ("tcp:127.0.0.1:5760", "serial:/dev/ttyACM0:57600", "/dev/ttyACM0"):
        with pytest.raises(ConnStrError, match="udpin:HOST:PORT or udpout:HOST:PORT") as info:
            parse_connstr(text, served)
        assert repr(text) in str(info.value)
    with pytest.raises(ConnStrError, match="serial:DEVICE:BAUD"):
        parse_connstr("udpin:127.0.0.1:14550", ("serial",))


def test_every_result_kind_is_listed() -> None:
    texts = ("udp:h:1", "udpin:h:1", "udpout:h:1", "tcp:h:1", "serial:/dev/x", "/dev/x,1", "COM1")
    assert {parse_connstr(t).kind for t in texts} == set(KINDS)
