"""The host's control period: one truth for the 100 Hz rate (issue 13 §3).

The controller, the live loop, the CLI and the simulator all step at this
rate; the firmware keeps its own ``recyglide.app.PERIOD_MS`` (a test checks
that the two agree).
"""

from __future__ import annotations

__all__ = ["RATE_HZ", "PERIOD_S"]

RATE_HZ = 100.0  # control rate of the paper's APF loop
PERIOD_S = 1.0 / RATE_HZ  # 10 ms: also the bound on detecting a lost safety channel
