"""Outputs of a simulated experiment: the printed table (side by side with the
paper's numbers), ``metrics.json``, 10 Hz CSV logs, the PNG figures and a
short ``report.md`` linking them. Every output says that the worker is a
simulated model.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
from dataclasses import asdict, is_dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from . import plots
from .effects import CALIBRATED, EFFECT_METRICS, P_VALUE_NOTE, PAPER_EXP3, RATIO_BAND, STRUCTURAL
from .worker import MODEL_NOTICE

__all__ = ["format_table", "write_outputs", "default_out_dir", "TITLES"]

TITLES = {
    1: "Experiment 1: blindfolded circling of a static point, four rendering ranges",
    2: "Experiment 2: hand in the middle of the A -> B path, static without feedback, free with feedback",
    3: "Experiment 3: collaborative pick-and-place task, without and with haptic feedback",
}
BANNER = "SIMULATION -- " + MODEL_NOTICE


def default_out_dir(number: int, now: datetime | None = None) -> Path:
    """./cohaptics-out/exp<N>-<timestamp>"""
    now = now or datetime.now()
    return Path("cohaptics-out") / ("exp%d-%s" % (number, now.strftime("%Y%m%d-%H%M%S")))


# --- formatting helpers ----------------------------------------------------------------------


def _mean(summary: dict, cond: str, key: str) -> float:
    return summary[cond][key]["mean"]


def _fmt(v: float, unit: str, scale: float = 1.0, digits: int = 1) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return ("%." + str(digits) + "f %s") % (v * scale, unit)


def _fmt_stat(st: dict, unit: str, scale: float = 1.0, digits: int = 1) -> str:
    if st["n"] == 0:
        return "-"
    if st["n"] == 1:
        return _fmt(st["mean"], unit, scale, digits)
    return ("%." + str(digits) + "f +- %." + str(digits) + "f %s") % (st["mean"] * scale, st["sd"] * scale, unit)


# --- the tables ----------------------------------------------------------------------------------


def _header(m: dict, number: int) -> list[str]:
    seeds = m["seeds"]
    runs = "1 run per condition" if len(seeds) == 1 else "%d seeds, mean +- sd over seeds" % len(seeds)
    seed_txt = str(seeds[0]) if len(seeds) == 1 else "%d..%d" % (seeds[0], seeds[-1])
    emu = m.get("emulator", "in-process")
    if m.get("recorded_live"):  # cohaptics analyze of 'cohaptics run --record' recordings
        return ["CoHaptics " + TITLES[number].replace("pick-and-place task", "task (recorded runs)"),
                "RECORDED RUNS -- %s; runs per condition: %d" % (emu, len(seeds)), ""]
    emu_txt = ("firmware in-process, virtual clock" if emu == "in-process"
               else "firmware under the MicroPython unix port, real time")
    return [
        "CoHaptics " + TITLES[number],
        BANNER,
        "seed %s (%s); emulated RecyGlide: %s" % (seed_txt, runs, emu_txt),
        "",
    ]


def _table_exp3(m: dict) -> list[str]:
    S = m["summary"]
    P = PAPER_EXP3
    rows = [
        ("minimum robot-hand distance", "min_distance_m", "cm", 100.0, 1),
        ("samples < d_AT (of those < 40 cm)", "share_under_d_at", "%", 100.0, 0),
        ("time avoiding (collision I + II)", "time_avoiding_s", "s", 1.0, 2),
        ("extra path to avoid", "extra_path_m", "cm", 100.0, 1),
        ("total path", "path_m", "m", 1.0, 2),
    ]
    w = 36
    src = "runs" if m.get("recorded_live") else "sim"
    lines = ["%-*s %10s %10s  | %16s %16s" % (w, "metric", "paper w/o", "paper with", src + " w/o", src + " with"),
             "-" * (w + 60)]
    for label, key, unit, sc, dg in rows:
        pw = P["without"].get(key)
        ph = P["with"].get(key)
        lines.append("%-*s %10s %10s  | %16s %16s" % (
            w, label, _fmt(pw, unit, sc, dg) if pw is not None else "-", _fmt(ph, unit, sc, dg) if ph is not None else "-",
            _fmt_stat(S["without"][key], unit, sc, dg), _fmt_stat(S["with"][key], unit, sc, dg)))
    extra_rows = [
        ("time in FDCM", "time_fdcm_s", "s", 1.0, 2),
        ("samples < d_AT (of all samples)", "share_under_d_at_all_samples", "%", 100.0, 0),
        ("task time", "task_time_s", "s", 1.0, 1),
    ]
    for label, key, unit, sc, dg in extra_rows:
        lines.append("%-*s %10s %10s  | %16s %16s" % (w, label, "-", "-", _fmt_stat(S["without"][key], unit, sc, dg),
                                                     _fmt_stat(S["with"][key], unit, sc, dg)))
    if "whole_body" in m:
        wb = m["whole_body"]
        lines.append("%-*s %10s %10s  | %16s %16s" % (w, "closest robot part not the TCP", "-", "-",
                                                     _fmt_stat(wb["without"], "%", 100.0, 0),
                                                     _fmt_stat(wb["with"], "%", 100.0, 0)))
    nw = m["no_worker"]
    lines.append("%-*s %10s %10s  | %16s" % (w, "path without any worker", "19.37 m", "", _fmt(nw["path_m"], "m", 1, 2)))
    unfinished = ["%s seed %d" % (c, r["seed"]) for r in m["runs"] for c in ("without", "with") if not r[c]["completed"]]
    if unfinished:
        lines.append("runs that did not finish the task (task time left out of the mean): " + ", ".join(unfinished))
    lines += [""] + _effects_block(m) + [""]
    for t in m.get("paired_tests", []):
        lines.append("paired over %d seeds, %s: %s improved in %d/%d, sign test p=%.2g, Wilcoxon p=%.2g%s" % (
            len(m["seeds"]), t["metric"], t["direction"], t["pairs_improved"], t["n"], t["sign_test_p"],
            t["wilcoxon_p"], " (significant at %.2g)" % t["alpha"] if t["significant"] else ""))
    if m.get("paired_tests"):
        lines.append("note: " + P_VALUE_NOTE)
    return lines


def _effects_block(m: dict) -> list[str]:
    """Effect sizes: delta with - without for the paper and the sim, the
    ratios sim / paper (without, with, delta) and the verdict on the delta."""
    E = m["effects"]
    w = 28
    lo, hi = RATIO_BAND
    fmt = "%-*s %19s %19s  %7s %7s %7s  %s"
    src = "runs" if m.get("recorded_live") else "sim"
    lines = ["effect of haptics, D = with - without; %s / paper ratios (outside %.1f-%.0fx: not reproduced)"
             % (src, lo, hi),
             fmt % (w, "metric", "paper D (rel.)", src + " D (rel.)", "w/o", "with", "D", "verdict on D"),
             "-" * (w + 80)]
    for key, label, unit, sc, dg, _ in EFFECT_METRICS:
        e = E[key]
        r = e["ratio"]
        v = e["verdict"]["delta"]
        lines.append(fmt % (w, label, _delta(e["paper"], unit, sc, dg), _delta(e["sim"], unit, sc, dg),
                            _ratio(r["without"]), _ratio(r["with"]), _ratio(r["delta"]),
                            v.upper() if v == "not reproduced" else v))
    for c in m.get("per_seed_claims", []):
        if c["seeds"] > 1:
            lines.append("per seed: %s in %d/%d seeds" % (c["claim"], c["seeds_holding"], c["seeds"]))
    return lines


def _delta(side: dict, unit: str, sc: float, dg: int) -> str:
    d, rel = side["delta"], side["relative"]
    if not math.isfinite(d):
        return "-"
    txt = ("%+." + str(dg) + "f %s") % (d * sc, unit)
    return txt + (" (%+.1f%%)" % (100 * rel) if math.isfinite(rel) else "")


def _ratio(r: float) -> str:
    if not math.isfinite(r):
        return "-"
    mark = "" if RATIO_BAND[0] <= r <= RATIO_BAND[1] else "!"
    return "%.2fx%s" % (r, mark)


def _table_exp2(m: dict) -> list[str]:
    S = m["summary"]
    w = 30
    lines = ["%-*s %18s %18s" % (w, "metric", "static, no feedback", "with feedback"), "-" * (w + 40)]
    for label, key, unit, sc, dg in (("TCP path A -> B", "path_m", "m", 1.0, 3),
                                     ("extra path (vs no hand)", "extra_path_m", "cm", 100.0, 1),
                                     ("minimum robot-hand distance", "min_distance_m", "cm", 100.0, 1),
                                     ("time avoiding", "time_avoiding_s", "s", 1.0, 2),
                                     ("time in FDCM", "time_fdcm_s", "s", 1.0, 2),
                                     ("time A -> B", "task_time_s", "s", 1.0, 2)):
        lines.append("%-*s %18s %18s" % (w, label, _fmt_stat(S["static"][key], unit, sc, dg),
                                         _fmt_stat(S["with"][key], unit, sc, dg)))
    lines.append("%-*s %18s" % (w, "path with no hand", _fmt(m["no_worker"]["path_m"], "m", 1, 3)))
    lines.append("paper: the TCP did not collide with the static hand, and its path with feedback was shorter "
                 "than with the static hand (no numbers given)")
    for t in m.get("paired_tests", []):
        lines.append("paired over %d seeds, %s: %s in %d/%d, sign test p=%.2g" % (
            len(m["seeds"]), t["metric"], t["direction"], t["pairs_improved"], t["n"], t["sign_test_p"]))
    return lines


def _table_exp1(m: dict) -> list[str]:
    lines = ["%-8s %6s %16s %16s %16s" % ("case", "d_SR", "median d", "IQR", "min d"), "-" * 66]
    for c in m["summary"]:
        lines.append("%-8s %6s %16s %16s %16s" % ("case %d" % c["case"], "%.0f cm" % (c["d_sr_m"] * 100),
                                                  _fmt_stat(c["median_m"], "cm", 100, 1),
                                                  _fmt_stat(c["iqr_m"], "cm", 100, 2),
                                                  _fmt_stat(c["min_m"], "cm", 100, 1)))
    lines.append("medians increase with d_SR in %.0f %% of seeds, IQRs in %.0f %% (paper: both increase)"
                 % (100 * m["medians_increasing_share"], 100 * m["iqrs_increasing_share"]))
    c = m["per_seed_claims"]
    lines.append("per seed, %s (paper's claim for its one trial): holds in %d/%d seeds%s -> %s" % (
        c["claim"], c["seeds_holding"], c["seeds"],
        "; below in seed(s) %s at %s cm" % (", ".join(map(str, c["seeds_below"])),
                                             ", ".join("%.1f" % (100 * v) for v in c["minima_below_m"]))
        if c["seeds_below"] else "", "reproduced" if c["reproduced"] else "NOT REPRODUCED"))
    return lines


def format_table(metrics: dict) -> str:
    """The printed table of an experiment's metrics."""
    n = metrics["experiment"]
    body = {3: _table_exp3, 2: _table_exp2, 1: _table_exp1}[n](metrics)
    lines = _header(metrics, n) + body
    t = metrics.get("timing")
    if t:
        lines += ["", "%d runs, %.0f simulated s in %.1f wall s (%.0fx real time)"
                  % (t["runs"], t["simulated_s"], t["wall_s"], t["sim_s_per_wall_s"])]
    return "\n".join(lines)


