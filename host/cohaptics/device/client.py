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

This module is the public facade. ``Device`` holds its parts, one object
each, the way bleak's ``BleakClient`` holds its backend; each part sees the
others only through a narrow interface and shares one record of the link
(:class:`~.link.LinkState`):

* :mod:`.requests`: sequence numbers, request/reply, the receive path;
* :mod:`.session`: capability handshake, identity, authentication, sealing,
  re-authentication (the request part's :class:`~.requests.SessionGuard`);
* :mod:`.streamer`: the paced setpoint stream and the keepalive;
* :mod:`.connection`: open, loss, reconnection, restore, callbacks (the
  request part's :class:`~.requests.Inbox`, the session's
  :class:`~.session.Lifecycle`);
* :mod:`.link`: the frozen :class:`~.link.DeviceOptions` and the link state;
* :mod:`.validate`: every argument rule (the codec's), worded for people.
"""

from __future__ import annotations

import asyncio
import warnings
from typing import Any, AsyncIterator, Callable, Dict, List, Optional, Sequence, Tuple, Union

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError
from .connection import END, Connection
from .cue_health import CueHealth, judge_cues
from .link import DeviceOptions, LinkState
from .requests import Requests
from .session import REKEY_MARGIN, IdentityError, Session
from .status import Capabilities, Status
from .streamer import Streamer
from .transport import Transport
from .validate import (DeviceArgumentError, VibSpec, check_config_value, check_scale, check_segments,
                       check_user_slot, check_vibrate, config_key, frame_units, loops_byte, setpoint_units,
                       slot_number, vib_byte)

__all__ = ["Device", "DeviceArgumentError", "DeviceOptions", "IdentityError", "VibSpec", "config_key",
           "REKEY_MARGIN", "slot_number", "vib_byte"]


_NO_LIMIT = 1 << 16


class Device:
    """A connected RecyGlide. Create it with :func:`cohaptics.device.connect`
    (or construct with a :class:`~cohaptics.device.transport.Transport` and
    ``await dev.open()``).

    Args:
        transport: the link.
        options: a :class:`~.link.DeviceOptions`, or its fields as keywords
            (``timeout``, ``connect_timeout``, ``rate_hz``, ``reconnect``,
            ``backoff``, ``max_attempts``, ``heartbeat``, ``dead_after``,
            ``key``, ``keystore``, ``require_auth``, ``device_id``,
            ``allow_open``: see there).
    """

    def __init__(self, transport: Transport, options: Optional[DeviceOptions] = None, **fields: Any) -> None:
        if options is not None and fields:
            raise DeviceArgumentError("give DeviceOptions or its fields as keywords, not both")
        self._link = link = LinkState(transport, options or DeviceOptions(**fields))
        self._requests = Requests(link)
        self._session = Session(link, self._requests)
        self._connection = Connection(link, self._requests, self._session)
        self._streamer = Streamer(link, self._requests, self._session, self._connection)
        self._requests.bind(guard=self._session, inbox=self._connection)
        self._session.bind(lifecycle=self._connection)
        self._listeners = self._connection.listeners
        self._tasks: List["asyncio.Task[Any]"] = []

    # --- what it is and how it is set up ------------------------------------------------------
    @property
    def transport(self) -> Transport:
        return self._link.transport

    @property
    def options(self) -> DeviceOptions:
        return self._link.options

    @property
    def timeout(self) -> float:
        """Default seconds to wait for a reply."""
        return self._link.options.timeout

    @property
    def rate_hz(self) -> float:
        """Most setpoints per second."""
        return self._link.options.rate_hz

    @property
    def name(self) -> str:
        """The connection string (``serial:/dev/ttyUSB0``, ``ble:RecyGlide``, ``emu:``)."""
        return self._link.name

    @property
    def caps(self) -> Optional[Capabilities]:
        """The capability record read on connecting (None before)."""
        return self._link.caps

    @property
    def status(self) -> Optional[Status]:
        """The latest status event received (None before the first)."""
        return self._link.status

    @property
    def stats(self) -> Dict[str, int]:
        """Counters: frames received, bad tags, reconnects, heartbeats..."""
        return self._link.stats

    @property
    def link_timeout_ms(self) -> int:
        """The device's link watchdog (its ``link_timeout_ms`` config key)."""
        return self._link.link_timeout_ms

    @property
    def status_period_ms(self) -> int:
        return self._link.status_period_ms

    @property
    def heartbeat_period(self) -> float:
        """Seconds between heartbeats while idle (a quarter of the link timeout)."""
        return self._streamer.heartbeat_period

    @property
    def dead_after(self) -> float:
        """Seconds without any frame before the link counts as dead."""
        return self._streamer.dead_after

    @property
    def last_setpoint(self) -> Optional[Tuple[int, float]]:
        """(sequence number, host time) of the last setpoint sent."""
        return self._streamer.last_setpoint

    # --- connection ------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """True while the link is up and the handshake done."""
        return self._link.up

    @property
    def failure(self) -> Optional[CohapticsError]:
        """Why the device stopped for good (link lost without reconnection,
        reconnection given up, protocol mismatch), else None."""
        return self._link.failed

    @property
    def emulator(self) -> Any:
        """The in-process :class:`~cohaptics.emu.EmulatedRecyGlide`, if any."""
        return getattr(self._link.transport, "emulator", None)

    async def open(self) -> "Device":
        """Open the link, read the capabilities, check the protocol major.

        Raises:
            DeviceNotFoundError, DeviceTimeoutError, ProtocolMismatchError.
        """
        self._link.start(asyncio.get_running_loop())
        self._streamer.reset()
        await self._connection.establish(restore=False)
        self._tasks.extend(self._streamer.start_loops())
        return self

    async def __aenter__(self) -> "Device":
        if self._link.loop is None:
            await self.open()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    async def close(self) -> None:
        """Close the link. Pending calls raise DeviceDisconnectedError, status
        iterators end. The device's watchdog brings it to its safe state."""
        ln = self._link
        if ln.closed:
            return
        ln.closed = True
        ln.up = False
        for t in self._tasks + self._connection.tasks():
            if t is not None and t is not asyncio.current_task():
                t.cancel()
        self._requests.fail_pending(DeviceDisconnectedError("%s: device closed" % self.name))
        try:
            await ln.transport.close()
            await ln.transport.release()
        finally:
            ln.settle()
            self._listeners.end_queues(END)
            self._connection.emit_conn("closed", "closed by the application")

    def _loop_or_fail(self) -> asyncio.AbstractEventLoop:
        if self._link.loop is None:
            raise DeviceDisconnectedError("%s is not open: await dev.open() first" % self.name)
        return self._link.loop

    # --- cue health -------------------------------------------------------------------------------
    def cue_health(self) -> CueHealth:
        """Whether the worker is being cued now: link and session up, a
        recent status from an authenticated device that is not in its safe
        state, and no recent setpoint rejection (see :mod:`.cue_health`)."""
        ln = self._link
        st = ln.status
        now = ln.now()
        return judge_cues(
            connected=ln.up and ln.failed is None and not ln.closed,
            needs_session=bool(ln.caps is not None and ln.caps.auth_required),
            in_session=self._session.active,
            status_flags=st.flags if st is not None else None,
            status_state=st.state_code if st is not None else None,
            status_age_s=now - st.received if st is not None else None,
            status_period_s=ln.status_period_ms / 1000.0,
            reject_age_s=now - ln.last_reject if ln.last_reject is not None else None)

    # --- callbacks and iterators ---------------------------------------------------------------
    def on_status(self, callback: Callable[[Status], Any]) -> Callable[[], None]:
        """Call ``callback(status)`` for every status event (pushed or
        requested). Coroutine functions are scheduled as tasks. Returns a
        function that unsubscribes."""
        return _subscribe(self._listeners.status, callback)

    def on_device_error(self, callback: Callable[[dict], Any]) -> Callable[[], None]:
        """Call ``callback(event)`` for error events not answering a request
        (a rejected setpoint): ``{"seq", "code", "op", "message"}``."""
        return _subscribe(self._listeners.errors, callback)

    def on_connection(self, callback: Callable[[str, str], Any]) -> Callable[[], None]:
        """Call ``callback(what, detail)`` on link changes: ``"lost"``,
        ``"reconnected"``, ``"restored"`` (after a device reboot), ``"failed"``, ``"closed"``."""
        return _subscribe(self._listeners.connection, callback)

    async def statuses(self, maxsize: int = 256) -> AsyncIterator[Status]:
        """Iterate over status events as they arrive::

            async for st in dev.statuses():
                ...

        Ends when the device is closed; raises DeviceDisconnectedError if the
        link is lost for good. If you fall behind by ``maxsize`` events the
        oldest are dropped."""
        q: "asyncio.Queue[Any]" = asyncio.Queue(maxsize)
        queues = self._listeners.queues
        queues.append(q)
        try:
            failed = self._link.failed
            if failed is not None:
                raise type(failed)(str(failed))
            if self._link.closed:
                return
            while True:
                item = await q.get()
                if item is END:
                    return
                if isinstance(item, BaseException):
                    raise type(item)(str(item))
                yield item
        finally:
            if q in queues:
                queues.remove(q)

    async def wait_for_status(self, predicate: Optional[Callable[[Status], bool]] = None,
                              timeout: Optional[float] = None) -> Status:
        """The next status event (for which ``predicate`` is true)."""
        timeout = self.timeout if timeout is None else timeout
        fut: "asyncio.Future[Status]" = self._loop_or_fail().create_future()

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
        self._streamer.post(setpoint_units(position_mm, depth_mm, vib))

    def set_frame_setpoint(self, setpoint: Any) -> None:
        """Post a renderer :class:`~cohaptics.control.renderer.Setpoint`
        (protocol units, slot 0 = vibration off), paced like :meth:`set_setpoint`."""
        self._streamer.post(frame_units(setpoint))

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
        await self._link.wait_up(self._link.now() + self.timeout, "SETPOINT")
        self._streamer.latest = units  # after the wait: a stop() meanwhile withdraws only what was posted before it
        return self._streamer.send()

    # --- commands --------------------------------------------------------------------------------
    async def heartbeat(self, timeout: Optional[float] = None) -> None:
        """One acknowledged heartbeat (a round trip check)."""
        await self._requests.request(P.OP_HEARTBEAT, timeout=timeout, response=False)

    async def get_status(self, timeout: Optional[float] = None) -> Status:
        """Ask for a status event now."""
        return await self._requests.request(P.OP_GET_STATUS, timeout=timeout, response=False)

    async def get_caps(self, timeout: Optional[float] = None) -> Capabilities:
        """Read the capability record again (also in :attr:`caps` after connecting)."""
        return Capabilities.from_record(await self._requests.request(P.OP_GET_CAPS, timeout=timeout))

    async def vibrate(self, m1: int, m2: int, duration_ms: int = 0, timeout: Optional[float] = None) -> None:
        """Run the motors directly at m1 / m2 % (0..100) for ``duration_ms``
        (0: until the next vibration command). Stops any pattern."""
        await self._requests.request(P.OP_VIBRATE, *check_vibrate(m1, m2, duration_ms), timeout=timeout)

    async def play(self, pattern: Union[int, str], scale: int = 100, loops: Optional[int] = None,
                   timeout: Optional[float] = None) -> None:
        """Play a pattern slot: a built-in name (``"pulse"``, ``"near"``...),
        ``user-N`` or a slot number. ``scale``: intensity 0..200 %;
        ``loops``: passes (0 = forever, None = the slot's default)."""
        slot = slot_number(pattern)
        await self._requests.request(P.OP_PLAY, slot, check_scale(scale), loops_byte(loops), timeout=timeout)

    async def stop(self, timeout: Optional[float] = None) -> None:
        """Stop patterns and vibration and move the contact home. A setpoint
        posted but not yet streamed is dropped, so none follows the STOP."""
        self._streamer.withdraw()
        await self._requests.request(P.OP_STOP, timeout=timeout)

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
        caps = self._link.caps
        slot_n = check_user_slot(slot_number(slot), users=caps.user_slots if caps else None)
        limit = caps.max_segments if caps and caps.max_segments else P.MAX_SEGMENTS
        segs = tuple(check_segments(segments, limit=_NO_LIMIT))  # the device's own limit, next
        if len(segs) > limit:
            raise DeviceRejectedError("pattern has %d segments but %s holds at most %d per pattern: shorten it"
                                      % (len(segs), self.name, limit), P.ERR_PATTERN_TOO_LARGE)
        # A user slot's default is one pass; sent explicitly because the
        # firmware's bank does not take the 0xFF "default" marker in DEFINE.
        lb = loops_byte(1 if loops is None else loops)
        await self._requests.upload(slot_n, segs, lb, timeout=timeout)
        self._connection.patterns[slot_n] = (segs, lb)

    async def upload_pattern(self, slot: Union[int, str], pattern: Any, timeout: Optional[float] = None,
                             loops: Optional[int] = None) -> None:
        """Upload a :class:`~cohaptics.patterns.Pattern` (its segments and
        its loops, unless ``loops`` overrides them) into a user slot."""
        await self.define_pattern(slot, list(pattern.segments), pattern.loops if loops is None else loops, timeout)

    async def get_config(self, key: Union[str, int], timeout: Optional[float] = None) -> int:
        """One config value by name (``"link_timeout_ms"``) or key number."""
        k = config_key(key)
        return await self._requests.request(P.OP_GET_CONFIG, k, timeout=timeout)

    async def get_all_config(self, timeout: Optional[float] = None) -> Dict[str, int]:
        """Every config value, by name (requests pipelined, 4 in flight)."""
        sem = asyncio.Semaphore(4)

        async def one(row: tuple) -> Tuple[str, int]:
            async with sem:
                return row[1], await self._requests.request(P.OP_GET_CONFIG, row[0], timeout=timeout)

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
        await self._requests.request(P.OP_SET_CONFIG, k, v, timeout=timeout)
        self._connection.overrides[k] = v
        if k == P.CFG_LINK_TIMEOUT_MS:
            self._link.link_timeout_ms = v
        elif k == P.CFG_STATUS_PERIOD_MS:
            self._link.status_period_ms = v

    async def save_config(self, timeout: Optional[float] = None) -> None:
        """Persist the config and user patterns on the device (atomic)."""
        await self._requests.request(P.OP_SAVE_CONFIG, timeout=self.timeout * 3 if timeout is None else timeout)


# --- helpers ------------------------------------------------------------------------------------
def _subscribe(callbacks: List[Callable[..., Any]], callback: Callable[..., Any]) -> Callable[[], None]:
    callbacks.append(callback)
    return lambda: callbacks.remove(callback) if callback in callbacks else None


def _is_frame_setpoint(value: Any) -> bool:
    return hasattr(value, "position_units")


def _deprecated(old: str, new: str) -> None:
    warnings.warn("%s is deprecated: use %s" % (old, new), DeprecationWarning, stacklevel=3)
