"""``cohaptics analyze``: the paper's table and figures from recordings.

Reads MCAP recordings (``cohaptics run --record``, or the recording.mcap every
``cohaptics demo`` / ``experiment`` writes) and computes the paper's metrics
with the simulator's own metric code: minimum distance, the share of samples
under d_AT among those within 40 cm, time in collision avoidance I + II (and
free drive apart), and the extra path against a run without any worker. The
conditions (without / with haptic feedback) are compared side by side with
the paper's values; the figures go to --out. A simulated run's recording
gives exactly the table the simulator printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cohaptics.errors import CohapticsError

__all__ = ["register", "run"]

EPILOG = """examples:
  cohaptics analyze cohaptics-out/exp3-20261218-101500/recording.mcap
  cohaptics analyze cohaptics-out/exp1-20261218-101500/recording.mcap
  cohaptics analyze without.mcap with.mcap --baseline no_worker.mcap --out figures/

Each run's condition comes from its recording: a simulated run's own, and for
'cohaptics run --record' the --condition given there (by default 'with' when a
haptic device was connected, 'without' otherwise). A file cut short (the
recorder was killed) is read up to its last flushed chunk, and said so.
"""


def register(sub: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    p = sub.add_parser("analyze", help="the paper's table and figures from MCAP recordings",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", nargs="+", metavar="RUN.mcap", help="recordings to analyse")
    p.add_argument("--baseline", metavar="NO_WORKER.mcap",
                   help="a recording of the task without any worker: the reference of the extra path")
    p.add_argument("--out", metavar="DIR", help="folder for the figures (default: beside the first recording)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from cohaptics.extras import require

    require("mcap", "record", "cohaptics analyze")
    from cohaptics.sim.recorded import analyze_recordings
    from cohaptics.sim.report import format_table

    for f in list(args.recordings) + ([args.baseline] if args.baseline else []):
        if not Path(f).is_file():
            raise CohapticsError("no recording %s: give the path of an .mcap file" % f)
    res = analyze_recordings(args.recordings, args.baseline)
    for note in res.notes:
        print("note: " + note, file=sys.stderr)
    print(format_table(res.metrics))
    out = Path(args.out) if args.out else Path(args.recordings[0]).with_suffix("").parent / (
        Path(args.recordings[0]).stem + "-analysis")
    figs = _figures(res, out)
    print()
    print("figures: %s" % ", ".join(str(out / f) for f in figs))
    sys.stdout.flush()
    return 0


def _figures(res, out: Path) -> list:
    """The experiment's figures from the recorded runs (the report's own),
    tagged as recorded runs when they are real ones."""
    import contextlib
    from types import SimpleNamespace

    from cohaptics.sim import plots
    from cohaptics.sim.report import _plots

    tag = contextlib.nullcontext() if not res.recorded else plots.figure_tag("recorded runs: " + res.recorded)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tag:
            if res.number == 2:
                scn = res.scenario
                logs = {c: res.first[c].log(scn.log_hz) for c in ("static", "with")}
                return [Path(plots.plot_distance(logs, out / "distance.png", d_at=scn.apf.d_at,
                                                 window=scn.render.window_far, d_act=scn.apf.d_act)).name]
            result = SimpleNamespace(experiment=res.number, scenario=res.scenario, traces=res.first,
                                     metrics=res.metrics)
            return [name for _, name in _plots(result, out)]
    except OSError as e:
        raise CohapticsError("cannot write the figures to %s (%s): pick another --out" % (out, e.strerror or e)) from None