# --- files ---------------------------------------------------------------------------------------


def _jsonable(x: Any) -> Any:
    if is_dataclass(x) and not isinstance(x, type):
        return _jsonable(asdict(x))
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if hasattr(x, "value") and isinstance(getattr(x, "value"), str):
        return x.value
    return x


def _write_log_csv(tr, hz: float, path: Path) -> str:
    log = tr.log(hz)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write("# %s\n" % BANNER)
        fh.write("# experiment %s, condition %s, seed %d, %.0f Hz log\n" % (tr.experiment, tr.condition, tr.seed, hz))
        w = csv.writer(fh)
        w.writerow(["t_s", "tcp_x", "tcp_y", "tcp_z", "hand_x", "hand_y", "hand_z", "d_ro_m", "branch",
                    "trajectory", "sp_pos_mm", "sp_depth_mm", "sp_slot", "dev_pos_mm", "dev_depth_mm", "dev_m1",
                    "dev_m2"])
        from .metrics import BRANCH_NAMES

        for i in range(len(log["t"])):
            d = float(log["d"][i])
            w.writerow(["%.2f" % log["t"][i]] + ["%.4f" % v for v in log["tcp"][i]] +
                       ["" if not np.isfinite(v) else "%.4f" % v for v in log["hand"][i]] +
                       ["%.4f" % d if np.isfinite(d) else "", BRANCH_NAMES[int(log["branch"][i])],
                        int(log["label"][i]), "%.2f" % log["sp_pos_mm"][i], "%.1f" % log["sp_depth_mm"][i],
                        int(log["sp_slot"][i]), "%.2f" % log["r_pos_mm"][i], "%.2f" % log["r_depth_mm"][i],
                        int(log["r_m1"][i]), int(log["r_m2"][i])])
    return str(path)


