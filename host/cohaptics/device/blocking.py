"""Blocking wrapper for scripts and notebooks.

:class:`BlockingDevice` runs the asyncio :class:`~cohaptics.device.Device`
in a private event-loop thread, so it works from plain scripts and inside
Jupyter (whose own loop is left alone)::

    from cohaptics.device import BlockingDevice

    with BlockingDevice("emu:") as dev:
        print(dev.caps.firmware_version)
        dev.play("double-pulse")
        dev.set_setpoint(40.0, 2.0, "near")    # returns at once
        for st in dev.statuses(timeout=2.0):   # blocking iterator
            print(st)
            break

Every method has the same name and arguments as on Device and blocks until
the device answers or the call's timeout expires: the public coroutines of
:class:`Device` are wrapped generically (:func:`_blocking`, one rule: run on
the SDK's loop, wait up to three times the call's timeout plus a margin, or
longer for the multi-frame calls in :data:`_SLOW`), so a new command on
``Device`` is here with no code. Only what is not a coroutine on ``Device``
(posting setpoints, callbacks, iterators, the emulator's clock) is written
out below. Callbacks registered with :meth:`on_status` run in the SDK's
thread: keep them short.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import queue
import threading
from typing import Any, Callable, Dict, Iterator, Optional

from cohaptics.errors import DeviceDisconnectedError, DeviceTimeoutError
from .client import Device, _deprecated, _is_frame_setpoint
from .cue_health import CueHealth
from .status import Capabilities, Status
from .validate import VibSpec, frame_units, setpoint_units

__all__ = ["BlockingDevice", "connect_blocking"]

_MARGIN = 2.0  # seconds the thread hop may add on top of a call's own timeout
# Calls that send several frames, each with the call's timeout: this many times the usual wait.
_SLOW = {"define_pattern": 8, "upload_pattern": 8, "get_all_config": 8, "save_config": 3}
# Device's state, read through as it is (caps and stats are written out: a check, a copy).
_MIRRORED = ("status", "connected", "name", "emulator", "failure", "timeout", "options", "last_setpoint")
# Coroutines of Device that are not commands: the wrapper's own lifetime covers them.
_NOT_WRAPPED = ("open", "close")


class BlockingDevice:
    """A connected RecyGlide with a blocking API.

    Args:
        target: connection string (``"emu:"``, ``"serial:/dev/ttyUSB0"``,
            ``"ble:RecyGlide"``); see :func:`cohaptics.device.connect`.
        **kwargs: passed to :func:`cohaptics.device.connect`.
    """

    def __init__(self, target: str = "ble:RecyGlide", **kwargs: Any) -> None:
        from .connect import connect

        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="cohaptics-device", daemon=True)
        self._thread.start()
        self._closed = False
        limit = kwargs.get("connect_timeout", 20.0 if target.startswith("ble:") else 5.0) + 15.0
        try:
            self._dev: Device = self._run(connect(target, **kwargs), limit)
        except BaseException:
            self._stop_loop()
            raise

    # --- plumbing ---------------------------------------------------------------------------
    def _run(self, coro: Any, limit: Optional[float] = None) -> Any:
        if self._closed:
            coro.close()
            raise DeviceDisconnectedError("device is closed")
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return fut.result(limit)
        except TimeoutError:
            fut.cancel()
            raise DeviceTimeoutError("call did not finish within %.1f s" % (limit or 0)) from None

    def _limit(self, timeout: Optional[float]) -> float:
        return (self._dev.timeout if timeout is None else timeout) * 3 + _MARGIN

    def _stop_loop(self) -> None:
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)
        if not self._loop.is_running():
            self._loop.close()

    @property
    def device(self) -> Device:
        """The underlying asyncio Device (use only from its loop: :attr:`loop`)."""
        return self._dev

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        return self._loop

    # --- state ---------------------------------------------------------------------------------
    @property
    def caps(self) -> Capabilities:
        assert self._dev.caps is not None
        return self._dev.caps

    @property
    def stats(self) -> Dict[str, int]:
        return dict(self._dev.stats)

    def cue_health(self) -> CueHealth:
        """Whether the worker is being cued now (:meth:`Device.cue_health`)."""
        return self._run(self._cue_health(), self._limit(None))

    async def _cue_health(self) -> CueHealth:
        return self._dev.cue_health()

    # --- streaming -------------------------------------------------------------------------------
    def set_setpoint(self, position_mm: float, depth_mm: float = 0.0, vib: VibSpec = "keep") -> None:
        """Post a setpoint in mm (validated here, sent by the SDK thread, latest wins)."""
        if _is_frame_setpoint(position_mm):
            _deprecated("set_setpoint(Setpoint)", "set_frame_setpoint(Setpoint)")
            return self.set_frame_setpoint(position_mm)
        setpoint_units(position_mm, depth_mm, vib)  # a bad value raises here, in the caller's thread
        self._loop.call_soon_threadsafe(self._dev.set_setpoint, position_mm, depth_mm, vib)

    def set_frame_setpoint(self, setpoint: Any) -> None:
        """Post a renderer Setpoint (validated here, sent by the SDK thread, latest wins)."""
        frame_units(setpoint)  # a bad value raises here, in the caller's thread
        self._loop.call_soon_threadsafe(self._dev.set_frame_setpoint, setpoint)

    def advance(self, ms: int) -> list:
        """Virtual-time emulator only (``emu:virtual``): run ``ms`` of emulated
        time in the SDK thread; returns the status frames pushed."""
        emu = self._dev.emulator
        if emu is None or not hasattr(emu, "advance"):
            raise DeviceDisconnectedError("advance() needs the in-process emulator (emu:virtual)")

        async def go() -> list:
            return emu.advance(ms)

        return self._run(go(), 60.0 + ms / 1000.0)

    # --- events ----------------------------------------------------------------------------------
    def on_status(self, callback: Callable[[Status], Any]) -> Callable[[], None]:
        """Register ``callback(status)``; it runs in the SDK thread."""
        off = self._dev.on_status(callback)
        return lambda: self._loop.call_soon_threadsafe(off)

    def on_connection(self, callback: Callable[[str, str], Any]) -> Callable[[], None]:
        off = self._dev.on_connection(callback)
        return lambda: self._loop.call_soon_threadsafe(off)

    def statuses(self, timeout: Optional[float] = None, maxsize: int = 256) -> Iterator[Status]:
        """Blocking iterator over status events. ``timeout``: seconds to wait
        for each one (DeviceTimeoutError if none comes; None waits forever).
        Stops when the device is closed."""
        q: "queue.Queue[Any]" = queue.Queue(maxsize)
        end = object()

        def put(item: Any) -> None:
            try:
                q.put_nowait(item)
            except queue.Full:
                try:
                    q.get_nowait()
                except queue.Empty:
                    pass
                q.put_nowait(item)

        def on_conn(what: str, detail: str) -> None:
            if what == "closed":
                put(end)
            elif what == "failed":
                put(DeviceDisconnectedError(detail))

        off1 = self.on_status(put)
        off2 = self.on_connection(on_conn)
        try:
            while True:
                try:
                    item = q.get(timeout=timeout)
                except queue.Empty:
                    raise DeviceTimeoutError("no status from %s within %.1f s" % (self.name, timeout)) from None
                if item is end:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            if not self._closed:
                off1()
                off2()

    def wait_for_status(self, predicate: Optional[Callable[[Status], bool]] = None,
                        timeout: Optional[float] = None) -> Status:
        return self._run(self._dev.wait_for_status(predicate, timeout), self._limit(timeout))

    # --- lifetime ------------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the device and stop the SDK thread (idempotent)."""
        if self._closed:
            return
        try:
            self._run(self._dev.close(), 10.0)
        finally:
            self._closed = True
            self._stop_loop()

    def __enter__(self) -> "BlockingDevice":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _mirror(name: str) -> property:
    """BlockingDevice's read-only view of ``Device.<name>``: plain values,
    read across threads without a hop (each is one attribute read)."""
    return property(lambda self: getattr(self._dev, name), doc=getattr(Device, name).__doc__)


def _blocking(name: str) -> Callable[..., Any]:
    """BlockingDevice's method for the coroutine ``Device.<name>``: the same
    signature and documentation, run on the SDK's loop."""
    coro = getattr(Device, name)
    sig = inspect.signature(coro)
    slow = _SLOW.get(name, 1)

    @functools.wraps(coro)
    def call(self: "BlockingDevice", *args: Any, **kwargs: Any) -> Any:
        timeout = sig.bind(self._dev, *args, **kwargs).arguments.get("timeout")
        return self._run(getattr(self._dev, name)(*args, **kwargs), self._limit(timeout) * slow)

    call.__signature__ = sig  # type: ignore[attr-defined]
    return call


for _name in _MIRRORED:
    setattr(BlockingDevice, _name, _mirror(_name))
for _name, _ in inspect.getmembers(Device, inspect.iscoroutinefunction):
    if not _name.startswith("_") and _name not in _NOT_WRAPPED and not hasattr(BlockingDevice, _name):
        setattr(BlockingDevice, _name, _blocking(_name))


def connect_blocking(target: str = "ble:RecyGlide", **kwargs: Any) -> BlockingDevice:
    """Blocking counterpart of :func:`cohaptics.device.connect`."""
    return BlockingDevice(target, **kwargs)
