"""A tiny name -> factory registry, one per kind of backend (LLM, texture synthesiser)."""
from __future__ import annotations

from typing import Callable, Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Maps a backend name to a factory ``f(cfg_section: dict) -> T``.

    Use ``@REGISTRY.register("name")`` on a class with a ``from_config`` classmethod, or on a function.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._factories: dict[str, Callable[[dict], T]] = {}

    def register(self, name: str) -> Callable:
        def deco(obj):
            if name in self._factories:
                raise ValueError(f"{self.kind} backend {name!r} is registered twice")
            self._factories[name] = getattr(obj, "from_config", obj)
            return obj
        return deco

    def names(self) -> list[str]:
        return sorted(self._factories)

    def build(self, name: str, cfg: dict | None = None) -> T:
        """Instantiate backend ``name`` from its config section (a plain dict)."""
        if name not in self._factories:
            raise KeyError(f"unknown {self.kind} backend {name!r}; expected one of {self.names()}")
        return self._factories[name](dict(cfg or {}))
