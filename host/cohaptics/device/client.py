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
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from typing import Any, AsyncIterator, Callable, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import cohaptics_protocol as P

from cohaptics.errors import (
    CohapticsError,
    ConfigError,
    DeviceDisconnectedError,
    DeviceRejectedError,
    DeviceTimeoutError,
    ProtocolMismatchError,
)
from .auth import AuthError, HostSession
from .cue_health import CueHealth, judge_cues
from .keystore import KeyStore
from .status import OP_NAMES, Capabilities, Status
from .transport import Transport

__all__ = ["Device", "DeviceArgumentError", "IdentityError", "VibSpec", "config_key"]

log = logging.getLogger("cohaptics.device")

VibSpec = Union[int, str, None]
_SLOT_BY_NAME = {v: k for k, v in P.SLOT_NAMES.items()}
_END = object()
# Renew the session this many frames before its counter runs out (2^24 - 1):
# ~80 s of streaming at 100 Hz, so the handshake has time to succeed.
REKEY_MARGIN = 8192
_SESSION_GONE = (P.ERR_NOT_AUTHENTICATED, P.ERR_AUTH_FAILED)


class DeviceArgumentError(CohapticsError, ValueError):
    """An argument the protocol cannot carry (caught before anything is sent)."""


class IdentityError(AuthError):
    """The device is not the one asked for: open when authentication is
    expected, another id than pinned or met before, or an id without a key."""


def _device_id(value: Union[bytes, str, None]) -> Optional[bytes]:
    if value is None or isinstance(value, bytes):
        if value is not None and len(value) != P.DEVICE_ID_LEN:
            raise DeviceArgumentError("device_id must be %d bytes, got %d" % (P.DEVICE_ID_LEN, len(value)))
        return value
    try:
        raw = bytes.fromhex(value)
    except ValueError:
        raw = b""
    if len(raw) != P.DEVICE_ID_LEN:
        raise DeviceArgumentError("device id must be %d hex digits, got %r" % (2 * P.DEVICE_ID_LEN, value))
    return raw


def config_key(name_or_key: Union[str, int]) -> int:
    """Config key number for a name (``"status_period_ms"``) or number."""
    if isinstance(name_or_key, str):
        row = P.CONFIG_BY_NAME.get(name_or_key)
        if row is None:
            raise ConfigError("unknown config key %r; known keys: %s"
                              % (name_or_key, ", ".join(r[1] for r in P.CONFIG_KEYS)))
        return row[0]
    if name_or_key not in P.CONFIG_BY_KEY:
        raise ConfigError("unknown config key number %r (valid: 1..%d)" % (name_or_key, len(P.CONFIG_KEYS)))
    return int(name_or_key)


def vib_byte(vib: VibSpec) -> int:
    """Setpoint vibration byte for a slot number or name, ``"off"``/None or ``"keep"``."""
    if vib is None or vib == "off":
        return P.VIB_OFF
    if vib == "keep":
        return P.VIB_KEEP
    if isinstance(vib, str):
        if vib in _SLOT_BY_NAME:
            return _SLOT_BY_NAME[vib]
        if vib.startswith("user-") and vib[5:].isdigit():
            vib = int(vib[5:])
        else:
            raise DeviceArgumentError("unknown vibration %r: use off, keep, a slot 1..%d or one of %s"
                                      % (vib, P.N_SLOTS - 1, ", ".join(P.SLOT_NAMES.values())))
    v = int(vib)
    if not (v == P.VIB_OFF or v == P.VIB_KEEP or 1 <= v < P.N_SLOTS):
        raise DeviceArgumentError("vibration slot must be 1..%d (or off/keep), got %r" % (P.N_SLOTS - 1, vib))
    return v


def slot_number(slot: Union[int, str]) -> int:
    """Pattern slot number for a number, a built-in name or ``user-N``."""
    if isinstance(slot, str):
        if slot in _SLOT_BY_NAME:
            return _SLOT_BY_NAME[slot]
        s = slot[5:] if slot.startswith("user-") else slot
        if not s.isdigit():
            raise DeviceArgumentError("unknown pattern %r: built-ins are %s, user slots %d..%d"
                                      % (slot, ", ".join(P.SLOT_NAMES.values()), P.USER_SLOT_FIRST,
                                         P.USER_SLOT_LAST))
        slot = int(s)
    if not 1 <= int(slot) < P.N_SLOTS:
        raise DeviceArgumentError("pattern slot must be 1..%d, got %r" % (P.N_SLOTS - 1, slot))
    return int(slot)


class _Pending:
    __slots__ = ("op", "fut", "arg")

    def __init__(self, op: int, fut: "asyncio.Future[Any]", arg: Any) -> None:
        self.op = op
        self.fut = fut
        self.arg = arg


