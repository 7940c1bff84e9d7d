"""The emulated controller on the network: RTDE, script ports, dashboard.

Contract: :class:`URController` binds the real ports on one address
(ur_rtde fixes them: RTDE 30004, dashboard 29999, script 30001-30003), so
controllers side by side take their own loopback addresses (127.0.0.2,
...). One thread runs everything: it accepts and reads every socket with a
selector, and runs the controller one period at a time against the clock
passed in; a period the thread could not run in time (a loaded machine) is
run late, in order, and counted in :attr:`URController.late_ticks`. Data
packages go out once per pass at each recipe's frequency. The robot itself
(:attr:`URController.robot`) takes the test hooks. :meth:`kill` drops every
socket at once with no goodbye, as a controller that dies.
"""

from __future__ import annotations

import math
import selectors
import socket
import struct
import threading
import time
from typing import Callable

from cohaptics.errors import CohapticsError

from .dashboard import GREETING, answer
from .robot import ControllerConfig, EmulatedRobot
from .wire import PROTOCOL_VERSIONS, MessageReader, MessageType, Recipe, frame

__all__ = ["URController", "PORTS", "URControllerError"]

RTDE_PORT, DASHBOARD_PORT = 30004, 29999
SCRIPT_PORTS = (30001, 30002, 30003)
PORTS = (RTDE_PORT, DASHBOARD_PORT) + SCRIPT_PORTS
_MAX_PENDING = 4 << 20  # a client that stops reading for this long is dropped
_MAX_SCRIPT = 1 << 20


class URControllerError(CohapticsError):
    """The emulated controller cannot start (its ports are taken)."""


