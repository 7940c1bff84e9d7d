"""Reads a recording back: runs, their columns (optionally decimated) and
events, and whether the file was cut short.

What it reads is what the recorder wrote for analysis (:mod:`.schemas`):
``/cohaptics/analysis`` (every row, in column batches) and
``/cohaptics/events`` (run start and end, stops, ...); the live view's
channels beside them are for viewers and are skipped.

A file the writer finished ends with the MCAP footer. One that was killed
(kill -9, a crash, power) ends inside or after its last flushed chunk: the
reader keeps every complete chunk and says so in :attr:`Recording.note`. A
run without its run_end event was interrupted (Ctrl-C); that is noted too.

Hostile files: a chunk's declared size is checked before it is
decompressed (at most :data:`CHUNK_LIMIT` bytes each), decompression itself
stops at the declared size, a record may not be longer than the file, and
anything malformed is one :class:`RecordingError` line.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

from cohaptics.errors import CohapticsError

from . import schemas as S

__all__ = ["RunLog", "Recording", "read_recording", "RecordingError", "restore", "CHUNK_LIMIT"]

# A run whose run_start has no period_s was written before runs stated
# their period, when every loop ran at 100 Hz: a fact about those files,
# not the host's rate (cohaptics.timing), which every new run records.
LEGACY_PERIOD_S = 0.01
CHUNK_LIMIT = 64 << 20  # bytes of one decompressed chunk (the recorder writes 256 kB ones)
_MAX_POINTS = 4096


class RecordingError(CohapticsError):
    """Not a cohaptics recording, or unreadable (one line)."""


def restore(x: Any) -> Any:
    """Undo the recorder's JSON mapping of non-finite floats ("nan", "inf")."""
    if isinstance(x, dict):
        return {k: restore(v) for k, v in x.items()}
    if isinstance(x, list):
        return [restore(v) for v in x]
    if isinstance(x, str) and x in ("nan", "inf", "-inf"):
        return float(x)
    return x


@dataclass
class RunLog:
    """One run of a recording. ``columns``: field -> (rows, width) array,
    every ``stride``-th row of the run (rows 0, stride, 2 stride ...);
    ``steps``: rows recorded in all; ``summary``: the run_end fields (None:
    interrupted or cut short), ``summary_event`` that whole event."""

    meta: dict
    n_points: int
    stride: int
    steps: int = 0
    columns: Dict[str, np.ndarray] = field(default_factory=dict)
    events: List[dict] = field(default_factory=list)
    summary: Optional[dict] = None
    summary_event: Optional[dict] = None
    _parts: Dict[str, list] = field(default_factory=dict, repr=False)

    def add(self, msg: dict) -> None:
        n = int(msg["n"])
        if n < 1:
            raise ValueError("a batch of %d rows" % n)
        first = (-self.steps) % self.stride  # the first row of this batch on the run's stride grid
        self.steps += n
        for nm, (_, w) in S.offsets(self.n_points).items():
            a = np.frombuffer(base64.b64decode(msg[nm], validate=True), dtype="<f8").reshape(w, n).T
            self._parts.setdefault(nm, []).append(a[first::self.stride].copy())

    def finish(self) -> None:
        for nm, (_, w) in S.offsets(self.n_points).items():
            parts = self._parts.pop(nm, [])
            self.columns[nm] = np.concatenate(parts) if parts else np.zeros((0, w))

    def col(self, name: str) -> np.ndarray:
        """A width-1 field as a flat array."""
        return self.columns[name][:, 0]


@dataclass
class Recording:
    path: str
    runs: List[RunLog]
    metadata: Dict[str, dict]
    complete: bool  # the writer finished the file (footer present)
    note: str  # "" for a complete file whose runs all ended

    @property
    def truncated(self) -> bool:
        return not self.complete


def _positive(meta: dict, key: str, default: float) -> float:
    v = meta.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError("its run_start says %s %r (a positive number is needed)" % (key, v))
    return float(v)


def _stride(meta: dict, hz: Optional[float]) -> int:
    period = _positive(meta, "period_s", LEGACY_PERIOD_S)
    if hz is None:
        return 1
    return max(1, min(1 << 20, int(round(1.0 / (hz * period)))))


