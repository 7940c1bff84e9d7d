"""The MCAP recorder: a telemetry Sink that streams to disk on its own thread.

The loop's side (:meth:`McapRecorder.cycle`, :meth:`add_row`, :meth:`event`)
only appends a row or queues a record and returns: it never waits for the
disk. Every BATCH rows (1 s at 100 Hz) go to a bounded queue; the writer
thread encodes them (schemas.py), adds one message per channel and flushes
the chunk, so a crash or a kill loses at most the batches not yet flushed,
and the reader says the file was cut short. If the disk falls behind and
the queue is full, a batch is dropped and counted (``dropped_batches``,
reported in the run's end event and by close()): memory stays bounded and
the loop is never blocked. A writer failure (disk full) is raised at the
loop's next call, so :class:`cohaptics.telemetry.Telemetry` drops the sink
with a warning.
"""

from __future__ import annotations

import base64
import json
import math
import os
import queue
import threading
import time
from itertools import chain
from typing import Any, Dict, List, Optional

import numpy as np

from cohaptics.errors import CohapticsError
from cohaptics.telemetry import Cycle, Event

from . import schemas as S

__all__ = ["McapRecorder", "RecorderError", "cycle_row"]



class RecorderError(CohapticsError):
    """The recording cannot be written (one line: what and where)."""


def _pad(values: Any, n: int) -> List[float]:
    """``n`` floats from ``values`` (NaN-padded, cut to n)."""
    flat = [] if values is None else np.asarray(values, dtype=float).ravel().tolist()
    return (flat + [math.nan] * n)[:n]


def cycle_row(c: Cycle, n_points: int) -> tuple:
    """The flat :data:`schemas.ROW` of a telemetry Cycle (P = ``n_points``)."""
    from cohaptics.control.apf import BRANCH_CODES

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


