"""Request and reply for a :class:`~cohaptics.device.Device`.

Every command gets a one-byte sequence number (wrapping, never one still
waiting for its reply), is sealed in an authenticated session, and waits for
the event with that number until its deadline. Incoming frames are opened,
decoded and matched here; statuses, unsolicited errors and tag failures are
handed on to the connection and session layers.

A mixin of :class:`~cohaptics.device.Device`: it owns ``_seq`` and
``_pending``.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable, Dict, Optional

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceRejectedError, DeviceTimeoutError
from .status import OP_NAMES, Status
from .validate import DeviceArgumentError

__all__ = ["RequestLayer"]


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


class RequestLayer:
    """Sequence numbers, pending requests, the receive path.

    Uses: the session (``_seal``, ``_unsealed``, ``_note_error``) and the
    connection layer (``_on_status``, ``_emit``)."""

    _seq: int
    _pending: Dict[int, _Pending]

    def _init_requests(self) -> None:
        self._seq = 0
        self._pending = {}

    def _now(self) -> float:
        return self._loop.time() if self._loop is not None else 0.0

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

    async def _upload(self, slot: int, segs: tuple, loops_b: int, link: bool = True,
                      timeout: Optional[float] = None) -> None:
        # Sealed frames carry 7 more bytes: one segment per DEFINE then.
        per_chunk = 1 if self._session is not None else P.SEGS_PER_CHUNK
        for first, chunk in P.split_pattern(list(segs), per_chunk):
            await self._request(P.OP_DEFINE, slot, len(segs), first, loops_b, chunk, timeout=timeout, link=link)
