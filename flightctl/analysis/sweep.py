"""How a study maps its independent cases: ``sweep(fn, cases) -> [fn(c) for c in cases]`` in order.

The studies take a ``sweep`` argument; by default the cases run here, one after the other. The command line
passes one that shows a progress bar and, with ``analyze --workers N``, runs the cases on the campaign
executor's worker processes. ``fn`` is a module-level function and the cases are picklable values, so the
result (and the study's JSON) is the same whichever sweep runs them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

Sweep = Callable[[Callable[[Any], Any], Sequence[Any]], list[Any]]


def serial(fn: Callable[[Any], Any], cases: Sequence[Any]) -> list[Any]:
    return [fn(c) for c in cases]
