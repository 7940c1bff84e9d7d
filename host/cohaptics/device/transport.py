"""The one interface every link to a RecyGlide implements.

A transport moves whole protocol frames (``bytes`` of at most
``cohaptics_protocol.MAX_FRAME``) in both directions; it knows nothing about
opcodes, sequence numbers or replies. :class:`cohaptics.device.Device` is
written against this class only, so the same protocol code runs on BLE,
USB serial and the emulator.

Implementing one::

    class MyTransport(Transport):
        async def open(self, timeout): ...      # connect, then call nothing
        async def close(self): ...              # idempotent
        async def send(self, frame, response): ...

and call ``self._deliver(frame)`` for every frame that arrives and
``self._lost(reason)`` once when the link drops by itself.
"""

from __future__ import annotations

import abc
import asyncio
from typing import Callable, Optional

import cohaptics_protocol as P

__all__ = ["Transport", "FrameCallback", "DisconnectCallback"]

FrameCallback = Callable[[bytes], None]
DisconnectCallback = Callable[[str], None]


class Transport(abc.ABC):
    """Abstract frame link.

    Attributes:
        on_frame: called (in the event loop thread) with each received frame.
        on_disconnect: called once with a one-line reason when the link drops
            without :meth:`close` having been called.
        description: the connection string, for messages (``"serial:/dev/ttyUSB0"``).
        virtual_clock: True for the emulator driven by virtual time: the
            :class:`~cohaptics.device.Device` then sends setpoints at once
            (the caller is the clock) and runs no heartbeat or reconnect task.
    """

    virtual_clock: bool = False

    def __init__(self, description: str) -> None:
        self.description = description
        self.on_frame: Optional[FrameCallback] = None
        self.on_disconnect: Optional[DisconnectCallback] = None
        self._open = False

    # --- what a transport implements ---------------------------------------------
    @abc.abstractmethod
    async def open(self, timeout: float) -> None:
        """Establish the link within ``timeout`` seconds or raise a
        :class:`~cohaptics.errors.CohapticsError` with a one-line message.
        May be called again after :meth:`close` (reconnection)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Tear the link down; safe to call twice. Does not call on_disconnect."""

    @abc.abstractmethod
    async def send(self, frame: bytes, response: bool) -> None:
        """Send one frame. ``response=True`` asks for an acknowledged write
        where the link has one (BLE write-with-response: config, uploads);
        ``False`` is fire-and-forget (setpoints, heartbeats). Serial and the
        emulator ignore the flag. Raises DeviceDisconnectedError if the link
        is down."""

    async def release(self) -> None:
        """Free what outlives reconnection (an emulator process); called once by
        :meth:`Device.close` after :meth:`close`."""

    @property
    def mtu(self) -> int:
        """Largest frame the link carries in one piece (bytes of payload)."""
        return P.MAX_FRAME

    @property
    def is_open(self) -> bool:
        return self._open

    async def read_caps(self, timeout: float) -> Optional[bytes]:
        """The capabilities record if the link can read it without a command
        (BLE: the capabilities characteristic), else None."""
        return None

    def send_nowait(self, frame: bytes) -> None:
        """Fire-and-forget send from synchronous code (setpoints)."""
        task = asyncio.get_running_loop().create_task(self.send(frame, False))
        task.add_done_callback(_swallow)

    # --- helpers for implementations --------------------------------------------------
    def _deliver(self, frame: bytes) -> None:
        cb = self.on_frame
        if cb is not None:
            cb(bytes(frame))

    def _lost(self, reason: str) -> None:
        if not self._open:
            return
        self._open = False
        cb = self.on_disconnect
        if cb is not None:
            cb(reason)


def _swallow(task: "asyncio.Task[None]") -> None:
    # A lost fire-and-forget frame is reported through on_disconnect, not here.
    if not task.cancelled():
        task.exception()
