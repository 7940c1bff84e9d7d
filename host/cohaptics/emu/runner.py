"""The firmware runner: the firmware's own code on an emulated clock.

:class:`EmulatedRecyGlide` wraps ``recyglide.device.Device`` (the firmware's
device core, unchanged) behind ``recyglide.hal_emu.EmuHal`` (virtual clock,
actuator trace) and ``MemFS`` (in-memory flash). It ticks the device every
10 ms of emulated time through the firmware's own ``recyglide.app.step``
(the body of the board's main loop) and pushes status every
``status_period_ms``.

Two ways to drive it:

* **virtual time** (simulations, deterministic tests): you call
  :meth:`EmulatedRecyGlide.advance`; nothing happens between calls::

      emu = EmulatedRecyGlide()
      emu.handle(cohaptics_protocol.encode_setpoint(1, 3000, 20, 2))
      emu.advance(500)                  # 50 ticks, 5 status frames
      pos_mm, depth_mm, m1, m2 = emu.rendered()

  or through the SDK: ``dev = await connect("emu:virtual")`` then
  ``dev.emulator.advance(10)`` after each ``dev.set_setpoint(...)``.
  There is no heartbeat in virtual time: like the real device, the emulated
  one goes to its safe state after ``link_timeout_ms`` of emulated time
  without a frame, so send setpoints (or ``heartbeat()``) as you advance.

* **real time** (interactive): ``await connect("emu:")`` runs an asyncio task
  that keeps the emulated clock on the wall clock (:mod:`cohaptics.emu.clock`).
"""

from __future__ import annotations

from typing import Callable, List, NamedTuple, Optional, Tuple

import numpy as np

import cohaptics_protocol as P
from recyglide import auth as fw_auth
from recyglide import app as fw_app
from recyglide.app import PERIOD_MS
from recyglide.device import Device as FirmwareDevice
from recyglide.hal_emu import KIND_MOTOR, KIND_SERVO, EmuHal, MemFS
from recyglide.ticks import TICKS_MASK

from cohaptics.device.keystore import secret_file
from cohaptics.errors import CohapticsError

__all__ = ["EmulatedRecyGlide", "Rendered", "TICK_MS", "KIND_SERVO", "KIND_MOTOR"]

TICK_MS = PERIOD_MS  # the firmware's 100 Hz tick
_HAL_TRACE = 4096  # records in the HAL ring between harvests (4 per tick)
_MASK = TICKS_MASK


class Rendered(NamedTuple):
    """What the actuators do now: contact position (mm along the stroke),
    depth (mm, negative = lifted), motor duties (% after the start threshold)."""

    position_mm: float
    depth_mm: float
    m1: int
    m2: int


