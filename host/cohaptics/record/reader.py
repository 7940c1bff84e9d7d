"""Reads a recording back: runs, their columns (optionally decimated) and
events, and whether the file was cut short.

A file the writer finished ends with the MCAP footer. One that was killed
(kill -9, a crash, power) ends inside or after its last flushed chunk: the
reader keeps every complete chunk and says so in :attr:`Recording.note`. A
run without its run_end event was interrupted (Ctrl-C); that is noted too.
"""

from __future__ import annotations

import base64
import json
import math
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from cohaptics.errors import CohapticsError

from . import schemas as S

__all__ = ["RunLog", "Recording", "read_recording", "RecordingError"]

# A run whose run_start has no period_s was written before runs stated
# their period, when every loop ran at 100 Hz: a fact about those files,
# not the host's rate (cohaptics.timing), which every new run records.
LEGACY_PERIOD_S = 0.01


class RecordingError(CohapticsError):
    """Not a cohaptics recording, or unreadable (one line)."""


@dataclass
class RunLog:
    """One run of a recording. ``columns``: field -> (rows, width) array,
    every ``stride``-th row of the run (rows 0, stride, 2 stride ...);
    ``steps``: rows recorded in all; ``summary``: the run_end fields (None:
    interrupted or cut short)."""

    meta: dict
    n_points: int
    stride: int
    steps: int = 0
    columns: Dict[str, np.ndarray] = field(default_factory=dict)
    events: List[dict] = field(default_factory=list)
    summary: Optional[dict] = None
    _parts: Dict[str, list] = field(default_factory=dict, repr=False)
    _seen: Dict[str, int] = field(default_factory=dict, repr=False)

    def add(self, topic: str, msg: dict) -> None:
        n = int(msg["n"])
        start = self._seen.get(topic, 0)
        self._seen[topic] = start + n
        first = (-start) % self.stride  # the first row of this batch on the run's stride grid
        names = ("t", "wall") + S.CHANNELS[topic][2]
        if topic == "/robot/joints":  # one channel counts the run's rows
            self.steps += n
        spec = {nm: w for nm, w, _ in S.ROW}
        for nm in names:
            if topic != "/robot/joints" and nm in ("t", "wall"):
                continue
            a = np.frombuffer(base64.b64decode(msg[nm]), dtype="<f8").reshape(S.width(spec[nm], self.n_points), n).T
            self._parts.setdefault(nm, []).append(a[first::self.stride].copy())

    def finish(self) -> None:
        spec = {nm: w for nm, w, _ in S.ROW}
        for nm, w, _ in S.ROW:
            parts = self._parts.pop(nm, [])
            self.columns[nm] = (np.concatenate(parts) if parts
                                else np.zeros((0, S.width(spec[nm], self.n_points))))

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


def _stride(meta: dict, hz: Optional[float]) -> int:
    if hz is None:
        return 1
    period = float(meta.get("period_s", LEGACY_PERIOD_S))
    return max(1, int(round(1.0 / (hz * period))))


def read_recording(path: "str | os.PathLike", hz: Optional[float] = None, *, log_hz: bool = False) -> Recording:
    """Read ``path``. hz: keep every k-th row of each run (k = 1/(hz*period));
    log_hz: use each run's own ``log_hz`` (what the metrics decimate to)."""
    from cohaptics.extras import require

    require("mcap", "record", "reading recordings")
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = str(path)
    try:
        fh = open(path, "rb")
    except OSError as e:
        raise RecordingError("cannot read %s (%s)" % (path, e.strerror or e)) from None
    runs: List[RunLog] = []
    meta: Dict[str, dict] = {}
    topics: Dict[int, str] = {}
    complete, cut = False, ""
    with fh:
        try:
            for rec in StreamReader(fh, record_size_limit=1 << 30).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    _message(runs, topics.get(rec.channel_id, ""), json.loads(rec.data), hz, log_hz)
                elif isinstance(rec, Metadata):
                    meta[rec.name] = json.loads(rec.metadata.get("json", "{}"))
                elif isinstance(rec, Footer):
                    complete = True
        except (McapError, ValueError, EOFError, KeyError) as e:  # cut short, or not ours
            if not runs and not topics:
                raise RecordingError("%s is not a cohaptics MCAP recording (%s)" % (path, e)) from None
            cut = type(e).__name__
    for r in runs:
        r.finish()
    return Recording(path, runs, meta, complete, _note(path, runs, complete, cut))


def _message(runs: List[RunLog], topic: str, msg: dict, hz: Optional[float], log_hz: bool) -> None:
    if topic == S.RUN_TOPIC:
        f = msg["fields"]
        if msg["kind"] == "run_start":
            runs.append(RunLog(f, int(f.get("n_points", 1)), _stride(f, f.get("log_hz") if log_hz else hz)))
        elif runs:
            runs[-1].summary = f
    elif not runs:
        return  # data before any run_start: not ours to interpret
    elif topic in S.CHANNELS:
        runs[-1].add(topic, msg)
    elif topic in (S.EVENT_TOPIC, S.STATUS_TOPIC):
        runs[-1].events.append(msg)


def _note(path: str, runs: List[RunLog], complete: bool, cut: str) -> str:
    notes = []
    if not complete:
        last = runs[-1] if runs else None
        upto = last.columns["t"][-1, 0] if last is not None and len(last.columns["t"]) else math.nan
        notes.append("%s is cut short (%s): the writer did not finish it (killed or crashed); read up to the last "
                     "flushed chunk, %d run(s), the last up to t=%.2f s" % (path, cut or "no footer", len(runs), upto))
    open_runs = [i for i, r in enumerate(runs) if r.summary is None]
    if open_runs and complete:
        notes.append("%s: run(s) %s have no end record (interrupted)" % (path, ", ".join(map(str, open_runs))))
    return "; ".join(notes)
