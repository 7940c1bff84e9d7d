"""The live view's channels and the messages of each sample: one logging
path for the live server and for recordings.

:class:`LiveChannels` registers the topics of :mod:`.topics` in a foxglove
``Context``; every sink attached to that context gets the same messages:
the WebSocket server of the live view (:mod:`.server`), the MCAP writer of
a recording (:mod:`cohaptics.record.writer`), or both. So the shipped
layout opens a recording exactly as it shows a live run.

Per row (:data:`cohaptics.telemetry.ROW`), at the row's log time:
``/cohaptics/control`` and ``/cohaptics/device`` (JSON, one object each),
``/cohaptics/tf`` (``foxglove.FrameTransforms``: base -> tcp with its
orientation, base -> point/i for every tracked point seen), and every
``1 / scene_hz`` s of loop time ``/cohaptics/scene`` (``foxglove.SceneUpdate``).
Events go to ``/cohaptics/events``; a device STATUS event is not repeated
there but shown in the device object's ``status``.

Message stamps equal log times (the caller's ``log_ns``), so the 3D panel
finds every transform at the time it plays. Concurrency: one thread at a
time (the live view's publisher, or the recorder's writer thread).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Dict, List, Optional, Sequence

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

from cohaptics.control.apf import BRANCH_CODES
from cohaptics.device.cue_health import CueHealth
from cohaptics.robot.kinematics import Kinematics
from cohaptics.telemetry import Cycle, Event, offsets

from . import topics
from .scene import FRAME, SceneBuilder

__all__ = ["LiveChannels", "cycle_row", "jsonable", "link_and_auth", "quaternion"]

_BRANCH_NAMES = {float(v): k for k, v in BRANCH_CODES.items()}
_STATUS_FIELDS = ("state", "position_mm", "depth_mm", "m1", "m2", "slot")
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _pad(values: Any, n: int) -> List[float]:
    """``n`` floats from ``values`` (NaN-padded, cut to n)."""
    flat = [] if values is None else np.asarray(values, dtype=float).ravel().tolist()
    return (flat + [math.nan] * n)[:n]


def cycle_row(c: Cycle, n_points: int) -> tuple:
    """The flat :data:`cohaptics.telemetry.ROW` of a Cycle (P = ``n_points``)."""
    tcp = np.asarray(c.tcp, dtype=float)
    if tcp.shape == (4, 4):
        pos, rot = tcp[:3, 3].tolist(), tcp.ravel().tolist()[:12]
    else:
        pos, rot = _pad(tcp, 3), _pad(c.extra.get("tcp_pose"), 12)
    d_ro = _pad(c.d_ro, n_points)
    finite = [v for v in d_ro if math.isfinite(v)]
    sp, r = c.setpoint, c.extra.get("rendered")
    nan = math.nan
    return (float(c.t), float(c.wall), *_pad(c.q, 6), *_pad(c.qd, 6), *pos, *rot, *_pad(c.raw, 3 * n_points),
            *_pad(c.points, 3 * n_points), 1.0 if c.tracker_ok else 0.0, *d_ro,
            float(c.extra.get("d", min(finite) if finite else math.inf)), float(BRANCH_CODES.get(c.branch, -1)),
            1.0 if c.halt else 0.0, float(c.late_ms),
            nan if sp is None else float(sp.position_mm), nan if sp is None else float(sp.depth_mm),
            nan if sp is None else float(sp.slot), nan if c.haptics_ok is None else float(bool(c.haptics_ok)),
            nan if r is None else float(r.position_mm), nan if r is None else float(r.depth_mm),
            nan if r is None else float(r.m1), nan if r is None else float(r.m2),
            *_pad(c.extra.get("hand"), 3), float(c.extra.get("label", 0)))


def jsonable(x: Any) -> Any:
    """JSON for event fields: numpy to plain, non-finite floats to the
    strings "nan", "inf", "-inf" (JSON has no such numbers), enums to their value."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else repr(v)
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return jsonable(dataclasses.asdict(x))
    if hasattr(x, "value") and isinstance(getattr(x, "value"), str):
        return x.value
    return x if isinstance(x, (str, int, bool, type(None))) else str(x)


def _num(x: float) -> str:
    """A JSON number (the shortest exact repr), or null for NaN / inf (the comparisons are false for NaN)."""
    return repr(float(x)) if -1e300 < x < 1e300 else "null"


def _str(x: Optional[str]) -> str:
    """A JSON string, or null."""
    return "null" if x is None else json.dumps(x)