def _plots(result, out: Path) -> list[tuple[str, str]]:
    """(caption, file name) of every figure written."""
    n = result.experiment
    scn = result.scenario
    tr = result.traces
    figs: list[tuple[str, str]] = []
    if n == 3:
        logs = {c: tr[c].log(scn.log_hz) for c in ("without", "with")}
        kw = {"d_at": scn.apf.d_at, "window": scn.render.window_far}
        figs.append(("Robot-hand distance over time with the d_AT line",
                     Path(plots.plot_distance(logs, out / "distance.png", d_act=scn.apf.d_act, **kw)).name))
        figs.append(("Histogram of the distances under 40 cm",
                     Path(plots.plot_histogram(logs, out / "histogram.png", **kw)).name))
        # Path lengths from the metrics (the 10 Hz log), the table's source.
        m = result.metrics
        first = m["runs"][0]
        lengths = {"none": m["no_worker"]["path_m"], "without": first["without"]["path_m"],
                   "with": first["with"]["path_m"]}
        figs.append(("TCP distance from the robot base: no worker / without / with haptics; path lengths from "
                     "the %g Hz log, as in the table" % scn.log_hz,
                     Path(plots.plot_tcp_from_base({c: tr[c] for c in ("none", "without", "with")},
                                                   out / "tcp_from_base.png", lengths,
                                                   "%g Hz log" % scn.log_hz)).name))
    elif n == 2:
        logs = {c: tr[c].log(scn.log_hz) for c in ("static", "with")}
        figs.append(("TCP paths A -> B", Path(plots.plot_exp2_paths(tr, scn.hand, out / "exp2_paths.png")).name))
        figs.append(("Robot-hand distance over time", Path(plots.plot_distance(
            logs, out / "distance.png", d_at=scn.apf.d_at, window=scn.render.window_far, d_act=scn.apf.d_act)).name))
    else:
        logs = {d: tr[d].log(scn.log_hz) for d in scn.ranges}
        figs.append(("Distance kept per rendering range (box plot)",
                     Path(plots.plot_exp1_box({d: logs[d]["d"] for d in scn.ranges}, out / "exp1_boxplot.png")).name))
        figs.append(("Distance to the static point over time",
                     Path(plots.plot_exp1_distance(logs, out / "exp1_distance.png")).name))
    return figs


