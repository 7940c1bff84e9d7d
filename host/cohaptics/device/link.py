"""What the parts of one :class:`~cohaptics.device.Device` share: its
options and the state of its link.

:class:`DeviceOptions` is the frozen, self-checked configuration (the
keyword arguments of ``Device`` and ``connect``). :class:`LinkState` is the
one record of the link that the request, session, streamer and connection
parts each hold (``Device`` composes them): whether it is up, closed or
failed for good, the event that wakes waiters when that settles, the host
times of the last frame each way, what the device said about itself
(capabilities, latest status, timing keys) and the counters.

Contract: only the connection part (and the session part while it
re-authenticates) changes ``up``, ``closed`` and ``failed``, through
:meth:`LinkState.mark_up`, :meth:`LinkState.mark_down` and
:meth:`LinkState.settle`; everything runs on the event loop the device was
opened in, so there is no locking.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any, Coroutine, Dict, Optional, Tuple, Union

from cohaptics.errors import CohapticsError, DeviceDisconnectedError
from cohaptics.timing import RATE_HZ
from .keystore import KeyStore
from .status import Capabilities, Status
from .transport import Transport
from .validate import DeviceArgumentError, device_id_bytes

__all__ = ["DeviceOptions", "LinkState", "STAT_NAMES"]

STAT_NAMES = ("frames_rx", "bad_events", "bad_tags", "unmatched", "setpoints_sent", "device_errors", "reconnects",
              "reboots", "heartbeats", "setpoints_rejected", "session_losses", "reauths")


@dataclass(frozen=True)
class DeviceOptions:
    """How a :class:`~cohaptics.device.Device` talks to its board.

    Args:
        timeout: default seconds to wait for a reply.
        connect_timeout: seconds for the link and the capability handshake.
        rate_hz: most setpoints per second (``set_setpoint`` coalesces).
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

    timeout: float = 1.0
    connect_timeout: float = 5.0
    rate_hz: float = RATE_HZ
    reconnect: bool = True
    backoff: Tuple[float, float] = (0.1, 5.0)
    max_attempts: Optional[int] = None
    heartbeat: bool = True
    dead_after: Optional[float] = None
    key: Optional[bytes] = None
    keystore: Optional[KeyStore] = None
    require_auth: bool = False
    device_id: Union[bytes, str, None] = None
    allow_open: bool = False

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise DeviceArgumentError("rate_hz must be > 0, got %r" % (self.rate_hz,))
        for name in ("timeout", "connect_timeout", "rate_hz"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("require_auth", "allow_open"):
            object.__setattr__(self, name, bool(getattr(self, name)))
        object.__setattr__(self, "device_id", device_id_bytes(self.device_id))


class LinkState:
    """The link of one device, as every part of it sees it (see the module).
    Slotted: a part cannot grow it with an attribute defined nowhere."""

    __slots__ = ("transport", "options", "loop", "settled", "up", "closed", "failed", "last_tx", "last_rx", "caps",
                 "status", "link_timeout_ms", "status_period_ms", "last_reject", "stats")

    def __init__(self, transport: Transport, options: DeviceOptions) -> None:
        self.transport = transport
        self.options = options
        self.loop: Optional[asyncio.AbstractEventLoop] = None
        self.settled: Optional[asyncio.Event] = None  # set: connected, failed or closed
        self.up = False
        self.closed = False
        self.failed: Optional[CohapticsError] = None
        self.last_tx = 0.0  # host times of the last frame sent / received: keepalive and dead-link checks
        self.last_rx = 0.0
        self.caps: Optional[Capabilities] = None
        self.status: Optional[Status] = None
        self.link_timeout_ms = 500
        self.status_period_ms = 100
        self.last_reject: Optional[float] = None  # host time of the last rejected setpoint
        self.stats: Dict[str, int] = dict.fromkeys(STAT_NAMES, 0)

    @property
    def name(self) -> str:
        return self.transport.description

    def now(self) -> float:
        """The event loop's clock (0 before the device is opened)."""
        return self.loop.time() if self.loop is not None else 0.0

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Opening: bind to the running loop, not closed, not failed."""
        self.loop = loop
        self.settled = asyncio.Event()
        self.closed = False
        self.failed = None

    def spawn(self, coro: Coroutine[Any, Any, Any]) -> "asyncio.Task[Any]":
        assert self.loop is not None
        return self.loop.create_task(coro)

    def mark_up(self) -> None:
        self.up = True
        assert self.settled is not None
        self.settled.set()

    def mark_down(self) -> None:
        """Link or session lost, being renewed: waiters wait."""
        self.up = False
        assert self.settled is not None
        self.settled.clear()

    def settle(self, failed: Optional[CohapticsError] = None) -> None:
        """Failed for good (``failed``) or closed: wake every waiter."""
        if failed is not None:
            self.failed = failed
        self.up = False
        if self.settled is not None:
            self.settled.set()

    async def wait_up(self, deadline: float, what: str) -> None:
        """Until the link is up; DeviceDisconnectedError if it is closed,
        failed, or not back by ``deadline`` (loop time)."""
        while True:
            if self.closed:
                raise DeviceDisconnectedError("%s is closed" % self.name)
            if self.failed is not None:
                raise type(self.failed)(str(self.failed))
            if self.up:
                return
            assert self.settled is not None
            left = deadline - self.now()
            if left <= 0:
                raise DeviceDisconnectedError("%s is not connected (reconnecting): %s not sent" % (self.name, what))
            try:
                await asyncio.wait_for(self.settled.wait(), left)
            except asyncio.TimeoutError:
                pass
