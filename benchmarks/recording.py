"""Recording rows: what MCAP recording costs the 100 Hz loop, and memory over
a long simulated run.

  overhead   experiment 3's loop (condition 'with', seed 0) with the run
             streamed into an McapRecorder, against the same run keeping
             its trace in memory (the baseline, same process, interleaved
             A/B repeats). Per-step wall time, min and median over the
             repeats; ratio = recorded / in-memory (target <= 1.05). The
             writer thread's encoding and compression are inside the
             measured time (it shares the GIL and the cores); the CPU
             time of all threads is in the note, less sensitive to load.
  Ir         callgrind instructions per control step of the same loop,
             recorded minus in memory, every thread (the writer thread's
             encoding, the MCAP writer, lz4) counted, close() included so
             the queue is drained inside the count: the absolute cost of
             recording, target <= 20k Ir per cycle (issue 24). Needs valgrind;
             without it the row says so. ``python -m benchmarks.recording
             --ir-child S`` is the process under callgrind.
  memory     resident set size sampled during one run (every 50 steps,
             /proc/self/statm) from 20 % to 95 % of the run: growth per
             step with recording, against the in-memory trace (the issue
             measured 0.43 kB per step there). Target: ~0 growth per step.
"""

from __future__ import annotations

import gc
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from cohaptics.record import McapRecorder
from cohaptics.sim.runner import Progress, run_exp3
from cohaptics.sim.scenarios import Exp3Scenario

from .common import Row

__all__ = ["rows"]


def _rss() -> int:
    """Resident set size now, bytes (Linux)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class _RssProbe(Progress):
    """A silent progress bar that samples the RSS whenever the loop reports."""

    def __init__(self) -> None:
        super().__init__(1.0, enabled=False)
        self.samples: list[tuple[float, int]] = []

    def update(self, sim_s: float, status: str = "") -> None:
        self.samples.append((sim_s, _rss()))


def _run(scn: Exp3Scenario, path: Path | None, probe: Progress | None = None) -> tuple[float, float, int]:
    """(wall s, CPU s of all threads, steps) of one run, recorded into
    ``path`` or kept in memory."""
    gc.collect()
    rec = McapRecorder(path) if path is not None else None
    t0, c0 = time.perf_counter(), time.process_time()
    tr = run_exp3("with", 0, scn, recorder=rec, progress=probe)
    if rec is not None:
        rec.close()  # the queue drained: everything written is inside the time
    return time.perf_counter() - t0, time.process_time() - c0, tr.n


def _growth(scn: Exp3Scenario, path: Path | None) -> float:
    """RSS growth per step, bytes, from 20 % to 95 % of one run, in a fresh
    process: in this one the heap already holds the freed memory of earlier
    runs, which a new run reuses without the RSS moving (both paths read 0)."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_growth_here, (scn, path))


