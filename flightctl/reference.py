"""The setpoint source the loop reads: scenarios (:mod:`flightctl.scenario`), missions
(:mod:`flightctl.mission`) and the flight supervisor implement it."""

from __future__ import annotations

import numpy as np

from flightctl.messages import Setpoint


class Reference:
    """Setpoint source: ``at(t)`` and ``preview(t, N, T)`` positions over the horizon."""

    def at(self, t: float) -> Setpoint:
        raise NotImplementedError

    def preview(self, t: float, N: int, T: float) -> dict[str, np.ndarray]:
        ts = t + T * np.arange(1, N + 1)
        pts = [self.at(float(tt)) for tt in ts]
        return {
            "pitch": np.array([p.x for p in pts]),
            "roll": np.array([p.y for p in pts]),
            "vertical": np.array([p.z for p in pts]),
        }


__all__ = ["Reference"]
