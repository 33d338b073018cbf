"""UDP transport for :class:`flightctl.gcs.face.GcsFace`: it only moves bytes.

Connection strings (pymavlink style):

* ``udpout:HOST:PORT`` (default ``udpout:127.0.0.1:14550``, where ground stations listen): send to
  HOST:PORT from an ephemeral port and take replies on the same socket.
* ``udpin:HOST:PORT`` (alias ``udp:``): bind HOST:PORT; streams go to the last sender (nothing is
  streamed until someone has spoken).

An empty HOST is 127.0.0.1 for ``udpout`` and every interface for ``udpin``
(:mod:`protocols.connstr`, the one parser).

:meth:`GcsServer.poll` never blocks: it drains the socket into the face, runs one face tick with the
telemetry and sends what the tick produced, then returns the requests the ground station made. Send
errors (nobody listening yet: ECONNREFUSED from an ICMP port-unreachable) are counted and ignored.

``impair=SPEC`` (tests of a ground station over a lossy link; :mod:`sitl.impair`, the spec of
``sitl --ardrone --impair``) passes what the face receives (``up``) and sends (``down``) through a
seeded :class:`~sitl.impair.LinkImpairment`, on the clock of :meth:`GcsServer.poll`: a delayed
datagram is handled or sent by the first poll at or after it is due. :meth:`GcsServer.impairment_stats`
counts what it did.
"""

from __future__ import annotations

import socket
from typing import TYPE_CHECKING, Any

from flightctl.gcs.face import GcsFace, GcsRequest, Telemetry
from flightctl.signing import wall_timestamp
from protocols.connstr import ConnStr
from protocols.connstr import parse_connstr as _parse_connstr

if TYPE_CHECKING:
    from sitl.impair import ImpairSpec

MAX_DATAGRAMS_PER_POLL = 256
GCS_KINDS = ("udpout", "udpin")


def parse_connstr(connstr: str) -> ConnStr:
    """A GCS connection string (``udpout:`` or ``udpin:``/``udp:`` HOST:PORT, the host rule of
    :mod:`protocols.connstr`) -> :class:`~protocols.connstr.ConnStr`; ConnStrError (a ValueError) else."""
    return _parse_connstr(connstr, GCS_KINDS)


class GcsServer:
    """Moves :class:`GcsFace` datagrams over one non-blocking UDP socket."""

    def __init__(self, connstr: str = "udpout:127.0.0.1:14550", face: GcsFace | None = None, *,
                 impair: ImpairSpec | str | None = None, impair_seed: int = 0) -> None:
        self.conn = parse_connstr(connstr)
        self.impairment: Any = None
        if impair is not None:
            from sitl.impair import ImpairSpec, LinkImpairment  # a test aid: only when asked for

            spec = ImpairSpec.parse(impair) if isinstance(impair, str) else impair
            self.impairment = None if spec.clean else LinkImpairment(spec, impair_seed)
        # a face of its own signs (once a key is set) with the wall clock, as the bridge's does
        self.face = face if face is not None else GcsFace(signing_clock=wall_timestamp)
        self.rx_datagrams = 0
        self.tx_datagrams = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self._closed = False
        self._peer: tuple[str, int] | None = None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if self.conn.kind == "udpin":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.conn.host, self.conn.port))
            else:
                self._peer = (socket.gethostbyname(self.conn.host), self.conn.port)
                local = "127.0.0.1" if self._peer[0].startswith("127.") else ""
                sock.bind((local, 0))
                if self._peer[0].endswith(".255"):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        except BaseException:
            sock.close()
            raise
        self._sock = sock

    @property
    def local_address(self) -> tuple[str, int]:
        addr = self._sock.getsockname()
        return str(addr[0]), int(addr[1])

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where streams go: the udpout target, or the last sender for udpin."""
        return self._peer

    def fileno(self) -> int:
        return self._sock.fileno()

    def impairment_stats(self) -> dict[str, object] | None:
        """What the impairment did (``up`` = ground station -> face, ``down`` = face -> ground station)."""
        return None if self.impairment is None else dict(self.impairment.stats())

    def poll(self, now_us: int, telemetry: Telemetry | None = None) -> list[GcsRequest]:
        """Receive everything waiting, tick the face, send its output; the requests made. Never blocks."""
        if self._closed:
            return []
        imp = self.impairment
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ECONNREFUSED from an earlier send to a closed port, and friends
                self.rx_errors += 1
                continue
            self.rx_datagrams += 1
            if imp is None:
                self._receive(data, (addr[0], addr[1]), now_us)
            else:
                imp.up.submit((data, (addr[0], addr[1])), now_us)
        if imp is not None:
            for data, addr in imp.up.due(now_us):
                self._receive(data, addr, now_us)
        for data, to in self.face.tick(now_us, telemetry):
            dest = to if isinstance(to, tuple) else self._peer
            if dest is None:
                continue
            if imp is None:
                self._sendto(data, dest)
            else:
                imp.down.submit((data, dest), now_us)
        if imp is not None:
            for data, dest in imp.down.due(now_us):
                self._sendto(data, dest)
        out: list[GcsRequest] = []
        while (req := self.face.next_request()) is not None:
            out.append(req)
        return out

    def _receive(self, data: bytes, addr: tuple[str, int], now_us: int) -> None:
        before = self.face.accepted_messages
        self.face.receive(data, now_us, addr)
        if self.conn.kind == "udpin" and self.face.accepted_messages > before:
            self._peer = addr  # only a valid (and, with signing, signed) message moves the stream

    def _sendto(self, data: bytes, dest: tuple[str, int]) -> None:
        try:
            self._sock.sendto(data, dest)
            self.tx_datagrams += 1
        except OSError:
            self.tx_errors += 1

    def close(self) -> None:
        """Close the socket; idempotent."""
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> GcsServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
