"""Building the control step's frozen messages without their generated ``__init__``, and the bounded
caches of what the controllers derive from their configuration (:class:`SetupCache`, :func:`value_key`).

A frozen slotted dataclass sets each field through ``object.__setattr__`` (looked up per field); a control
step builds a handful of them per period. :func:`slot_setters` gives the slot descriptors' setters instead,
so a builder makes the very same value (same type, same fields, still frozen) for about half the cost. It
returns None when the class is not exactly what the builder assumes (other fields, or a ``__post_init__``
that must run), and the caller then uses the class's own constructor.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

import numpy as np

__all__ = ["SetupCache", "known_key", "read_only", "remember_key", "slot_setters", "value_key"]


def slot_setters(cls: type, names: tuple[str, ...]) -> tuple[Callable[[Any, Any], None], ...] | None:
    """The slot setters of the frozen slotted dataclass ``cls`` when ``names`` are exactly its fields, in
    order, and nothing runs after its ``__init__`` (no ``__post_init__``); else None."""
    try:
        if (tuple(f.name for f in dataclasses.fields(cls)) != names
                or tuple(getattr(cls, "__slots__", ())) != names or hasattr(cls, "__post_init__")):
            return None
        return tuple(cls.__dict__[n].__set__ for n in names)
    except (TypeError, AttributeError, KeyError):
        return None


# -- set-up caches ---------------------------------------------------------------------------------
# What a controller derives from its configuration (models, Riccati solutions, QP matrices) is a pure
# function of the configuration's values; instances built from equal values share one set of these
# arrays, made read-only, and keep their own state. The cache keys are the values, spelled exactly.


def value_key(v: object) -> Hashable:
    """A hashable key that is equal for two values exactly when they are the same value to the last bit:
    floats by their hex spelling (so ``-0.0`` and ``0.0`` differ, and a NaN equals itself), arrays by
    dtype, shape and bytes, dataclasses by class and fields, dicts by sorted items. TypeError for a value
    of another kind (the caller then builds without the cache)."""
    t = type(v)
    if t is float:
        return ("f", v.hex())  # type: ignore[attr-defined]
    if t is str:
        return ("s", v)
    if t is bool:
        return ("b", v)
    if t is int:
        return ("i", v)
    if v is None:
        return None
    if t is tuple or t is list:
        return ("t", tuple([value_key(x) for x in v]))  # type: ignore[attr-defined]
    names = _FIELDS.get(t)
    if names is None and dataclasses.is_dataclass(v) and not isinstance(v, type):
        names = _FIELDS[t] = (t.__module__, t.__qualname__, tuple(f.name for f in dataclasses.fields(v)))
    if names is not None:
        return (names[0], names[1], tuple([(n, value_key(getattr(v, n))) for n in names[2]]))
    if isinstance(v, np.ndarray):
        return ("a", v.dtype.str, v.shape, np.ascontiguousarray(v).tobytes())
    if isinstance(v, dict):
        return ("d", tuple(sorted((str(k), value_key(x)) for k, x in v.items())))
    if isinstance(v, bool | np.bool_):
        return ("b", bool(v))
    if isinstance(v, float | np.floating):
        return ("f", float(v).hex())
    if isinstance(v, int | np.integer):
        return ("i", int(v))
    if isinstance(v, str):
        return ("s", str(v))
    if isinstance(v, tuple | list):
        return ("t", tuple([value_key(x) for x in v]))
    raise TypeError(f"no value key for {type(v).__name__}")


_FIELDS: dict[type, tuple[str, str, tuple[str, ...]]] = {}  # a dataclass's module, name and field names

# the keys of shared immutable values (the cached loop models), by identity: object -> (object, key)
_KNOWN: OrderedDict[int, tuple[object, Hashable]] = OrderedDict()
_KNOWN_SIZE = 256


def remember_key(v: object) -> Hashable:
    """``value_key(v)``, kept for :func:`known_key` while ``v`` is among the last 256 remembered: for a value
    that never changes (a frozen dataclass of read-only arrays, shared from a cache), so its key is worked out
    once. The entry holds ``v``, so its ``id`` names no other object meanwhile."""
    key = value_key(v)
    with _KNOWN_LOCK:
        _KNOWN[id(v)] = (v, key)
        _KNOWN.move_to_end(id(v))
        while len(_KNOWN) > _KNOWN_SIZE:
            _KNOWN.popitem(last=False)
    return key


def known_key(v: object) -> Hashable:
    """``value_key(v)``: the remembered key when ``v`` itself was remembered (:func:`remember_key`), else
    worked out (TypeError as there)."""
    hit = _KNOWN.get(id(v))
    if hit is not None and hit[0] is v:
        return hit[1]
    return value_key(v)


_KNOWN_LOCK = threading.Lock()


def read_only(a: np.ndarray) -> np.ndarray:
    """``a``, marked read-only (a cached array: shared by every instance built from the same values)."""
    a.flags.writeable = False
    return a


T = TypeVar("T")


class SetupCache(Generic[T]):
    """A bounded, thread-safe cache of set-up values by :func:`value_key` (least recently used out first).

    ``get(key, build)`` returns the value cached under ``key`` or ``build()``'s, cached; the values must
    be immutable (arrays read-only), since every caller gets the same object."""

    def __init__(self, maxsize: int = 32) -> None:
        self.maxsize = maxsize
        self._items: OrderedDict[Hashable, T] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, build: Callable[[], T]) -> T:
        with self._lock:
            value = self._items.get(key, _MISSING)
            if value is not _MISSING:
                self._items.move_to_end(key)
                self.hits += 1
                return value  # type: ignore[return-value]
        value = build()  # outside the lock: a build may take milliseconds (two threads may both build)
        with self._lock:
            self.misses += 1
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._items)


_MISSING = object()
