"""`cohaptics calibrate pairs.csv`: fit the tracker->base transform and save it.

pairs.csv has a header with columns tx,ty,tz (tracker reading) and bx,by,bz
(the same point in the robot base frame), in metres, one pair per row; an
optional ``name`` column labels the points in the report. Other columns are
ignored; blank lines and lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Sequence, TextIO

import numpy as np

from cohaptics.mocap.csvtable import number, read_table
from cohaptics.mocap.calibration import SCALE_TOLERANCE, CalibrationError, CalibrationWarning, RigidFit, fit_rigid

__all__ = ["register", "run", "main", "read_pairs", "format_fit"]

PAIR_COLS = ("tx", "ty", "tz", "bx", "by", "bz")
DEFAULT_MAX_RMS_MM = 10.0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `calibrate` subcommand; the handler is ``args.func(args) -> exit code``."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit the tracker->robot-base transform from point pairs",
        description="Fit the rigid transform tracker -> robot base (Kabsch/Umeyama) from a CSV of point pairs "
                    "with columns tx,ty,tz,bx,by,bz in metres, print it and write it as JSON.",
    )
    p.add_argument("pairs", help="CSV file with columns tx,ty,tz,bx,by,bz (metres), optional name")
    p.add_argument("--out", default="calib.json", help="calibration file to write (default: %(default)s)")
    p.add_argument("--scale-check", action="store_true",
                   help="also estimate a scale as a unit check (warns if it is off 1 by more than %d %%%%)"
                        % round(SCALE_TOLERANCE * 100))
    p.add_argument("--max-rms", type=float, default=DEFAULT_MAX_RMS_MM, metavar="MM",
                   help="refuse to write the file if the RMS residual exceeds this (default: %(default)s mm)")
    p.set_defaults(func=run)
    return p


def read_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read tracker points, base points and point names from pairs.csv."""
    name = str(path)
    _, cols, rows = read_table(path, PAIR_COLS, "tx,ty,tz,bx,by,bz", CalibrationError, "one row per point pair")
    idx = [cols.index(c) for c in PAIR_COLS]
    name_idx = cols.index("name") if "name" in cols else None
    data, names = [], []
    for lineno, row in rows:
        vals = []
        for c, j in zip(PAIR_COLS, idx):
            v = number(row, j, c, name, lineno, CalibrationError)
            if not math.isfinite(v):
                raise CalibrationError("%s line %d: column %s is %s; remeasure or remove the point"
                                       % (name, lineno, c, row[j].strip()))
            vals.append(v)
        data.append(vals)
        names.append(row[name_idx].strip() if name_idx is not None else "line %d" % lineno)
    if not data:
        raise CalibrationError("%s: header but no point pairs" % name)
    arr = np.asarray(data, dtype=np.float64)
    return arr[:, :3], arr[:, 3:], names


def format_fit(fit: RigidFit, names: Sequence[str] | None = None) -> str:
    """Human-readable report of a fit (residuals in mm)."""
    out = ["R (tracker -> base):"]
    for row in fit.R:
        out.append("  [%s]" % "  ".join("% .6f" % v for v in row))
    out.append("t (m): [%s]" % ", ".join("% .6f" % v for v in fit.t))
    angle, axis = fit.rotation_angle_axis
    out.append("rotation: %.3f deg about [%s]" % (math.degrees(angle), ", ".join("%.4f" % v for v in axis)))
    res = np.asarray(fit.residuals)
    worst = int(np.argmax(res)) if res.size else 0
    names = list(names) if names is not None else ["%d" % (i + 1) for i in range(res.size)]
    out.append("RMS residual: %.3f mm   max residual: %.3f mm (%s)"
               % (fit.rms * 1000, fit.max_residual * 1000, names[worst] if res.size else "-"))
    out.append("per-point residuals (mm):")
    width = max([len(n) for n in names] + [4])
    for i, (n, r) in enumerate(zip(names, res)):
        out.append("  %3d  %-*s  %8.3f%s" % (i + 1, width, n, r * 1000, "  <- max" if i == worst else ""))
    if fit.reflection_fixed:
        out.append("note: the plain SVD solution was a reflection and was corrected to a rotation"
                   + ("; with this large residual the tracker frame may be left-handed (e.g. Unity): "
                      "flip one axis in the bridge" if fit.rms > 0.005 else ""))
    if fit.scale is not None:
        out.append("scale (unit check, not applied): %.5f  %s" % (
            fit.scale, "OK" if fit.scale_ok else
            "WARNING: off 1 by more than %d %%: tracker and base points in different units (mm vs m?)"
            % round(SCALE_TOLERANCE * 100)))
    return "\n".join(out)


def run(args: argparse.Namespace, stdout: TextIO | None = None, stderr: TextIO | None = None) -> int:
    """Handler of `cohaptics calibrate`; returns the exit code (2 on error)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    try:
        if Path(args.out).resolve() == Path(args.pairs).resolve():
            raise CalibrationError("--out %s is the pairs file itself; writing it would destroy the "
                                   "measurements: pick another name, e.g. --out calib.json" % args.out)
        a, b, names = read_pairs(args.pairs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)  # reported in the printout instead
            fit = fit_rigid(a, b, with_scale=args.scale_check)
        fit = replace(fit, meta={"source": str(args.pairs)})
        print("calibration from %d point pairs in %s" % (fit.n_points, args.pairs), file=stdout)
        print(format_fit(fit, names), file=stdout)
        if not math.isfinite(args.max_rms) or args.max_rms <= 0:
            raise CalibrationError("--max-rms must be a positive number of mm, got %r" % args.max_rms)
        if fit.rms * 1000 > args.max_rms:
            raise CalibrationError("RMS residual %.1f mm exceeds --max-rms %g mm, %s not written; check the point "
                                   "pairing and units, or pass a larger --max-rms to accept"
                                   % (fit.rms * 1000, args.max_rms, args.out))
        fit.save(args.out)
    except CalibrationError as e:
        print("cohaptics calibrate: error: %s" % e, file=stderr)
        return 2
    print("wrote %s" % args.out, file=stdout)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m cohaptics.cli.calibrate pairs.csv``."""
    parser = argparse.ArgumentParser(prog="cohaptics")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(["calibrate", *(argv if argv is not None else sys.argv[1:])])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
