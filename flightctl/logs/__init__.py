"""MCAP flight logs: :class:`~flightctl.logs.writer.McapLogger` writes them, :mod:`flightctl.logs.review`
reads, summarizes, plots and exports them, :mod:`flightctl.logs.cli` is ``flightctl log``."""

from __future__ import annotations

from typing import Any

from flightctl.registry import LazyRegistry

# lazy: importing flightctl.logs does not import mcap/matplotlib
_NAMES: LazyRegistry[Any] = LazyRegistry("flightctl.logs name", {
    "McapLogger": ("flightctl.logs.writer", "McapLogger"),
    "LogError": ("flightctl.logs.review", "LogError"),
    "read_log": ("flightctl.logs.review", "read_log"),
    "summary": ("flightctl.logs.review", "summary"),
    "plot": ("flightctl.logs.review", "plot"),
    "export_csv": ("flightctl.logs.review", "export_csv"),
})

__all__ = list(_NAMES)


def __getattr__(name: str) -> Any:
    if name not in _NAMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return _NAMES[name]
