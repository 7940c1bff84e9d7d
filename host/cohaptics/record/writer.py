"""The MCAP recorder: a telemetry Sink that streams to disk on its own thread.

What it writes (:mod:`.schemas`): the live view's channels, one message
per row at its log time, through the live view's own logging path
(:class:`cohaptics.liveview.channels.LiveChannels` on a foxglove
``Context`` whose sink is foxglove-sdk's MCAP writer), and the compact
``/cohaptics/analysis`` channel that ``cohaptics analyze`` reads.

The loop's side (:meth:`McapRecorder.cycle`, :meth:`add_row`, :meth:`event`)
only appends a row or an event to the open batch and returns: it never
waits for the disk. Every BATCH rows (1 s at 100 Hz) the batch goes to a
bounded queue; the writer thread logs its messages. The MCAP writer chunks
by size (``chunk_size``, lz4): memory holds one open chunk and one index
entry per chunk written, so it stays flat, and a kill loses at most the
open chunk and the queue; the reader says the file was cut short. A run's
end flushes its chunk. If the disk falls behind and the queue is full, a
batch is dropped and counted (``dropped_batches``, in the run's end event).
A writer failure (disk full) is raised at the loop's next call, so
:class:`cohaptics.telemetry.Telemetry` drops the sink with a warning.

Times: each run has its own time range. A live run's log times are the
wall clock (the run's start on ``time.time()`` plus the loop's monotonic
time since); a simulated run (``sim_clock``) continues one simulated clock
from the previous run's end, so runs of one file never overlap.
"""

from __future__ import annotations

import base64
import json
import os
import queue
import threading
import time
from itertools import chain
from typing import Any, Dict, List, Optional

import numpy as np

from cohaptics.errors import CohapticsError
from cohaptics.liveview.channels import cycle_row
from cohaptics.telemetry import Cycle, Event

from . import schemas as S

__all__ = ["McapRecorder", "RecorderError", "merge_parts", "remove_parts", "SCENE_HZ", "CHUNK_SIZE"]

SCENE_HZ = 10.0  # the recorded scene's rate (the live view draws 30 Hz); transforms and plots: every row
CHUNK_SIZE = 256 << 10  # bytes before compression: ~2 s of a 100 Hz run


class RecorderError(CohapticsError):
    """The recording cannot be written (one line: what and where)."""


class _Batch:
    """Rows and events in loop order, and what they are logged with."""

    __slots__ = ("items", "rows", "offset", "n_points")

    def __init__(self, offset: float, n_points: int) -> None:
        self.items: List[Any] = []  # rows (tuples), (row, texts) pairs and Events, in order
        self.rows = 0
        self.offset, self.n_points = offset, n_points


