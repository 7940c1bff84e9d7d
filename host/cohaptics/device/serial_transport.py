"""USB serial transport: protocol frames in the COBS + CRC-16 envelope.

Opened with pyserial (exclusive lock, raw mode); on POSIX the file
descriptor is then watched by the asyncio loop directly (no thread, no
polling delay), elsewhere a reader thread hands bytes to the loop.
Corrupted envelopes are dropped and counted in :attr:`SerialTransport.bad_envelopes`.

Example::

    dev = await cohaptics.device.connect("serial:/dev/ttyUSB0")
"""

from __future__ import annotations

import asyncio
import errno
import os
import threading
from typing import Optional

import cohaptics_protocol as P

from cohaptics.errors import DeviceDisconnectedError, DeviceNotFoundError
from .transport import Transport

__all__ = ["SerialTransport", "PortBusyError", "DEFAULT_BAUD"]

DEFAULT_BAUD = 115200
TX_LIMIT = 4096  # bytes queued for a port that stopped draining, then drop


class PortBusyError(DeviceNotFoundError):
    """The port exists but another program holds it."""


class SerialTransport(Transport):
    """Serial link to ``port`` (a path such as ``/dev/ttyUSB0``, ``COM3`` or a
    pseudo-terminal ``/dev/pts/3``)."""

    def __init__(self, port: str, baudrate: int = DEFAULT_BAUD) -> None:
        super().__init__("serial:%s" % port)
        self.port = port
        self.baudrate = baudrate
        self.bad_envelopes = 0
        self.tx_dropped = 0
        self._ser = None
        self._reader = P.EnvelopeReader()
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._fd = -1
        self._tx = bytearray()
        self._writer_armed = False
        self._thread: Optional[threading.Thread] = None

    # --- open / close -------------------------------------------------------------------
    async def open(self, timeout: float) -> None:
        if self._open:
            return
        self._loop = asyncio.get_running_loop()
        self._ser = open_port(self.port, self.baudrate)
        self._reader = P.EnvelopeReader()
        self._tx = bytearray()
        self._open = True
        fd = getattr(self._ser, "fd", None)
        if isinstance(fd, int) and hasattr(self._loop, "add_reader") and os.name == "posix":
            self._fd = fd
            os.set_blocking(fd, False)
            self._loop.add_reader(fd, self._on_readable)
        else:  # pragma: no cover - Windows
            self._fd = -1
            self._thread = threading.Thread(target=self._read_thread, name="cohaptics-serial", daemon=True)
            self._thread.start()

    async def close(self) -> None:
        self._open = False
        self._shutdown()

    def _shutdown(self) -> None:
        loop = self._loop
        if self._fd >= 0 and loop is not None and not loop.is_closed():
            loop.remove_reader(self._fd)
            if self._writer_armed:
                loop.remove_writer(self._fd)
        self._writer_armed = False
        self._fd = -1
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass
        self._tx = bytearray()

    # --- receive ----------------------------------------------------------------------------
    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as e:
            self._drop("%s went away (%s)" % (self.port, e.strerror or e))
            return
        if not data:
            self._drop("%s closed by the device" % self.port)
            return
        self._feed(data)

    def _feed(self, data: bytes) -> None:
        frames = self._reader.feed(data)
        self.bad_envelopes = self._reader.bad
        for f in frames:
            self._deliver(f)

    def _drop(self, reason: str) -> None:
        if not self._open:
            return
        self._shutdown()
        self._lost(reason)

    def _read_thread(self) -> None:  # pragma: no cover - Windows
        ser = self._ser
        loop = self._loop
        assert loop is not None
        while self._open and ser is not None:
            try:
                data = ser.read(max(1, ser.in_waiting))
            except Exception as e:
                loop.call_soon_threadsafe(self._drop, "%s went away (%s)" % (self.port, e))
                return
            if data:
                loop.call_soon_threadsafe(self._feed, data)

    # --- send ---------------------------------------------------------------------------------
    async def send(self, frame: bytes, response: bool) -> None:
        if not self._open or self._ser is None:
            raise DeviceDisconnectedError("%s is not connected" % self.description)
        env = P.wrap(frame)
        if self._fd < 0:  # pragma: no cover - Windows
            try:
                self._ser.write(env)
            except Exception as e:
                self._drop("%s went away (%s)" % (self.port, e))
                raise DeviceDisconnectedError("%s went away while sending" % self.description) from None
            return
        if len(self._tx) + len(env) > TX_LIMIT:
            self.tx_dropped += 1  # nothing drains the port: drop whole frames
            return
        self._tx += env
        self._flush()

    def send_nowait(self, frame: bytes) -> None:
        # Serial writes never wait, so setpoints skip the task round trip.
        if self._fd >= 0 and self._open:
            env = P.wrap(frame)
            if len(self._tx) + len(env) > TX_LIMIT:
                self.tx_dropped += 1
                return
            self._tx += env
            self._flush()
        else:
            super().send_nowait(frame)

    def _flush(self) -> None:
        if not self._tx or self._fd < 0:
            return
        try:
            n = os.write(self._fd, self._tx)
        except BlockingIOError:
            n = 0
        except OSError as e:
            self._drop("%s went away (%s)" % (self.port, e.strerror or e))
            return
        del self._tx[:n]
        loop = self._loop
        if self._tx and not self._writer_armed and loop is not None:
            loop.add_writer(self._fd, self._flush)
            self._writer_armed = True
        elif not self._tx and self._writer_armed and loop is not None:
            loop.remove_writer(self._fd)
            self._writer_armed = False


def open_port(port: str, baudrate: int = DEFAULT_BAUD):
    """Open ``port`` with pyserial (exclusive, non-blocking, input flushed);
    one-line DeviceNotFoundError / PortBusyError on failure."""
    import serial

    try:
        ser = serial.Serial(port=None, baudrate=baudrate, timeout=0, write_timeout=1.0, exclusive=True)
        ser.port = port
        ser.open()
    except serial.SerialException as e:
        raise _port_error(port, e) from None
    except (OSError, ValueError) as e:
        raise _port_error(port, e) from None
    try:
        ser.reset_input_buffer()  # stale bytes from before we opened
    except Exception:
        pass
    return ser


def _port_error(port: str, e: Exception) -> DeviceNotFoundError:
    code = getattr(e, "errno", None)
    text = str(e)
    if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY) or "exclusively lock" in text:
        return PortBusyError("serial port %s is busy: another program has it open (close it, e.g. a serial "
                             "monitor or another cohaptics, and retry)" % port)
    if code == errno.ENOENT or "No such file" in text or "FileNotFoundError" in text:
        return DeviceNotFoundError("serial port %s not found: is the device plugged in? (list ports with "
                                   "'python -m serial.tools.list_ports')" % port)
    if code == errno.EACCES or "Permission denied" in text:
        return DeviceNotFoundError("no permission to open serial port %s: add yourself to the 'dialout' "
                                   "group (Linux) and log in again" % port)
    return DeviceNotFoundError("cannot open serial port %s: %s" % (port, text.splitlines()[0] if text else e))
