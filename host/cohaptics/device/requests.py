"""Request and reply for a :class:`~cohaptics.device.Device`.

Every command gets a one-byte sequence number (wrapping, never one still
waiting for its reply), is sealed in an authenticated session, and waits for
the event with that number until its deadline. Incoming frames are opened,
decoded and matched here; statuses and unsolicited errors go up to the
:class:`Inbox`, tag failures and error codes to the :class:`SessionGuard`.

A part of :class:`~cohaptics.device.Device`: it owns the sequence numbers
and the pending requests, reads the shared :class:`~.link.LinkState`, and
talks upward only through the two interfaces it is bound to.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable, Dict, Optional, Protocol, Tuple


import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError
from .auth import AuthError
from .link import LinkState
from .status import OP_NAMES, Status
from .validate import DeviceArgumentError

__all__ = ["Inbox", "Requests", "SessionGuard"]


class SessionGuard(Protocol):
    """What the request path needs of the session (:class:`~.session.Session`)."""

    @property
    def in_session(self) -> bool: ...

    def seal(self, frame: bytes) -> bytes: ...

    def open_event(self, frame: bytes) -> Optional[Tuple[bytes, bool]]:
        """(event, authentic) in a session, the frame itself outside one;
        None for a frame whose tag fails (see :meth:`unsealed`)."""

    def unsealed(self, frame: bytes) -> None: ...

    def note_error(self, ev: dict) -> None: ...


class Inbox(Protocol):
    """Where decoded events that answer no request go (:class:`~.connection.Connection`)."""

    def on_status(self, st: Status) -> None: ...

    def on_device_error(self, ev: dict) -> None: ...


class _Pending:
    __slots__ = ("op", "fut", "arg")

    def __init__(self, op: int, fut: "asyncio.Future[Any]", arg: Any) -> None:
        self.op = op
        self.fut = fut
        self.arg = arg


def _resolve(fut: "asyncio.Future[Any]", value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


def _reject(fut: "asyncio.Future[Any]", exc: BaseException) -> None:
    if not fut.done():
        fut.set_exception(exc)
        fut.exception()  # mark retrieved: a timed-out waiter may be gone


# event kind -> the request it answers (matched by seq and this opcode)
_ANSWERS = {"caps": P.OP_GET_CAPS, "challenge": P.OP_AUTH_HELLO, "auth_ok": P.OP_AUTH_PROVE}


class Requests:
    """Sequence numbers, pending requests, the receive path."""

    def __init__(self, link: LinkState) -> None:
        self._link = link
        self._seq = 0
        self.pending: Dict[int, _Pending] = {}
        self._guard: Optional[SessionGuard] = None
        self._inbox: Optional[Inbox] = None

    def bind(self, guard: SessionGuard, inbox: Inbox) -> None:
        """The session and the connection, built on top of this part."""
        self._guard = guard
        self._inbox = inbox

    def next_seq(self) -> int:
        for _ in range(256):
            s = self._seq
            self._seq = (s + 1) & 0xFF
            if s not in self.pending:
                return s
        raise DeviceArgumentError("256 requests outstanding on %s: wait for replies" % self._link.name)

    async def request(self, op: int, *args: Any, timeout: Optional[float] = None, response: bool = True,
                      link: bool = True) -> Any:
        what = OP_NAMES.get(op, "opcode %d" % op)

        def build(seq: int) -> bytes:
            try:
                return P.encode_command(op, seq, *args)
            except P.ProtocolError as e:
                raise DeviceArgumentError("%s %r not sent: %s" % (what, args, e)) from None

        return await self.exchange(op, build, args[0] if args else None, timeout=timeout,
                                   response=response, link=link)

    async def exchange(self, op: int, build: Callable[[int], bytes], arg: Any = None, *,
                       timeout: Optional[float] = None, response: bool = True, link: bool = True) -> Any:
        """Send the frame build(seq) makes (sealed in an authenticated
        session) and wait for the reply with that seq."""
        ln = self._link
        if ln.loop is None:
            raise DeviceDisconnectedError("%s is not open: await dev.open() first" % ln.name)
        assert self._guard is not None
        timeout = ln.options.timeout if timeout is None else timeout
        what = OP_NAMES.get(op, "opcode %d" % op)
        deadline = ln.now() + timeout
        if link:
            await ln.wait_up(deadline, what)
        seq = self.next_seq()
        frame = build(seq)
        if not P.OP_AUTH_FIRST <= op <= P.OP_AUTH_LAST:
            frame = self._guard.seal(frame)
        if len(frame) > ln.transport.mtu:
            raise DeviceArgumentError("%s frame (%d bytes) exceeds the link MTU (%d)"
                                      % (what, len(frame), ln.transport.mtu))
        fut: "asyncio.Future[Any]" = ln.loop.create_future()
        self.pending[seq] = _Pending(op, fut, arg)
        try:
            await asyncio.wait_for(ln.transport.send(frame, response), max(0.001, deadline - ln.now()))
            ln.last_tx = ln.now()
            return await asyncio.wait_for(fut, max(0.001, deadline - ln.now()))
        except asyncio.TimeoutError:
            raise DeviceTimeoutError("no reply to %s from %s within %.1f s: device gone or busy?"
                                     % (what, ln.name, timeout)) from None
        finally:
            self.pending.pop(seq, None)

    def fail_pending(self, exc: CohapticsError) -> None:
        for p in list(self.pending.values()):
            _reject(p.fut, type(exc)(str(exc)))

    def on_frame(self, frame: bytes) -> None:
        """The transport's receive callback."""
        ln = self._link
        assert self._guard is not None and self._inbox is not None
        now = ln.now()
        ln.stats["frames_rx"] += 1
        opened = self._guard.open_event(frame)
        if opened is None:
            return self._unconfirmed(frame)
        frame, authentic = opened
        if authentic:  # in a session only sealed frames show the device is there
            ln.last_rx = now
        try:
            ev = P.decode_event(frame)
        except P.ProtocolError:
            ln.stats["bad_events"] += 1
            return
        kind = ev["event"]
        p = self.pending.get(ev["seq"])
        if kind == "status":
            st = Status.from_event(ev, now)
            if p is not None and p.op == P.OP_GET_STATUS:
                _resolve(p.fut, st)
            self._inbox.on_status(st)
        elif kind == "error":
            self._on_error(ev, p)
        elif kind == "ack":
            if p is not None and ev["op"] == p.op:
                _resolve(p.fut, None)
        elif kind == "config":
            if p is not None and p.op == P.OP_GET_CONFIG and p.arg == ev["key"]:
                _resolve(p.fut, ev["value"])
            else:
                ln.stats["unmatched"] += 1
        elif p is not None and p.op == _ANSWERS.get(kind):
            _resolve(p.fut, ev)

    def _on_error(self, ev: dict, p: Optional[_Pending]) -> None:
        assert self._guard is not None and self._inbox is not None
        self._guard.note_error(ev)
        code = ev["code"]
        if p is not None and ev["op"] == p.op:
            _reject(p.fut, DeviceRejectedError(
                "%s rejected %s: %s (error %d)" % (self._link.name, OP_NAMES.get(p.op, p.op),
                                                   P.ERROR_NAMES.get(code, "unknown error"), code), code))
        else:
            self._link.stats["device_errors"] += 1
            ev["message"] = P.ERROR_NAMES.get(code, "unknown error")
            self._inbox.on_device_error(ev)

    def _unconfirmed(self, frame: bytes) -> None:
        # A confirmation without a valid tag: forged, replayed or corrupted
        # on the way. It confirms nothing, and the request it names fails.
        assert self._guard is not None
        self._guard.unsealed(frame)
        p = self.pending.get(frame[1]) if len(frame) > 1 else None
        if p is not None:
            _reject(p.fut, AuthError(
                "%s not confirmed: the reply from %s had no valid session tag (forged or altered on the "
                "link?); the device may not have acted" % (OP_NAMES.get(p.op, p.op), self._link.name)))

    async def upload(self, slot: int, segs: tuple, loops_b: int, link: bool = True,
                     timeout: Optional[float] = None) -> None:
        # Sealed frames carry 7 more bytes: one segment per DEFINE then.
        assert self._guard is not None
        per_chunk = 1 if self._guard.in_session else P.SEGS_PER_CHUNK
        for first, chunk in P.split_pattern(list(segs), per_chunk):
            await self.request(P.OP_DEFINE, slot, len(segs), first, loops_b, chunk, timeout=timeout, link=link)