def _new_run(f: Any, hz: Optional[float], log_hz: bool) -> RunLog:
    if not isinstance(f, dict):
        raise ValueError("a run_start without fields")
    n = f.get("n_points", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= _MAX_POINTS:
        raise ValueError("its run_start says n_points %r (0..%d)" % (n, _MAX_POINTS))
    rate = _positive(f, "log_hz", 10.0) if log_hz else hz
    return RunLog(f, n, _stride(f, rate))


def _chunk_records(chunk: Any) -> list:
    """The records of a chunk, decompressed within CHUNK_LIMIT (checked first)."""
    from mcap.stream_reader import breakup_chunk

    size = int(chunk.uncompressed_size)
    if size > CHUNK_LIMIT:
        raise ValueError("a chunk declares %d bytes uncompressed (at most %d are read)" % (size, CHUNK_LIMIT))
    src = io.BytesIO(chunk.data)
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().stream_reader(src).read(size + 1)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError("unknown chunk compression %r" % chunk.compression)
    if len(data) != size:
        raise ValueError("a chunk holds %s bytes, not the %d it declares" % (
            "more" if len(data) > size else len(data), size))
    return breakup_chunk(dataclasses.replace(chunk, compression="", data=data))


class _Damaged(Exception):
    """A complete record whose content is not what the recorder writes."""


class _Reading:
    """The state of one pass over a file's records."""

    def __init__(self, hz: Optional[float], log_hz: bool) -> None:
        self.hz, self.log_hz = hz, log_hz
        self.runs: List[RunLog] = []
        self.meta: Dict[str, dict] = {}
        self.topics: Dict[int, str] = {}
        self.complete = False

    def record(self, rec: Any) -> None:
        from mcap.records import Channel, Chunk, Footer, Message, Metadata

        if isinstance(rec, Chunk):
            for r in _chunk_records(rec):
                self.record(r)
        elif isinstance(rec, Channel):
            self.topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = self.topics.get(rec.channel_id, "")
            if topic in (S.ANALYSIS_TOPIC, S.EVENT_TOPIC):
                try:
                    self.message(topic, json.loads(rec.data))
                except Exception as e:  # noqa: BLE001 - anything in a hostile message: one line
                    raise _Damaged("a malformed message on %s at log time %d ns (%s)"
                                   % (topic, rec.log_time, _why(e))) from None
        elif isinstance(rec, Metadata):
            data = json.loads(rec.metadata.get("json", "{}"))
            if not isinstance(data, dict):
                raise ValueError("metadata %s is not an object" % rec.name)
            self.meta[rec.name] = data
        elif isinstance(rec, Footer):
            self.complete = True

    def message(self, topic: str, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise ValueError("a message on %s is not an object" % topic)
        if topic == S.ANALYSIS_TOPIC:
            if self.runs:  # rows before any run_start: not ours to interpret
                self.runs[-1].add(msg)
            return
        kind = msg["kind"]
        if kind == "run_start":
            self.runs.append(_new_run(msg["fields"], self.hz, self.log_hz))
        elif not self.runs:
            return
        elif kind == "run_end":
            self.runs[-1].summary, self.runs[-1].summary_event = msg["fields"], msg
        elif kind != "status":
            self.runs[-1].events.append(msg)


def read_recording(path: "str | os.PathLike", hz: Optional[float] = None, *, log_hz: bool = False) -> Recording:
    """Read ``path``. hz: keep every k-th row of each run (k = 1/(hz*period));
    log_hz: use each run's own ``log_hz`` (what the metrics decimate to)."""
    from mcap.stream_reader import StreamReader

    path = str(path)
    try:
        fh = open(path, "rb")
        size = os.fstat(fh.fileno()).st_size
    except OSError as e:
        raise RecordingError("cannot read %s (%s)" % (path, e.strerror or e)) from None
    if size == 0:
        fh.close()
        raise RecordingError("%s is empty (0 bytes): not an MCAP recording; record one with --record" % path)
    reading, cut = _Reading(hz, log_hz), ""
    with fh:
        try:
            for rec in StreamReader(fh, emit_chunks=True, record_size_limit=size).records:
                reading.record(rec)
        except _Damaged as e:
            raise RecordingError("%s has %s: not a recording cohaptics wrote, or damaged" % (path, e)) from None
        except Exception as e:  # noqa: BLE001 - a hostile file may raise anything: one line, or the note
            if not reading.runs:
                raise RecordingError("%s is not a cohaptics MCAP recording (%s)" % (path, _why(e))) from None
            cut = _why(e)
    runs = reading.runs
    for r in runs:
        r.finish()
    return Recording(path, runs, reading.meta, reading.complete and not cut, _note(path, runs, reading.complete, cut))


def _why(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return "%s: %s" % (type(e).__name__, text[:160]) if text else type(e).__name__


def _note(path: str, runs: List[RunLog], complete: bool, cut: str) -> str:
    notes = []
    if cut or not complete:
        last = runs[-1] if runs else None
        upto = last.columns["t"][-1, 0] if last is not None and len(last.columns["t"]) else math.nan
        notes.append("%s is cut short (%s): the writer did not finish it (killed or crashed); read up to the last "
                     "complete chunk, %d run(s), the last up to t=%.2f s" % (path, cut or "no footer", len(runs), upto))
    open_runs = [i for i, r in enumerate(runs) if r.summary is None]
    if open_runs and complete and not cut:
        notes.append("%s: run(s) %s have no end record (interrupted)" % (path, ", ".join(map(str, open_runs))))
    return "; ".join(notes)