def _differences_exp3(m: dict) -> list[str]:
    out = []
    for key, label, unit, sc, dg, _ in EFFECT_METRICS:
        e = m["effects"][key]
        p, q, r = e["paper"], e["sim"], e["ratio"]
        f = "%." + str(dg) + "f"
        u = "%" if unit == "pp" else unit
        out.append(("- **%s**: paper " + f + " -> " + f + " %s (D %s), simulation " + f + " -> " + f + " %s (D %s); "
                    "sim / paper %.2f without haptics, %.2f with, %.2f for the effect: **%s**.") % (
                       label, p["without"] * sc, p["with"] * sc, u, _delta(p, unit, sc, dg), q["without"] * sc,
                       q["with"] * sc, u, _delta(q, unit, sc, dg), r["without"], r["with"], r["delta"],
                       e["verdict"]["delta"]))
    for c in m.get("per_seed_claims", []):
        out.append("- per seed, %s: %d of %d seeds (D from %+.3f to %+.3f%s)." % (
            c["claim"], c["seeds_holding"], c["seeds"], c["delta_min"], c["delta_max"],
            "; fails in seeds " + ", ".join(map(str, c["failing_seeds"])) if c["failing_seeds"] else ""))
    S = m["summary"]
    nw = m["no_worker"]["path_m"]
    out.append("- **total path**: paper 19.37 / 19.75 / 19.44 m (no worker / without / with), simulation "
               "%.2f / %.2f / %.2f m. The paper's cell layout is not published; ours (rack beside the robot, shared "
               "boxes in front, 0.5 m transfer height) gives a no-worker path %.0f %% %s than the paper's." % (
                   nw, _mean(S, "without", "path_m"), _mean(S, "with", "path_m"), abs(100 * (nw / 19.37 - 1)),
                   "shorter" if nw < 19.37 else "longer"))
    if any(r[c]["extra_path_m"] < 0 for r in m["runs"] for c in ("without", "with")):
        out.append("- An extra path below zero is real, not a bug: a hand near a corner of the planned path pushes "
                   "the TCP to the inside of the corner, which cuts it short.")
    return out


