"""A small named registry for plugins (backends, driver profiles, metrics).

Duplicate names raise, so two plugins can never silently shadow each other.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Maps names to plugins of one kind.

    >>> r: Registry[int] = Registry("numbers")
    >>> r.register("one", 1)
    >>> r.get("one")
    1
    >>> r.register("one", 2)
    Traceback (most recent call last):
    ...
    KeyError: "numbers: 'one' is already registered"
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}

    def register(self, name: str, item: T) -> None:
        if name in self._items:
            raise KeyError(f"{self.kind}: {name!r} is already registered")
        self._items[name] = item

    def decorator(self, name: str) -> Callable[[T], T]:
        def wrap(item: T) -> T:
            self.register(name, item)
            return item

        return wrap

    def get(self, name: str) -> T:
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(sorted(self._items)) or "none"
            raise KeyError(f"{self.kind}: unknown name {name!r} (known: {known})") from None

    def names(self) -> list[str]:
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._items))
