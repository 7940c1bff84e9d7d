"""The live view sink: each control cycle to a foxglove WebSocket server.

Concurrency contract (see :mod:`cohaptics.telemetry`): ``cycle()`` and
``event()`` run on the control loop and only copy the record (a flat
:data:`cohaptics.telemetry.ROW`) into a bounded queue. A publisher thread
logs them through :class:`.channels.LiveChannels`, the same logging path a
recording takes, and the SDK's Rust core sends them on its own threads (a
slow viewer loses its oldest messages; it never holds up the loop). A
channel nobody subscribes to costs one ``has_sinks()`` call: no message is
built. The 3D scene is thinned to ``scene_hz`` (a viewer redraws at ~30 Hz);
the plots and the transforms get every cycle.

The server binds 127.0.0.1 unless told otherwise: the view shows where the
worker's hands are, so it stays on this machine by default. It speaks
foxglove-sdk's subprotocol ``foxglove.sdk.v1`` only (README: which viewers
connect).
"""

from __future__ import annotations

from typing import Any

import foxglove

from cohaptics.publisher import BatchPublisher
from cohaptics.robot.kinematics import Kinematics
from cohaptics.telemetry import Cycle, Event

from .channels import LiveChannels, cycle_row

__all__ = ["LiveView", "DEFAULT_PORT", "LOOPBACK", "SUBPROTOCOL"]

DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket data source
LOOPBACK = "127.0.0.1"
SUBPROTOCOL = "foxglove.sdk.v1"  # the only WebSocket subprotocol foxglove-sdk's server accepts


class LiveView:
    """A :class:`cohaptics.telemetry.Sink` serving the loop live to Foxglove.

    ``kinematics``: the robot's model (links are drawn from it); ``zones``:
    the controller's thresholds (d_AT, d_ACT), drawn as spheres. ``port`` 0
    picks a free one (read it back from :attr:`port`).

    ``cycle()`` / ``event()`` only copy the record into a bounded queue; a
    :class:`cohaptics.publisher.BatchPublisher` thread logs the batch every
    ``publish_period`` s (a lone log call wakes the SDK's runtime: up to
    ms measured here; back to back they cost ~1 us)."""

    def __init__(self, kinematics: Kinematics, *, zones: "tuple[float, float]", host: str = LOOPBACK,
                 port: int = DEFAULT_PORT, scene_hz: float = 30.0, name: str = "cohaptics",
                 publish_period: float = 0.02, queue_len: int = 1000) -> None:
        self._ctx = foxglove.Context()  # our own: a recording's channels stay apart
        self.channels = LiveChannels(self._ctx, kinematics, zones=zones, scene_hz=scene_hz)
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        self.host = host
        self.cycles = 0
        self.n_points = 1  # the run's tracked points (its run_start event says)
        self.publisher = BatchPublisher(self._publish, period=publish_period, queue_len=queue_len,
                                        name="cohaptics-liveview")

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return "ws://%s:%d" % (self.host, self.port)

    def cycle(self, c: Cycle) -> None:
        self.cycles += 1
        # raises once the publisher failed: the fan-out then drops us
        self.publisher.put((cycle_row(c, self.n_points), (c.tracker_reason, c.extra.get("cue_health")),
                            self.n_points))

    def event(self, e: Event) -> None:
        if e.kind == "run_start":
            self.n_points = int(e.fields.get("n_points", 1))
        self.publisher.put(e)

    def close(self) -> None:
        try:
            self.publisher.close()
        finally:
            self.server.stop()

    def _publish(self, batch: list) -> None:
        for item in batch:
            if isinstance(item, Event):
                self.channels.log_event(item, int(item.wall * 1e9))
            else:
                row, text, n_points = item
                self.channels.log_rows((row,), n_points, (int(row[1] * 1e9),), (text,))
