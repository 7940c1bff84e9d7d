"""The authenticated session of a :class:`~cohaptics.device.Device`.

The capability handshake, the identity checks (an open device where an
authenticated one is expected, another id than pinned or met before), the
challenge-response, sealing outgoing frames, and what happens when the
session is lost while the link stays up (PROTOCOL.md, Security): the device
counts as not connected, the session is renewed with back-off and the state
the application changed is re-applied.

A part of :class:`~cohaptics.device.Device`: it owns the live
:class:`~.auth.HostSession` and the identity met first, talks through the
request part (:mod:`.requests`, whose :class:`~.requests.SessionGuard` it
is) and hands link-level outcomes to a :class:`Lifecycle` (the connection).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Optional, Protocol, Tuple

import cohaptics_protocol as P

from cohaptics.errors import (CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError,
                             ProtocolMismatchError)
from .auth import AuthError, HostSession
from .keystore import KeyStore
from .link import LinkState
from .requests import Requests
from .status import Capabilities

__all__ = ["IdentityError", "Lifecycle", "REKEY_MARGIN", "Session"]

log = logging.getLogger("cohaptics.device")

# Renew the session this many frames before its counter runs out (2^24 - 1):
# ~80 s of streaming at 100 Hz, so the handshake has time to succeed.
REKEY_MARGIN = 8192
_SESSION_GONE = (P.ERR_NOT_AUTHENTICATED, P.ERR_AUTH_FAILED)


class IdentityError(AuthError):
    """The device is not the one asked for: open when authentication is
    expected, another id than pinned or met before, or an id without a key."""


class Lifecycle(Protocol):
    """What the session needs of the connection (:class:`~.connection.Connection`)."""

    async def restore(self) -> None: ...

    async def reconnect_loop(self, reason: str) -> None: ...

    def fail(self, exc: CohapticsError) -> None: ...

    def emit_conn(self, what: str, detail: str) -> None: ...

    def forget_uptime(self) -> None:
        """A new session: earlier uptimes say nothing about reboots."""


class Session:
    """Handshake, identity, authentication, sealing and re-authentication."""

    def __init__(self, link: LinkState, requests: Requests) -> None:
        self._link = link
        self._requests = requests
        self._life: Optional[Lifecycle] = None
        self.identity: Optional[bytes] = None  # the id of the first session: later ones must match
        self.current: Optional[HostSession] = None
        self.reauth_task: Optional["asyncio.Task[Any]"] = None

    def bind(self, lifecycle: Lifecycle) -> None:
        """The connection, built on top of this part."""
        self._life = lifecycle

    @property
    def in_session(self) -> bool:
        return self.current is not None

    @property
    def active(self) -> bool:
        return self.current is not None and self.current.active

    async def handshake(self) -> Capabilities:
        ln = self._link
        timeout = ln.options.connect_timeout
        deadline = ln.now() + timeout
        raw = None
        try:
            raw = await asyncio.wait_for(ln.transport.read_caps(timeout), timeout)
        except asyncio.TimeoutError:
            raw = None
        if raw is not None:
            try:
                return Capabilities.from_record(P.decode_caps_payload(bytes(raw)))
            except P.ProtocolError:
                raise ProtocolMismatchError("%s: capabilities record unreadable (%d bytes): not a RecyGlide?"
                                            % (ln.name, len(raw))) from None
        # The device may still be booting or have a half frame in its buffer:
        # ask again with a fresh sequence number until the deadline.
        while True:
            left = deadline - ln.now()
            if left <= 0:
                raise DeviceTimeoutError(
                    "no answer from %s within %.1f s: is it a RecyGlide running the firmware "
                    "(cohaptics flash), powered and not at the REPL?" % (ln.name, timeout))
            try:
                rec = await self._requests.request(P.OP_GET_CAPS, timeout=min(0.3, left), link=False)
                return Capabilities.from_record(rec)
            except DeviceTimeoutError:
                continue

    async def start(self, caps: Capabilities, restore: bool) -> None:
        """Check the device's identity, authenticate if it asks, re-apply
        state and read the timing keys: on connect, reconnect and re-auth."""
        ln = self._link
        if caps.proto_major != P.PROTO_MAJOR:
            newer = caps.proto_major > P.PROTO_MAJOR
            raise ProtocolMismatchError(
                "%s speaks protocol %s but this SDK speaks %d.x: %s" % (
                    ln.name, caps.protocol, P.PROTO_MAJOR,
                    "update the SDK (pip install -U cohaptics)" if newer
                    else "update the firmware (cohaptics flash)"))
        self._check_open(caps)
        ln.caps = caps
        self.current = None
        if caps.flags & P.CAP_AUTH_REQUIRED:
            await self._authenticate()
        ln.last_reject = None
        if restore:
            assert self._life is not None
            await self._life.restore()
        request = self._requests.request
        ln.link_timeout_ms = await request(P.OP_GET_CONFIG, P.CFG_LINK_TIMEOUT_MS, link=False)
        ln.status_period_ms = await request(P.OP_GET_CONFIG, P.CFG_STATUS_PERIOD_MS, link=False)

    def _check_open(self, caps: Capabilities) -> None:
        """Refuse an open device where an authenticated one is expected
        (PROTOCOL.md, Security: device identity)."""
        if caps.flags & P.CAP_AUTH_REQUIRED:
            return
        opts = self._link.options
        if opts.require_auth:
            why = "authentication is required (require_auth / --require-auth)"
        elif opts.device_id is not None:
            why = "device id %s was asked for" % opts.device_id.hex()
        elif self.identity is not None:
            why = "it authenticated as device %s before" % self.identity.hex()
        elif opts.key is not None:
            why = "a key was given for it"
        elif opts.allow_open or getattr(self._link.transport, "emulator", None) is not None:
            return  # a bench board, or the emulator in this process
        else:
            store = opts.keystore or KeyStore()
            if not store.ids():
                return
            why = "the key store %s holds device keys" % store.path
        raise IdentityError("%s does not require authentication but %s: refusing a possible impostor "
                            "(for an open bench board pass --allow-open / allow_open=True)" % (self._link.name, why))

    def _check_identity(self, dev_id: bytes) -> None:
        want = self._link.options.device_id or self.identity
        if want is not None and dev_id != want:
            raise IdentityError("%s presents device id %s but %s was expected: refusing a possible impostor "
                                "(check the connection string's #id)" % (self._link.name, dev_id.hex(), want.hex()))

    async def _authenticate(self) -> None:
        """Challenge-response with the device's secret (PROTOCOL.md, Security)."""
        name, opts = self._link.name, self._link.options
        session = HostSession()
        exchange = self._requests.exchange
        try:
            challenge = await exchange(P.OP_AUTH_HELLO, session.hello, link=False)
        except DeviceRejectedError as e:
            if e.code == P.ERR_RATE_LIMITED:
                # A lockout anyone in range can trigger: no reason to re-provision.
                raise AuthError("%s refused the handshake: too many failed attempts recently (rate limited); "
                                "wait up to %d s and connect again; if this repeats without you, someone else "
                                "may be trying to connect" % (name, P.LOCKOUT_MAX_MS // 1000)) from None
            raise
        dev_id = challenge["device_id"]
        self._check_identity(dev_id)
        secret = opts.key
        if secret is None:
            store = opts.keystore or KeyStore()
            secret = store.get(dev_id)
            if secret is None:
                raise IdentityError("%s (device id %s) requires authentication but %s has no key for it: "
                                    "provision it with 'cohaptics flash' or copy its key into that file"
                                    % (name, dev_id.hex(), store.path))
        try:
            ok = await exchange(P.OP_AUTH_PROVE, lambda seq: session.prove(seq, challenge, secret), link=False)
        except DeviceRejectedError as e:
            if e.code == P.ERR_AUTH_FAILED:
                raise AuthError("%s (device id %s) refused our key: the key on this host does not match the "
                                "device's; re-provision it with 'cohaptics flash'" % (name, dev_id.hex())) from None
            raise
        session.accept(ok)
        self.current = session
        self.identity = dev_id

    def seal(self, frame: bytes) -> bytes:
        s = self.current
        if s is None or (len(frame) == 2 and frame[0] in P.UNAUTHENTICATED_OPS):
            return frame
        sealed = s.seal(frame)
        if s.counter >= P.CTR_MAX - REKEY_MARGIN:
            self.lost("session counter at %d of %d" % (s.counter, P.CTR_MAX), fail_pending=False)
        return sealed

    def open_event(self, frame: bytes) -> Optional[Tuple[bytes, bool]]:
        s = self.current
        if s is None or not s.active:
            return frame, True
        return s.open_event(frame)

    def jump_counter(self, counter: int) -> None:
        """Test hook: move the live session's counter (the device accepts
        gaps), so counter exhaustion can be reached without 2^24 frames."""
        assert self.active and self.current is not None
        self.current.counter = int(counter)

    def note_error(self, ev: dict) -> None:
        """Every error event, before it is matched: a rejected setpoint
        means no cue; 'not authenticated' for our sealed frame means the
        device has lost our session."""
        op = ev["op"]
        if op == P.OP_SETPOINT:
            self._link.last_reject = self._link.now()
            self._link.stats["setpoints_rejected"] += 1
        if ev["code"] in _SESSION_GONE and self.current is not None and not P.OP_AUTH_FIRST <= op <= P.OP_AUTH_LAST:
            self.lost("the device answered %s to a sealed frame" % P.ERROR_NAMES.get(ev["code"], ev["code"]))

    def lost(self, reason: str, fail_pending: bool = True) -> None:
        """The link is up but our session is gone (or about to be): stop
        sending, authenticate again, re-apply state; the device counts as not
        connected meanwhile, so ``cue_health`` says so."""
        ln = self._link
        if not ln.up or ln.closed:
            return
        assert self._life is not None
        ln.mark_down()
        ln.stats["session_losses"] += 1
        log.warning("%s: authenticated session lost (%s): authenticating again", ln.name, reason)
        if fail_pending:
            self._requests.fail_pending(DeviceDisconnectedError("session with %s lost (%s): authenticating again"
                                                                % (ln.name, reason)))
        self._life.emit_conn("session-lost", reason)
        if not ln.options.reconnect:
            self._life.fail(AuthError("authenticated session with %s lost (%s); reconnect=False, so it is not "
                                      "renewed: open the device again" % (ln.name, reason)))
            return
        self.reauth_task = ln.spawn(self._reauth_loop(reason))

    async def _reauth_loop(self, reason: str) -> None:
        """Handshake again on the open link, with back-off; a link that no
        longer answers goes to the reconnect path, an impostor fails."""
        ln, life = self._link, self._life
        assert life is not None
        delay, longest = ln.options.backoff
        attempts = 0
        while not ln.closed:
            try:
                rec = await self._requests.request(P.OP_GET_CAPS, link=False)
                await self.start(Capabilities.from_record(rec), restore=True)
            except (DeviceTimeoutError, DeviceDisconnectedError) as e:
                log.warning("%s: no answer while re-authenticating (%s): reconnecting", ln.name, e)
                life.emit_conn("lost", str(e))
                await life.reconnect_loop(str(e))
                return
            except (IdentityError, ProtocolMismatchError) as e:
                life.fail(e)
                return
            except CohapticsError as e:  # locked out by a failed handshake, a busy device
                reason = str(e)
                log.warning("%s: authenticating again failed (%s): retrying in %.2f s", ln.name, reason, delay)
            else:
                life.forget_uptime()
                ln.stats["reauths"] += 1
                ln.mark_up()
                log.info("%s: authenticated again", ln.name)
                life.emit_conn("reauthenticated", "after %d attempt(s)" % (attempts + 1))
                return
            attempts += 1
            if ln.options.max_attempts is not None and attempts >= ln.options.max_attempts:
                life.fail(AuthError("lost the session with %s and could not authenticate again after %d "
                                    "attempts: %s" % (ln.name, attempts, reason)))
                return
            await asyncio.sleep(delay)
            delay = min(longest, delay * 2)

    def unsealed(self, frame: bytes) -> None:
        """A frame whose session tag fails (the request part fails the
        request it names)."""
        ln = self._link
        ln.stats["bad_tags"] += 1
        if frame and frame[0] == P.EV_STATUS and self.current is not None:
            # A plain STATUS in a session: the device has lost our session
            # (rebooted, or another host's handshake), or a relay forged it.
            # Either way the only safe answer is a new handshake.
            self.lost("the device sends statuses outside our session")
        what = "event 0x%02x" % frame[0] if frame else "empty event"
        n = ln.stats["bad_tags"]
        (log.warning if n == 1 or n % 100 == 0 else log.debug)(
            "%s: %s without a valid session tag dropped (%d so far)", ln.name, what, n)