class McapRecorder:
    """Records telemetry (Cycles and Events) into one MCAP file ``path``.

    A file holds one or more runs, each opened by :meth:`begin_run` (its
    run_start event) and closed by :meth:`end_run`. ``kinematics``: the
    robot drawn in the scene (default the UR10 model); ``views``: False
    writes the analysis channel and the events only (the parts of parallel
    runs, which :func:`merge_parts` turns into a full recording)."""

    def __init__(self, path: "str | os.PathLike", *, batch: int = S.BATCH, max_pending: int = 64,
                 kinematics: Any = None, scene_hz: float = SCENE_HZ, views: bool = True,
                 chunk_size: int = CHUNK_SIZE) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self.path = str(path)
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=int(chunk_size), profile=S.FORMAT,
                                compression_threads=0)
        try:
            self._w = foxglove.open_mcap(self.path, allow_overwrite=True, context=self._ctx, writer_options=opts)
        except Exception as e:  # noqa: BLE001 - the SDK reports a bad path as its own error type
            raise RecorderError("cannot write the recording %s (%s): pick another path"
                                % (self.path, str(e).splitlines()[0] if str(e) else type(e).__name__)) from None
        self._analysis = foxglove.Channel(S.ANALYSIS_TOPIC, message_encoding="json", context=self._ctx,
                                          schema=foxglove.Schema(name=S.ANALYSIS_SCHEMA_NAME, encoding="jsonschema",
                                                                 data=S.analysis_schema())).base
        self.channels = self._views(kinematics, scene_hz, views)
        self.batch = int(batch)
        self.n_points = 1
        self.dropped_batches = 0
        self.batches = 0
        self._sim_clock = False
        self._clock_end: Optional[float] = None  # log time (s) of the last row queued
        self._open = _Batch(0.0, 1)
        self.rows = self._open.items  # the open batch (the simulator appends to it through add_row)
        self._q: "queue.Queue[Any]" = queue.Queue(max_pending)
        self._error: Optional[BaseException] = None
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name="cohaptics-mcap-writer", daemon=True)
        self._thread.start()

    def _views(self, kinematics: Any, scene_hz: float, views: bool) -> Any:
        from cohaptics.control import APFConfig
        from cohaptics.liveview.channels import LiveChannels
        from cohaptics.robot.kinematics import Kinematics

        apf = APFConfig()
        self._rows_too = views  # without: the events still go through the live view's channel
        return LiveChannels(self._ctx, kinematics if kinematics is not None else Kinematics(),
                            zones=(apf.d_at, apf.d_act), scene_hz=scene_hz)

    # --- the loop's side: quick, never waits for the disk -------------------------

    def begin_run(self, fields: dict, *, n_points: int, t: float = 0.0, wall: Optional[float] = None,
                  sim_clock: bool = False) -> None:
        """Open a run: its run_start event holds ``fields`` (what it is) and
        ``n_points`` (P, the tracked points per row)."""
        fields = dict(fields, n_points=int(n_points), sim_clock=bool(sim_clock))
        self.event(Event(float(t), time.time() if wall is None else wall, "run_start", fields))

    def add_row(self, row: tuple) -> None:
        """Append one :data:`schemas.ROW` (the simulator's fast path)."""
        b = self._open
        b.items.append(row)
        b.rows += 1
        if b.rows >= self.batch:
            self.flush_rows()

    def cycle(self, c: Cycle) -> None:
        b = self._open
        b.items.append((cycle_row(c, self.n_points), (c.tracker_reason, c.extra.get("cue_health"))))
        b.rows += 1
        if b.rows >= self.batch:
            self.flush_rows()

    def event(self, e: Event) -> None:
        """Record an event in loop order. A run_start event opens a run (its
        ``n_points`` field, default 1, sets the row layout), as
        :meth:`begin_run` does."""
        if e.kind == "run_start":
            self.flush_rows()
            f = e.fields
            self.n_points = int(f.get("n_points", 1))
            self._sim_clock = bool(f.get("sim_clock", False))
            if self._sim_clock:  # continue one simulated clock from the last run's end
                offset = 0.0 if self._clock_end is None else self._clock_end + 0.01 - float(e.t)
            else:  # the wall clock at this instant, then the loop's monotonic time since
                offset = float(e.wall) - float(e.t)
            self._open = _Batch(offset, self.n_points)
            self.rows = self._open.items
        self._open.items.append(e)
        if e.kind in ("run_start", "run_end"):
            self.flush_rows()
            end = self._open.offset + float(e.t)
            self._clock_end = end if self._clock_end is None else max(self._clock_end, end)

    def end_run(self, fields: dict, t: float, wall: Optional[float] = None) -> None:
        """Close the run with its summary (run_end event)."""
        self.event(Event(float(t), time.time() if wall is None else wall, "run_end",
                         dict(fields, dropped_batches=self.dropped_batches)))

    def metadata(self, name: str, data: dict) -> None:
        """An MCAP metadata record (strings), e.g. the experiment's timing."""
        from cohaptics.liveview.channels import jsonable

        self.flush_rows()
        self._put(("meta", name, {"json": json.dumps(jsonable(data), sort_keys=True)}))

    def flush_rows(self) -> None:
        b = self._open
        if b.items:
            self._open = _Batch(b.offset, b.n_points)
            self.rows = self._open.items
            self._put(b, drop_ok=not any(isinstance(x, Event) for x in b.items))
            last = next((x for x in reversed(b.items) if not isinstance(x, Event)), None)
            if last is not None:
                row = last[0] if isinstance(last[0], tuple) else last
                self._clock_end = b.offset + row[0]

    def _put(self, item: Any, drop_ok: bool = False) -> None:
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

    def _write(self, item: Any) -> None:
        if isinstance(item, _Batch):
            self._write_batch(item)
        else:
            self._w.write_metadata(item[1], item[2])
        self.batches += 1

    def _write_batch(self, b: _Batch) -> None:
        """The views row by row, events in their place between the rows (a
        STATUS shows in the device messages after it); then the batch's rows
        as one analysis message."""
        rows: List[tuple] = []
        texts: List[Any] = []
        start = 0  # first row not yet logged on the views
        ch, off = self.channels, b.offset
        width = sum(w for _, w in S.offsets(b.n_points).values())
        for x in b.items:
            if not isinstance(x, Event) and len(x[0] if isinstance(x[0], tuple) else x) != width:
                raise RecorderError("a row does not fit the %d-point layout of %d values" % (b.n_points, width))
            if isinstance(x, Event):
                self._log_views(rows[start:], texts[start:], b)
                start = len(rows)
                if x.kind == "run_start":
                    ch.set_thresholds(x.fields)
                ch.log_event(x, _ns(off + x.t))
                if x.kind == "run_end":
                    self._w.flush()  # the run's end is on disk
            elif isinstance(x[0], tuple):  # a cycle's (row, texts)
                rows.append(x[0])
                texts.append(x[1])
            else:
                rows.append(x)
                texts.append(None)
        self._log_views(rows[start:], texts[start:], b)
        if rows:
            self._write_analysis(rows, b)

    def _log_views(self, rows: List[tuple], texts: List[Any], b: _Batch) -> None:
        if rows and self._rows_too:
            self.channels.log_rows(rows, b.n_points, [_ns(b.offset + r[0]) for r in rows], texts)

    def _write_analysis(self, rows: List[tuple], b: _Batch) -> None:
        at = S.offsets(b.n_points)
        n, width = len(rows), sum(w for _, w in at.values())
        # Column-major: each field's (width, n) block is one contiguous run of
        # bytes, encoded straight from a memoryview with no copy per field.
        cols = np.fromiter(chain.from_iterable(rows), "<f8", n * width).reshape(n, width).T.copy()
        mv = memoryview(cols).cast("B")
        step = 8 * n
        body = ", ".join('"%s": "%s"' % (f, base64.b64encode(mv[first * step:(first + w) * step]).decode("ascii"))
                         for f, (first, w) in at.items())
        self._analysis.log(('{"n": %d, %s}' % (n, body)).encode("ascii"), _ns(b.offset + rows[0][0]))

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
            self._w.close()
        except Exception as e:  # noqa: BLE001 - the SDK's own error type
            err = err or e
        if err is not None:
            raise RecorderError("the recording %s failed (%s)" % (self.path, err))


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def merge_parts(parts: List[str], path: str, metadata: Optional[Dict[str, dict]] = None) -> None:
    """The parts of parallel runs (analysis rows and events only) as one
    full recording at ``path``: every run replayed in order through a
    recorder, so the live view's channels are written once, each run on
    one simulated clock after the last; ``metadata`` added, parts deleted."""
    from .reader import read_recording

    rec = McapRecorder(path)
    try:
        for part in parts:
            for run in read_recording(part).runs:
                _replay(rec, run)
        for name, data in (metadata or {}).items():
            rec.metadata(name, data)
    finally:
        rec.close()
    for part in parts:
        os.remove(part)


