"""The :class:`PositionSource` contract: a non-blocking stream of accepted position fixes and its health."""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType
from typing import Any

from protocols.mocap import AcceptedFix


class PositionSourceError(ValueError):
    """A position URI that is malformed, of an unknown scheme, or whose source cannot open."""


class PositionSource(ABC):
    """An external position source. ``open`` binds/connects, ``poll`` returns (never blocks) the fixes
    accepted since the last call, oldest first, each with its local measurement time (the monotonic
    clock, ``time.monotonic``); ``health`` gives the counts (rate, age, gaps, rejected messages)."""

    def __init__(self, uri: str) -> None:
        self.uri = uri

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def poll(self) -> list[AcceptedFix]: ...

    @abstractmethod
    def health(self) -> dict[str, Any]: ...

    def __enter__(self) -> PositionSource:
        self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
