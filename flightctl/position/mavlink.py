"""``mavlink://CONNSTR[?options]``: ODOMETRY, VISION_POSITION_ESTIMATE and ATT_POS_MOCAP over UDP.

CONNSTR is ``udpin:HOST:PORT`` (bind and take whoever sends: a mocap bridge sending to us) or
``udpout:HOST:PORT`` (send a HEARTBEAT each second to HOST:PORT, so that a bridge serving that port
learns where to send, and take what comes back). Options (query string): ``sigma`` [m] the std used when
a message sends no covariance (default 0.01), ``max_age`` [s] (0.25), ``clock``
(auto|monotonic|wall|offset, see :mod:`protocols.mocap`), ``latency`` [s] (0 ; for ``clock=offset``), ``yaw``
(1, the default: the messages' yaw corrects the heading the horizontal loops are closed in; 0: it is not
used, the heading is the vehicle's own).
Decoding, frames, time sync and the health counts are :mod:`protocols.mocap`'s; this module is the socket.
"""

from __future__ import annotations

import contextlib
import socket
import time
from typing import Any
from urllib.parse import parse_qsl

from flightctl.position.base import PositionSource, PositionSourceError
from protocols.connstr import ConnStrError, parse_connstr
from protocols.mavlink import new_codec, parse_datagram
from protocols.mocap import AcceptedFix, MocapConfig, MocapRejectError, MocapStream, decode_position

_HEARTBEAT_S = 1.0
YAW_VALUES = {"1": True, "on": True, "true": True, "0": False, "off": False, "false": False}
"""The values the ``yaw`` option takes."""


def parse_position_uri(uri: str) -> tuple[str, MocapConfig]:
    """``mavlink://udpin:127.0.0.1:14560?sigma=0.005`` -> (connstr, config); PositionSourceError if malformed."""
    if not uri.startswith("mavlink://"):
        raise PositionSourceError(f"{uri!r}: want mavlink://CONNSTR[?sigma=M&max_age=S&clock=C&latency=S&yaw=1|0]")
    body, _, query = uri[len("mavlink://"):].partition("?")
    opts: dict[str, Any] = {}
    for k, v in parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)) if query else []:
        if k in ("sigma", "max_age", "latency"):
            try:
                opts[k] = float(v)
            except ValueError:
                raise PositionSourceError(f"{uri!r}: {k}={v!r} is not a number") from None
        elif k == "clock":
            opts[k] = v
        elif k == "yaw":
            if v not in YAW_VALUES:
                raise PositionSourceError(f"{uri!r}: yaw={v!r}: want 1 or 0 (on or off)")
            opts[k] = YAW_VALUES[v]
        else:
            raise PositionSourceError(f"{uri!r}: unknown option {k!r} (sigma, max_age, clock, latency, yaw)")
    try:
        cfg = MocapConfig(**opts)
        parse_connstr(body, kinds=("udpin", "udpout"))
    except (ConnStrError, ValueError) as exc:
        raise PositionSourceError(f"{uri!r}: {exc}") from None
    return body, cfg


class MavlinkPositionSource(PositionSource):
    """Position fixes from a MAVLink stream on UDP (see the module docstring)."""

    def __init__(self, uri: str, **options: Any) -> None:
        super().__init__(uri)
        if options:
            raise PositionSourceError(f"{uri!r}: unexpected options {sorted(options)}")
        self.connstr, self.cfg = parse_position_uri(uri)
        self.conn = parse_connstr(self.connstr, kinds=("udpin", "udpout"))
        self.stream = MocapStream(self.cfg)
        self.malformed = 0
        self.foreign = 0
        self._codec = new_codec(src_system=1, src_component=197)  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY-ish peer
        self._sock: socket.socket | None = None
        self._next_hb = 0.0

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) (after :meth:`open`)."""
        if self._sock is None:
            raise RuntimeError("position source not open")
        h, p = self._sock.getsockname()[:2]
        return str(h), int(p)

    def open(self) -> None:
        if self._sock is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.conn.host, self.conn.port) if self.conn.kind == "udpin" else ("0.0.0.0", 0))
        except OSError as exc:
            s.close()
            raise PositionSourceError(f"{self.uri!r}: cannot bind: {exc}") from exc
        s.setblocking(False)
        self._sock = s

    def close(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            with contextlib.suppress(OSError):
                s.close()

    def _heartbeat(self, now: float) -> None:
        if self.conn.kind != "udpout" or now < self._next_hb or self._sock is None:
            return
        self._next_hb = now + _HEARTBEAT_S
        c = self._codec
        msg = c.heartbeat_encode(18, 8, 0, 0, 0)  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID
        with contextlib.suppress(OSError):
            self._sock.sendto(bytes(msg.pack(c)), (self.conn.host, self.conn.port))

    def _poll(self) -> list[AcceptedFix]:
        s = self._sock
        if s is None:
            return []
        self._heartbeat(time.monotonic())
        out: list[AcceptedFix] = []
        for _ in range(256):
            try:
                data, _addr = s.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            recv, wall = time.monotonic(), time.time()
            msgs, bad = parse_datagram(self._codec, data)
            self.malformed += bad
            for m in msgs:
                try:
                    fix = decode_position(m)
                except MocapRejectError as exc:
                    self.stream.reject(exc.reason)
                    continue
                if fix is None:
                    self.foreign += 1
                    continue
                acc = self.stream.offer(fix, recv, wall)
                if acc is not None:
                    out.append(acc)
        return out

    def health(self) -> dict[str, Any]:
        return {"uri": self.uri, **self.stream.health(time.monotonic()), "malformed": self.malformed,
                "foreign": self.foreign}


__all__ = ["MavlinkPositionSource", "parse_position_uri"]
