"""MCAP flight logs: :class:`~flightctl.logs.writer.McapLogger` writes them, :mod:`flightctl.logs.review`
reads, summarizes, plots and exports them, :mod:`flightctl.logs.cli` is ``flightctl log``."""

from __future__ import annotations

from typing import Any

__all__ = ["McapLogger", "LogError", "read_log", "summary", "plot", "export_csv"]


def __getattr__(name: str) -> Any:  # lazy: importing flightctl.logs does not import mcap/matplotlib
    if name == "McapLogger":
        from flightctl.logs.writer import McapLogger

        return McapLogger
    if name in ("LogError", "read_log", "summary", "plot", "export_csv"):
        from flightctl.logs import review

        return getattr(review, name)
    raise AttributeError(name)
