"""The in-process front-end: :class:`EmuTransport`, the transport behind
``connect("emu:")`` (wall clock) and ``connect("emu:virtual")`` (virtual
clock), in front of an :class:`~cohaptics.emu.runner.EmulatedRecyGlide`.

Clock policy (:mod:`cohaptics.emu.clock`): ``virtual`` -- emulated time
moves only when you call ``transport.emulator.advance(ms)``; ``wall`` -- a
:class:`~cohaptics.emu.clock.WallClock` task runs the 10 ms ticks as they
fall due.
"""

from __future__ import annotations

import asyncio
from typing import Optional

from cohaptics.device.transport import Transport
from cohaptics.errors import DeviceDisconnectedError
from .clock import WallClock, run_on_wall_clock
from .runner import EmulatedRecyGlide

__all__ = ["EmuTransport"]


class EmuTransport(Transport):
    """Transport to an :class:`EmulatedRecyGlide` in this process: frames are
    handed to the firmware code directly, replies and status pushes come back
    through :attr:`on_frame`.

    ``realtime=True``: an asyncio task keeps the emulated clock on the wall
    clock (100 Hz ticks). ``realtime=False``: virtual time; you advance the
    clock with ``transport.emulator.advance(ms)`` and every reply is
    delivered before :meth:`send` returns.
    """

    def __init__(self, emulator: Optional[EmulatedRecyGlide] = None, *, realtime: bool = True) -> None:
        super().__init__("emu:" if realtime else "emu:virtual")
        self.emulator = emulator if emulator is not None else EmulatedRecyGlide()
        self.realtime = realtime
        self.virtual_clock = not realtime
        self._task: Optional[asyncio.Task] = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._clock: Optional[WallClock] = None

    async def open(self, timeout: float) -> None:
        if self._open:
            return
        self._loop = asyncio.get_running_loop()
        self.emulator.on_event = self._on_event
        self._open = True
        if self.realtime:
            self._clock = WallClock(self._loop, self.emulator.now_ms)
            self._task = self._loop.create_task(run_on_wall_clock(self.emulator, self._clock, lambda: self._open))

    async def close(self) -> None:
        self._open = False
        if self.emulator.on_event == self._on_event:
            self.emulator.on_event = None
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass

    def simulate_drop(self, reason: str = "emulated link drop") -> None:
        """Drop the link as if the radio went away (for tests)."""
        if self._task is not None:
            self._task.cancel()
            self._task = None
        self._lost(reason)

    def _wall_ms(self) -> int:
        assert self._clock is not None
        return self._clock.now_ms()

    def _on_event(self, frame: bytes) -> None:
        if self._open:
            self._deliver(frame)

    def _handle(self, frame: bytes) -> None:
        if not self._open:
            raise DeviceDisconnectedError("%s is not connected" % self.description)
        if self.realtime:
            self.emulator.advance_to(self._wall_ms())
        reply = self.emulator.handle(frame)
        if reply is not None:
            if self.realtime and self._loop is not None:
                self._loop.call_soon(self._on_event, reply)  # like real I/O: never re-entrant
            else:
                self._deliver(reply)

    async def send(self, frame: bytes, response: bool) -> None:
        self._handle(frame)

    def send_nowait(self, frame: bytes) -> None:
        self._handle(frame)
