"""Qualisys Track Manager over the QTM RT protocol, through Qualisys' ``qtm-rt``.

``qtm:HOST[:PORT]?bodies=wrist,elbow[&max_gap=N]``: PORT is QTM's
little-endian RT port (22223). The client runs on its own asyncio loop in a
worker thread: it asks for the 6DOF parameters (the bodies' names, in
streaming order), then streams every frame's 6D component over TCP. Bodies
are matched by name; QTM sends an untracked body as NaN, which is a lost
body. When a frame's body count no longer matches the parameters (bodies
added or removed in QTM), every body is lost until the names have been
fetched again: a body is never paired with another body's pose.

Each frame's own timestamp (microseconds, QTM's clock) shows a delay that
grows mid-session (bodies.py, "growing delay").

A dropped connection (QTM restarted, or a packet the client could not parse,
which ends the session) is reported, and the worker reconnects; the new
session is a restart fault.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
import xml.etree.ElementTree as ET
from typing import Any, Sequence

import numpy as np

from cohaptics.extras import require

from .bodies import BodyFrame, BodySource, Clock, host_port, parse_spec
from .calibration import _matrix_to_quat

__all__ = ["QtmSource", "open_qtm", "body_names", "USAGE"]

EXTRA = "mocap-qtm"
USAGE = "qtm:HOST[:PORT]?bodies=NAME[,NAME...][&max_gap=N]"
RT_PORT = 22223  # QTM's little-endian port (base port 22222 + 1)
RT_VERSION = "1.25"


def body_names(xml: bytes | str) -> list[str]:
    """The 6DOF bodies' names, in streaming order, from GetParameters 6D."""
    root = ET.fromstring(xml)
    six = root.find("The_6D")
    return [] if six is None else [(b.findtext("Name") or "") for b in six.findall("Body")]


class QtmSource(BodySource):
    """Follows ``bodies`` on the QTM at ``host:port``."""

    def __init__(self, host: str, bodies: Sequence[str], *, port: int = RT_PORT, clock: Clock = time.monotonic,
                 max_frame_gap: int = 1, connect_timeout: float = 1.0, silence_s: float = 0.25) -> None:
        require("qtm_rt", EXTRA, "the qtm: mocap source")
        super().__init__("qtm", bodies, clock=clock, max_frame_gap=max_frame_gap)
        logging.getLogger("qtm_rt").addHandler(logging.NullHandler())  # our faults say it, once per cause
        self.host, self.port = host, port
        self._timeout = connect_timeout
        self._silence = silence_s
        self._names: list[str] = []
        self._stale_names = False
        self._last_frame = 0.0
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(self._main(),),
                                        name="qtm-source", daemon=True)
        self._thread.start()

    def _on_packet(self, packet: Any) -> None:
        self._last_frame = time.monotonic()
        try:
            six = packet.get_6d()
            if six is None:
                raise ValueError("no 6D component in the frame")
            header, rows = six
            rows = list(rows)
        except Exception as e:  # whatever the decoder hit
            self.report("malformed", "malformed: QTM frame the client could not decode (%s: %s)"
                        % (type(e).__name__, e))
            return
        poses = {}
        if header.body_count != len(self._names) or len(rows) != len(self._names):
            self._stale_names = True  # the body list changed in QTM: names first
        elif not self._stale_names:
            for name, (pos, rot) in zip(self._names, rows):
                R = np.array(rot.matrix, dtype=np.float64).reshape(3, 3).T  # QTM sends it column by column
                p = np.array((pos.x, pos.y, pos.z), dtype=np.float64) / 1000.0  # mm -> m
                if np.all(np.isfinite(p)) and np.all(np.isfinite(R)):
                    poses[name] = (p, _matrix_to_quat(R))
        self.deposit(BodyFrame(packet.framenumber, poses, packet.timestamp / 1e6))  # QTM's microseconds

    async def _watch(self, conn: Any, lost: asyncio.Event) -> None:
        """Until the session ends: refetch names when needed, watch for silence."""
        self._last_frame = time.monotonic()
        while not (lost.is_set() or self.stopping) and time.monotonic() - self._last_frame < self._silence:
            if self._stale_names:
                self._names = body_names(await conn.get_parameters(["6d"]))
                self._stale_names = False
            await asyncio.sleep(0.01)

    async def _session(self) -> None:
        import qtm_rt

        lost = asyncio.Event()
        conn = await qtm_rt.connect(self.host, self.port, version=RT_VERSION, timeout=self._timeout,
                                    on_disconnect=lambda exc: lost.set())
        if conn is None:
            self.report("disconnected", "disconnected: QTM at %s:%d does not answer" % (self.host, self.port))
            return
        try:
            self._names = body_names(await conn.get_parameters(["6d"]))
            self._stale_names = False
            self.session_started()
            await conn.stream_frames(frames="allframes", components=["6d"], on_packet=self._on_packet)
            await self._watch(conn, lost)
        except (asyncio.TimeoutError, ET.ParseError, qtm_rt.QRTCommandException) as e:
            self.stats.last_error = "%s: %s" % (type(e).__name__, e)
        finally:
            if conn.has_transport():  # qtm-rt's disconnect() fails once the transport is gone
                conn.disconnect()
        if not self.stopping:
            self.report("disconnected", "disconnected: QTM session ended (%s); reconnecting"
                        % ("connection lost" if lost.is_set() else "no frame for %.2f s" % self._silence))

    async def _main(self) -> None:
        while not self.stopping:
            try:
                await self._session()
            except Exception as e:  # the worker must outlive any client error: it is the only way back
                self.report("disconnected", "disconnected: QTM at %s:%d: %s: %s"
                            % (self.host, self.port, type(e).__name__, e))
            await asyncio.sleep(0.1)

    def close(self) -> None:
        super().close()
        self._thread.join(timeout=3.0)
        if not self._thread.is_alive():
            self._loop.close()


def open_qtm(spec: str, *, clock: Clock = time.monotonic) -> QtmSource:
    address, opts = parse_spec(spec, "qtm", USAGE)
    host, port = host_port(address, RT_PORT, spec, USAGE)
    return QtmSource(host, opts["bodies"], port=port, clock=clock, max_frame_gap=opts["max_gap"])