def _bool(x: float) -> str:
    """1 / 0 / NaN as true / false / null."""
    return "null" if x != x else ("true" if x else "false")


_LINK_AUTH = {CueHealth.NOT_CONNECTED.value: ("down", "unknown"), CueHealth.NOT_AUTHENTICATED.value: ("up", "no session")}


def link_and_auth(haptics_ok: Optional[bool], cue_health: Optional[str]) -> tuple:
    """(link, auth) shown for the device, from its cue health."""
    if haptics_ok is None and cue_health is None:
        return "none", "none"
    return _LINK_AUTH.get(cue_health, ("up", "ok"))  # past the session check: authenticated, or none required


def quaternion(r: Sequence[float]) -> tuple:
    """(x, y, z, w) of the rotation in the 3x4 row-major pose ``r`` (12 values)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r[0], r[1], r[2], r[4], r[5], r[6], r[8], r[9], r[10]
    tr = m00 + m11 + m22
    if not tr == tr:  # NaN: no orientation known
        return 0.0, 0.0, 0.0, 1.0
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1e-12, 1.0 + m00 - m11 - m22))
        return 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    if m11 > m22:
        s = 2.0 * math.sqrt(max(1e-12, 1.0 + m11 - m00 - m22))
        return (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    s = 2.0 * math.sqrt(max(1e-12, 1.0 + m22 - m00 - m11))
    return (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s


def _json_channel(topic: str, schema: dict, ctx: Any) -> Any:
    data = json.dumps(schema, sort_keys=True).encode()
    return foxglove.Channel(topic, message_encoding="json", context=ctx,
                            schema=foxglove.Schema(name=schema["title"], encoding="jsonschema", data=data))


class LiveChannels:
    """The live view's channels in ``ctx``; :meth:`log_rows` and
    :meth:`log_event` turn rows and events into their messages.
    ``kinematics``: the robot's model (links are drawn from it); ``zones``:
    the controller's thresholds (d_AT, d_ACT), drawn as spheres; ``scene_hz``:
    the scene's rate (0: every row)."""

    def __init__(self, ctx: Any, kinematics: Kinematics, *, zones: "tuple[float, float]", scene_hz: float) -> None:
        self.scene = SceneUpdateChannel(topics.SCENE, context=ctx)
        self.tf = FrameTransformsChannel(topics.TRANSFORMS, context=ctx)
        self.control = _json_channel(topics.CONTROL, topics.CONTROL_SCHEMA, ctx).base  # raw bytes: no wrapper
        self.device = _json_channel(topics.DEVICE, topics.DEVICE_SCHEMA, ctx).base
        self.events = _json_channel(topics.EVENTS, topics.EVENT_SCHEMA, ctx).base
        self._builder = SceneBuilder(kinematics, *zones)
        self._scene_period = 1.0 / scene_hz if scene_hz > 0 else 0.0
        self._next_scene = -math.inf
        self._prev: Optional[tuple] = None  # (t, tcp) of the last row, for the TCP speed
        self._status = "null"  # the last STATUS as JSON
        self._n_points = -1
        self._at: Dict[str, tuple] = {}
        self._frames: List[str] = []  # point_frame(i), made once

    def set_thresholds(self, fields: dict) -> None:
        """d_AT / d_ACT of the spheres from a run_start's fields (when it has them)."""
        for name in ("d_at", "d_act"):
            v = fields.get(name)
            if isinstance(v, (int, float)) and math.isfinite(v) and v > 0:
                setattr(self._builder, name, float(v))

    def log_rows(self, rows: Sequence[tuple], n_points: int, log_ns: Sequence[int],
                 texts: Optional[Sequence[Optional[tuple]]] = None) -> None:
        """Log each row at its log time; ``texts``: per row (tracker_reason,
        cue_health) or None (the row carries no strings)."""
        if n_points != self._n_points:
            self._n_points, self._at = n_points, offsets(n_points)
            self._frames = [topics.point_frame(i) for i in range(n_points)]
        for i, row in enumerate(rows):
            text = texts[i] if texts is not None else None
            self._log_row(row, int(log_ns[i]), text or (None, None))

    def _log_row(self, row: tuple, ns: int, text: tuple) -> None:
        at = self._at
        t = row[0]
        if self._prev is not None and t < self._prev[0]:  # the clock restarted: a new (simulated) run
            self._prev, self._next_scene = None, -math.inf
        tcp = row[at["tcp"][0]:at["tcp"][0] + 3]
        p0, w = at["points"]
        points = row[p0:p0 + w]
        if self.control.has_sinks():
            self.control.log(self._control(row, t, tcp, text[0]).encode(), ns)
        if self.device.has_sinks():
            self.device.log(self._device(row, t, text[1]).encode(), ns)
        stamp = Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        if self.tf.has_sinks():
            self.tf.log(self._transforms(row, tcp, points, stamp), log_time=ns)
        if t >= self._next_scene and self.scene.has_sinks():
            self._next_scene = t + self._scene_period
            q = np.asarray(row[at["q"][0]:at["q"][0] + 6])
            pts = np.asarray(points, dtype=float).reshape(-1, 3)
            self.scene.log(self._builder.update(q, np.asarray(tcp), pts, bool(row[at["tracker_ok"][0]]), ns * 1e-9),
                           log_time=ns)
        self._prev = (t, tcp)

    def _control(self, row: tuple, t: float, tcp: tuple, reason: Optional[str]) -> str:
        at = self._at
        prev = self._prev
        speed = math.nan
        if prev is not None and t > prev[0]:
            speed = math.dist(tcp, prev[1]) / (t - prev[0])
        d0, n = at["d_ro"]
        code = row[at["branch"][0]]
        return ('{"t": %s, "d_ro": %s, "d_ro_points": [%s], "speed": %s, "branch": "%s", "branch_code": %d, '
                '"halt": %s, "tracker_ok": %s, "tracker_reason": %s, "late_ms": %s}'
                % (_num(t), _num(row[at["d"][0]]), ", ".join(_num(x) for x in row[d0:d0 + n]), _num(speed),
                   _BRANCH_NAMES.get(code, "unknown"), code if code == code else -1, _bool(row[at["halt"][0]]),
                   _bool(row[at["tracker_ok"][0]]), _str(reason), _num(row[at["late_ms"][0]])))

    def _device(self, row: tuple, t: float, cue_health: Optional[str]) -> str:
        at = self._at
        ok = row[at["haptics_ok"][0]]
        link, auth = link_and_auth(None if ok != ok else bool(ok), cue_health)
        s0, r0 = at["sp_pos_mm"][0], at["r_pos_mm"][0]
        pos, depth, slot = row[s0], row[s0 + 1], row[s0 + 2]
        sp = "null" if pos != pos else '{"position_mm": %s, "depth_mm": %s, "slot": %d}' % (
            _num(pos), _num(depth), slot if slot == slot else 0)
        r = row[r0:r0 + 4]
        rendered = "null" if r[0] != r[0] else '{"position_mm": %s, "depth_mm": %s, "m1": %s, "m2": %s}' % (
            _num(r[0]), _num(r[1]), _num(r[2]), _num(r[3]))
        return ('{"t": %s, "haptics_ok": %s, "cue_health": %s, "link": "%s", "auth": "%s", "setpoint": %s, '
                '"rendered": %s, "status": %s}' % (_num(t), _bool(ok), _str(cue_health), link, auth, sp,
                                                    rendered, self._status))

    def _transforms(self, row: tuple, tcp: tuple, points: tuple, stamp: Timestamp) -> FrameTransforms:
        r0 = self._at["tcp_pose"][0]
        x, y, z, w = quaternion(row[r0:r0 + 12])
        out: List[FrameTransform] = [FrameTransform(
            timestamp=stamp, parent_frame_id=FRAME, child_frame_id=topics.TCP_FRAME,
            translation=Vector3(x=tcp[0], y=tcp[1], z=tcp[2]), rotation=Quaternion(x=x, y=y, z=z, w=w))]
        for i in range(len(points) // 3):
            px, py, pz = points[3 * i:3 * i + 3]
            if px == px and py == py and pz == pz:  # NaN: not tracked now, no transform
                out.append(FrameTransform(timestamp=stamp, parent_frame_id=FRAME, child_frame_id=self._frames[i],
                                          translation=Vector3(x=px, y=py, z=pz), rotation=_IDENTITY))
        return FrameTransforms(transforms=out)

    def log_event(self, e: Event, log_ns: int) -> None:
        if e.kind == "status":  # shown in the device object, not repeated as an event (one per period)
            self._status = json.dumps({k: jsonable(e.fields[k]) for k in _STATUS_FIELDS if k in e.fields})
        elif self.events.has_sinks():
            msg = {"t": float(e.t), "wall": float(e.wall), "kind": e.kind, "fields": jsonable(e.fields)}
            self.events.log(json.dumps(msg).encode(), int(log_ns))