def _growth_here(scn: Exp3Scenario, path: Path | None) -> float:
    probe = _RssProbe()
    _run(scn, path, probe)
    s = probe.samples
    a, b = s[len(s) // 5], s[int(len(s) * 0.95)]
    return (b[1] - a[1]) / max(1.0, (b[0] - a[0]) / 0.01)


IR_BUDGET = 20_000  # Ir per control cycle that recording may add (issue 24)


def _ir_child(seconds: float) -> None:
    """Under callgrind: warm both paths up, then one in-memory and one
    recorded run between getppid() markers; print the steps."""
    scn = Exp3Scenario(objects=1, max_time=seconds)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ir.mcap"
        for _ in range(2):
            _run(scn, None)
            _run(scn, path)
        os.getppid()
        n_plain = run_exp3("with", 0, scn).n
        os.getppid()
        rec = McapRecorder(path)
        n_rec = run_exp3("with", 0, scn, recorder=rec).n
        rec.close()
        os.getppid()
    print(json.dumps({"plain": n_plain, "recorded": n_rec}))


def ir_row(quick: bool = False) -> Row:
    """The recording's Ir per cycle (module docstring)."""
    from .instructions import MARK, ToolMissing, callgrind

    seconds = 2.0 if quick else 5.0
    what = "recording cost per control cycle, Ir (experiment 3 loop, writer thread included)"
    try:
        parts, out = callgrind([sys.executable, "-m", "benchmarks.recording", "--ir-child", str(seconds)],
                               marker=MARK)
    except ToolMissing as e:
        return Row(9, what, float("nan"), "Ir/step", None, "same loop, no recording", None,
                   "<= %dk Ir/step" % (IR_BUDGET // 1000), None, str(e))
    steps = json.loads(out.strip().splitlines()[-1])
    plain, recorded = parts[1] / steps["plain"], parts[2] / steps["recorded"]
    extra = recorded - plain
    return Row(9, what, extra, "Ir/step", plain, "the same loop keeping its trace in memory (Ir/step)", None,
               "<= %dk Ir/step" % (IR_BUDGET // 1000), extra <= IR_BUDGET,
               "callgrind Ir of every thread; recorded %.0f, in memory %.0f Ir/step (+%.1f %%), %d steps; what a "
               "step writes: control, device, tf (one message each), scene at %g Hz, the analysis batch"
               % (recorded, plain, 100.0 * extra / plain, steps["recorded"], _scene_hz()))


def _scene_hz() -> float:
    from cohaptics.record.writer import SCENE_HZ

    return SCENE_HZ


def rows(quick: bool = False) -> list[Row]:
    scn = Exp3Scenario(objects=1, max_time=3.0) if quick else Exp3Scenario()
    repeat = 1 if quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        _run(scn, path)  # warm-up: imports, first file
        plain, recorded, cpu_plain, cpu_rec = [], [], [], []
        for _ in range(repeat):  # interleaved, so load changes hit both alike
            w, c, n = _run(scn, None)
            plain.append(w / n * 1e6)
            cpu_plain.append(c / n * 1e6)
            w, c, n = _run(scn, path)
            recorded.append(w / n * 1e6)
            cpu_rec.append(c / n * 1e6)
        size = path.stat().st_size
        grow_rec = _growth(scn, path)
        grow_mem = _growth(scn, None)
    ratio = min(recorded) / min(plain)
    med = statistics.median(recorded) / statistics.median(plain)
    return [
        Row(7, "recording overhead per control step (experiment 3 loop)", min(recorded), "us/step", min(plain),
            "same run, trace kept in memory, no recording (interleaved A/B)", 1.0 / ratio,
            "recorded/plain <= 1.05", ratio <= 1.05,
            "recorded/plain %.3f (min), %.3f (median); min/median recorded %.1f/%.1f us, plain %.1f/%.1f us; "
            "CPU time of all threads (writer included) recorded/plain %.3f (min); %d steps, %d repeats, "
            "%.0f B/step on disk (lz4)"
            % (ratio, med, min(recorded), statistics.median(recorded), min(plain), statistics.median(plain),
               min(cpu_rec) / min(cpu_plain), n, repeat, size / n)),
        Row(8, "memory over a long run: growth per step, recording on", grow_rec, "B/step", grow_mem,
            "same run, trace kept in memory", None, "~0 B/step (flat)",
            # Judged only when the measure can tell: the in-memory trace must be seen to grow.
            abs(grow_rec) < 20.0 if grow_mem > 100.0 else None,
            "RSS from 20 %% to 95 %% of one %d-step run, each in a fresh process; the in-memory trace grows "
            "%.0f B/step" % (n, grow_mem)),
        ir_row(quick),
    ]


if __name__ == "__main__":
    if sys.argv[1:2] == ["--ir-child"]:
        _ir_child(float(sys.argv[2]))
    else:
        print("\n".join(str(r) for r in [ir_row("--quick" in sys.argv)]))
