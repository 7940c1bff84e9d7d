"""The live view's topics and the JSON schemas of its JSON channels.

Defined once: :mod:`.channels` logs on these topics (for the live server
and for recordings alike), the layout (:mod:`cohaptics.liveview.layout`)
plots these fields, and the tests read them back from the server's
advertisements and from recordings.
"""

from __future__ import annotations

__all__ = ["SCENE", "TRANSFORMS", "CONTROL", "DEVICE", "EVENTS", "CONTROL_SCHEMA", "DEVICE_SCHEMA", "EVENT_SCHEMA",
           "TCP_FRAME", "point_frame"]

SCENE = "/cohaptics/scene"      # foxglove.SceneUpdate (protobuf): robot, TCP, points, d_AT / d_ACT spheres
CONTROL = "/cohaptics/control"  # JSON: d_RO, TCP speed, branch, per control cycle
DEVICE = "/cohaptics/device"    # JSON: what the RecyGlide renders, its link and session
EVENTS = "/cohaptics/events"    # JSON: the loop's events (run start / end, protective stops, deadline misses, ...)
TRANSFORMS = "/cohaptics/tf"    # foxglove.FrameTransforms (protobuf): base -> tcp, base -> point/i, every cycle

TCP_FRAME = "tcp"


def point_frame(i: int) -> str:
    """The frame of tracked point ``i`` (its transform from the base frame: the point's position)."""
    return "point/%d" % i


_NUM = {"type": ["number", "null"]}
_STR = {"type": ["string", "null"]}

CONTROL_SCHEMA = {
    "title": "cohaptics.Control",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "loop clock, s"},
        "d_ro": dict(_NUM, description="distance from the robot to the nearest tracked point, m (null: none)"),
        "d_ro_points": {"type": "array", "items": _NUM, "description": "distance to each tracked point, m"},
        "speed": dict(_NUM, description="TCP speed, m/s (null on the first cycle)"),
        "branch": {"type": "string", "description": "controller branch"},
        "branch_code": {"type": "integer", "description": "position 0, collision_I 1, collision_II 2, fdcm 3, "
                                                          "protective_stop 4"},
        "halt": {"type": "boolean", "description": "a protective stop was applied"},
        "tracker_ok": {"type": "boolean"},
        "tracker_reason": _STR,
        "late_ms": {"type": "number", "description": "how late the cycle started, ms"},
    },
    "required": ["t", "d_ro", "d_ro_points", "speed", "branch", "branch_code", "halt", "tracker_ok",
                 "tracker_reason", "late_ms"],
}

_STATUS = {
    "type": ["object", "null"],
    "description": "the device's last STATUS: what it renders",
    "properties": {"state": {"type": ["string", "integer"]}, "position_mm": {"type": "number"}, "depth_mm": {"type": "number"},
                   "m1": {"type": "number"}, "m2": {"type": "number"}, "slot": {"type": "integer"}},
}
_RENDERED = {
    "type": ["object", "null"],
    "description": "what the device renders (its last STATUS), null: unknown",
    "properties": {"position_mm": _NUM, "depth_mm": _NUM, "m1": _NUM, "m2": _NUM},
}
_SETPOINT = {
    "type": ["object", "null"],
    "description": "the setpoint sent this cycle",
    "properties": {"position_mm": _NUM, "depth_mm": _NUM, "slot": {"type": "integer"}},
}

DEVICE_SCHEMA = {
    "title": "cohaptics.Device",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "haptics_ok": {"type": ["boolean", "null"], "description": "the device confirms its cues (null: no device)"},
        "cue_health": _STR,
        "link": {"type": "string", "enum": ["up", "down", "none"]},
        "auth": {"type": "string", "enum": ["ok", "no session", "unknown", "none"]},
        "setpoint": _SETPOINT,
        "rendered": _RENDERED,
        "status": _STATUS,
    },
    "required": ["t", "haptics_ok", "cue_health", "link", "auth", "setpoint", "rendered", "status"],
}

EVENT_SCHEMA = {
    "title": "cohaptics.Event",
    "type": "object",
    "description": "run_start (what the run is), run_end (its summary), protective_stop, deadline_miss, "
                   "haptics_lost; non-finite numbers in fields are the strings nan, inf, -inf",
    "properties": {"t": {"type": "number", "description": "loop clock, s"},
                   "wall": {"type": "number", "description": "s since the epoch"},
                   "kind": {"type": "string"}, "fields": {"type": "object"}},
    "required": ["t", "wall", "kind", "fields"],
}
