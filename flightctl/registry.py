"""The one lazy-registry idiom: a table ``name -> (module, attribute)``, imported on first use.

Links by URI scheme (:data:`flightctl.links.REGISTRY`), the ``analyze`` studies
(:data:`flightctl.analysis.studies.STUDIES`) and the lazy names of :mod:`flightctl.logs` are each one
:class:`LazyRegistry`: the table is plain data a reader checks at a glance, nothing is imported until
a name is asked for (a link's optional dependency, mcap, matplotlib), and an unknown name is an error
that names it and the known ones, never a choice by trial.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["LazyRegistry", "UnknownNameError"]


class UnknownNameError(KeyError):
    """A name the registry does not have. A ``KeyError`` (mapping use), printed without quotes."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class LazyRegistry(Generic[T]):
    """``kind`` names what the table holds ("link scheme", "study") for the error messages.

    ``registry[name]`` imports ``module`` and returns its ``attribute`` (cached); an unknown name
    raises :class:`UnknownNameError`; a module that cannot be imported raises its ``ImportError``
    (the caller decides whether that is an error of its own kind). Iteration gives the names in
    table order; ``in`` and ``len`` look at the table only (nothing is imported).
    """

    def __init__(self, kind: str, table: Mapping[str, tuple[str, str]]) -> None:
        self.kind = kind
        self._table = dict(table)
        self._loaded: dict[str, T] = {}

    @property
    def table(self) -> Mapping[str, tuple[str, str]]:
        """The ``name -> (module, attribute)`` table (read-only)."""
        return MappingProxyType(self._table)

    def names(self) -> tuple[str, ...]:
        return tuple(self._table)

    def entry(self, name: str) -> tuple[str, str]:
        """``(module, attribute)`` of ``name``, without importing anything."""
        try:
            return self._table[name]
        except KeyError:
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; known: {', '.join(sorted(self._table)) or 'none'}") from None

    def __getitem__(self, name: str) -> T:
        try:
            return self._loaded[name]
        except KeyError:
            pass
        module, attribute = self.entry(name)
        value: T = getattr(importlib.import_module(module), attribute)
        self._loaded[name] = value
        return value

    def __contains__(self, name: object) -> bool:
        return name in self._table

    def __iter__(self) -> Iterator[str]:
        return iter(self._table)

    def __len__(self) -> int:
        return len(self._table)

    def __repr__(self) -> str:
        return f"LazyRegistry({self.kind!r}, {self._table!r})"
