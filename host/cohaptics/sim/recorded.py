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

from .runner import trace_from_run

__all__ = ["traces_from_recording", "Analysis", "analyze_recordings"]


def traces_from_recording(rec: Recording) -> Dict[Tuple[str, int], Any]:
    """(condition, seed) -> RunTrace of every run in the recording."""
    return {(t.condition, t.seed): t for t in (trace_from_run(r) for r in rec.runs)}


@dataclass
class Analysis:
    """What analyze found: the experiment number, the metrics (as the
    simulator builds them), the first seed's traces per condition, the
    scenario values the metrics used, notes on the files, and ``recorded``:
    a line naming real (not simulated) runs, "" for simulations."""

    number: int
    metrics: dict
    first: dict
    scenario: Any
    notes: List[str]
    recorded: str = ""


def _scenario(meta: dict, ranges: Sequence[float] = ()) -> Any:
    """The scenario values the metrics read, from a run_start event."""
    return SimpleNamespace(apf=SimpleNamespace(d_at=float(meta.get("d_at", 0.30)), d_act=float(meta.get("d_act", 0.10))),
                           render=SimpleNamespace(window_far=float(meta.get("window_far", 0.40))),
                           log_hz=float(meta.get("log_hz", 10.0)), ranges=tuple(ranges),
                           duration=float(meta.get("duration", math.nan)))


_NUMBERS = {"exp1": 1, "exp2": 2, "exp3": 3, "live": 3}  # what each run says it is -> the experiment analysed
_CONDITIONS = {3: ("without", "with"), 2: ("static", "with")}


def _number(runs: Sequence[RunLog]) -> int:
    exps = {str(r.meta.get("experiment", "live")) for r in runs}
    numbers = {_NUMBERS.get(e) for e in exps}
    if len(numbers) != 1 or None in numbers:
        raise CohapticsError("cannot analyse recordings of %s together: give runs of one experiment (exp1, exp2, or "
                             "exp3 and real runs)" % ", ".join(sorted(exps)))
    return numbers.pop()


def _keyed(recs: Sequence[Recording], number: int) -> Dict[Tuple[Any, int], Any]:
    """(condition, seed) -> trace (experiment 1: (d_SR, seed)); real runs all
    say seed 0, so they are numbered per condition."""
    traces: Dict[Tuple[Any, int], Any] = {}
    for rec in recs:
        for run in rec.runs:
            tr = trace_from_run(run)
            cond = float(run.meta.get("d_sr", math.nan)) if number == 1 else tr.condition
            while (cond, tr.seed) in traces:
                tr.seed += 1
            traces[(cond, tr.seed)] = tr
    return traces


def _seeds(traces: dict, conds: Sequence[Any]) -> List[int]:
    seeds = sorted({s for c, s in traces if c in conds})
    missing = [("%s seed %d" % (c, s)) for s in seeds for c in conds if (c, s) not in traces]
    if missing or not seeds:
        raise CohapticsError("the recordings lack the run(s) %s: give a run of each condition (%s) per seed"
                             % (", ".join(missing) or "with a worker", " and ".join(map(str, conds))))
    return seeds


def _baseline(traces: dict, base: Optional[Recording], notes: List[str]) -> Any:
    """The no-worker trace; a note if a hand was tracked in it (its path is then no baseline)."""
    none = [(t, "a run in the recordings") for (c, _), t in traces.items() if c == "none"]
    if base is not None:
        none = [(trace_from_run(r), base.path) for r in base.runs] or none
    if not none:
        raise CohapticsError("no run without a worker: record one with 'cohaptics run ... --condition none' and "
                             "pass it as --baseline NO_WORKER.mcap")
    tr, where = none[0]
    d = np.asarray(tr.d, float)
    seen = float(np.mean(np.isfinite(d))) if d.size else 0.0
    if seen > 0.0:
        notes.append("the no-worker baseline (%s, condition none) tracked a hand in %.0f %% of its samples (closest "
                     "%.2f m): its path is not a path without a worker, so 'extra path' is off; record the baseline "
                     "with nobody in the cell" % (where, 100.0 * seen, float(np.nanmin(d))))
    return tr


def _real_runs(runs: Sequence[RunLog]) -> str:
    """The line naming real runs ("" when every run is simulated)."""
    live = [r.meta for r in runs if r.meta.get("experiment") == "live"]
    if not live:
        return ""
    return "robot %s, mocap %s, device %s" % tuple(
        "/".join(sorted({str(x.get(k)) for x in live})) for k in ("robot", "mocap", "device"))


def analyze_recordings(paths: Sequence["str | os.PathLike"], baseline: "str | os.PathLike | None" = None) -> Analysis:
    """The paper's metrics over the runs in ``paths``; ``baseline``: a
    recording of the task without any worker (its path is the reference
    of the extra path), else a no-worker run inside ``paths`` (experiments
    2 and 3)."""
    from .metrics import experiment_metrics

    recs = [read_recording(p, log_hz=True) for p in paths]
    base = read_recording(baseline, log_hz=True) if baseline is not None else None
    notes = [r.note for r in recs + ([base] if base else []) if r.note]
    runs = [r for rec in recs for r in rec.runs]
    if not runs:
        raise CohapticsError("no runs in %s: record one with --record" % ", ".join(map(str, paths)))
    number = _number(runs)
    traces = _keyed(recs, number)
    conds = _CONDITIONS.get(number) or tuple(sorted({c for c, _ in traces}))
    seeds = _seeds(traces, conds)
    if number != 1:
        traces[("none", seeds[0])] = _baseline(traces, base, notes)
    scn = _scenario(runs[0].meta, conds if number == 1 else ())
    m = experiment_metrics(number, traces, seeds, scn)
    info = recs[0].metadata.get(S.META_NAME, {})
    m["emulator"] = info.get("emulator", "in-process")
    recorded = _real_runs(runs + (base.runs if base else []))
    if recorded:
        m["recorded_live"] = True
        m["emulator"] = recorded
    if info.get("timing") and len(recs) == 1 and base is None:
        m["timing"] = restore(info["timing"])  # the run's own timing line, so the table is the printed one
    first = {c: t for (c, s), t in traces.items() if s == seeds[0]}
    return Analysis(number, m, first, scn, notes, recorded)
