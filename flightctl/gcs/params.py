"""The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over a live table.

Every parameter is MAV_PARAM_TYPE_REAL32 (AUTOPILOT_VERSION advertises PARAM_FLOAT) with an inclusive
range (:class:`flightctl.gcs.values.ParamSpec`); its index is its place in the table the face was built
with. PARAM_REQUEST_LIST is answered with every PARAM_VALUE, PARAM_REQUEST_READ with one (by index when
``param_index`` >= 0, an index out of the table answered with nothing; else by name, an unknown name with
a rate-limited STATUSTEXT). PARAM_SET (:func:`judge_set`): a value outside the range (as float32), not
finite, or fractional for an integer parameter is refused with a STATUSTEXT and answered with the
unchanged value; an accepted change (integer ones rounded) is stored, becomes ``ParamSet`` and is
echoed, with a STATUSTEXT INFO; a set to the value it has is only echoed. The runtime changes one
itself with :meth:`flightctl.gcs.face.GcsFace.update_param`, which announces it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from flightctl.gcs.values import ParamSet, ParamSpec, f32
from flightctl.messages import Severity
from protocols.mavlink import mavlink2

m = mavlink2


class ParamTable:
    """The live parameters, in their announced order; names are 1..16 characters, values in range."""

    def __init__(self, params: Mapping[str, ParamSpec] | None = None) -> None:
        self._params: dict[str, ParamSpec] = {}
        for name, spec in (params or {}).items():
            if not 0 < len(name) <= 16:
                raise ValueError(f"parameter name must be 1..16 characters: {name!r}")
            if not spec.lo <= spec.value <= spec.hi:
                raise ValueError(f"parameter {name} = {spec.value} outside [{spec.lo}, {spec.hi}]")
            self._params[name] = spec
        self._names = list(self._params)

    def __contains__(self, name: object) -> bool:
        return name in self._params

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __getitem__(self, name: str) -> ParamSpec:
        return self._params[name]

    def as_dict(self) -> dict[str, ParamSpec]:
        return dict(self._params)

    def value_or(self, name: str, default: float) -> float:
        """The value of ``name``, or ``default`` when the table has no such parameter."""
        spec = self._params.get(name)
        return float(spec.value) if spec is not None else float(default)

    def store(self, name: str, value: float) -> None:
        """Give the existing parameter ``name`` the value ``value`` (its range unchecked)."""
        spec = self._params[name]
        self._params[name] = ParamSpec(value, spec.lo, spec.hi, spec.integer)

    def value_msg(self, tx: Any, name: str) -> Any:
        """The PARAM_VALUE of ``name``."""
        spec = self._params[name]
        return tx.param_value_encode(
            name.encode("ascii"), spec.value, m.MAV_PARAM_TYPE_REAL32, len(self._names), self._names.index(name),
        )

    def set(self, tx: Any, name: str, value: float, request: Callable[[ParamSet], str],
            say: Callable[[int, str], None]) -> Any:
        """PARAM_SET of the existing parameter ``name`` to ``value`` (:func:`judge_set`): an accepted change
        is stored, handed to ``request`` and told with ``say``, a refusal told; returns the PARAM_VALUE
        echo, with the value the parameter has then (the runtime may have changed it meanwhile)."""
        new, text = judge_set(name, self._params[name], value)
        if new is not None:
            self.store(name, new)
            request(ParamSet(name, new))
            say(Severity.INFO, text)
        elif text:
            say(Severity.WARNING, text)
        return self.value_msg(tx, name)

    def read(self, tx: Any, name: str, index: int) -> tuple[Any, bool]:
        """PARAM_REQUEST_READ: (its PARAM_VALUE or None, whether ``name`` is unknown, to warn about)."""
        if index >= 0:
            return (self.value_msg(tx, self._names[index]) if index < len(self._names) else None), False
        if name in self._params:
            return self.value_msg(tx, name), False
        return None, True


def judge_set(name: str, spec: ParamSpec, value: float) -> tuple[float | None, str]:
    """PARAM_SET of ``name`` (now ``spec``) to ``value``: (the value to store, or None to keep the one it
    has; the STATUSTEXT to send, "" for none). A refusal is (None, its WARNING text); an accepted change
    (value, its INFO text); a set to the value it has (None, "")."""
    ok = math.isfinite(value) and f32(spec.lo) <= value <= f32(spec.hi)
    if ok and spec.integer and value != round(value):
        ok = False
    if not ok:
        return None, f"{name}: {value:g} rejected, range [{spec.lo:g}, {spec.hi:g}]"
    if f32(value) == f32(spec.value):
        return None, ""
    if spec.integer:
        value = float(round(value))
    return value, f"{name} = {value:g}"
