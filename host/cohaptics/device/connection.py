"""The connection lifecycle of a :class:`~cohaptics.device.Device`.

Opening the link, noticing its loss, reconnecting with exponential back-off,
re-applying what the application changed (after a reconnect or a device
reboot under a live link) and telling the application: status and
connection callbacks and the status iterators' queues.

A part of :class:`~cohaptics.device.Device`: it changes the shared
:class:`~.link.LinkState` (up, failed), owns what a reconnect re-applies and
the :class:`Listeners`; it is the request part's :class:`~.requests.Inbox`
and the session's :class:`~.session.Lifecycle`.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError, DeviceDisconnectedError, DeviceTimeoutError, ProtocolMismatchError
from .link import LinkState
from .requests import Requests
from .session import Session
from .status import Status

__all__ = ["Connection", "END", "Listeners"]

log = logging.getLogger("cohaptics.device")
END = object()  # ends a status iterator


def _put_latest(q: "asyncio.Queue[Any]", item: Any) -> None:
    if q.full():
        try:
            q.get_nowait()
        except asyncio.QueueEmpty:
            pass
    q.put_nowait(item)


class Listeners:
    """The application's callbacks and status iterators' queues."""

    def __init__(self, link: LinkState) -> None:
        self._link = link  # for its name in log lines (a transport may learn its address on connecting)
        self.status: List[Callable[[Status], Any]] = []
        self.errors: List[Callable[[dict], Any]] = []
        self.connection: List[Callable[[str, str], Any]] = []
        self.queues: List["asyncio.Queue[Any]"] = []

    def emit(self, cbs: Iterable[Callable[..., Any]], *args: Any) -> None:
        for cb in list(cbs):
            try:
                r = cb(*args)
                if inspect.isawaitable(r):
                    asyncio.ensure_future(r)
            except Exception:
                log.exception("%s: callback %r failed", self._link.name, cb)

    def publish(self, st: Status) -> None:
        self.emit(self.status, st)
        for q in self.queues:
            _put_latest(q, st)

    def end_queues(self, item: Any) -> None:
        for q in list(self.queues):
            _put_latest(q, item)


class Connection:
    """Open, lose, reconnect, restore; publish statuses and link changes."""

    def __init__(self, link: LinkState, requests: Requests, session: Session) -> None:
        self._link = link
        self._requests = requests
        self._session = session
        self.listeners = Listeners(link)
        self.overrides: Dict[int, int] = {}  # config set through the SDK: re-applied after a reconnect
        self.patterns: Dict[int, Tuple[tuple, int]] = {}  # uploaded patterns: likewise
        self._uptime_ref: Optional[int] = None  # the last uptime seen: one going backwards is a reboot
        self._reconnect_task: Optional["asyncio.Task[Any]"] = None
        self._restore_task: Optional["asyncio.Task[Any]"] = None

    def tasks(self) -> List[Optional["asyncio.Task[Any]"]]:
        """Its background tasks (reconnecting, restoring, re-authenticating)."""
        return [self._reconnect_task, self._restore_task, self._session.reauth_task]

    async def establish(self, restore: bool) -> None:
        ln = self._link
        tr = ln.transport
        timeout = ln.options.connect_timeout
        tr.on_frame = self._requests.on_frame
        tr.on_disconnect = self._on_disconnect
        try:
            await asyncio.wait_for(tr.open(timeout), timeout)
        except asyncio.TimeoutError:
            await tr.close()
            raise DeviceTimeoutError("could not open %s within %.1f s" % (ln.name, timeout)) from None
        try:
            ln.last_rx = ln.last_tx = ln.now()
            await self._session.start(await self._session.handshake(), restore)
        except BaseException:
            await tr.close()
            raise
        self.forget_uptime()
        ln.mark_up()

    def forget_uptime(self) -> None:
        self._uptime_ref = None  # a new session: earlier uptimes say nothing about reboots

    def _on_disconnect(self, reason: str) -> None:
        if not self._link.closed:
            self.link_lost(reason)

    def link_lost(self, reason: str) -> None:
        ln = self._link
        if not ln.up:
            reauth = self._session.reauth_task
            if reauth is not None and not reauth.done():
                # Mid re-authentication: fail its request so it reconnects now.
                self._requests.fail_pending(DeviceDisconnectedError("link to %s lost (%s)" % (ln.name, reason)))
            return
        ln.mark_down()
        log.warning("%s: link lost (%s)", ln.name, reason)
        self._requests.fail_pending(DeviceDisconnectedError("link to %s lost (%s)" % (ln.name, reason)))
        self.emit_conn("lost", reason)
        if ln.options.reconnect and not ln.transport.virtual_clock:
            self._reconnect_task = ln.spawn(self.reconnect_loop(reason))
        else:
            self.fail(DeviceDisconnectedError("link to %s lost (%s)" % (ln.name, reason)))

    async def reconnect_loop(self, reason: str) -> None:
        ln = self._link
        delay, longest = ln.options.backoff
        attempts = 0
        last: Exception = DeviceDisconnectedError(reason)
        while not ln.closed:
            try:
                await ln.transport.close()
            except Exception:
                pass
            try:
                await self.establish(restore=True)
                ln.stats["reconnects"] += 1
                log.info("%s: reconnected", ln.name)
                self.emit_conn("reconnected", "after %d attempt(s)" % (attempts + 1))
                return
            except ProtocolMismatchError as e:
                self.fail(e)
                return
            except CohapticsError as e:
                last = e
            attempts += 1
            if ln.options.max_attempts is not None and attempts >= ln.options.max_attempts:
                self.fail(DeviceDisconnectedError("lost %s and could not reconnect after %d attempts: %s"
                                                  % (ln.name, attempts, last)))
                return
            await asyncio.sleep(delay)
            delay = min(longest, delay * 2)

    def fail(self, exc: CohapticsError) -> None:
        self._link.settle(failed=exc)
        self._requests.fail_pending(exc)
        self.listeners.end_queues(exc)
        self.emit_conn("failed", str(exc))

    async def restore(self) -> None:
        """Re-apply config changes and uploaded patterns (after reconnect/reboot)."""
        for key, value in list(self.overrides.items()):
            await self._requests.request(P.OP_SET_CONFIG, key, value, link=False)
        for slot, (segs, loops) in list(self.patterns.items()):
            await self._requests.upload(slot, segs, loops, link=False)

    async def _restore_after_reboot(self) -> None:
        ln = self._link
        try:
            await self.restore()
            ln.link_timeout_ms = await self._requests.request(P.OP_GET_CONFIG, P.CFG_LINK_TIMEOUT_MS, link=False)
            self.emit_conn("restored", "device rebooted; config and patterns re-applied")
        except CohapticsError as e:
            log.warning("%s: could not restore state after a reboot: %s", ln.name, e)

    def on_status(self, st: Status) -> None:
        ln = self._link
        ln.status = st
        if ln.up and self._session.in_session and not st.flags & P.FLAG_AUTHENTICATED:
            # Rebooted, or another host's handshake dropped our session.
            self._session.lost("the device reports no authenticated session")
        if not ln.up:
            return self.listeners.publish(st)
        ref = self._uptime_ref
        self._uptime_ref = st.uptime_ms
        if ref is not None and st.uptime_ms + 1000 < ref:
            # The device rebooted under us without the link dropping.
            ln.stats["reboots"] += 1
            log.warning("%s: device rebooted (uptime %d -> %d ms)", ln.name, ref, st.uptime_ms)
            if self._restore_task is None or self._restore_task.done():
                self._restore_task = ln.spawn(self._restore_after_reboot())
        self.listeners.publish(st)

    def on_device_error(self, ev: dict) -> None:
        self.listeners.emit(self.listeners.errors, ev)

    def emit_conn(self, what: str, detail: str) -> None:
        self.listeners.emit(self.listeners.connection, what, detail)
