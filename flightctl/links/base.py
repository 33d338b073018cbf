"""The one link abstraction: every vehicle link implements :class:`Transport`.

Modelled on python-can's ``BusABC``: the base class owns context-manager use, an idempotent
``close()``, the health counters and argument checks; a link implements a few ``_hooks``.
Links are chosen by URI scheme through the lazy registry in ``flightctl.links``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import replace
from typing import Any, ClassVar
from urllib.parse import parse_qs, urlsplit

from flightctl.messages import Command, LinkHealth, VehicleState


class LinkError(RuntimeError):
    """A link could not be opened or used (bad URI, socket error, closed link)."""


class Transport(ABC):
    """A vehicle link. Units and frames as in :mod:`flightctl.messages`."""

    scheme: ClassVar[str] = ""

    def __init__(self, uri: str, **options: Any) -> None:
        parts = urlsplit(uri)
        if parts.scheme != self.scheme:
            raise LinkError(f"{type(self).__name__} takes {self.scheme}:// URIs, got {uri!r}")
        self.uri = uri
        self.host = parts.hostname or ""
        self.port = parts.port
        self.query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        self.options = options
        self._health = LinkHealth()
        self._open = False
        self._closed = False
        # optional tap on the raw bytes ("rx"/"tx", datagram), e.g. the MCAP logger's /link/raw
        self.raw_hook: Callable[[str, bytes], None] | None = None

    # -- lifecycle ---------------------------------------------------------------------------------
    def open(self) -> None:
        if self._closed:
            raise LinkError(f"{self.uri}: link was closed; make a new one")
        if not self._open:
            self._open_link()
            self._open = True
            self._health.connected = True

    def close(self) -> None:
        """Idempotent: closing twice, or a link never opened, is fine."""
        if self._open and not self._closed:
            try:
                self._close_link()
            finally:
                self._health.connected = False
        self._open = False
        self._closed = True

    def __enter__(self) -> Transport:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._open

    # -- data --------------------------------------------------------------------------------------
    def read_state(self, timeout: float) -> VehicleState | None:
        """The newest vehicle state, waiting at most ``timeout`` [s]; None if nothing arrived."""
        if not self._open:
            raise LinkError(f"{self.uri}: read on a link that is not open")
        state = self._read_state(max(0.0, timeout))
        if state is not None:
            self._health.packets_rx += 1
            self._health.last_rx_us = state.t_us
        return state

    def send(self, cmd: Command) -> None:
        if not self._open:
            raise LinkError(f"{self.uri}: send on a link that is not open")
        self._send(cmd)
        self._health.packets_tx += 1

    def health(self) -> LinkHealth:
        return replace(self._health, detail=dict(self._health.detail))

    # -- flight actions (links without them land/take off by command only) -------------------------
    def arm(self) -> None:
        """Arm the motors (a no-op for vehicles that arm on take-off, like the AR.Drone)."""

    def takeoff(self) -> None:
        self._action("takeoff")

    def land(self) -> None:
        self._action("land")

    def emergency(self) -> None:
        self._action("emergency")

    def _action(self, name: str) -> None:
        """Hook for flight actions; the default accepts them (in-process plants fly already)."""

    # -- hooks -------------------------------------------------------------------------------------
    @abstractmethod
    def _open_link(self) -> None: ...

    @abstractmethod
    def _close_link(self) -> None: ...

    @abstractmethod
    def _read_state(self, timeout: float) -> VehicleState | None: ...

    @abstractmethod
    def _send(self, cmd: Command) -> None: ...