class Device:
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
                 rate_hz: float = 100.0, reconnect: bool = True, backoff: Tuple[float, float] = (0.1, 5.0),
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
        self.device_id = _device_id(device_id)
        self.allow_open = bool(allow_open)
        self._identity: Optional[bytes] = None  # the id of the first session: later ones must match
        self._session: Optional[HostSession] = None
        self._last_reject: Optional[float] = None  # host time of the last rejected setpoint
        self.caps: Optional[Capabilities] = None
        self.status: Optional[Status] = None
        self.link_timeout_ms = 500
        self.status_period_ms = 100
        self.stats: Dict[str, int] = dict(frames_rx=0, bad_events=0, bad_tags=0, unmatched=0, setpoints_sent=0,
                                          device_errors=0, reconnects=0, reboots=0, heartbeats=0,
                                          setpoints_rejected=0, session_losses=0, reauths=0)
        self._seq = 0
        self._pending: Dict[int, _Pending] = {}
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._settled: Optional[asyncio.Event] = None  # set: connected, failed or closed
        self._up = False
        self._closed = False
        self._failed: Optional[CohapticsError] = None
        self._status_cbs: List[Callable[[Status], Any]] = []
        self._error_cbs: List[Callable[[dict], Any]] = []
        self._conn_cbs: List[Callable[[str, str], Any]] = []
        self._queues: List["asyncio.Queue[Any]"] = []
        self._overrides: Dict[int, int] = {}
        self._patterns: Dict[int, Tuple[tuple, int]] = {}
        self._sp_latest: Optional[Tuple[int, int, int]] = None
        self._sp_event: Optional[asyncio.Event] = None
        self._last_tx = 0.0
        self._last_rx = 0.0
        self._last_sp_tx = -1e9
        self._uptime_ref: Optional[int] = None
        self.last_setpoint: Optional[Tuple[int, float]] = None  # (seq, host time sent)
        self._tasks: List["asyncio.Task[Any]"] = []
        self._reconnect_task: Optional["asyncio.Task[Any]"] = None
        self._restore_task: Optional["asyncio.Task[Any]"] = None
        self._reauth_task: Optional["asyncio.Task[Any]"] = None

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
        """The in-process :class:`~cohaptics.device.emulator.EmulatedRecyGlide`, if any."""
        return getattr(self.transport, "emulator", None)

    @property
    def heartbeat_period(self) -> float:
        """Seconds between heartbeats while idle: a quarter of the device's
        link timeout, so two can be lost before the watchdog trips."""
        return min(2.0, max(0.02, self.link_timeout_ms / 4000.0))

    @property
    def dead_after(self) -> float:
        if self._dead_after is not None:
            return self._dead_after
        return max(1.0, 4 * self.heartbeat_period)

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
            self._end_queues(_END)
            self._emit_conn("closed", "closed by the application")

    async def _establish(self, restore: bool) -> None:
        tr = self.transport
        tr.on_frame = self._on_frame
        tr.on_disconnect = self._on_disconnect
        try:
            await asyncio.wait_for(tr.open(self.connect_timeout), self.connect_timeout)
        except asyncio.TimeoutError:
            await tr.close()
            raise DeviceTimeoutError("could not open %s within %.1f s" % (self.name, self.connect_timeout)) from None
        try:
            self._last_rx = self._last_tx = self._now()
            await self._start_session(await self._handshake(), restore)
        except BaseException:
            await tr.close()
            raise
        self._uptime_ref = None  # a new session: earlier uptimes say nothing about reboots
        self._up = True
        assert self._settled is not None
        self._settled.set()

    async def _handshake(self) -> Capabilities:
        deadline = self._now() + self.connect_timeout
        raw = None
        try:
            raw = await asyncio.wait_for(self.transport.read_caps(self.connect_timeout), self.connect_timeout)
        except asyncio.TimeoutError:
            raw = None
        if raw is not None:
            try:
                return Capabilities.from_record(P.decode_caps_payload(bytes(raw)))
            except P.ProtocolError:
                raise ProtocolMismatchError("%s: capabilities record unreadable (%d bytes): not a RecyGlide?"
                                            % (self.name, len(raw))) from None
        # The device may still be booting or have a half frame in its buffer:
        # ask again with a fresh sequence number until the deadline.
        while True:
            left = deadline - self._now()
            if left <= 0:
                raise DeviceTimeoutError(
                    "no answer from %s within %.1f s: is it a RecyGlide running the firmware "
                    "(cohaptics flash), powered and not at the REPL?" % (self.name, self.connect_timeout))
            try:
                rec = await self._request(P.OP_GET_CAPS, timeout=min(0.3, left), link=False)
                return Capabilities.from_record(rec)
            except DeviceTimeoutError:
                continue

    async def _start_session(self, caps: Capabilities, restore: bool) -> None:
        """Check the device's identity, authenticate if it asks, re-apply
        state and read the timing keys: on connect, reconnect and re-auth."""
        if caps.proto_major != P.PROTO_MAJOR:
            newer = caps.proto_major > P.PROTO_MAJOR
            raise ProtocolMismatchError(
                "%s speaks protocol %s but this SDK speaks %d.x: %s" % (
                    self.name, caps.protocol, P.PROTO_MAJOR,
                    "update the SDK (pip install -U cohaptics)" if newer
                    else "update the firmware (cohaptics flash)"))
        self._check_open(caps)
        self.caps = caps
        self._session = None
        if caps.flags & P.CAP_AUTH_REQUIRED:
            await self._authenticate()
        self._last_reject = None
        if restore:
            await self._restore()
        self.link_timeout_ms = await self._request(P.OP_GET_CONFIG, P.CFG_LINK_TIMEOUT_MS, link=False)
        self.status_period_ms = await self._request(P.OP_GET_CONFIG, P.CFG_STATUS_PERIOD_MS, link=False)

    def _check_open(self, caps: Capabilities) -> None:
        """Refuse an open device where an authenticated one is expected
        (PROTOCOL.md, Security: device identity)."""
        if caps.flags & P.CAP_AUTH_REQUIRED:
            return
        if self.require_auth:
            why = "authentication is required (require_auth / --require-auth)"
        elif self.device_id is not None:
            why = "device id %s was asked for" % self.device_id.hex()
        elif self._identity is not None:
            why = "it authenticated as device %s before" % self._identity.hex()
        elif self.key is not None:
            why = "a key was given for it"
        elif self.allow_open or self.emulator is not None:
            return  # a bench board, or the emulator in this process
        else:
            store = self.keystore or KeyStore()
            if not store.ids():
                return
            why = "the key store %s holds device keys" % store.path
        raise IdentityError("%s does not require authentication but %s: refusing a possible impostor "
                            "(for an open bench board pass --allow-open / allow_open=True)" % (self.name, why))

    def _check_identity(self, dev_id: bytes) -> None:
        want = self.device_id or self._identity
        if want is not None and dev_id != want:
            raise IdentityError("%s presents device id %s but %s was expected: refusing a possible impostor "
                                "(check the connection string's #id)" % (self.name, dev_id.hex(), want.hex()))

    async def _authenticate(self) -> None:
        """Challenge-response with the device's secret (PROTOCOL.md, Security)."""
        session = HostSession()
        try:
            challenge = await self._exchange(P.OP_AUTH_HELLO, session.hello, link=False)
        except DeviceRejectedError as e:
            if e.code == P.ERR_RATE_LIMITED:
                # A lockout anyone in range can trigger: no reason to re-provision.
                raise AuthError("%s refused the handshake: too many failed attempts recently (rate limited); "
                                "wait up to %d s and connect again; if this repeats without you, someone else "
                                "may be trying to connect" % (self.name, P.LOCKOUT_MAX_MS // 1000)) from None
            raise
        dev_id = challenge["device_id"]
        self._check_identity(dev_id)
        secret = self.key
        if secret is None:
            store = self.keystore or KeyStore()
            secret = store.get(dev_id)
            if secret is None:
                raise IdentityError("%s (device id %s) requires authentication but %s has no key for it: "
                                    "provision it with 'cohaptics flash' or copy its key into that file"
                                    % (self.name, dev_id.hex(), store.path))
        try:
            ok = await self._exchange(P.OP_AUTH_PROVE, lambda seq: session.prove(seq, challenge, secret), link=False)
        except DeviceRejectedError as e:
            if e.code == P.ERR_AUTH_FAILED:
                raise AuthError("%s (device id %s) refused our key: the key on this host does not match the "
                                "device's; re-provision it with 'cohaptics flash'" % (self.name, dev_id.hex())) from None
            raise
        session.accept(ok)
        self._session = session
        self._identity = dev_id

    def _seal(self, frame: bytes) -> bytes:
        s = self._session
        if s is None or (len(frame) == 2 and frame[0] in P.UNAUTHENTICATED_OPS):
            return frame
        sealed = s.seal(frame)
        if s.counter >= P.CTR_MAX - REKEY_MARGIN:
            self._session_lost("session counter at %d of %d" % (s.counter, P.CTR_MAX), fail_pending=False)
        return sealed

    def _jump_session_counter(self, counter: int) -> None:
        """Test hook: move the live session's counter (the device accepts
        gaps), so counter exhaustion can be reached without 2^24 frames."""
        assert self._session is not None and self._session.active
        self._session.counter = int(counter)

    # --- session loss and re-authentication --------------------------------------------------
    def _note_error(self, ev: dict) -> None:
        """Every error event, before it is matched: a rejected setpoint
        means no cue; 'not authenticated' for our sealed frame means the
        device has lost our session."""
        op = ev["op"]
        if op == P.OP_SETPOINT:
            self._last_reject = self._now()
            self.stats["setpoints_rejected"] += 1
        if ev["code"] in _SESSION_GONE and self._session is not None and not P.OP_AUTH_FIRST <= op <= P.OP_AUTH_LAST:
            self._session_lost("the device answered %s to a sealed frame" % P.ERROR_NAMES.get(ev["code"], ev["code"]))

    def _session_lost(self, reason: str, fail_pending: bool = True) -> None:
        """The link is up but our session is gone (or about to be): stop
        sending, authenticate again, re-apply state; the device counts as not
        connected meanwhile, so :meth:`cue_health` says so."""
        if not self._up or self._closed:
            return
        self._up = False
        assert self._settled is not None and self._loop is not None
        self._settled.clear()
        self.stats["session_losses"] += 1
        log.warning("%s: authenticated session lost (%s): authenticating again", self.name, reason)
        if fail_pending:
            self._fail_pending(DeviceDisconnectedError("session with %s lost (%s): authenticating again"
                                                       % (self.name, reason)))
        self._emit_conn("session-lost", reason)
        if not self.reconnect:
            self._fail(AuthError("authenticated session with %s lost (%s); reconnect=False, so it is not "
                                 "renewed: open the device again" % (self.name, reason)))
            return
        self._reauth_task = self._loop.create_task(self._reauth_loop(reason))

    async def _reauth_loop(self, reason: str) -> None:
        """Handshake again on the open link, with back-off; a link that no
        longer answers goes to the reconnect path, an impostor fails."""
        delay, longest = self.backoff
        attempts = 0
        while not self._closed:
            try:
                rec = await self._request(P.OP_GET_CAPS, link=False)
                await self._start_session(Capabilities.from_record(rec), restore=True)
            except (DeviceTimeoutError, DeviceDisconnectedError) as e:
                log.warning("%s: no answer while re-authenticating (%s): reconnecting", self.name, e)
                self._emit_conn("lost", str(e))
                await self._reconnect_loop(str(e))
                return
            except (IdentityError, ProtocolMismatchError) as e:
                self._fail(e)
                return
            except CohapticsError as e:  # locked out by a failed handshake, a busy device
                reason = str(e)
                log.warning("%s: authenticating again failed (%s): retrying in %.2f s", self.name, reason, delay)
            else:
                self._uptime_ref = None
                self.stats["reauths"] += 1
                self._up = True
                assert self._settled is not None
                self._settled.set()
                log.info("%s: authenticated again", self.name)
                self._emit_conn("reauthenticated", "after %d attempt(s)" % (attempts + 1))
                return
            attempts += 1
            if self.max_attempts is not None and attempts >= self.max_attempts:
                self._fail(AuthError("lost the session with %s and could not authenticate again after %d "
                                     "attempts: %s" % (self.name, attempts, reason)))
                return
            await asyncio.sleep(delay)
            delay = min(longest, delay * 2)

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

    def _on_disconnect(self, reason: str) -> None:
        if not self._closed:
            self._link_lost(reason)

    def _link_lost(self, reason: str) -> None:
        if not self._up:
            if self._reauth_task is not None and not self._reauth_task.done():
                # Mid re-authentication: fail its request so it reconnects now.
                self._fail_pending(DeviceDisconnectedError("link to %s lost (%s)" % (self.name, reason)))
            return
        self._up = False
        assert self._settled is not None
        self._settled.clear()
        log.warning("%s: link lost (%s)", self.name, reason)
        self._fail_pending(DeviceDisconnectedError("link to %s lost (%s)" % (self.name, reason)))
        self._emit_conn("lost", reason)
        if self.reconnect and not self.transport.virtual_clock:
            self._reconnect_task = self._loop.create_task(self._reconnect_loop(reason))  # type: ignore[union-attr]
        else:
            self._fail(DeviceDisconnectedError("link to %s lost (%s)" % (self.name, reason)))

    async def _reconnect_loop(self, reason: str) -> None:
        delay, longest = self.backoff
        attempts = 0
        last: Exception = DeviceDisconnectedError(reason)
        while not self._closed:
            try:
                await self.transport.close()
            except Exception:
                pass
            try:
                await self._establish(restore=True)
                self.stats["reconnects"] += 1
                log.info("%s: reconnected", self.name)
                self._emit_conn("reconnected", "after %d attempt(s)" % (attempts + 1))
                return
            except ProtocolMismatchError as e:
                self._fail(e)
                return
            except CohapticsError as e:
                last = e
            attempts += 1
            if self.max_attempts is not None and attempts >= self.max_attempts:
                self._fail(DeviceDisconnectedError("lost %s and could not reconnect after %d attempts: %s"
                                                   % (self.name, attempts, last)))
                return
            await asyncio.sleep(delay)
            delay = min(longest, delay * 2)

    def _fail(self, exc: CohapticsError) -> None:
        self._failed = exc
        self._up = False
        if self._settled is not None:
            self._settled.set()
        self._fail_pending(exc)
        self._end_queues(exc)
        self._emit_conn("failed", str(exc))

    async def _restore(self) -> None:
        """Re-apply config changes and uploaded patterns (after reconnect/reboot)."""
        for key, value in list(self._overrides.items()):
            await self._request(P.OP_SET_CONFIG, key, value, link=False)
        for slot, (segs, loops) in list(self._patterns.items()):
            await self._upload(slot, segs, loops, link=False)

    async def _restore_after_reboot(self) -> None:
        try:
            await self._restore()
            self.link_timeout_ms = await self._request(P.OP_GET_CONFIG, P.CFG_LINK_TIMEOUT_MS, link=False)
            self._emit_conn("restored", "device rebooted; config and patterns re-applied")
        except CohapticsError as e:
            log.warning("%s: could not restore state after a reboot: %s", self.name, e)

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
                if item is _END:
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

    def _emit(self, cbs: Iterable[Callable[..., Any]], *args: Any) -> None:
        for cb in list(cbs):
            try:
                r = cb(*args)
                if inspect.isawaitable(r):
                    asyncio.ensure_future(r)
            except Exception:
                log.exception("%s: callback %r failed", self.name, cb)

    def _emit_conn(self, what: str, detail: str) -> None:
        self._emit(self._conn_cbs, what, detail)

    def _end_queues(self, item: Any) -> None:
        for q in list(self._queues):
            _put_latest(q, item)

    # --- receive path ----------------------------------------------------------------------------
    def _now(self) -> float:
        return self._loop.time() if self._loop is not None else 0.0

    def _on_frame(self, frame: bytes) -> None:
        now = self._now()
        self.stats["frames_rx"] += 1
        s = self._session
        authentic = True
        if s is not None and s.active:
            opened = s.open_event(frame)
            if opened is None:
                return self._unsealed(frame)
            frame, authentic = opened
        if authentic:  # in a session only sealed frames show the device is there
            self._last_rx = now
        try:
            ev = P.decode_event(frame)
        except P.ProtocolError:
            self.stats["bad_events"] += 1
            return
        kind = ev["event"]
        p = self._pending.get(ev["seq"])
        if kind == "status":
            st = Status.from_event(ev, now)
            if p is not None and p.op == P.OP_GET_STATUS:
                _resolve(p.fut, st)
            self._on_status(st)
        elif kind == "error":
            self._note_error(ev)
            code = ev["code"]
            if p is not None and ev["op"] == p.op:
                _reject(p.fut, DeviceRejectedError(
                    "%s rejected %s: %s (error %d)" % (self.name, OP_NAMES.get(p.op, p.op),
                                                       P.ERROR_NAMES.get(code, "unknown error"), code), code))
            else:
                self.stats["device_errors"] += 1
                ev["message"] = P.ERROR_NAMES.get(code, "unknown error")
                self._emit(self._error_cbs, ev)
        elif kind == "ack":
            if p is not None and ev["op"] == p.op:
                _resolve(p.fut, None)
        elif kind == "config":
            if p is not None and p.op == P.OP_GET_CONFIG and p.arg == ev["key"]:
                _resolve(p.fut, ev["value"])
            else:
                self.stats["unmatched"] += 1
        elif kind == "caps":
            if p is not None and p.op == P.OP_GET_CAPS:
                _resolve(p.fut, ev)
        elif kind == "challenge":
            if p is not None and p.op == P.OP_AUTH_HELLO:
                _resolve(p.fut, ev)
        elif kind == "auth_ok":
            if p is not None and p.op == P.OP_AUTH_PROVE:
                _resolve(p.fut, ev)

    def _unsealed(self, frame: bytes) -> None:
        # A confirmation without a valid tag: forged, replayed or corrupted
        # on the way. It confirms nothing, and the request it names fails.
        self.stats["bad_tags"] += 1
        if frame and frame[0] == P.EV_STATUS and self._session is not None:
            # A plain STATUS in a session: the device has lost our session
            # (rebooted, or another host's handshake), or a relay forged it.
            # Either way the only safe answer is a new handshake.
            self._session_lost("the device sends statuses outside our session")
        p = self._pending.get(frame[1]) if len(frame) > 1 else None
        what = "event 0x%02x" % frame[0] if frame else "empty event"
        n = self.stats["bad_tags"]
        (log.warning if n == 1 or n % 100 == 0 else log.debug)(
            "%s: %s without a valid session tag dropped (%d so far)", self.name, what, n)
        if p is not None:
            _reject(p.fut, AuthError(
                "%s not confirmed: the reply from %s had no valid session tag (forged or altered on the "
                "link?); the device may not have acted" % (OP_NAMES.get(p.op, p.op), self.name)))

    def _on_status(self, st: Status) -> None:
        self.status = st
        if self._up and self._session is not None and not st.flags & P.FLAG_AUTHENTICATED:
            # Rebooted, or another host's handshake dropped our session.
            self._session_lost("the device reports no authenticated session")
        if not self._up:
            return self._publish(st)
        ref = self._uptime_ref
        self._uptime_ref = st.uptime_ms
        if ref is not None and st.uptime_ms + 1000 < ref:
            # The device rebooted under us without the link dropping.
            self.stats["reboots"] += 1
            log.warning("%s: device rebooted (uptime %d -> %d ms)", self.name, ref, st.uptime_ms)
            if self._restore_task is None or self._restore_task.done():
                self._restore_task = self._loop.create_task(self._restore_after_reboot())  # type: ignore
        self._publish(st)

    def _publish(self, st: Status) -> None:
        self._emit(self._status_cbs, st)
        for q in self._queues:
            _put_latest(q, st)

    # --- send path -------------------------------------------------------------------------------
    def _next_seq(self) -> int:
        for _ in range(256):
            s = self._seq
            self._seq = (s + 1) & 0xFF
            if s not in self._pending:
                return s
        raise DeviceArgumentError("256 requests outstanding on %s: wait for replies" % self.name)

    async def _wait_link(self, deadline: float, what: str) -> None:
        while True:
            if self._closed:
                raise DeviceDisconnectedError("%s is closed" % self.name)
            if self._failed is not None:
                raise type(self._failed)(str(self._failed))
            if self._up:
                return
            assert self._settled is not None
            left = deadline - self._now()
            if left <= 0:
                raise DeviceDisconnectedError("%s is not connected (reconnecting): %s not sent" % (self.name, what))
            try:
                await asyncio.wait_for(self._settled.wait(), left)
            except asyncio.TimeoutError:
                pass

    async def _request(self, op: int, *args: Any, timeout: Optional[float] = None, response: bool = True,
                       link: bool = True) -> Any:
        what = OP_NAMES.get(op, "opcode %d" % op)

        def build(seq: int) -> bytes:
            try:
                return P.encode_command(op, seq, *args)
            except P.ProtocolError as e:
                raise DeviceArgumentError("%s %r not sent: %s" % (what, args, e)) from None

        return await self._exchange(op, build, args[0] if args else None, timeout=timeout,
                                    response=response, link=link)

    async def _exchange(self, op: int, build: Callable[[int], bytes], arg: Any = None, *,
                        timeout: Optional[float] = None, response: bool = True, link: bool = True) -> Any:
        """Send the frame build(seq) makes (sealed in an authenticated
        session) and wait for the reply with that seq."""
        if self._loop is None:
            raise DeviceDisconnectedError("%s is not open: await dev.open() first" % self.name)
        timeout = self.timeout if timeout is None else timeout
        what = OP_NAMES.get(op, "opcode %d" % op)
        deadline = self._now() + timeout
        if link:
            await self._wait_link(deadline, what)
        seq = self._next_seq()
        frame = build(seq)
        if not P.OP_AUTH_FIRST <= op <= P.OP_AUTH_LAST:
            frame = self._seal(frame)
        if len(frame) > self.transport.mtu:
            raise DeviceArgumentError("%s frame (%d bytes) exceeds the link MTU (%d)"
                                      % (what, len(frame), self.transport.mtu))
        fut: "asyncio.Future[Any]" = self._loop.create_future()
        self._pending[seq] = _Pending(op, fut, arg)
        try:
            await asyncio.wait_for(self.transport.send(frame, response), max(0.001, deadline - self._now()))
            self._last_tx = self._now()
            return await asyncio.wait_for(fut, max(0.001, deadline - self._now()))
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("no reply to %s from %s within %.1f s: device gone or busy?"
                                     % (what, self.name, timeout)) from None
        finally:
            self._pending.pop(seq, None)

    def _fail_pending(self, exc: CohapticsError) -> None:
        for p in list(self._pending.values()):
            _reject(p.fut, type(exc)(str(exc)))

    # --- setpoint streaming ----------------------------------------------------------------------
    def set_setpoint(self, position_mm: Any, depth_mm: float = 0.0, vib: VibSpec = "keep") -> None:
        """Post the contact setpoint; returns at once. The newest value is
        sent at most ``rate_hz`` times a second (immediately if the last one
        went out more than a period ago). Also accepts a renderer
        :class:`~cohaptics.control.renderer.Setpoint` as the only argument.

        Args:
            position_mm: along the stroke, 0..75 mm.
            depth_mm: contact depth, 0..4 mm.
            vib: pattern slot (number or name) to play, ``"off"`` or ``"keep"``.
        """
        self._post_setpoint(_setpoint_units(position_mm, depth_mm, vib))

    def _post_setpoint(self, units: Tuple[int, int, int]) -> None:
        self._sp_latest = units
        if self.transport.virtual_clock:
            if self._up:
                self._send_setpoint()
        elif self._sp_event is not None:
            self._sp_event.set()

    async def send_setpoint(self, position_mm: Any, depth_mm: float = 0.0, vib: VibSpec = "keep") -> int:
        """Send one setpoint now (unpaced) and return its sequence number."""
        self._sp_latest = _setpoint_units(position_mm, depth_mm, vib)
        await self._wait_link(self._now() + self.timeout, "SETPOINT")
        return self._send_setpoint()

    def _send_setpoint(self) -> int:
        sp = self._sp_latest
        assert sp is not None
        seq = self._next_seq()
        self.transport.send_nowait(self._seal(P.encode_setpoint(seq, sp[0], sp[1], sp[2])))
        now = self._now()
        self._last_tx = self._last_sp_tx = now
        self.last_setpoint = (seq, now)
        self.stats["setpoints_sent"] += 1
        return seq

    async def _stream_loop(self) -> None:
        ev = self._sp_event
        assert ev is not None and self._settled is not None
        period = 1.0 / self.rate_hz
        while not self._closed:
            await ev.wait()
            wait = self._last_sp_tx + period - self._now()
            if wait > 0:
                await asyncio.sleep(wait)
            if not self._up:
                await self._settled.wait()
                if self._failed is not None or self._closed:
                    return
                continue
            ev.clear()  # posts during the wait collapse into this send
            try:
                self._send_setpoint()
            except CohapticsError as e:
                log.debug("%s: setpoint not sent: %s", self.name, e)

    async def _keepalive_loop(self) -> None:
        assert self._settled is not None
        while not self._closed:
            if not self._up:
                await self._settled.wait()
                if self._failed is not None or self._closed:
                    return
                continue
            period = self.heartbeat_period
            await asyncio.sleep(period / 2)
            if not self._up:
                continue
            now = self._now()
            if now - self._last_rx > self.dead_after:
                await self.transport.close()
                self._link_lost("no frame from the device for %.1f s" % (now - self._last_rx))
                continue
            if now - self._last_tx >= period * 0.9 or now - self._last_rx >= 2 * period:
                try:
                    seq = self._next_seq()
                    self.transport.send_nowait(self._seal(P.encode_command(P.OP_HEARTBEAT, seq)))
                    self._last_tx = now
                    self.stats["heartbeats"] += 1
                except CohapticsError:
                    pass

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
        for nm, v in (("m1", m1), ("m2", m2)):
            if not 0 <= int(v) <= P.INTENSITY_MAX:
                raise DeviceArgumentError("%s must be 0..%d %%, got %r" % (nm, P.INTENSITY_MAX, v))
        if not 0 <= int(duration_ms) <= 0xFFFF:
            raise DeviceArgumentError("duration_ms must be 0..65535, got %r" % (duration_ms,))
        await self._request(P.OP_VIBRATE, int(m1), int(m2), int(duration_ms), timeout=timeout)

    async def play(self, pattern: Union[int, str], scale: int = 100, loops: Optional[int] = None,
                   timeout: Optional[float] = None) -> None:
        """Play a pattern slot: a built-in name (``"pulse"``, ``"near"``...),
        ``user-N`` or a slot number. ``scale``: intensity 0..200 %;
        ``loops``: passes (0 = forever, None = the slot's default)."""
        slot = slot_number(pattern)
        if not 0 <= int(scale) <= P.SCALE_MAX:
            raise DeviceArgumentError("scale must be 0..%d %%, got %r" % (P.SCALE_MAX, scale))
        lb = _loops_byte(loops)
        await self._request(P.OP_PLAY, slot, int(scale), lb, timeout=timeout)

    async def stop(self, timeout: Optional[float] = None) -> None:
        """Stop patterns and vibration and move the contact home."""
        await self._request(P.OP_STOP, timeout=timeout)

    async def define_pattern(self, slot: Union[int, str], segments: Any, loops: Optional[int] = None,
                             timeout: Optional[float] = None) -> None:
        """Upload a pattern into a user slot (``user_slots``, 8..15).

        Args:
            segments: ``[(duration_ms, m1_start, m1_end, m2_start, m2_end), ...]``
                (intensities %), or an object with ``.segments`` and ``.loops``
                (a loaded pattern file).
            loops: passes when played with default loops (0 = forever,
                None = once).

        The upload is re-applied automatically after a reconnect or reboot.
        Raises DeviceRejectedError (code ERR_PATTERN_TOO_LARGE) if the pattern
        has more segments than the device holds.
        """
        if hasattr(segments, "segments"):
            if loops is None:
                loops = getattr(segments, "loops", None)
            segments = segments.segments
        slot_n = slot_number(slot)
        caps = self.caps
        users = caps.user_slots if caps else range(P.USER_SLOT_FIRST, P.N_SLOTS)
        if slot_n not in users:
            raise DeviceArgumentError("slot %d is built in (read-only): upload into a user slot %d..%d"
                                      % (slot_n, users.start, users.stop - 1))
        segs = _check_segments(segments)
        limit = caps.max_segments if caps and caps.max_segments else P.MAX_SEGMENTS
        if len(segs) > limit:
            raise DeviceRejectedError("pattern has %d segments but %s holds at most %d per pattern: shorten it"
                                      % (len(segs), self.name, limit), P.ERR_PATTERN_TOO_LARGE)
        # A user slot's default is one pass; sent explicitly because the
        # firmware's bank does not take the 0xFF "default" marker in DEFINE.
        lb = _loops_byte(1 if loops is None else loops)
        await self._upload(slot_n, segs, lb, timeout=timeout)
        self._patterns[slot_n] = (segs, lb)

    async def _upload(self, slot: int, segs: tuple, loops_b: int, link: bool = True,
                      timeout: Optional[float] = None) -> None:
        # Sealed frames carry 7 more bytes: one segment per DEFINE then.
        per_chunk = 1 if self._session is not None else P.SEGS_PER_CHUNK
        for first, chunk in P.split_pattern(list(segs), per_chunk):
            await self._request(P.OP_DEFINE, slot, len(segs), first, loops_b, chunk, timeout=timeout, link=link)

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
        row = P.CONFIG_BY_KEY[k]
        try:
            v = int(value)
        except (TypeError, ValueError):
            raise ConfigError("%s needs an integer, got %r" % (row[1], value)) from None
        if P.check_config(k, v):
            extra = " and not 0" if k in (P.CFG_S1_DIR, P.CFG_S2_DIR) else ""
            raise ConfigError("%s must be %d..%d%s, got %d" % (row[1], row[2], row[3], extra, v))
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
def _resolve(fut: "asyncio.Future[Any]", value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


def _reject(fut: "asyncio.Future[Any]", exc: BaseException) -> None:
    if not fut.done():
        fut.set_exception(exc)
        fut.exception()  # mark retrieved: a timed-out waiter may be gone


def _put_latest(q: "asyncio.Queue[Any]", item: Any) -> None:
    if q.full():
        try:
            q.get_nowait()
        except asyncio.QueueEmpty:
            pass
    q.put_nowait(item)


def _loops_byte(loops: Optional[int]) -> int:
    if loops is None:
        return P.LOOPS_DEFAULT
    if not 0 <= int(loops) < P.LOOPS_DEFAULT:
        raise DeviceArgumentError("loops must be 0 (forever) .. %d, got %r" % (P.LOOPS_DEFAULT - 1, loops))
    return int(loops)


def _check_segments(segments: Sequence[Any]) -> tuple:
    try:
        segs = tuple(tuple(int(v) for v in s) for s in segments)
    except (TypeError, ValueError):
        raise DeviceArgumentError("segments must be (duration_ms, m1_start, m1_end, m2_start, m2_end) "
                                  "tuples of integers") from None
    if not segs:
        raise DeviceArgumentError("a pattern needs at least one segment")
    for i, s in enumerate(segs):
        if len(s) != 5:
            raise DeviceArgumentError("segment %d has %d values, needs 5: (duration_ms, m1_start, m1_end, "
                                      "m2_start, m2_end)" % (i, len(s)))
        if not 1 <= s[0] <= 0xFFFF:
            raise DeviceArgumentError("segment %d: duration must be 1..65535 ms, got %d" % (i, s[0]))
        if min(s[1:]) < 0 or max(s[1:]) > P.INTENSITY_MAX:
            raise DeviceArgumentError("segment %d: intensities must be 0..%d %%" % (i, P.INTENSITY_MAX))
    return segs


def _setpoint_units(position_mm: Any, depth_mm: float, vib: VibSpec) -> Tuple[int, int, int]:
    if hasattr(position_mm, "position_mm"):  # a renderer Setpoint
        sp = position_mm
        return sp.position_units, sp.depth_units, sp.slot if sp.slot else P.VIB_OFF
    try:
        pos = int(round(float(position_mm) * 100.0))
        dep = int(round(float(depth_mm) * 10.0))
    except (TypeError, ValueError, OverflowError):
        raise DeviceArgumentError("setpoint needs numbers, got %r, %r" % (position_mm, depth_mm)) from None
    if not 0 <= pos <= P.POS_MAX:
        raise DeviceArgumentError("position must be 0..%g mm, got %r" % (P.POS_MAX / 100.0, position_mm))
    if not 0 <= dep <= P.DEPTH_MAX:
        raise DeviceArgumentError("depth must be 0..%g mm, got %r" % (P.DEPTH_MAX / 10.0, depth_mm))
    return pos, dep, vib_byte(vib)
