"""The asyncio RecyGlide client: one protocol implementation for every transport.

Typical use::

    import asyncio
    from cohaptics.device import connect

    async def main():
        async with await connect("serial:/dev/ttyUSB0") as dev:
            print(dev.caps.firmware_version)
            await dev.play("pulse")
            dev.set_setpoint(30.0, 2.0, "near")       # non-blocking, latest wins
            async for status in dev.statuses():
                print(status.position_mm, status.m1, status.m2)

    asyncio.run(main())

What the client does for you:

* numbers every frame (one byte, wrapping) and matches each reply to its
  request; every call has a timeout and raises a
  :class:`~cohaptics.errors.CohapticsError` with a one-line message;
* streams setpoints at ``rate_hz`` at most, always sending the newest one;
* sends heartbeats while no setpoints flow, so the device's link watchdog
  (``link_timeout_ms``) never trips while you are connected but idle;
* notices a dead link (no frame back for ``dead_after`` s), reconnects with
  exponential back-off and re-applies what you changed through
  :meth:`Device.set_config` and :meth:`Device.define_pattern`; it does the same
  when the device reboots under you (its uptime goes backwards);
* notices a lost authenticated session while the link stays up (the device
  rebooted, another host started a handshake, or the session counter nears
  2^24) and authenticates again with back-off, then re-applies the same state;
* refuses a device that may be an impostor: an open device when you asked for
  authentication (``require_auth``), pinned an id (``device_id``), gave a key
  or hold keys in the key store (unless ``allow_open``), and a device whose
  challenge names another id than the one asked for or met before;
* tells you whether the worker is being cued: :meth:`Device.cue_health`.

All methods must be called from the event loop the device was opened in;
for plain threads use :class:`cohaptics.device.BlockingDevice`.

This module is the public facade; the work is done in layers, one module
each, that share the device's state (each initialises its own part):

* :mod:`.requests`: sequence numbers, request/reply, the receive path;
* :mod:`.session`: capability handshake, identity, authentication, sealing,
  re-authentication;
* :mod:`.streamer`: the paced setpoint stream and the keepalive;
* :mod:`.connection`: open, loss, reconnection, restore, callbacks;
* :mod:`.validate`: every argument rule (the codec's), worded for people.
"""

from __future__ import annotations

import asyncio
import warnings
from typing import Any, AsyncIterator, Callable, Dict, List, Optional, Sequence, Tuple, Union

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError
from cohaptics.timing import RATE_HZ
from .connection import END, Connection
from .cue_health import CueHealth, judge_cues
from .keystore import KeyStore
from .requests import RequestLayer
from .session import REKEY_MARGIN, IdentityError, SessionLayer
from .status import Capabilities, Status
from .streamer import Streamer
from .transport import Transport
from .validate import (DeviceArgumentError, VibSpec, check_config_value, check_scale, check_segments,
                       check_user_slot, check_vibrate, config_key, device_id_bytes, frame_units, loops_byte,
                       setpoint_units, slot_number, vib_byte)

__all__ = ["Device", "DeviceArgumentError", "IdentityError", "VibSpec", "config_key", "REKEY_MARGIN",
           "slot_number", "vib_byte"]


_NO_LIMIT = 1 << 16


