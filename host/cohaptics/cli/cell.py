"""cohaptics cell: a simulated cell as separate processes on loopback.

N simulated UR10s, each on its own task, share one workspace with M MODEL
workers (cohaptics.sim.worker, not human data), each wearing an emulated
RecyGlide. Process layout: this process is the Zenoh router; one process per
robot node (each robot's controller runs on its own PC); one tracker
process (trackers feed one host); the workers in groups of
``--workers-per-process`` (a BLE gateway serves the workers near it: each
group process hosts their haptics nodes, RecyGlide emulators and the
models); one recorder. 3 robots x 5 workers: 7 node processes.

Prints the paper's metrics per robot-worker pair, per robot and per worker,
writes cell_metrics.json, cell_log.npz, cell_log.mcap (every verified robot
state, for Foxglove or the mcap CLI) and plots into --out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

from cohaptics.errors import CohapticsError, ConfigError

from ._args import output_dir, positive, seed

EPILOG = """examples:
  cohaptics cell --robots 3 --workers 5 --duration 20
  cohaptics cell --robots 1 --workers 2 --duration 5 --seed 3 --out cell-run
Ctrl-C stops every node, prints what was recorded and exits 130.
"""

MAX_DURATION = 3600.0
READY_TIMEOUT_S = 90.0


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("cell", help="run a simulated cell (N robots, M MODEL workers) as processes on the bus",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=3, help="simulated robots, 1-8 (default 3)")
    p.add_argument("--workers", type=int, default=5, help="MODEL workers, 1-30 (default 5)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of cell time (real time; default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the layout and the workers' schedules")
    p.add_argument("--out", metavar="DIR", help="output folder (default ./cohaptics-out/cell-<timestamp>)")
    p.add_argument("--workers-per-process", type=int, default=3, help="workers per group process (default 3)")
    p.add_argument("--haptics-lost", default="slow", choices=("slow", "stop"), help="robots' haptics-lost policy")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    from cohaptics.cell.world import MAX_ROBOTS, MAX_WORKERS

    if not 1 <= args.robots <= MAX_ROBOTS:
        raise ConfigError("--robots must be 1..%d, got %d" % (MAX_ROBOTS, args.robots))
    if not 1 <= args.workers <= MAX_WORKERS:
        raise ConfigError("--workers must be 1..%d, got %d" % (MAX_WORKERS, args.workers))
    positive("--duration", args.duration, maximum=MAX_DURATION)
    seed("--seed", args.seed)
    if not 1 <= args.workers_per_process <= MAX_WORKERS:
        raise ConfigError("--workers-per-process must be 1..%d, got %d" % (MAX_WORKERS, args.workers_per_process))


def run(args: argparse.Namespace) -> int:
    from cohaptics.extras import CELL, require

    _check(args)
    require("zenoh", CELL, "cohaptics cell")
    from cohaptics.cell.cellrun import CellRun

    out = output_dir(args.out, os.path.join("cohaptics-out", time.strftime("cell-%Y%m%d-%H%M%S")))
    run_ = CellRun(out, args.robots, args.workers, args.seed, per_process=args.workers_per_process,
                   haptics_lost=args.haptics_lost, progress=not args.no_progress)
    interrupted = False
    try:
        run_.launch(READY_TIMEOUT_S)
        try:
            run_.run(args.duration)
        except KeyboardInterrupt:
            interrupted = True
            run_.interrupt()
        log = run_.finish()
    finally:
        run_.close()
    if log is None:
        raise CohapticsError("no cell log was written (see %s)" % (out / "logs"))
    return _report(args, out, run_, log, interrupted)


def _report(args: argparse.Namespace, out: Path, run_: Any, log: Any, interrupted: bool) -> int:
    from cohaptics.cell.metrics import cell_metrics

    m = cell_metrics(log)
    m["nodes"] = run_.node_summary()
    m["interrupted"] = interrupted
    (out / "cell_metrics.json").write_text(json.dumps(m, indent=1, default=_json_default))
    plots: List[str] = []
    if not args.no_plots and any(t.n for t in log.robots.values()):
        from cohaptics.cell.plots import plot_cell

        plots = plot_cell(log, out, m["d_at_m"], m["window_m"])
    if args.json:
        print(json.dumps(m, default=_json_default))
    else:
        print(format_tables(m, args, interrupted))
        rec = out / "cell_log.mcap"  # the recorder node's MCAP file of every verified robot state
        print("wrote %s%s%s" % (out / "cell_metrics.json", ", %s" % rec if rec.exists() else "",
                                "".join(", " + p for p in plots)))
    if interrupted:
        print("cohaptics cell: interrupted after %.1f s of cell time" % run_.elapsed, file=sys.stderr)
        return 130
    bad = [n for n, s in m["nodes"].items() if s.get("exit") not in (0, None)]
    if bad:
        print("cohaptics cell: node(s) %s failed: see %s" % (", ".join(bad), out / "logs"), file=sys.stderr)
        return 1
    return 0


def _json_default(x: Any) -> Any:
    return float(x) if isinstance(x, (int, float)) else str(x)


def _f(v: Any, fmt: str = "%.3f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt % v


def format_tables(m: Dict[str, Any], args: argparse.Namespace, interrupted: bool) -> str:
    """The per-pair, per-robot and per-worker tables (plain text)."""
    lines = ["cohaptics cell: %d robots x %d workers, %.0f s, seed %d%s" % (
        args.robots, args.workers, args.duration, args.seed, " (INTERRUPTED)" if interrupted else ""),
        "MODEL worker: simulated hands (cohaptics.sim.worker), not human data; d_AT = %.2f m, %g Hz log"
        % (m["d_at_m"], m["log_hz"]), "",
        "per pair        min d (m)  share<d_AT  avoid (s)  fdcm (s)  stop (s)"]
    for p in m["pairs"]:
        lines.append("%-4s %-10s %9s  %10s  %9s  %8s  %8s" % (
            p["robot"], p["worker"], _f(p["min_distance_m"]), _f(p["share_under_d_at"], "%.2f"),
            _f(p["time_avoiding_s"], "%.1f"), _f(p["time_fdcm_s"], "%.1f"), _f(p["time_protective_stop_s"], "%.1f")))
    lines += ["", "per robot  path (m)  placed  avoid (s)  stop (s)  misses  cpu %"]
    for r, v in m["robots"].items():
        n = m["nodes"].get(r, {})
        lines.append("%-9s %9s  %6s  %9s  %8s  %6s  %5s" % (
            r, _f(v["path_m"], "%.2f"), _f(v["placed"], "%d"), _f(v["time_avoiding_s"], "%.1f"),
            _f(v["time_protective_stop_s"], "%.1f"), _f(n.get("deadline_misses"), "%d"), _f(n.get("cpu_pct"), "%.0f")))
    lines += ["", "per worker  min d (m)  share<d_AT  reactions  felt (s)"]
    for w, v in m["workers"].items():
        lines.append("%-10s %10s  %10s  %9s  %8s" % (
            w, _f(v["min_distance_m"]), _f(v["share_under_d_at"], "%.2f"), _f(v["reactions"], "%d"),
            _f(v["felt_time_s"], "%.1f")))
    lines += ["", "per node process   cpu %  steps  misses  step p99 (ms)"]
    for n, v in m["nodes"].items():
        lines.append("%-17s %6s  %5s  %6s  %13s" % (n[:17], _f(v.get("cpu_pct"), "%.0f"), _f(v.get("steps"), "%d"),
                                                   _f(v.get("deadline_misses"), "%d"), _f(v.get("step_p99_ms"), "%.1f")))
    return "\n".join(lines)
