"""The authenticated session of a :class:`~cohaptics.device.Device`.

The capability handshake, the identity checks (an open device where an
authenticated one is expected, another id than pinned or met before), the
challenge-response, sealing outgoing frames, and what happens when the
session is lost while the link stays up (PROTOCOL.md, Security): the device
counts as not connected, the session is renewed with back-off and the state
the application changed is re-applied.

A mixin of :class:`~cohaptics.device.Device`: it owns ``_session`` and
``_identity`` and uses the request layer (:mod:`.requests`) to talk.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Optional

import cohaptics_protocol as P

from cohaptics.errors import (CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError,
                             ProtocolMismatchError)
from .auth import AuthError, HostSession
from .keystore import KeyStore
from .requests import _reject
from .status import OP_NAMES, Capabilities

__all__ = ["IdentityError", "REKEY_MARGIN", "SessionLayer"]

log = logging.getLogger("cohaptics.device")

# Renew the session this many frames before its counter runs out (2^24 - 1):
# ~80 s of streaming at 100 Hz, so the handshake has time to succeed.
REKEY_MARGIN = 8192
_SESSION_GONE = (P.ERR_NOT_AUTHENTICATED, P.ERR_AUTH_FAILED)


class IdentityError(AuthError):
    """The device is not the one asked for: open when authentication is
    expected, another id than pinned or met before, or an id without a key."""


class SessionLayer:
    """Handshake, identity, authentication, sealing and re-authentication.

    Uses: the request layer (``_request``, ``_exchange``, ``_fail_pending``,
    ``_now``) and the connection layer (``_restore``, ``_reconnect_loop``,
    ``_fail``, ``_emit_conn``)."""

    _session: Optional[HostSession]
    _identity: Optional[bytes]

    def _init_session(self) -> None:
        self._identity = None  # the id of the first session: later ones must match
        self._session = None
        self._reauth_task: Optional["asyncio.Task[Any]"] = None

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
