"""Dict round trips for the frozen parameter dataclasses (APFConfig,
RenderConfig, WorkerParams): copy with changes, to a dict, from a dict refusing unknown
keys with one line naming them."""

from __future__ import annotations

from dataclasses import asdict, fields, replace
from typing import Any, Dict, Type, TypeVar

from cohaptics.errors import ConfigError

T = TypeVar("T", bound="DictParams")


class DictParams:
    """Mixin for a frozen dataclass whose __post_init__ validates it."""

    def replace(self: T, **changes: Any) -> T:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: Type[T], d: Dict[str, Any]) -> T:
        """Build from a dict (e.g. JSON); unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        bad = sorted(set(d) - known)
        if bad:
            raise ConfigError("unknown %s key(s): %s (known: %s)"
                              % (cls.__name__, ", ".join(bad), ", ".join(sorted(known))))
        return cls(**d)
