"""Setpoint streaming and keepalive for a :class:`~cohaptics.device.Device`.

The newest setpoint wins: posts between two sends collapse into one, sent at
most ``rate_hz`` times a second. While no setpoints flow, heartbeats keep the
device's link watchdog fed, and a device that falls silent for
``dead_after`` seconds counts as a lost link. On a virtual-clock transport
(``emu:virtual``) there are no loops: a post is sent at once.

A part of :class:`~cohaptics.device.Device`: it owns the newest setpoint
and its wake-up event, takes sequence numbers from the request part, seals
through the session part and reports a silent device to the connection.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError
from .connection import Connection
from .link import LinkState
from .requests import Requests
from .session import Session

__all__ = ["Streamer"]

log = logging.getLogger("cohaptics.device")


class Streamer:
    """Paced setpoint stream and idle heartbeats."""

    def __init__(self, link: LinkState, requests: Requests, session: Session, connection: Connection) -> None:
        self._link = link
        self._requests = requests
        self._session = session
        self._connection = connection
        self.latest: Optional[Tuple[int, int, int]] = None  # the newest posted (position, depth, vib) in protocol units
        self._posted: Optional[asyncio.Event] = None  # set by a post, created in reset()
        self._last_sp_tx = -1e9
        self.last_setpoint: Optional[Tuple[int, float]] = None  # (seq, host time sent)

    @property
    def heartbeat_period(self) -> float:
        """Seconds between heartbeats while idle: a quarter of the device's
        link timeout, so two can be lost before the watchdog trips."""
        return min(2.0, max(0.02, self._link.link_timeout_ms / 4000.0))

    @property
    def dead_after(self) -> float:
        given = self._link.options.dead_after
        return given if given is not None else max(1.0, 4 * self.heartbeat_period)

    def reset(self) -> None:
        """On open, before the link is up: posts from now on wake the stream."""
        self._posted = asyncio.Event()

    def start_loops(self) -> "list[asyncio.Task[None]]":
        """Once the link is up: the stream and keepalive loops, unless the
        transport runs on a virtual clock (there a post is sent at once)."""
        ln = self._link
        if ln.transport.virtual_clock:
            return []
        tasks = [ln.spawn(self._stream_loop())]
        if ln.options.heartbeat:
            tasks.append(ln.spawn(self._keepalive_loop()))
        return tasks

    def post(self, units: Tuple[int, int, int]) -> None:
        self.latest = units
        if self._link.transport.virtual_clock:
            if self._link.up:
                self.send()
        elif self._posted is not None:
            self._posted.set()

    def withdraw(self) -> None:
        """Drop a posted setpoint not sent yet (before a STOP: a setpoint the
        stream loop sent after it would put the contact back on the skin)."""
        self.latest = None
        if self._posted is not None:
            self._posted.clear()

    def send(self) -> int:
        """Send the newest setpoint now; returns its sequence number."""
        ln = self._link
        sp = self.latest
        assert sp is not None
        seq = self._requests.next_seq()
        ln.transport.send_nowait(self._session.seal(P.encode_setpoint(seq, sp[0], sp[1], sp[2])))
        now = ln.now()
        ln.last_tx = self._last_sp_tx = now
        self.last_setpoint = (seq, now)
        ln.stats["setpoints_sent"] += 1
        return seq

    async def _stream_loop(self) -> None:
        ln = self._link
        ev = self._posted
        assert ev is not None and ln.settled is not None
        period = 1.0 / ln.options.rate_hz
        while not ln.closed:
            await ev.wait()
            wait = self._last_sp_tx + period - ln.now()
            if wait > 0:
                await asyncio.sleep(wait)
            if not ln.up:
                await ln.settled.wait()
                if ln.failed is not None or ln.closed:
                    return
                continue
            if not ev.is_set() or self.latest is None:
                continue  # withdrawn during the wait (a STOP went first)
            ev.clear()  # posts during the wait collapse into this send
            try:
                self.send()
            except CohapticsError as e:
                log.debug("%s: setpoint not sent: %s", ln.name, e)

    async def _keepalive_loop(self) -> None:
        ln = self._link
        assert ln.settled is not None
        while not ln.closed:
            if not ln.up:
                await ln.settled.wait()
                if ln.failed is not None or ln.closed:
                    return
                continue
            period = self.heartbeat_period
            await asyncio.sleep(period / 2)
            if not ln.up:
                continue
            now = ln.now()
            if now - ln.last_rx > self.dead_after:
                await ln.transport.close()
                self._connection.link_lost("no frame from the device for %.1f s" % (now - ln.last_rx))
                continue
            if now - ln.last_tx >= period * 0.9 or now - ln.last_rx >= 2 * period:
                try:
                    seq = self._requests.next_seq()
                    ln.transport.send_nowait(self._session.seal(P.encode_command(P.OP_HEARTBEAT, seq)))
                    ln.last_tx = now
                    ln.stats["heartbeats"] += 1
                except CohapticsError:
                    pass
