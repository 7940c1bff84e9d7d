"""The paper's metrics from recordings, with the simulator's own metric code.

A recording's runs become :class:`cohaptics.sim.runner.RunTrace` objects
holding every k-th step (k from the run's logging rate, 10 Hz), exactly the
samples ``RunTrace.log`` gives the metrics in the simulator; then
:func:`cohaptics.sim.metrics.experiment_metrics` and
:func:`cohaptics.sim.report.format_table` do the rest. The simulator itself
computes its metrics this way from its recording (run_experiment(record=)),
so a recorded run analysed later prints the same table byte for byte.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cohaptics.errors import CohapticsError
from cohaptics.record import schemas as S
from cohaptics.record.reader import Recording, RunLog, read_recording, restore

from .runner import RunTrace

__all__ = ["trace_from_run", "traces_from_recording", "Analysis", "analyze_recordings"]


def _ints(a: np.ndarray, dtype: Any) -> np.ndarray:
    """Integer codes of a float column (NaN, e.g. no device: 0)."""
    return np.nan_to_num(a, nan=0.0).astype(dtype)


def trace_from_run(run: RunLog) -> Any:
    """The RunTrace of a recorded run (its stride's steps only)."""
    m, s, c = run.meta, restore(run.summary or {}), run.columns
    col = run.col
    return RunTrace(str(m.get("experiment", "live")), str(m.get("condition", "")), int(m.get("seed", 0)),
                    col("t").copy(), c["tcp"].copy(), c["hand"].copy(), col("d").copy(),
                    _ints(col("branch"), np.int8), _ints(col("label"), np.int8), col("sp_pos_mm").copy(),
                    col("sp_depth_mm").copy(), _ints(col("sp_slot"), np.int16), col("r_pos_mm").copy(),
                    col("r_depth_mm").copy(), col("r_m1").copy(), col("r_m2").copy(),
                    task_time=float(s.get("task_time", math.nan)), completed=bool(s.get("completed", True)),
                    wall_s=float(s.get("wall_s", 0.0)), device=str(s.get("device", m.get("device", ""))),
                    frames_sent=int(s.get("frames_sent", 0)), device_errors=int(s.get("device_errors", 0)),
                    info=dict(s.get("info", {})), haptics_lost_steps=int(s.get("haptics_lost_steps", 0)),
                    stride=run.stride, steps=int(s.get("steps", run.steps)))


def traces_from_recording(rec: Recording) -> Dict[Tuple[str, int], Any]:
    """(condition, seed) -> RunTrace of every run in the recording."""
    return {(t.condition, t.seed): t for t in (trace_from_run(r) for r in rec.runs)}


@dataclass
class Analysis:
    """What analyze found: the experiment number, the metrics (as the
    simulator builds them), the first seed's traces per condition, the
    scenario values the metrics used, and notes on the files."""

    number: int
    metrics: dict
    first: dict
    scenario: Any
    notes: List[str]


def _scenario(meta: dict) -> Any:
    """The scenario values the metrics read, from a run_start event."""
    return SimpleNamespace(apf=SimpleNamespace(d_at=float(meta.get("d_at", 0.30)), d_act=float(meta.get("d_act", 0.10))),
                           render=SimpleNamespace(window_far=float(meta.get("window_far", 0.40))),
                           log_hz=float(meta.get("log_hz", 10.0)))


def _number(runs: Sequence[RunLog]) -> int:
    exps = {str(r.meta.get("experiment", "live")) for r in runs}
    if exps <= {"exp3", "live"}:
        return 3
    if exps == {"exp2"}:
        return 2
    raise CohapticsError("cannot analyse recordings of %s together: give runs of one experiment"
                         % ", ".join(sorted(exps)))


def analyze_recordings(paths: Sequence["str | os.PathLike"], baseline: "str | os.PathLike | None" = None) -> Analysis:
    """The paper's metrics over the runs in ``paths``; ``baseline``: a
    recording of the task without any worker (its path is the reference
    of the extra path), else a no-worker run inside ``paths``."""
    from .metrics import experiment_metrics

    recs = [read_recording(p, log_hz=True) for p in paths]
    base = read_recording(baseline, log_hz=True) if baseline is not None else None
    notes = [r.note for r in recs + ([base] if base else []) if r.note]
    runs = [r for rec in recs for r in rec.runs]
    if not runs:
        raise CohapticsError("no runs in %s: record one with --record" % ", ".join(map(str, paths)))
    number = _number(runs)
    traces: Dict[Tuple[str, int], Any] = {}
    for rec in recs:
        for tr in (trace_from_run(r) for r in rec.runs):
            while (tr.condition, tr.seed) in traces:  # live runs all say seed 0: number them per condition
                tr.seed += 1
            traces[(tr.condition, tr.seed)] = tr
    conds = ("without", "with") if number == 3 else ("static", "with")
    seeds = sorted({s for c, s in traces if c in conds})
    missing = [("%s seed %d" % (c, s)) for s in seeds for c in conds if (c, s) not in traces]
    if missing or not seeds:
        raise CohapticsError("the recordings lack the run(s) %s: give a run of each condition (%s) per seed"
                             % (", ".join(missing) or "with a worker", " and ".join(conds)))
    none = [t for (c, _), t in traces.items() if c == "none"]
    if base is not None:
        none = [trace_from_run(r) for r in base.runs] or none
    if not none:
        raise CohapticsError("no run without a worker: record one and pass it as --baseline NO_WORKER.mcap")
    traces[("none", seeds[0])] = none[0]
    m = experiment_metrics(number, traces, seeds, _scenario(runs[0].meta))
    info = recs[0].metadata.get(S.META_NAME, {})
    m["emulator"] = info.get("emulator", "in-process")
    live = [r.meta for r in runs + (base.runs if base else []) if r.meta.get("experiment") == "live"]
    if live:
        m["recorded_live"] = True
        m["emulator"] = "robot %s, mocap %s, device %s" % tuple(
            "/".join(sorted({str(x.get(k)) for x in live})) for k in ("robot", "mocap", "device"))
    if info.get("timing") and len(recs) == 1 and base is None:
        m["timing"] = restore(info["timing"])  # the run's own timing line, so the table is the printed one
    first = {c: t for (c, s), t in traces.items() if s == seeds[0]}
    return Analysis(number, m, first, _scenario(runs[0].meta), notes)
