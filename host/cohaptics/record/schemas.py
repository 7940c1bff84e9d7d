"""What a recording holds: the live view's channels, plus one compact
analysis channel, and that channel's JSON schema.

A recording carries the live view's channels and schemas
(:mod:`cohaptics.liveview.topics`, written through the same
:class:`cohaptics.liveview.channels.LiveChannels`): ``/cohaptics/control``
and ``/cohaptics/device`` (one JSON object per cycle), ``/cohaptics/tf``
(``foxglove.FrameTransforms`` per cycle: the TCP and every tracked point),
``/cohaptics/scene`` (``foxglove.SceneUpdate`` at the recorder's
``scene_hz``) and ``/cohaptics/events`` (run_start, run_end, protective
stops, deadline misses, haptics lost). So Foxglove plots it with the
shipped layout.

Beside them, ``/cohaptics/analysis`` holds every row (:data:`ROW`) in
column batches, what ``cohaptics analyze`` reads: a JSON object of fields,
each the little-endian float64 bytes of a (width, n) array in base64
(column-major: all n values of its first column, then of the next;
``{"n": n, "t": ..., ...}``), one message per :data:`BATCH` rows at its
first row's log time.
"""

from __future__ import annotations

import json
from typing import Dict

from cohaptics.liveview import topics
from cohaptics.telemetry import ROW, ROW_INDEX, offsets, width

__all__ = ["ROW", "ROW_INDEX", "ANALYSIS_TOPIC", "EVENT_TOPIC", "BATCH", "FORMAT", "width", "offsets",
           "analysis_schema", "META_NAME", "ANALYSIS_SCHEMA_NAME"]

FORMAT = "cohaptics-recording/2"  # in the header's profile and the analysis schema's $id
META_NAME = "cohaptics.experiment"  # the MCAP metadata record a simulated experiment ends with
BATCH = 100  # rows per analysis message: 1 s of a 100 Hz loop
ANALYSIS_TOPIC = "/cohaptics/analysis"
ANALYSIS_SCHEMA_NAME = "cohaptics.AnalysisRows"
EVENT_TOPIC = topics.EVENTS


def analysis_schema() -> bytes:
    """The JSON schema of the analysis channel's messages."""
    props: Dict[str, dict] = {"n": {"type": "integer", "minimum": 1, "description": "rows in this batch"}}
    for name, w, unit in ROW:
        props[name] = {"type": "string", "contentEncoding": "base64",
                       "description": "float64 little-endian, column-major, shape (%s, n): %s" % (w, unit)}
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": FORMAT + ANALYSIS_TOPIC,
                       "title": ANALYSIS_SCHEMA_NAME,
                       "description": "every row of the run in column batches of up to %d rows" % BATCH,
                       "type": "object", "properties": props, "required": list(props),
                       "additionalProperties": False}, sort_keys=True).encode()