class EmulatedRecyGlide:
    """One emulated RecyGlide. See the module docstring.

    Args:
        config: config values by name (``{"status_period_ms": 10}``), set
            and saved to the emulated flash at boot (they survive :meth:`reboot`).
        fs: the emulated flash (a ``MemFS``); pass the same one to a new
            emulator to keep saved config across "power cycles".
        start_ms: emulated clock at boot.
        trace: keep the actuator trace (see :meth:`trace`): for tests and
            analyses that ask for it. Off by default, so a long run
            (``cohaptics run --device emu:``) stays flat in memory; the
            trace grows 4 records a tick (~130 B a cycle) up to ``trace_limit``.
        trace_limit: most records kept (4 per tick); older ones are dropped.
        secret: ``(device_id, key)`` to provision, as ``cohaptics flash``
            does on a board: the emulated flash gets a ``secret.key`` and the
            firmware then requires authentication.
    """

    def __init__(self, config: Optional[dict] = None, *, fs: Optional[MemFS] = None, start_ms: int = 0,
                 trace: bool = False, trace_limit: int = 2_000_000, caps_flags: int = 0,
                 secret: Optional[Tuple[bytes, bytes]] = None) -> None:
        self.fs = fs if fs is not None else MemFS()
        self.caps_flags = caps_flags
        self.keep_trace = trace
        self.trace_limit = trace_limit
        self.on_event: Optional[Callable[[bytes], None]] = None
        self._t = int(start_ms)
        self._chunks: List[np.ndarray] = []
        self._n_chunk = 0
        self._rendered: Optional[Rendered] = None  # rendered(): last record and its inputs
        self._rendered_key: tuple = ()
        self.boots = 0
        self._sink = _StatusSink(self)
        self._links = [self._sink]  # app.step's links: the emulator's one status sink
        self._boot()
        if config:
            for name, value in config.items():
                row = P.CONFIG_BY_NAME.get(name)
                if row is None:
                    raise KeyError("unknown config key %r" % name)
                self._command(P.OP_SET_CONFIG, row[0], int(value))
            self._command(P.OP_SAVE_CONFIG)
        if secret is not None:
            self.fs.files[fw_auth.SECRET_FILE] = secret_file(secret[0], secret[1])
            self._boot()
            self.boots = 1

    def _boot(self) -> None:
        self.hal = EmuHal(start_ms=self._t & _MASK, trace_capacity=_HAL_TRACE)
        # Like the board: a secret.key on the flash means authentication.
        self.device = FirmwareDevice(self.hal, self.fs, self.caps_flags, secret=fw_auth.load_secret(self.fs))
        self._next_tick = self._t + TICK_MS  # Device() ran its first tick at boot
        self.boots += 1

    def _command(self, op: int, *args: int) -> bytes:
        reply = self.handle(P.encode_command(op, 0, *args))
        ev = P.decode_event(reply) if reply else {}
        if ev.get("event") == "error":
            raise ValueError("emulator refused %s: %s" % (op, P.ERROR_NAMES.get(ev["code"])))
        return reply or b""

    # --- clock -------------------------------------------------------------------------
    @property
    def now_ms(self) -> int:
        """Emulated time in ms (never wraps; the device sees it mod 2**30)."""
        return self._t

    def advance(self, ms: int) -> List[bytes]:
        """Run ``ms`` of emulated time: a tick every 10 ms, status pushes as
        configured. Returns the pushed status frames (also passed to
        :attr:`on_event`)."""
        return self.advance_to(self._t + int(ms))

    def advance_to(self, t_ms: int) -> List[bytes]:
        """Run up to emulated time ``t_ms`` (no-op if it is in the past)."""
        dev = self.device
        hal = self.hal
        sink = self._sink
        sink.frames = pushed = []  # a fresh list per call: the caller keeps it
        links = self._links
        step = fw_app.step
        nt = self._next_tick
        while nt <= t_ms:
            now = nt & _MASK
            hal.now = now
            self._t = nt  # what a status callback or a harvest sees as "now"
            step(dev, links, now)  # the board's loop body: tick, then status if due
            if hal.n >= _HAL_TRACE - 8:
                self._harvest()
            nt += TICK_MS
        self._next_tick = nt
        if t_ms > self._t:
            self._t = t_ms
        hal.now = self._t & _MASK
        return pushed

    @property
    def next_tick_ms(self) -> int:
        """Emulated time of the next 10 ms tick (a wall-clock policy sleeps until it)."""
        return self._next_tick

    # --- frames --------------------------------------------------------------------------
    def handle(self, frame: bytes) -> Optional[bytes]:
        """Give the device one command frame at the current emulated time;
        returns its reply frame (None for an accepted SETPOINT)."""
        buf = bytearray(frame)
        reply = self.device.handle(buf, len(buf))
        return bytes(reply) if reply is not None else None

    def status(self) -> dict:
        """The status record the device would push now, decoded."""
        frame = bytes(self.device.status_frame(self.hal.now))
        if frame[0] == P.EV_SEALED_STATUS:
            frame = frame[:P.SEALED_STATUS_LEN]  # our own device's view: no tag to check
        return P.decode_event(frame)

    def reboot(self) -> None:
        """Power-cycle: RAM state (uploaded patterns not saved, setpoint,
        counters) is lost, saved config survives in :attr:`fs`."""
        self._harvest()
        self._boot()

    # --- what the actuators do -------------------------------------------------------------
    def rendered(self) -> Rendered:
        """Contact point and motor duties now, from the servo pulses actually
        written (forward kinematics of the firmware's own servo map)."""
        dev = self.device
        servos = dev.servos
        p1, p2 = dev.pulse[0], dev.pulse[1]
        m = self.hal.motor_pct
        m1, m2 = m[0], m[1]
        # Simulations ask every tick while the actuators mostly hold still:
        # the same pulses and duties give the same (immutable) record, so the
        # servo map's FK runs only when something moved. The ServoMap is
        # replaced, never changed, on a config change: key on its identity.
        r = self._rendered
        if r is not None and self._rendered_key == (servos, p1, p2, m1, m2):
            return r
        c = servos.contact_from_pulses(p1, p2)
        pos, depth = (float("nan"), float("nan")) if c is None else (float(c[0]), float(c[1]))
        r = Rendered(pos, depth, int(m1), int(m2))
        self._rendered = r
        self._rendered_key = (servos, p1, p2, m1, m2)
        return r

    def _harvest(self) -> None:
        hal = self.hal
        n = hal.n
        if n == 0:
            return
        hal.n = 0
        if not self.keep_trace:
            return
        rec = np.frombuffer(hal.trace, dtype=np.intc, count=4 * n).reshape(n, 4).astype(np.int64)
        # Unwrap the device's 2**30 tick times against the emulated clock.
        now_w = self._t & _MASK
        rec[:, 0] = self._t - ((now_w - rec[:, 0]) & _MASK)
        self._chunks.append(rec)
        self._n_chunk += n
        while self._n_chunk > self.trace_limit and len(self._chunks) > 1:
            self._n_chunk -= len(self._chunks.pop(0))

    def trace(self, kind: Optional[int] = None, index: Optional[int] = None) -> np.ndarray:
        """Actuator writes so far as an (N, 4) int64 array of rows
        ``(t_ms, kind, index, value)``: kind KIND_SERVO (value: pulse ns) or
        KIND_MOTOR (value: duty %), index 0/1. Filter with ``kind``/``index``.
        Only on an emulator made with ``trace=True``."""
        if not self.keep_trace:
            raise CohapticsError("this emulator keeps no actuator trace: make it with "
                                 "EmulatedRecyGlide(trace=True) (and pass it as emulator= to connect)")
        self._harvest()
        rec = np.concatenate(self._chunks) if self._chunks else np.zeros((0, 4), dtype=np.int64)
        if len(self._chunks) > 1:
            self._chunks = [rec]
        if kind is not None:
            rec = rec[rec[:, 1] == kind]
        if index is not None:
            rec = rec[rec[:, 2] == index]
        return rec

    def motor_trace(self, index: int) -> np.ndarray:
        """(N, 2) array of (t_ms, duty %) for motor ``index`` (0 or 1)."""
        return self.trace(KIND_MOTOR, index)[:, [0, 3]]

    def servo_trace(self, index: int) -> np.ndarray:
        """(N, 2) array of (t_ms, pulse ns) for servo ``index`` (0 or 1)."""
        return self.trace(KIND_SERVO, index)[:, [0, 3]]

    def clear_trace(self) -> None:
        self._harvest()
        self._chunks = []
        self._n_chunk = 0


class _StatusSink:
    """The emulator's one "link" for ``app.step``: keeps the status frames
    the device pushes and hands each to :attr:`EmulatedRecyGlide.on_event`."""

    __slots__ = ("emu", "frames")

    def __init__(self, emu: EmulatedRecyGlide) -> None:
        self.emu = emu
        self.frames: List[bytes] = []

    def send(self, frame: bytes) -> None:
        f = bytes(frame)  # the device reuses its buffer
        self.frames.append(f)
        cb = self.emu.on_event
        if cb is not None:
            cb(f)
