"""MAVLink connection strings, pymavlink style: one parser for the vehicle link, the ground-station face
and the simulated vehicle. Pure: it reads a string, it opens nothing.

The forms (surrounding whitespace is ignored)::

    udpin:HOST:PORT      bind HOST:PORT and talk to whoever sends (``udp:`` is the same, as in pymavlink)
    udpout:HOST:PORT     send to HOST:PORT from an ephemeral port
    tcp:HOST:PORT        TCP client to HOST:PORT
    serial:DEVICE[:BAUD] a serial port (BAUD defaults to 57600)
    DEVICE[,BAUD]        the same, for a DEVICE that starts with ``/`` or ``COM`` (``/dev/ttyACM0,57600``)

The host rule is pymavlink's: HOST:PORT is exactly two fields, so HOST holds no ``:``; HOST may be
empty, meaning every interface (``0.0.0.0``) for ``udpin`` and this machine (``127.0.0.1``) for
``udpout`` and ``tcp``. PORT is decimal, 0..65535; 0 (an ephemeral port) only for ``udpin``, since
nothing can be sent to port 0. BAUD is a positive decimal.

Every malformed string raises :class:`ConnStrError` (a ValueError) naming the string, as does a form
the caller does not serve (``kinds``).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

__all__ = ["DEFAULT_BAUD", "KINDS", "ConnStr", "ConnStrError", "parse_connstr"]

KINDS = ("udpin", "udpout", "tcp", "serial")
"""The kinds :func:`parse_connstr` returns (``udp:`` comes back as ``udpin``)."""
DEFAULT_BAUD = 57600
_NET = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp"}
_EMPTY_HOST = {"udpin": "0.0.0.0", "udpout": "127.0.0.1", "tcp": "127.0.0.1"}


class ConnStrError(ValueError):
    """A connection string that is malformed, or of a kind the caller does not serve."""


@dataclass(frozen=True, slots=True)
class ConnStr:
    """A parsed connection string. For ``serial``, ``host`` is the device and ``port`` the baud rate."""

    kind: str
    host: str
    port: int


def _decimal(text: str) -> int | None:
    return int(text) if text.isascii() and text.isdigit() else None


def _parse(s: str) -> ConnStr:
    prefix, sep, rest = s.partition(":")
    kind = _NET.get(prefix) if sep else None
    if kind is not None:
        fields = rest.split(":")
        port = _decimal(fields[-1]) if len(fields) == 2 else None
        if port is None or port > 65535 or (port == 0 and kind != "udpin"):
            lowest = 0 if kind == "udpin" else 1
            raise ConnStrError(f"{s!r}: want {prefix}:HOST:PORT (HOST without ':', PORT {lowest}..65535)")
        return ConnStr(kind, fields[0] or _EMPTY_HOST[kind], port)
    if prefix == "serial" and sep:
        dev, colon, baud_text = rest.rpartition(":")
        if not colon:
            dev, baud_text = rest, str(DEFAULT_BAUD)
        baud = _decimal(baud_text)
        if not dev or not baud:
            raise ConnStrError(f"{s!r}: want serial:DEVICE:BAUD")
        return ConnStr("serial", dev, baud)
    if s.startswith("/") or s.upper().startswith("COM"):
        dev, comma, baud_text = s.partition(",")
        baud = _decimal(baud_text) if comma else DEFAULT_BAUD
        if not dev or not baud:
            raise ConnStrError(f"{s!r}: want DEVICE,BAUD")
        return ConnStr("serial", dev, baud)
    raise ConnStrError(f"{s!r}: not a connection string (udpin:/udpout:/tcp:HOST:PORT, serial:DEVICE:BAUD)")


def parse_connstr(connstr: str, kinds: Collection[str] = KINDS) -> ConnStr:
    """``connstr`` -> :class:`ConnStr` (see the module docstring for the forms and the host rule).

    ``kinds``: the kinds the caller serves (a subset of :data:`KINDS`); any other raises
    :class:`ConnStrError` too, naming them."""
    conn = _parse(connstr.strip())
    if conn.kind not in kinds:
        forms = " or ".join(f"{k}:DEVICE:BAUD" if k == "serial" else f"{k}:HOST:PORT" for k in kinds)
        raise ConnStrError(f"{connstr.strip()!r}: a {conn.kind} connection is not served here (use {forms})")
    return conn
