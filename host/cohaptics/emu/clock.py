"""Clock policies for the firmware runner (:class:`~cohaptics.emu.runner.EmulatedRecyGlide`).

* virtual: emulated time moves only when the caller advances it
  (``emu.advance(ms)``): simulations and deterministic tests;
* wall: :class:`WallClock` maps the event loop's clock to emulated ms and
  :func:`run_on_wall_clock` runs the 10 ms ticks as they fall due (``emu:``,
  the BLE :class:`~cohaptics.emu.peripheral.VirtualPeripheral`).
"""

from __future__ import annotations

import asyncio
from typing import Callable

from .runner import EmulatedRecyGlide

__all__ = ["WallClock", "run_on_wall_clock"]


class WallClock:
    """Emulated ms on the event loop's clock from the moment it is made, plus
    ``skew_ms`` (a lockstep front-end moves emulated time ahead of the wall)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, emu_ms: int) -> None:
        self.loop = loop
        self.skew_ms = 0
        self._t0_wall = loop.time()
        self._t0_emu = emu_ms

    def now_ms(self) -> int:
        return self._t0_emu + int((self.loop.time() - self._t0_wall) * 1000.0) + self.skew_ms

    def seconds_until(self, emu_ms: int) -> float:
        """Wall seconds from now until emulated time ``emu_ms`` (>= 0)."""
        wall = (emu_ms - self.skew_ms - self._t0_emu) / 1000.0 + self._t0_wall
        return max(0.0, wall - self.loop.time())


async def run_on_wall_clock(emu: EmulatedRecyGlide, clock: WallClock,
                            running: Callable[[], bool] = lambda: True) -> None:
    """Keep ``emu`` on ``clock``: run each tick when it falls due (a task)."""
    while running():
        emu.advance_to(clock.now_ms())
        await asyncio.sleep(clock.seconds_until(emu.next_tick_ms))
