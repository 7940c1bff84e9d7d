"""The connection lifecycle of a :class:`~cohaptics.device.Device`.

Opening the link, noticing its loss, reconnecting with exponential back-off,
re-applying what the application changed (after a reconnect or a device
reboot under a live link) and telling the application: status and
connection callbacks and the status iterators' queues.

A mixin of :class:`~cohaptics.device.Device`: it owns ``_up``,
``_settled``, ``_failed``, ``_overrides``, ``_patterns`` and the callback
lists.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceTimeoutError, ProtocolMismatchError
from .status import Status

__all__ = ["Connection", "END"]

log = logging.getLogger("cohaptics.device")
END = object()  # ends a status iterator


def _put_latest(q: "asyncio.Queue[Any]", item: Any) -> None:
    if q.full():
        try:
            q.get_nowait()
        except asyncio.QueueEmpty:
            pass
    q.put_nowait(item)


class Connection:
    """Open, lose, reconnect, restore; publish statuses and link changes.

    Uses: the request layer (``_on_frame``, ``_request``, ``_upload``,
    ``_fail_pending``, ``_now``) and the session (``_handshake``,
    ``_start_session``, ``_session_lost``)."""

    _up: bool
    _closed: bool
    _failed: Optional[CohapticsError]
    _settled: Optional[asyncio.Event]

    def _init_connection(self) -> None:
        self._settled = None  # set: connected, failed or closed
        self._up = False
        self._closed = False
        self._failed = None
        self._status_cbs: List[Callable[[Status], Any]] = []
        self._error_cbs: List[Callable[[dict], Any]] = []
        self._conn_cbs: List[Callable[[str, str], Any]] = []
        self._queues: List["asyncio.Queue[Any]"] = []
        self._overrides: Dict[int, int] = {}  # config set through the SDK: re-applied after a reconnect
        self._patterns: Dict[int, Tuple[tuple, int]] = {}  # uploaded patterns: likewise
        self._uptime_ref: Optional[int] = None  # the last uptime seen: one going backwards is a reboot
        self._reconnect_task: Optional["asyncio.Task[Any]"] = None
        self._restore_task: Optional["asyncio.Task[Any]"] = None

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
