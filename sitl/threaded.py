"""What every SITL front door shares: a background thread, context-manager use, ``running``."""

from __future__ import annotations

import threading
from typing import Self


class ThreadedServer:
    """Base of the SITL servers: subclasses implement ``start()`` (returns self) and an idempotent,
    bounded ``stop(timeout)``, and keep their loop thread in ``self._thread``."""

    _thread: threading.Thread | None = None

    def start(self) -> Self:
        raise NotImplementedError

    def stop(self, timeout: float = 2.0) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()