class Device(Connection, SessionLayer, Streamer, RequestLayer):
    """A connected RecyGlide. Create it with :func:`cohaptics.device.connect`
    (or construct with a :class:`~cohaptics.device.transport.Transport` and
    ``await dev.open()``).

    Args:
        transport: the link.
        timeout: default seconds to wait for a reply.
        connect_timeout: seconds for the link and the capability handshake.
        rate_hz: most setpoints per second (:meth:`set_setpoint` coalesces).
        reconnect: reconnect after a drop (False: a drop closes the device and
            every waiting call raises DeviceDisconnectedError).
        backoff: (first, longest) delay between reconnection attempts, s.
        max_attempts: give up after this many failed attempts (None: never).
        heartbeat: keep the device watchdog fed while idle, and watch the link
            (without it a device that falls silent is never noticed).
        dead_after: seconds without any frame from the device before the
            link counts as dead (default: max(1 s, 4 heartbeat periods)).
        key: the device's 32-byte secret for an authenticated device; by
            default it is looked up in ``keystore`` by the device's id.
        keystore: where provisioned secrets live (default: the user's).
        require_auth: refuse a device that does not require authentication.
        device_id: the id (4 bytes or 8 hex digits) the device must present
            in its challenge; an open device is refused.
        allow_open: accept an open (bench) device although the key store
            holds keys. Without it, holding keys means expecting them used.
    """

    def __init__(self, transport: Transport, *, timeout: float = 1.0, connect_timeout: float = 5.0,
                 rate_hz: float = RATE_HZ, reconnect: bool = True, backoff: Tuple[float, float] = (0.1, 5.0),
                 max_attempts: Optional[int] = None, heartbeat: bool = True,
                 dead_after: Optional[float] = None, key: Optional[bytes] = None,
                 keystore: Optional[KeyStore] = None, require_auth: bool = False,
                 device_id: Union[bytes, str, None] = None, allow_open: bool = False) -> None:
        if rate_hz <= 0:
            raise DeviceArgumentError("rate_hz must be > 0, got %r" % (rate_hz,))
        self.transport = transport
        self.timeout = float(timeout)
        self.connect_timeout = float(connect_timeout)
        self.rate_hz = float(rate_hz)
        self.reconnect = reconnect
        self.backoff = backoff
        self.max_attempts = max_attempts
        self.heartbeat_enabled = heartbeat
        self._dead_after = dead_after
        self.key = key
        self.keystore = keystore
        self.require_auth = bool(require_auth)
        self.device_id = device_id_bytes(device_id)
        self.allow_open = bool(allow_open)
        self._last_reject: Optional[float] = None  # host time of the last rejected setpoint
        self.caps: Optional[Capabilities] = None
        self.status: Optional[Status] = None
        self.link_timeout_ms = 500
        self.status_period_ms = 100
        self.stats: Dict[str, int] = dict(frames_rx=0, bad_events=0, bad_tags=0, unmatched=0, setpoints_sent=0,
                                          device_errors=0, reconnects=0, reboots=0, heartbeats=0,
                                          setpoints_rejected=0, session_losses=0, reauths=0)
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._last_tx = 0.0  # host times of the last frame sent / received: keepalive and dead-link checks
        self._last_rx = 0.0
        self._tasks: List["asyncio.Task[Any]"] = []
        self._init_requests()
        self._init_session()
        self._init_streamer()
        self._init_connection()

    # --- connection ------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The connection string (``serial:/dev/ttyUSB0``, ``ble:RecyGlide``, ``emu:``)."""
        return self.transport.description

    @property
    def connected(self) -> bool:
        """True while the link is up and the handshake done."""
        return self._up

    @property
    def failure(self) -> Optional[CohapticsError]:
        """Why the device stopped for good (link lost without reconnection,
        reconnection given up, protocol mismatch), else None."""
        return self._failed

    @property
    def emulator(self) -> Any:
        """The in-process :class:`~cohaptics.emu.EmulatedRecyGlide`, if any."""
        return getattr(self.transport, "emulator", None)

    async def open(self) -> "Device":
        """Open the link, read the capabilities, check the protocol major.

        Raises:
            DeviceNotFoundError, DeviceTimeoutError, ProtocolMismatchError.
        """
        self._loop = asyncio.get_running_loop()
        self._settled = asyncio.Event()
        self._sp_event = asyncio.Event()
        self._closed = False
        self._failed = None
        await self._establish(restore=False)
        if not self.transport.virtual_clock:
            self._tasks.append(self._loop.create_task(self._stream_loop()))
            if self.heartbeat_enabled:
                self._tasks.append(self._loop.create_task(self._keepalive_loop()))
        return self

    async def __aenter__(self) -> "Device":
        if self._loop is None:
            await self.open()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    async def close(self) -> None:
        """Close the link. Pending calls raise DeviceDisconnectedError, status
        iterators end. The device's watchdog brings it to its safe state."""
        if self._closed:
            return
        self._closed = True
        self._up = False
        for t in self._tasks + [self._reconnect_task, self._restore_task, self._reauth_task]:
            if t is not None and t is not asyncio.current_task():
                t.cancel()
        self._fail_pending(DeviceDisconnectedError("%s: device closed" % self.name))
        try:
            await self.transport.close()
            await self.transport.release()
        finally:
            if self._settled is not None:
                self._settled.set()
            self._end_queues(END)
            self._emit_conn("closed", "closed by the application")

    # --- cue health -------------------------------------------------------------------------------
    def cue_health(self) -> CueHealth:
        """Whether the worker is being cued now: link and session up, a
        recent status from an authenticated device that is not in its safe
        state, and no recent setpoint rejection (see :mod:`.cue_health`)."""
        st = self.status
        now = self._now()
        session = self._session
        return judge_cues(
            connected=self._up and self._failed is None and not self._closed,
            needs_session=bool(self.caps is not None and self.caps.auth_required),
            in_session=session is not None and session.active,
            status_flags=st.flags if st is not None else None,
            status_state=st.state_code if st is not None else None,
            status_age_s=now - st.received if st is not None else None,
            status_period_s=self.status_period_ms / 1000.0,
            reject_age_s=now - self._last_reject if self._last_reject is not None else None)

    # --- callbacks and iterators ---------------------------------------------------------------
    def on_status(self, callback: Callable[[Status], Any]) -> Callable[[], None]:
        """Call ``callback(status)`` for every status event (pushed or
        requested). Coroutine functions are scheduled as tasks. Returns a
        function that unsubscribes."""
        self._status_cbs.append(callback)
        return lambda: self._status_cbs.remove(callback) if callback in self._status_cbs else None

    def on_device_error(self, callback: Callable[[dict], Any]) -> Callable[[], None]:
        """Call ``callback(event)`` for error events not answering a request
        (a rejected setpoint): ``{"seq", "code", "op", "message"}``."""
        self._error_cbs.append(callback)
        return lambda: self._error_cbs.remove(callback) if callback in self._error_cbs else None

    def on_connection(self, callback: Callable[[str, str], Any]) -> Callable[[], None]:
        """Call ``callback(what, detail)`` on link changes: ``"lost"``,
        ``"reconnected"``, ``"restored"`` (after a device reboot), ``"failed"``, ``"closed"``."""
        self._conn_cbs.append(callback)
        return lambda: self._conn_cbs.remove(callback) if callback in self._conn_cbs else None

    async def statuses(self, maxsize: int = 256) -> AsyncIterator[Status]:
        """Iterate over status events as they arrive::

            async for st in dev.statuses():
                ...

        Ends when the device is closed; raises DeviceDisconnectedError if the
        link is lost for good. If you fall behind by ``maxsize`` events the
        oldest are dropped."""
        q: "asyncio.Queue[Any]" = asyncio.Queue(maxsize)
        self._queues.append(q)
        try:
            if self._failed is not None:
                raise type(self._failed)(str(self._failed))
            if self._closed:
                return
            while True:
                item = await q.get()
                if item is END:
                    return
                if isinstance(item, BaseException):
                    raise type(item)(str(item))
                yield item
        finally:
            if q in self._queues:
                self._queues.remove(q)

    async def wait_for_status(self, predicate: Optional[Callable[[Status], bool]] = None,
                              timeout: Optional[float] = None) -> Status:
        """The next status event (for which ``predicate`` is true)."""
        timeout = self.timeout if timeout is None else timeout
        fut: "asyncio.Future[Status]" = self._loop.create_future()  # type: ignore[union-attr]

        def cb(st: Status) -> None:
            if not fut.done() and (predicate is None or predicate(st)):
                fut.set_result(st)

        off = self.on_status(cb)
        try:
            return await asyncio.wait_for(fut, timeout)
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("no matching status from %s within %.1f s" % (self.name, timeout)) from None
        finally:
            off()

    # --- setpoint streaming ----------------------------------------------------------------------
    def set_setpoint(self, position_mm: float, depth_mm: float = 0.0, vib: VibSpec = "keep") -> None:
        """Post the contact setpoint in millimetres; returns at once. The
        newest value is sent at most ``rate_hz`` times a second (immediately
        if the last one went out more than a period ago).

        Args:
            position_mm: along the stroke, 0..75 mm.
            depth_mm: contact depth, 0..4 mm.
            vib: pattern slot (number or name) to play, ``"off"`` or ``"keep"``.
        """
        if _is_frame_setpoint(position_mm):
            _deprecated("set_setpoint(Setpoint)", "set_frame_setpoint(Setpoint)")
            return self.set_frame_setpoint(position_mm)
        self._post_setpoint(setpoint_units(position_mm, depth_mm, vib))

    def set_frame_setpoint(self, setpoint: Any) -> None:
        """Post a renderer :class:`~cohaptics.control.renderer.Setpoint`
        (protocol units, slot 0 = vibration off), paced like :meth:`set_setpoint`."""
        self._post_setpoint(frame_units(setpoint))

    async def send_setpoint(self, position_mm: float, depth_mm: float = 0.0, vib: VibSpec = "keep") -> int:
        """Send one setpoint in millimetres now (unpaced); returns its sequence number."""
        if _is_frame_setpoint(position_mm):
            _deprecated("send_setpoint(Setpoint)", "send_frame_setpoint(Setpoint)")
            return await self.send_frame_setpoint(position_mm)
        return await self._send_now(setpoint_units(position_mm, depth_mm, vib))

    async def send_frame_setpoint(self, setpoint: Any) -> int:
        """Send a renderer Setpoint now (unpaced); returns its sequence number."""
        return await self._send_now(frame_units(setpoint))

    async def _send_now(self, units: Tuple[int, int, int]) -> int:
        self._sp_latest = units
        await self._wait_link(self._now() + self.timeout, "SETPOINT")
        return self._send_setpoint()

    # --- commands --------------------------------------------------------------------------------
    async def heartbeat(self, timeout: Optional[float] = None) -> None:
        """One acknowledged heartbeat (a round trip check)."""
        await self._request(P.OP_HEARTBEAT, timeout=timeout, response=False)

    async def get_status(self, timeout: Optional[float] = None) -> Status:
        """Ask for a status event now."""
        return await self._request(P.OP_GET_STATUS, timeout=timeout, response=False)

    async def get_caps(self, timeout: Optional[float] = None) -> Capabilities:
        """Read the capability record again (also in :attr:`caps` after connecting)."""
        return Capabilities.from_record(await self._request(P.OP_GET_CAPS, timeout=timeout))

    async def vibrate(self, m1: int, m2: int, duration_ms: int = 0, timeout: Optional[float] = None) -> None:
        """Run the motors directly at m1 / m2 % (0..100) for ``duration_ms``
        (0: until the next vibration command). Stops any pattern."""
        await self._request(P.OP_VIBRATE, *check_vibrate(m1, m2, duration_ms), timeout=timeout)

    async def play(self, pattern: Union[int, str], scale: int = 100, loops: Optional[int] = None,
                   timeout: Optional[float] = None) -> None:
        """Play a pattern slot: a built-in name (``"pulse"``, ``"near"``...),
        ``user-N`` or a slot number. ``scale``: intensity 0..200 %;
        ``loops``: passes (0 = forever, None = the slot's default)."""
        slot = slot_number(pattern)
        await self._request(P.OP_PLAY, slot, check_scale(scale), loops_byte(loops), timeout=timeout)

    async def stop(self, timeout: Optional[float] = None) -> None:
        """Stop patterns and vibration and move the contact home."""
        await self._request(P.OP_STOP, timeout=timeout)

    async def define_pattern(self, slot: Union[int, str], segments: Sequence[Sequence[int]],
                             loops: Optional[int] = None, timeout: Optional[float] = None) -> None:
        """Upload segments into a user slot (``user_slots``, 8..15).

        Args:
            segments: ``[(duration_ms, m1_start, m1_end, m2_start, m2_end), ...]``
                (intensities %).
            loops: passes when played with default loops (0 = forever,
                None = once).

        The upload is re-applied automatically after a reconnect or reboot.
        Raises DeviceRejectedError (code ERR_PATTERN_TOO_LARGE) if the pattern
        has more segments than the device holds. For a loaded pattern file
        use :meth:`upload_pattern`.
        """
        if hasattr(segments, "segments"):
            _deprecated("define_pattern(slot, Pattern)", "upload_pattern(slot, Pattern)")
            return await self.upload_pattern(slot, segments, timeout=timeout, loops=loops)
        caps = self.caps
        slot_n = check_user_slot(slot_number(slot), users=caps.user_slots if caps else None)
        limit = caps.max_segments if caps and caps.max_segments else P.MAX_SEGMENTS
        segs = tuple(check_segments(segments, limit=_NO_LIMIT))  # the device's own limit, next
        if len(segs) > limit:
            raise DeviceRejectedError("pattern has %d segments but %s holds at most %d per pattern: shorten it"
                                      % (len(segs), self.name, limit), P.ERR_PATTERN_TOO_LARGE)
        # A user slot's default is one pass; sent explicitly because the
        # firmware's bank does not take the 0xFF "default" marker in DEFINE.
        lb = loops_byte(1 if loops is None else loops)
        await self._upload(slot_n, segs, lb, timeout=timeout)
        self._patterns[slot_n] = (segs, lb)

    async def upload_pattern(self, slot: Union[int, str], pattern: Any, timeout: Optional[float] = None,
                             loops: Optional[int] = None) -> None:
        """Upload a :class:`~cohaptics.patterns.Pattern` (its segments and
        its loops, unless ``loops`` overrides them) into a user slot."""
        await self.define_pattern(slot, list(pattern.segments), pattern.loops if loops is None else loops, timeout)

    async def get_config(self, key: Union[str, int], timeout: Optional[float] = None) -> int:
        """One config value by name (``"link_timeout_ms"``) or key number."""
        k = config_key(key)
        return await self._request(P.OP_GET_CONFIG, k, timeout=timeout)

    async def get_all_config(self, timeout: Optional[float] = None) -> Dict[str, int]:
        """Every config value, by name (requests pipelined, 4 in flight)."""
        sem = asyncio.Semaphore(4)

        async def one(row: tuple) -> Tuple[str, int]:
            async with sem:
                return row[1], await self._request(P.OP_GET_CONFIG, row[0], timeout=timeout)

        tasks = [asyncio.ensure_future(one(r)) for r in P.CONFIG_KEYS]
        try:
            pairs = await asyncio.gather(*tasks)
        except BaseException:
            # The first failure is raised; end the rest and collect their
            # outcomes, or asyncio reports them at shutdown as tracebacks.
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            raise
        return dict(pairs)

    async def set_config(self, key: Union[str, int], value: int, timeout: Optional[float] = None) -> None:
        """Change a config value (in RAM; :meth:`save_config` persists it).
        Checked against the protocol's range first (ConfigError). The change
        is re-applied automatically after a reconnect or reboot."""
        k = config_key(key)
        v = check_config_value(k, value)
        await self._request(P.OP_SET_CONFIG, k, v, timeout=timeout)
        self._overrides[k] = v
        if k == P.CFG_LINK_TIMEOUT_MS:
            self.link_timeout_ms = v
        elif k == P.CFG_STATUS_PERIOD_MS:
            self.status_period_ms = v

    async def save_config(self, timeout: Optional[float] = None) -> None:
        """Persist the config and user patterns on the device (atomic)."""
        await self._request(P.OP_SAVE_CONFIG, timeout=self.timeout * 3 if timeout is None else timeout)


# --- helpers ------------------------------------------------------------------------------------
def _is_frame_setpoint(value: Any) -> bool:
    return hasattr(value, "position_units")


def _deprecated(old: str, new: str) -> None:
    warnings.warn("%s is deprecated: use %s" % (old, new), DeprecationWarning, stacklevel=3)