class _Conn:
    """One client socket: what it sent, what waits to go out."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.out = bytearray()
        self.closed = False

    def send(self, data: bytes) -> None:
        self.out += data

    def flush(self) -> None:
        while self.out and not self.closed:
            try:
                n = self.sock.send(self.out)
            except BlockingIOError:
                break
            except OSError:
                self.closed = True
                return
            del self.out[:n]
        if len(self.out) > _MAX_PENDING:
            self.closed = True


class _RTDEConn(_Conn):
    def __init__(self, sock: socket.socket, ctl: "URController") -> None:
        super().__init__(sock)
        self.ctl = ctl
        self.reader = MessageReader()
        self.version = 1
        self.outputs: list[Recipe] = []
        self.inputs: dict[int, Recipe] = {}
        self.started = False
        self._slots: dict[int, int] = {}  # output recipe id -> last period slot sent
        self._handlers = {
            MessageType.REQUEST_PROTOCOL_VERSION: self._protocol_version,
            MessageType.GET_URCONTROL_VERSION: self._controller_version,
            MessageType.SETUP_OUTPUTS: self._setup_outputs,
            MessageType.SETUP_INPUTS: self._setup_inputs,
            MessageType.START: self._start,
            MessageType.PAUSE: self._pause,
            MessageType.DATA_PACKAGE: self._data,
        }

    def received(self, data: bytes) -> None:
        for msg_type, payload in self.reader.feed(data):
            handler = self._handlers.get(msg_type)
            if handler is not None:
                handler(payload)

    def _protocol_version(self, payload: bytes) -> None:
        (v,) = struct.unpack(">H", payload[:2])
        ok = v in PROTOCOL_VERSIONS
        if ok:
            self.version = v
        self.send(frame(MessageType.REQUEST_PROTOCOL_VERSION, bytes([ok])))

    def _controller_version(self, payload: bytes) -> None:
        self.send(frame(MessageType.GET_URCONTROL_VERSION, struct.pack(">IIII", *self.ctl.config.version)))

    def _setup_outputs(self, payload: bytes) -> None:
        freq = self.ctl.config.rate_hz
        if self.version >= 2:
            (freq,) = struct.unpack(">d", payload[:8])
            payload = payload[8:]
        recipe = Recipe(len(self.outputs) + 1, _names(payload), "output", freq)
        if recipe.valid and math.isfinite(freq) and 0 < freq <= self.ctl.config.rate_hz:
            self.outputs.append(recipe)
        self.send(frame(MessageType.SETUP_OUTPUTS, recipe.reply()))

    def _setup_inputs(self, payload: bytes) -> None:
        recipe = Recipe(len(self.inputs) + 1, _names(payload), "input")
        if recipe.valid:
            self.inputs[recipe.id] = recipe
        self.send(frame(MessageType.SETUP_INPUTS, recipe.reply()))

    def _start(self, payload: bytes) -> None:
        self.started = bool(self.outputs) or bool(self.inputs)
        self.send(frame(MessageType.START, bytes([self.started])))

    def _pause(self, payload: bytes) -> None:
        self.started = False
        self.send(frame(MessageType.PAUSE, b"\x01"))

    def _data(self, payload: bytes) -> None:
        recipe = self.inputs.get(payload[0]) if payload else None
        if recipe is None or len(payload) != recipe.size:
            self.ctl.rejected_packages += 1  # a real controller ignores it too
            return
        self.ctl.robot.write_inputs(recipe.unpack(payload))

    def publish(self, values: dict, tick: int, rate: float) -> None:
        if not self.started:
            return
        for recipe in self.outputs:
            slot = tick // max(1, int(round(rate / recipe.frequency)))
            if slot != self._slots.get(recipe.id):
                self._slots[recipe.id] = slot
                self.send(frame(MessageType.DATA_PACKAGE, recipe.pack(values)))
                self.ctl.packages_sent += 1


class _DashboardConn(_Conn):
    def __init__(self, sock: socket.socket, ctl: "URController") -> None:
        super().__init__(sock)
        self.ctl = ctl
        self._buf = b""
        self.send((GREETING + "\n").encode())

    def received(self, data: bytes) -> None:
        self._buf += data
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            reply = answer(self.ctl.robot, line.decode("utf-8", "replace"))
            self.send((reply + "\n").encode())
            if reply == "Disconnected":
                self.closed = True


class _ScriptConn(_Conn):
    """A script port: complete ``def ...: ... end`` programs are uploaded."""

    def __init__(self, sock: socket.socket, ctl: "URController") -> None:
        super().__init__(sock)
        self.ctl = ctl
        self._text = ""

    def received(self, data: bytes) -> None:
        self._text += data.decode("utf-8", "replace")
        if len(self._text) > _MAX_SCRIPT:
            self._text = ""
            self.closed = True
            return
        lines = self._text.split("\n")
        start = 0
        for i, line in enumerate(lines[:-1]):
            if line.rstrip() == "end":  # the top-level end closes the program
                self.ctl.robot.upload("\n".join(lines[start:i + 1]) + "\n")
                start = i + 1
        self._text = "\n".join(lines[start:])


_KINDS = {RTDE_PORT: _RTDEConn, DASHBOARD_PORT: _DashboardConn}


def _names(payload: bytes) -> list[str]:
    return [n for n in payload.decode("utf-8", "replace").split(",") if n]


class URController:
    """An emulated UR controller on ``host`` (loopback only by default).

    clock: seconds, monotonic (passed in for tests). Use as a context
    manager or call :meth:`start` / :meth:`close`.
    """

    def __init__(self, host: str = "127.0.0.1", config: ControllerConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.host = host
        self.config = config or ControllerConfig()
        self.robot = EmulatedRobot(self.config)
        self.clock = clock
        self.late_ticks = 0
        self.packages_sent = 0
        self.rejected_packages = 0
        self.error: str | None = None  # why the loop ended, if not by close()
        self._sel = selectors.DefaultSelector()
        self._conns: list[_Conn] = []
        self._listeners: list[socket.socket] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._t0 = 0.0

    # --- life ------------------------------------------------------------------------------

    def start(self) -> "URController":
        for port in PORTS:
            self._listeners.append(self._listen(port))
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._t0 = self.clock()
        self._thread = threading.Thread(target=self._run, name="ur-emulator %s" % self.host, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop ticking and close every socket (idempotent)."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        self._close_all()

    kill = close  # a controller that dies: every socket closes, nothing said

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "URController":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the loop --------------------------------------------------------------------------------

    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, port))
        except OSError as e:
            s.close()
            self._close_all()
            raise URControllerError("cannot open %s:%d for the emulated UR controller (%s): another controller "
                                    "(or URSim) runs there; pick another loopback address (emulate --ur --ur-host 127.0.0.2)"
                                    % (self.host, port, e.strerror or e)) from None
        s.listen(8)
        s.setblocking(False)
        self._sel.register(s, selectors.EVENT_READ, port)
        return s

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as e:  # a bug: say so where the CLI and the tests look (self.error), then close
            self.error = "%s: %s" % (type(e).__name__, e)
        finally:
            self._close_all()

    def _loop(self) -> None:
        while not self._stop.is_set():
            timeout = self._t0 + self.robot.ticks * self.robot.period - self.clock()
            for key, _ in self._sel.select(max(0.0, timeout)):
                self._ready(key)
            self._run_due_ticks()
            for c in self._conns:
                c.flush()
            self._drop_closed()

    def _ready(self, key: selectors.SelectorKey) -> None:
        if key.data is None:
            self._wake_r.recv(64)
        elif isinstance(key.data, int):
            self._accept(key.fileobj, key.data)
        else:
            conn = key.data
            try:
                data = conn.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                conn.closed = True
                return
            try:
                conn.received(data)
            except (ValueError, struct.error, IndexError):
                conn.closed = True  # a malformed stream: drop that client, nothing else changes

    def _accept(self, listener, port: int) -> None:
        try:
            sock, _ = listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn = _KINDS.get(port, _ScriptConn)(sock, self)
        self._conns.append(conn)
        self._sel.register(sock, selectors.EVENT_READ, conn)

    def _run_due_ticks(self) -> None:
        due = int((self.clock() - self._t0) / self.robot.period) + 1
        n = due - self.robot.ticks
        if n <= 0:
            return
        self.late_ticks += n - 1
        for i in range(n):
            self.robot.tick(late=i < n - 1)
        values = self.robot.outputs()
        for c in self._conns:
            if isinstance(c, _RTDEConn):
                c.publish(values, self.robot.ticks, self.config.rate_hz)

    def _drop_closed(self) -> None:
        for c in [c for c in self._conns if c.closed]:
            self._conns.remove(c)
            self._forget(c.sock)

    def _forget(self, sock: socket.socket) -> None:
        try:
            self._sel.unregister(sock)
        except (KeyError, ValueError):
            pass
        sock.close()

    def _close_all(self) -> None:
        for c in self._conns:
            self._forget(c.sock)
        self._conns = []
        for s in self._listeners:
            self._forget(s)
        self._listeners = []
