"""Checks on small arrays that run every control step, where numpy's
per-call overhead is larger than the work."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["all_finite"]


def all_finite(a: np.ndarray) -> bool:
    """True if every entry is finite. On a list: np.all(np.isfinite(a))
    costs ~3 us on a 6-vector, about ten times this."""
    return all(map(math.isfinite, a.ravel().tolist()))
