"""A named registry of callables: the one front door of each stage (methods, operators)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Generic, TypeVar

from srtorch.core.checks import check_choice

T = TypeVar("T")

__all__ = ["Registry"]


class Registry(Mapping[str, T], Generic[T]):
    """Mapping from method names to implementations, with helpful errors.

    Example:
        >>> METHODS = Registry("demosaic method")
        >>> @METHODS.register("bilinear")
        ... def _bilinear(x):
        ...     return x
        >>> sorted(METHODS)
        ['bilinear']
        >>> METHODS["menon"]
        Traceback (most recent call last):
        ...
        ValueError: unknown demosaic method 'menon'; choose one of: bilinear
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        """Decorator that registers an implementation under ``name``."""

        def deco(obj: T) -> T:
            if name in self._items:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._items[name] = obj
            return obj

        return deco

    def add(self, name: str, obj: T) -> T:
        """Register ``obj`` under ``name`` and return it."""
        return self.register(name)(obj)

    def __getitem__(self, name: str) -> T:
        check_choice(name, self._items, self.kind)
        return self._items[name]

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {sorted(self._items)})"
