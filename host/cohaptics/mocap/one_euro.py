"""The 1€ filter (Casiez, Roussel and Vogel, CHI 2012) over an N-dim vector.

Each axis is filtered independently, exactly as N scalar 1€ filters would
be (per-axis speed, per-axis cutoff), with explicit timestamps so irregular
sample spacing is handled:

    alpha(fc, dt) = 1 / (1 + tau / dt),   tau = 1 / (2 pi fc)
    dx   = (x - x_hat_prev) / dt
    dx_h = dx_hat_prev + alpha(d_cutoff, dt) * (dx - dx_hat_prev)
    fc   = min_cutoff + beta * |dx_h|
    x_h  = x_hat_prev + alpha(fc, dt) * (x - x_hat_prev)

The first sample after construction or reset() passes through unchanged.

Timestamps must increase. A sample whose timestamp is equal to or earlier
than the previous one is not filtered in: the previous estimate is returned
unchanged and ``ignored`` is incremented (no division by zero or negative dt,
no state change). If the source's clock restarted, call reset().

Defaults are for hand position in metres: min_cutoff 1 Hz keeps a resting
hand steady; beta 10 s/m raises the cutoff with speed so that the steady lag
at speed v, about v / (2 pi (min_cutoff + beta v)), stays below
1 / (2 pi beta) = 16 mm. d_cutoff 1 Hz is the paper's recommendation.
Parameters may be scalars or per-axis arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["OneEuroFilter"]


class OneEuroFilter:
    """Vectorised 1€ filter; see the module docstring."""

    def __init__(self, min_cutoff: ArrayLike = 1.0, beta: ArrayLike = 10.0, d_cutoff: ArrayLike = 1.0) -> None:
        self.min_cutoff = np.asarray(min_cutoff, dtype=np.float64)
        self.beta = np.asarray(beta, dtype=np.float64)
        self.d_cutoff = np.asarray(d_cutoff, dtype=np.float64)
        if not (np.all(self.min_cutoff > 0) and np.all(self.d_cutoff > 0)):
            raise ValueError("min_cutoff and d_cutoff must be > 0 Hz")
        if not np.all(self.beta >= 0):
            raise ValueError("beta must be >= 0")
        self.ignored = 0
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample passes through unchanged."""
        self._t: float | None = None
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None

    @property
    def value(self) -> np.ndarray | None:
        """The last estimate (a copy), or None after reset."""
        return None if self._x is None else self._x.copy()

    @staticmethod
    def _alpha(cutoff: np.ndarray, dt: float) -> np.ndarray:
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, t: float, x: ArrayLike) -> np.ndarray:
        return self.filter(t, x)

    def filter(self, t: float, x: ArrayLike) -> np.ndarray:
        """Filter one sample taken at time ``t`` (seconds); returns a new array."""
        x = np.array(x, dtype=np.float64)
        t = float(t)
        if not (math.isfinite(t) and np.all(np.isfinite(x))):
            raise ValueError("1€ filter input must be finite; drop the sample and reset() after a tracking fault")
        if self._x is None:
            self._t, self._x, self._dx = t, x, np.zeros_like(x)
            return x.copy()
        if x.shape != self._x.shape:
            raise ValueError("1€ filter got shape %s after %s; reset() before changing dimension"
                             % (x.shape, self._x.shape))
        dt = t - self._t
        if not dt > 0:
            self.ignored += 1
            return self._x.copy()
        dx = (x - self._x) / dt
        self._dx = self._dx + self._alpha(self.d_cutoff, dt) * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self._dx)
        self._x = self._x + self._alpha(cutoff, dt) * (x - self._x)
        self._t = t
        return self._x.copy()
