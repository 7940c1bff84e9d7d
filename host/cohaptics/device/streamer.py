"""Setpoint streaming and keepalive for a :class:`~cohaptics.device.Device`.

The newest setpoint wins: posts between two sends collapse into one, sent at
most ``rate_hz`` times a second. While no setpoints flow, heartbeats keep the
device's link watchdog fed, and a device that falls silent for
``dead_after`` seconds counts as a lost link. On a virtual-clock transport
(``emu:virtual``) there are no loops: a post is sent at once.

A mixin of :class:`~cohaptics.device.Device`: it owns ``_sp_latest``,
``_sp_event`` and ``_last_sp_tx`` and sends through the request layer's
sequence numbers and the session's sealing.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import CohapticsError

__all__ = ["Streamer"]

log = logging.getLogger("cohaptics.device")


class Streamer:
    """Paced setpoint stream and idle heartbeats.

    Uses: the request layer (``_next_seq``, ``_now``), the session
    (``_seal``) and the connection layer (``_link_lost``)."""

    _sp_latest: Optional[Tuple[int, int, int]]
    _sp_event: Optional[asyncio.Event]
    _last_sp_tx: float

    def _init_streamer(self) -> None:
        self._sp_latest = None  # the newest posted (position, depth, vib) in protocol units
        self._sp_event = None  # set by a post, created in open()
        self._last_sp_tx = -1e9
        self.last_setpoint: Optional[Tuple[int, float]] = None  # (seq, host time sent)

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

    def _post_setpoint(self, units: Tuple[int, int, int]) -> None:
        self._sp_latest = units
        if self.transport.virtual_clock:
            if self._up:
                self._send_setpoint()
        elif self._sp_event is not None:
            self._sp_event.set()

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
