"""The live view sink: each control cycle to a foxglove WebSocket server.

Concurrency contract (see :mod:`cohaptics.telemetry`): ``cycle()`` and
``event()`` run on the control loop and only copy the record into a
bounded queue. A publisher thread builds the messages and hands them to the
SDK, whose Rust core sends them on its own threads (a slow viewer loses its
oldest messages; it never holds up the loop). A channel nobody subscribes
to costs one ``has_sinks()`` call: no message is built. The 3D scene is
thinned to ``scene_hz`` (a viewer redraws at ~30 Hz); the plots get every
cycle.

The server binds 127.0.0.1 unless told otherwise: the view shows where the
worker's hands are, so it stays on this machine by default.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Dict, Optional

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel

from cohaptics.device.cue_health import CueHealth
from cohaptics.publisher import BatchPublisher
from cohaptics.robot.kinematics import Kinematics
from cohaptics.control.apf import BRANCH_CODES
from cohaptics.telemetry import Cycle, Event

from . import topics
from .scene import SceneBuilder

__all__ = ["LiveView", "DEFAULT_PORT", "LOOPBACK"]

DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket data source
LOOPBACK = "127.0.0.1"
_STATUS_FIELDS = ("state", "position_mm", "depth_mm", "m1", "m2", "slot")


def _num(x: Any) -> Optional[float]:
    """A JSON number, or None for NaN / inf / missing."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    return str(o)


def link_and_auth(haptics_ok: Optional[bool], cue_health: Optional[str]) -> tuple:
    """(link, auth) shown for the device, from its cue health."""
    if haptics_ok is None and cue_health is None:
        return "none", "none"
    if cue_health == CueHealth.NOT_CONNECTED.value:
        return "down", "unknown"
    if cue_health == CueHealth.NOT_AUTHENTICATED.value:
        return "up", "no session"
    return "up", "ok"  # past the session check: authenticated, or none required


class _Snap:
    """What the publisher needs of one cycle, copied (the loop reuses its arrays)."""

    __slots__ = ("t", "wall", "q", "tcp", "points", "tracker_ok", "tracker_reason", "branch", "d_ro", "setpoint",
                 "halt", "haptics_ok", "late_ms", "cue_health")

    def __init__(self, c: Cycle) -> None:
        self.t, self.wall, self.q, self.tcp = c.t, c.wall, np.array(c.q, dtype=float), np.array(c.tcp, dtype=float)
        self.points, self.d_ro = np.array(c.points, dtype=float), np.array(c.d_ro, dtype=float)
        self.tracker_ok, self.tracker_reason, self.branch = c.tracker_ok, c.tracker_reason, c.branch
        self.setpoint, self.halt, self.haptics_ok, self.late_ms = c.setpoint, c.halt, c.haptics_ok, c.late_ms
        self.cue_health = c.extra.get("cue_health")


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
        self._ctx = foxglove.Context()  # our own: channels of other sinks (an MCAP writer) stay apart
        self._scene_ch = SceneUpdateChannel(topics.SCENE, context=self._ctx)
        self._control_ch = foxglove.Channel(topics.CONTROL, schema=topics.CONTROL_SCHEMA, context=self._ctx)
        self._device_ch = foxglove.Channel(topics.DEVICE, schema=topics.DEVICE_SCHEMA, context=self._ctx)
        self._events_ch = foxglove.Channel(topics.EVENTS, schema=topics.EVENT_SCHEMA, context=self._ctx)
        self._scene = SceneBuilder(kinematics, *zones)
        self._scene_period = 1.0 / scene_hz if scene_hz > 0 else 0.0
        self._next_scene = -math.inf
        self._prev: Optional[tuple] = None  # (t, tcp) of the last cycle, for the TCP speed
        self._status: Optional[Dict[str, Any]] = None
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        self.host = host
        self.cycles = 0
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
        self.publisher.put(_Snap(c))  # raises once the publisher failed: the fan-out then drops us

    def event(self, e: Event) -> None:
        self.publisher.put(e)

    def close(self) -> None:
        try:
            self.publisher.close()
        finally:
            self.server.stop()

    def _publish(self, batch: list) -> None:
        for item in batch:
            if isinstance(item, Event):
                self._publish_event(item)
            else:
                self._publish_cycle(item)

    def _publish_cycle(self, c: _Snap) -> None:
        if self._prev is not None and c.t < self._prev[0]:  # the loop's clock restarted: a new (simulated) run
            self._prev, self._next_scene = None, -math.inf
        log_time = int(c.wall * 1e9)
        speed = self._speed(c)
        if self._control_ch.has_sinks():
            self._control_ch.log(self._control(c, speed), log_time=log_time)
        if self._device_ch.has_sinks():
            self._device_ch.log(self._device(c), log_time=log_time)
        if c.t >= self._next_scene and self._scene_ch.has_sinks():
            self._next_scene = c.t + self._scene_period
            self._scene_ch.log(self._scene.update(c.q, c.tcp, c.points, c.tracker_ok, c.wall), log_time=log_time)

    def _publish_event(self, e: Event) -> None:
        if e.kind == "status":  # shown on the device topic, not repeated as an event (one per period)
            self._status = {k: e.fields[k] for k in _STATUS_FIELDS if k in e.fields}
        elif self._events_ch.has_sinks():
            msg = json.dumps({"t": e.t, "kind": e.kind, "fields": e.fields}, default=_jsonable)
            self._events_ch.log(msg.encode(), log_time=int(e.wall * 1e9))

    def _speed(self, c: _Snap) -> Optional[float]:
        prev, self._prev = self._prev, (c.t, c.tcp)
        if prev is None or not c.t > prev[0]:
            return None
        return float(np.linalg.norm(c.tcp - prev[1]) / (c.t - prev[0]))

    @staticmethod
    def _control(c: _Snap, speed: Optional[float]) -> Dict[str, Any]:
        d = c.d_ro.ravel()
        finite = d[np.isfinite(d)]
        return {"t": c.t, "d_ro": float(finite.min()) if finite.size else None,
                "d_ro_points": [_num(x) for x in d], "speed": speed, "branch": c.branch,
                "branch_code": BRANCH_CODES.get(c.branch, -1), "halt": bool(c.halt),
                "tracker_ok": bool(c.tracker_ok), "tracker_reason": c.tracker_reason, "late_ms": float(c.late_ms)}

    def _device(self, c: _Snap) -> Dict[str, Any]:
        link, auth = link_and_auth(c.haptics_ok, c.cue_health)
        sp = c.setpoint
        setpoint = None if sp is None else {"position_mm": float(sp.position_mm), "depth_mm": float(sp.depth_mm),
                                            "slot": int(sp.slot), "cue": bool(getattr(sp, "cue", False))}
        return {"t": c.t, "haptics_ok": c.haptics_ok, "cue_health": c.cue_health, "link": link, "auth": auth,
                "setpoint": setpoint, "status": self._status}
