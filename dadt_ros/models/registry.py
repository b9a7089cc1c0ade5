"""Detector components found by name, so a YAML config can say ``name: second``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class ModelConfigError(ValueError):
    """A model config that names an unknown component or holds a bad value."""


class Registry:
    """Name -> builder for one kind of component (3D encoder, BEV encoder, head)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._builders: dict[str, Callable[..., Any]] = {}

    def register(self, name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
        """A decorator that registers a builder under ``name`` (twice is an error)."""

        def add(builder: Callable[..., Any]) -> Callable[..., Any]:
            if name in self._builders:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._builders[name] = builder
            return builder

        return add

    def names(self) -> list[str]:
        """The registered names, sorted."""
        return sorted(self._builders)

    def build(self, section: dict[str, Any], **context: Any) -> Any:
        """Build from a config section ``{name: ..., <options>}``; ``context`` adds derived args."""
        if not isinstance(section, dict) or "name" not in section:
            raise ModelConfigError(
                f"{self.kind} config must be a mapping with a 'name', got {section!r}"
            )
        options = dict(section)
        name = options.pop("name")
        if name not in self._builders:
            raise ModelConfigError(
                f"unknown {self.kind} {name!r}; known: {', '.join(self.names()) or 'none'}"
            )
        try:
            return self._builders[name](**options, **context)
        except TypeError as exc:
            # A misspelt option reaches the builder as an unexpected keyword argument.
            raise ModelConfigError(f"bad options for {self.kind} {name!r}: {exc}") from exc


ENCODERS_3D = Registry("3D encoder")
BEV_ENCODERS = Registry("BEV encoder")
DENSE_HEADS = Registry("dense head")
