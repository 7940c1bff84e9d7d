"""The recorder node's MCAP file: every verified robot state of the cell.

A :class:`cohaptics.cell.recorder.Sink`: each state message the recorder
accepted (verified with its robot's key, in counter order) becomes one MCAP
message on its bus key expression (``cohaptics/v2/<cell>/robot/<r>/state``),
JSON-encoded with a JSON schema, log time = the cell clock (seconds since the
launcher's go time, in ns), so Foxglove plots its fields (``.workers.<w>.d``).
Beside it, at the same log time, one ``foxglove.FrameTransforms`` (protobuf,
its descriptor embedded) on ``/cohaptics/cell/tf``: cell -> ``<robot>/tcp``,
so the 3D panel shows every robot's TCP. Foxglove and the ``mcap`` CLI read
it beside the per-run recordings of :mod:`cohaptics.record`.

It runs on the recorder's own thread, not on a control loop, so it writes
directly; chunks are flushed by the mcap writer as they fill (1 MiB), and
``close()`` writes the summary. A file cut short by a crash keeps every
complete chunk (``cohaptics.record``'s reader notes a missing footer).
"""

from __future__ import annotations

import json
import math
import time
from typing import Any, Dict

__all__ = ["McapCellSink", "STATE_SCHEMA", "TF_TOPIC", "CELL_FRAME"]

TF_TOPIC = "/cohaptics/cell/tf"
CELL_FRAME = "cell"

# What a robot state carries (docs/bus.md, STATE body); extra fields are allowed.
STATE_SCHEMA = {
    "type": "object",
    "title": "cohaptics.cell.RobotState",
    "properties": {
        "t": {"type": "number", "description": "the robot node's clock, s"},
        "tcp": {"type": "array", "items": {"type": "number"}, "description": "TCP position, cell frame, m"},
        "branch": {"type": "string", "description": "the controller's branch"},
        "workers": {"type": "object", "description": "per worker: d (robot to worker, m) and state"},
    },
}


def _finite(x: Any) -> Any:
    """JSON without NaN or infinities (strings instead), as the recorder's events."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _robot_name(key: str) -> str:
    """``r1`` of ``cohaptics/v1/<cell>/robot/r1/state`` (the key itself if it has no robot part)."""
    parts = key.split("/")
    return parts[parts.index("robot") + 1] if "robot" in parts[:-1] else key


def _tcp_transform(key: str, tcp: Any, ns: int) -> "bytes | None":
    """The encoded FrameTransforms cell -> <robot>/tcp, or None without a finite TCP."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

    try:
        x, y, z = (float(v) for v in tcp)
    except (TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (x, y, z)):
        return None
    stamp = Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
    return FrameTransforms(transforms=[FrameTransform(
        timestamp=stamp, parent_frame_id=CELL_FRAME, child_frame_id="%s/tcp" % _robot_name(key),
        translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))]).encode()


class McapCellSink:
    """Writes each verified robot state to ``path`` (see the module docstring)."""

    def __init__(self, path: str) -> None:
        from cohaptics.extras import require

        require("mcap", "record", "the cell recorder's MCAP file")
        from mcap.writer import CompressionType, Writer

        self.path = path
        self._fh = open(path, "wb")
        self._w = Writer(self._fh, compression=CompressionType.LZ4)
        self._w.start(profile="", library="cohaptics.cell")
        self._schema = self._w.register_schema("cohaptics.cell.RobotState", "jsonschema",
                                               json.dumps(STATE_SCHEMA).encode())
        self._channels: Dict[str, int] = {}
        self._tf = self._transforms_channel()
        self.messages = 0
        self._closed = False

    def _transforms_channel(self) -> int:
        from foxglove.messages import FrameTransforms

        sc = FrameTransforms.get_schema()
        return self._w.register_channel(TF_TOPIC, "protobuf", self._w.register_schema(sc.name, sc.encoding, sc.data))

    def write(self, key: str, t: float, body: Dict[str, Any]) -> None:
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channels[key] = self._w.register_channel(key, "json", self._schema)
        ns = max(0, int(round(t * 1e9)))
        self._w.add_message(ch, ns, json.dumps(_finite(body)).encode(), ns, sequence=self.messages)
        self.messages += 1
        tf = _tcp_transform(key, body.get("tcp"), ns)
        if tf is not None:
            self._w.add_message(self._tf, ns, tf, ns, sequence=self.messages)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._w.add_metadata("cohaptics.cell", {"messages": str(self.messages), "closed_wall": str(time.time())})
            self._w.finish()
        finally:
            self._fh.close()