def remove_parts(parts: List[str]) -> None:
    """Delete the part files of parallel runs that were interrupted (the
    experiment printed no table, so it leaves no recording); say so on stderr."""
    import sys

    gone = [p for p in parts if os.path.exists(p)]
    for p in gone:
        os.remove(p)
    if gone:
        print("recording: the run was interrupted; removed its %d unfinished part file(s) %s" % (
            len(gone), ", ".join(os.path.basename(p) for p in gone)), file=sys.stderr)


def _replay(rec: McapRecorder, run: Any) -> None:
    """One run read back (every row) into ``rec``, rows and events in loop order."""
    from .reader import restore

    meta = dict(run.meta)
    rec.begin_run(meta, n_points=run.n_points, t=float(meta.get("t0", 0.0)), sim_clock=True)
    at = S.offsets(run.n_points)
    table = np.concatenate([run.columns[f] for f in at], axis=1) if run.steps else np.zeros((0, 0))
    events = sorted(run.events, key=lambda m: m["t"])
    k = 0
    for row in table.tolist():
        while k < len(events) and events[k]["t"] <= row[0]:
            rec.event(Event(events[k]["t"], events[k]["wall"], events[k]["kind"], restore(events[k]["fields"])))
            k += 1
        rec.add_row(tuple(row))
    for e in events[k:]:
        rec.event(Event(e["t"], e["wall"], e["kind"], restore(e["fields"])))
    if run.summary is not None:
        s = run.summary_event
        rec.event(Event(s["t"], s["wall"], "run_end", restore(s["fields"])))