_WHY = [
    "The worker is a model; its calibrated parameters and their targets are named above, the rest (WorkerParams, "
    "below) are our choices from the literature, not measurements. The paper reports one trial of one person per condition, so its numbers carry an unknown "
    "trial-to-trial spread; ours are per seed (use `--runs` for mean and spread).",
    "The paper does not give the cell layout, the task timing of the worker, the repulsion gains of its "
    "collision controllers, d_DCT or the gripper's tolerances; we chose them (see the scenario and APFConfig "
    "documentation). The position controller saturates along the error, not per axis, so the planned straight "
    "segments stay straight.",
    "The 'share under d_AT' is our reading of the paper: the fraction of the samples under 40 cm (the "
    "histogram's samples) that are under 30 cm; the share among all samples is also reported.",
]


def _provenance() -> list[str]:
    """What is structural, what was calibrated (to which target), and what p-values mean."""
    lines = ["## What is built in and what was calibrated", ""]
    lines += ["- " + t for t in STRUCTURAL]
    lines += ["- calibrated: `%s` -> %s." % (params, target) for params, target in CALIBRATED]
    lines += ["- " + P_VALUE_NOTE, ""]
    return lines


def _report_md(result, figs: list[tuple[str, str]], table: str, logs: list[str], command: str) -> str:
    m = result.metrics
    n = result.experiment
    lines = ["# CoHaptics simulation: %s" % TITLES[n], "",
             "> **%s**" % MODEL_NOTICE, "",
             "Produced by `%s` on %s (Python %s, %s)." % (command, datetime.now().strftime("%Y-%m-%d %H:%M"),
                                                          platform.python_version(), platform.machine()), "",
             "In every run the renderer's SETPOINT frames went through the protocol codec into the emulated "
             "RecyGlide (the firmware's own `Device` code%s), and the worker model reacted to what the device "
             "actually rendered (contact position and depth from the servo pulses, motor duties)." % (
                 " on a virtual clock, in-process" if result.emulator == "in-process"
                 else " under the MicroPython unix port, real time; the worker felt the device's status reports"), "",
             "## Results", "", "```", table, "```", ""]
    lines += ["## Figures", ""]
    for cap, name in figs:
        lines += ["### %s" % cap, "", "![%s](%s)" % (cap, name), ""]
    if n == 3:
        lines += ["## Effect sizes: where the simulation agrees with the paper and where not", ""]
        lines += _differences_exp3(m) + [""]
        lines += _provenance()
        lines += ["- " + w for w in _WHY] + [""]
    elif n == 2:
        S = m["summary"]
        shorter = S["with"]["path_m"]["mean"] < S["static"]["path_m"]["mean"]
        lines += ["## Compared with the paper", "",
                  "- The paper (its experiment-2 text says \"as in case 4 of experiment 2\" for the 40-20 cm "
                  "window; experiment 1 is meant): with feedback the TCP path was shorter than around the static hand. Simulation: "
                  "%.3f m with feedback vs %.3f m static (%s)." % (S["with"]["path_m"]["mean"],
                                                                   S["static"]["path_m"]["mean"],
                                                                   "same direction" if shorter else "NOT the paper's direction"),
                  "- The paper gives no numbers for this experiment; the hand position and the A, B points are ours.",
                  "- " + _WHY[0], ""]
    else:
        c1 = m["per_seed_claims"]
        lines += ["## Compared with the paper", "",
                  "- The paper: median and IQR of the distance increase from case 1 to case 4, and in case 4 the "
                  "user never came closer than 0.1 m. Simulation: medians increase in %.0f %% of the seeds, IQRs in "
                  "%.0f %%; smallest distance in case 4: %.1f cm (mean over seeds)." % (
                      100 * m["medians_increasing_share"], 100 * m["iqrs_increasing_share"],
                      100 * m["summary"][-1]["min_m"]["mean"]),
                  "- Per seed, %s: %d of %d seeds%s (the paper's claim is about its one trial, so it is checked "
                  "per seed, not on the mean): **%s**." % (
                      c1["claim"], c1["seeds_holding"], c1["seeds"],
                      "; below in seeds %s at %s cm" % (", ".join(map(str, c1["seeds_below"])),
                                                         ", ".join("%.1f" % (100 * v) for v in c1["minima_below_m"]))
                      if c1["seeds_below"] else "", "reproduced" if c1["reproduced"] else "not reproduced"),
                  "- The modelled worker aims at a light cue (a quarter of the stroke) and corrects in units of the "
                  "felt contact displacement, so the kept distance and its spread scale with the rendering range; "
                  "the paper gives no numbers for this experiment.", "- " + _WHY[0], ""]
    if logs:
        lines += ["## Logs", "", "10 Hz CSV logs of the first seed: " + ", ".join("[%s](%s)" % (p, p) for p in logs), ""]
    lines += ["## Worker model parameters", "", "| parameter | value |", "|---|---|"]
    for k, v in m["parameters"]["worker"].items():
        lines.append("| %s | %s |" % (k, v))
    lines += ["", "All metrics and every parameter are in [metrics.json](metrics.json).", ""]
    return "\n".join(lines)


