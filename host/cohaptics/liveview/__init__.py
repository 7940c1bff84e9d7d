"""Live view: the control loop served to Foxglove over its WebSocket protocol.

:class:`LiveView` (in :mod:`.server`) is a telemetry sink; :func:`open_live_view`
checks the ``live`` extra first, so a missing foxglove-sdk is a one-line error
naming the extra. The scene is built in :mod:`.scene`, the topics and their
schemas are in :mod:`.topics`, and the shipped Foxglove layout in :mod:`.layout`.
"""

from __future__ import annotations

from typing import Any

from cohaptics import extras

__all__ = ["open_live_view", "RealTimeHold"]


def open_live_view(kinematics: Any, *, d_at: float, d_act: float, host: str = "127.0.0.1", port: int = 8765,
                   **kw: Any) -> Any:
    """Start the live view's server and return the sink (:class:`.server.LiveView`)."""
    extras.require("foxglove", extras.LIVE, "the live view (--live)")
    from .server import LiveView

    return LiveView(kinematics, zones=(d_at, d_act), host=host, port=port, **kw)


class RealTimeHold:
    """A sink that holds a simulated loop back to real time, so a viewer
    sees the run as it would happen. For simulations only: it sleeps on the
    loop's thread (a real loop is paced by its own clock,
    :class:`cohaptics.cycle.Pacer`)."""

    def __init__(self, speed: float = 1.0) -> None:
        import time

        self._time = time
        self.speed = float(speed)
        self._t0: Any = None

    def cycle(self, c: Any) -> None:
        now = self._time.monotonic()
        if self._t0 is None or c.t < self._t0[0]:  # first cycle, or a new run restarted the clock
            self._t0 = (c.t, now)
        ahead = (c.t - self._t0[0]) / self.speed - (now - self._t0[1])
        if ahead > 0:
            self._time.sleep(ahead)

    def event(self, e: Any) -> None:
        pass

    def close(self) -> None:
        pass
