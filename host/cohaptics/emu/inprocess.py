"""The in-process front-end: :class:`EmuTransport`, the transport behind
``connect("emu:")`` (wall clock) and ``connect("emu:virtual")`` (virtual
clock), in front of an :class:`~cohaptics.emu.runner.EmulatedRecyGlide`.

Clock policy: ``virtual`` -- emulated time moves only when you call
``transport.emulator.advance(ms)``; ``wall`` -- :class:`WallClock` keeps the
emulated clock on the event loop's clock and an asyncio task runs the 10 ms
ticks as they fall due.
"""

from __future__ import annotations

import asyncio
from typing import Optional

from cohaptics.device.transport import Transport
from cohaptics.errors import DeviceDisconnectedError
from .runner import EmulatedRecyGlide

__all__ = ["EmuTransport", "WallClock"]


class WallClock:
    """Emulated ms on the event loop's clock, from the moment it is made."""

    def __init__(self, loop: asyncio.AbstractEventLoop, emu_ms: int) -> None:
        self.loop = loop
        self._t0_wall = loop.time()
        self._t0_emu = emu_ms

    def now_ms(self) -> int:
        return self._t0_emu + int((self.loop.time() - self._t0_wall) * 1000.0)

    def seconds_until(self, emu_ms: int) -> float:
        """Wall seconds from now until emulated time ``emu_ms`` (>= 0)."""
        return max(0.0, (emu_ms - self._t0_emu) / 1000.0 + self._t0_wall - self.loop.time())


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
            self._task = self._loop.create_task(self._ticker())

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

    async def _ticker(self) -> None:
        emu = self.emulator
        clock = self._clock
        assert clock is not None
        while self._open:
            emu.advance_to(clock.now_ms())
            await asyncio.sleep(clock.seconds_until(emu.next_tick_ms))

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
