"""Checks of numeric command-line options, run before anything connects or
moves: a bad value is one CohapticsError line (exit 2) naming the option,
what it got and what it takes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Union

from cohaptics.errors import ConfigError

__all__ = ["positive", "non_negative", "seed", "output_dir", "MAX_RATE_HZ"]

# The live loop's control rate ceiling: above it the asyncio loop cannot keep
# its deadlines on a desktop (100000 Hz missed 364 of 365), so refuse it.
MAX_RATE_HZ = 1000.0


def _range_error(option: str, value: float, unit: str, rule: str) -> ConfigError:
    return ConfigError("%s must be %s%s, got %s" % (option, rule, unit and " " + unit, _fmt(value)))


def _fmt(value: Optional[float]) -> str:
    return "%g" % value if isinstance(value, (int, float)) else repr(value)


def positive(option: str, value: Optional[float], unit: str = "s", maximum: Optional[float] = None) -> None:
    """value is None (option not given) or finite, > 0 and <= maximum."""
    if value is None:
        return
    rule = "a number > 0" if maximum is None else "a number > 0 and <= %g" % maximum
    if not math.isfinite(value) or value <= 0 or (maximum is not None and value > maximum):
        raise _range_error(option, value, unit, rule)


def non_negative(option: str, value: Optional[float], unit: str = "s") -> None:
    """value is None or finite and >= 0."""
    if value is not None and (not math.isfinite(value) or value < 0):
        raise _range_error(option, value, unit, "a number >= 0")


def record_file(path: str) -> str:
    """``--record FILE.mcap``: the mcap library is there and the folder exists
    (CohapticsError in one line otherwise), before anything runs."""
    from pathlib import Path

    from cohaptics.errors import CohapticsError
    from cohaptics.extras import require

    require("mcap", "record", "--record")
    parent = Path(path).parent
    if not parent.is_dir():
        raise CohapticsError("--record %s: folder %s does not exist: create it or pick another path" % (path, parent))
    return str(path)


def seed(option: str, value: int) -> None:
    """A seed numpy takes: a whole number >= 0 (-1 used to end in numpy's traceback)."""
    if value < 0:
        raise ConfigError("%s must be a whole number >= 0, got %d" % (option, value))


def output_dir(value: Optional[str], default: Union[str, Path]) -> Path:
    """``--out DIR`` (or the default folder), created now, before a long run,
    so an unwritable place is one line naming the option, not a traceback
    at the end."""
    out = Path(value) if value else Path(default)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out %s exists and is not a folder: pick another path" % out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError("cannot create --out %s (%s): pick another folder" % (out, e.strerror or e)) from None
    return out