def write_outputs(result, out_dir: str | os.PathLike, command: str = "cohaptics") -> dict:
    """Write metrics.json, the figures, the 10 Hz logs of the first seed and
    report.md into out_dir (created). Returns {"table", "dir", "files"}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = result.metrics
    scn = result.scenario
    params = {"worker": _jsonable(scn.worker), "scenario": _jsonable(scn)}
    if hasattr(scn, "apf"):
        params["apf"] = _jsonable(scn.apf)
        params["render"] = _jsonable(scn.render)
    m["parameters"] = params
    m["model_notice"] = MODEL_NOTICE
    m["command"] = command
    m["python"] = sys.version.split()[0]
    table = format_table(m)
    figs = _plots(result, out)
    logs = []
    hz = scn.log_hz
    for key, tr in result.traces.items():
        nm = ("log_%s.csv" % key) if isinstance(key, str) else ("log_dsr%02dcm.csv" % round(key * 100))
        logs.append(Path(_write_log_csv(tr, hz, out / nm)).name)
    with open(out / "metrics.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(m), fh, indent=1)
    (out / "table.txt").write_text(table + "\n", encoding="utf-8")
    (out / "report.md").write_text(_report_md(result, figs, table, logs, command), encoding="utf-8")
    files = ["metrics.json", "report.md", "table.txt"] + [f for _, f in figs] + logs
    return {"table": table, "dir": str(out), "files": files, "figures": [f for _, f in figs]}