def _jsonable(x: Any) -> Any:
    """JSON for event fields: numpy to plain, non-finite floats to strings."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else repr(v)
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    if hasattr(x, "value") and isinstance(getattr(x, "value"), str):
        return x.value
    return x if isinstance(x, (str, int, bool, type(None))) else str(x)


class McapRecorder:
    """Records telemetry (Cycles and Events) into one MCAP file ``path``.

    A file holds one or more runs, each opened by :meth:`begin_run` (its
    run_start event) and closed by :meth:`end_run`. ``sim_clock``: log times
    of successive runs continue one simulated clock (each run's ``t``
    restarts at 0), so log_time stays monotonic over the file."""

    def __init__(self, path: "str | os.PathLike", *, batch: int = S.BATCH, max_pending: int = 64,
                 compression: str = "lz4") -> None:
        from cohaptics.extras import require

        require("mcap", "record", "recording (--record)")
        from mcap.writer import CompressionType, Writer

        self.path = str(path)
        try:
            self._fh = open(self.path, "wb")
        except OSError as e:
            raise RecorderError("cannot write the recording %s (%s): pick another path"
                                % (self.path, e.strerror or e)) from None
        # lz4 by default: the mcap writer makes a new zstd context for every
        # chunk, which costs the loop more than the 25 % smaller file is worth.
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(self._fh, compression=comp, chunk_size=8 << 20)
        self._w.start(profile=S.FORMAT, library="cohaptics")
        self._chan = self._register()
        self.batch = int(batch)
        self.rows: List[tuple] = []
        self.n_points = 1
        self.dropped_batches = 0
        self.batches = 0
        self._offset = 0.0
        self._clock_end: Optional[float] = None
        self._sim_clock = False
        self._q: "queue.Queue[Any]" = queue.Queue(max_pending)
        self._error: Optional[BaseException] = None
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name="cohaptics-mcap-writer", daemon=True)
        self._thread.start()

    def _register(self) -> Dict[str, int]:
        chan = {}
        for topic in S.CHANNELS:
            sid = self._w.register_schema(S.CHANNELS[topic][0], S.SCHEMA_ENCODING, S.batch_schema(topic))
            chan[topic] = self._w.register_channel(topic, S.MESSAGE_ENCODING, sid)
        for topic in (S.STATUS_TOPIC, S.EVENT_TOPIC, S.RUN_TOPIC):
            sid = self._w.register_schema("Event" + topic.replace("/", "_"), S.SCHEMA_ENCODING, S.event_schema(topic))
            chan[topic] = self._w.register_channel(topic, S.MESSAGE_ENCODING, sid)
        return chan

    # --- the loop's side: quick, never waits for the disk -------------------------

    def begin_run(self, fields: dict, *, n_points: int, t: float = 0.0, wall: Optional[float] = None,
                  sim_clock: bool = False) -> None:
        """Open a run: its run_start event holds ``fields`` (what it is) and
        ``n_points`` (P, the tracked points per row)."""
        self.flush_rows()
        if sim_clock and self._clock_end is not None:
            self._offset = self._clock_end + 0.01 - float(t)
        fields = dict(fields, n_points=int(n_points), sim_clock=bool(sim_clock))
        self.event(Event(float(t), time.time() if wall is None else wall, "run_start", fields))

    def add_row(self, row: tuple) -> None:
        """Append one :data:`schemas.ROW` (the simulator's fast path)."""
        rows = self.rows
        rows.append(row)
        if len(rows) >= self.batch:
            self.flush_rows()

    def cycle(self, c: Cycle) -> None:
        self.add_row(cycle_row(c, self.n_points))

    def event(self, e: Event) -> None:
        """Queue an event. A run_start event opens a run (its ``n_points``
        field, default 1, sets the row layout), as :meth:`begin_run` does."""
        self.flush_rows()  # keep the order: rows before the event, then the event
        if e.kind == "run_start":
            self.n_points = int(e.fields.get("n_points", 1))
        topic = {"status": S.STATUS_TOPIC, "run_start": S.RUN_TOPIC, "run_end": S.RUN_TOPIC}.get(e.kind, S.EVENT_TOPIC)
        self._put(("event", topic, self._offset + e.t, {"t": e.t, "wall": e.wall, "kind": e.kind,
                                                         "fields": _jsonable(e.fields)}))

    def end_run(self, fields: dict, t: float, wall: Optional[float] = None) -> None:
        """Close the run with its summary (run_end event)."""
        self.event(Event(float(t), time.time() if wall is None else wall, "run_end",
                         dict(fields, dropped_batches=self.dropped_batches)))

    def metadata(self, name: str, data: dict) -> None:
        """An MCAP metadata record (strings), e.g. the experiment's timing."""
        self.flush_rows()
        self._put(("meta", name, {"json": json.dumps(_jsonable(data), sort_keys=True)}))

    def flush_rows(self) -> None:
        if self.rows:
            rows, self.rows = self.rows, []
            self._put(("rows", rows, self._offset, self.n_points), drop_ok=True)

    def _put(self, item: tuple, drop_ok: bool = False) -> None:
        if self._error is not None:  # sticky: every later call, and close(), says so too
            raise RecorderError("the recording %s failed (%s)" % (self.path, self._error))
        if self._closed:
            raise RecorderError("the recording %s is closed" % self.path)
        try:
            self._q.put_nowait(item)
        except queue.Full:
            if not drop_ok:  # events are rare and small: wait for room rather than lose one
                self._q.put(item)
            else:
                self.dropped_batches += 1
        if item[0] == "rows":
            self._clock_end = item[2] + item[1][-1][0]

    # --- the writer thread -------------------------------------------------------------

    def _drain(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self._error is not None:
                continue  # failed: drain so the loop never blocks on a full queue
            try:
                self._write(item)
            except Exception as exc:  # noqa: BLE001 - reported on the loop's next call
                self._error = exc

    def _write(self, item: tuple) -> None:
        kind = item[0]
        if kind == "rows":
            self._write_rows(item[1], item[2], item[3])
        elif kind == "event":
            _, topic, log_t, msg = item
            ns = int(round(log_t * 1e9))
            self._w.add_message(self._chan[topic], ns, json.dumps(msg).encode(), ns)
            if msg["kind"] in ("run_start", "run_end"):
                self._w.flush()
        else:
            self._w.add_metadata(item[1], item[2])
        self.batches += 1

    def _write_rows(self, rows: List[tuple], offset: float, n_points: int) -> None:
        at = S.offsets(n_points)
        n, width = len(rows), sum(w for _, w in at.values())
        if any(len(r) != width for r in rows):
            raise RecorderError("a row does not fit the %d-point layout of %d values" % (n_points, width))
        # Column-major: each field's (width, n) block is one contiguous run of
        # bytes, encoded straight from a memoryview with no copy per field.
        cols = np.fromiter(chain.from_iterable(rows), "<f8", n * width).reshape(n, width).T.copy()
        mv = memoryview(cols).cast("B")
        step = 8 * n

        def b64(field: str) -> str:
            first, w = at[field]
            return base64.b64encode(mv[first * step:(first + w) * step]).decode("ascii")

        ns = max(0, int(round((offset + float(cols[0, 0])) * 1e9)))
        head = '{"n": %d, "t": "%s", "wall": "%s"' % (n, b64("t"), b64("wall"))
        for topic, (_, _, fields) in S.CHANNELS.items():
            # base64 needs no JSON escaping: the message is assembled, not dumped
            body = "".join(', "%s": "%s"' % (f, b64(f)) for f in fields)
            self._w.add_message(self._chan[topic], ns, (head + body + "}").encode("ascii"), ns)
        self._w.flush()  # one chunk per batch: a crash loses at most what is still queued

    def close(self) -> None:
        """Write what is queued, the summary and the footer; close the file.
        Raises RecorderError if the writer failed."""
        if self._closed:
            return
        try:
            self.flush_rows()
        finally:
            self._closed = True
            self._q.put(None)
            self._thread.join()
        err = self._error
        try:
            if err is None:
                self._w.finish()
        finally:
            self._fh.close()
        if err is not None:
            raise RecorderError("the recording %s failed (%s)" % (self.path, err))


def merge_parts(parts: List[str], path: str, metadata: Optional[Dict[str, dict]] = None) -> None:
    """Concatenate the part files of parallel runs into one recording at
    ``path`` (in order; log times shifted so one simulated clock runs on),
    add ``metadata`` and delete the parts. Streams: one chunk at a time."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as out:
        w = Writer(out, chunk_size=8 << 20, compression=CompressionType.LZ4)
        w.start(profile=S.FORMAT, library="cohaptics")
        chan: Dict[str, int] = {}
        cursor = 0  # ns: where the next part's clock starts
        for part in parts:
            local: Dict[int, int] = {}
            schemas: Dict[int, Schema] = {}
            first = last = None
            with open(part, "rb") as fh:
                for rec in StreamReader(fh).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        if rec.topic not in chan:
                            sc = schemas[rec.schema_id]
                            chan[rec.topic] = w.register_channel(rec.topic, rec.message_encoding,
                                                                 w.register_schema(sc.name, sc.encoding, sc.data))
                        local[rec.id] = chan[rec.topic]
                    elif isinstance(rec, Message):
                        first = rec.log_time if first is None else first
                        ns = cursor + rec.log_time - first
                        last = ns if last is None else max(last, ns)
                        w.add_message(local[rec.channel_id], ns, rec.data, ns)
            w.flush()
            cursor = (last if last is not None else cursor) + 10_000_000
        for name, data in (metadata or {}).items():
            w.add_metadata(name, {"json": json.dumps(_jsonable(data), sort_keys=True)})
        w.finish()
    for part in parts:
        os.remove(part)
