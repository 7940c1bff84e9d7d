"""Outputs of the sweeps (sensitivity, radio link, experiment 4): a table,
PNG figures, metrics.json and report.md in one folder. Every output says
that the worker is a simulated model."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .effects import EFFECT_METRICS, RATIO_BAND  # noqa: E402
from .plots import _finish  # noqa: E402
from .report import BANNER, _jsonable  # noqa: E402
from .worker import MODEL_NOTICE  # noqa: E402

__all__ = ["sensitivity_table", "plot_sensitivity", "write_sweep", "exp4_table", "plot_exp4_pareto", "link_table", "plot_link"]


def _f(v: float, sc: float, dg: int) -> str:
    return ("%+." + str(dg) + "f") % (v * sc) if math.isfinite(v) else "-"


def sensitivity_table(res) -> str:
    """One row per setting: the seed-mean delta of every effect; then the band."""
    keys = EFFECT_METRICS
    head = "%-24s %7s " % ("parameter", "value") + " ".join("%15s" % ("D " + lab[:12]) for _, lab, *_ in keys)
    lines = ["CoHaptics experiment 3: sensitivity of the haptics effects to the worker model", BANNER,
             "seeds %s per setting; one parameter at a time at the low / high end of its range" % (res.seeds,), "",
             head, "-" * len(head)]
    for r in res.settings:
        val = "" if not math.isfinite(r["value"]) else "%.3g" % r["value"]
        cells = " ".join("%15s" % (_f(r["effects"][k]["sim"]["delta"], sc, dg) + " " + u)
                         for k, _, u, sc, dg, _ in keys)
        lines.append("%-24s %7s %s%s" % (r["parameter"], val, cells, "" if r["completed"] else "  (a run did not finish)"))
    lines.append("-" * len(head))
    for k, lab, u, sc, dg, _ in keys:
        b = res.bands[k]
        lines.append("band of D %-28s %s .. %s %s (paper %s %s; ratio %.2f-%.2fx; paper inside: %s; overlaps %.1f-%.0fx: %s)"
                     % (lab, _f(b["delta_min"], sc, dg), _f(b["delta_max"], sc, dg), u, _f(b["paper_delta"], sc, dg),
                        u, b["ratio_min"], b["ratio_max"], "yes" if b["paper_inside"] else "NO", RATIO_BAND[0],
                        RATIO_BAND[1], "yes" if b["band_overlaps_half_to_double"] else "NO"))
    lines.append("%d runs in %.0f wall s" % (res.runs, res.wall_s))
    return "\n".join(lines)


def plot_sensitivity(res, path: str | Path) -> str:
    """One panel per effect: the delta at each parameter's low and high end
    (a vertical bar), the default, the paper's delta and its 1/2-2x band."""
    keys = EFFECT_METRICS
    params = [p for p in dict.fromkeys(r["parameter"] for r in res.settings) if p != "default"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.0 * len(keys), 4.2), squeeze=False)
    for ax, (k, lab, u, sc, dg, _) in zip(axes[0], keys):
        pd = res.bands[k]["paper_delta"] * sc
        lo, hi = sorted((pd * RATIO_BAND[0], pd * RATIO_BAND[1]))
        ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label="paper x 0.5-2")
        ax.axhline(pd, color="tab:green", lw=1.5, label="paper")
        ax.axhline(res.default["effects"][k]["sim"]["delta"] * sc, color="k", lw=1, ls="--", label="sim default")
        for i, p in enumerate(params):
            vals = [r["effects"][k]["sim"]["delta"] * sc for r in res.settings if r["parameter"] == p]
            ax.plot([i, i], [min(vals), max(vals)], color="tab:orange", lw=3)
            ax.plot([i] * len(vals), vals, "o", color="tab:orange", ms=4)
        ax.set_xticks(range(len(params)))
        ax.set_xticklabels(params, rotation=60, ha="right", fontsize=7)
        ax.set_title("D %s (%s)" % (lab, u), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _finish(fig, path)


def write_sweep(out_dir: str | Path, name: str, table: str, metrics: dict, figures: list[tuple[str, str]],
                command: str, notes: list[str] = ()) -> dict:
    """Write table.txt, metrics.json and report.md (figures already written
    into out_dir). Returns {"table", "dir", "files", "figures"}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = dict(metrics, model_notice=MODEL_NOTICE, command=command)
    with open(out / "metrics.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(metrics), fh, indent=1)
    (out / "table.txt").write_text(table + "\n", encoding="utf-8")
    md = ["# CoHaptics simulation: %s" % name, "", "> **%s**" % MODEL_NOTICE, "", "Produced by `%s`." % command, "",
          "## Results", "", "```", table, "```", ""]
    for cap, fn in figures:
        md += ["### %s" % cap, "", "![%s](%s)" % (cap, fn), ""]
    if notes:
        md += ["## Notes", ""] + ["- " + n for n in notes] + [""]
    md += ["All numbers are in [metrics.json](metrics.json).", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    figs = [f for _, f in figures]
    return {"table": table, "dir": str(out), "files": ["metrics.json", "report.md", "table.txt"] + figs,
            "figures": figs}


def as_dict(x: Any) -> Any:
    return asdict(x) if is_dataclass(x) and not isinstance(x, type) else x


# --- experiment 4 ---------------------------------------------------------------------------

_E4_ROWS = (("min. whole-body distance (all)", "min_whole_body_m", "cm", 100.0, 1),
            ("time within 0.1 m, whole body", "time_within_0_1_m_s", "s", 1.0, 2),
            ("robot speed within 0.3 m (mean)", "speed_within_0_3_m_mps", "cm/s", 100.0, 1),
            ("minimum distance (controller's own)", "min_distance_m", "cm", 100.0, 1),
            ("SSM's own rule: violation", "violation_s", "s", 1.0, 2),
            ("violation episodes", "violation_episodes", "", 1.0, 1),
            ("halted by safety (SSM stop, FDCM)", "halted_s", "s", 1.0, 2),
            ("task time", "task_time_s", "s", 1.0, 1),
            ("robot idle beyond no-worker run", "idle_extra_s", "s", 1.0, 2),
            ("extra path", "extra_path_m", "cm", 100.0, 1))


def exp4_table(m: dict) -> str:
    """Conditions side by side: safety then productivity, mean +- sd over seeds."""
    conds = m["conditions"]
    w = 34
    lines = ["CoHaptics experiment 4: ISO/TS 15066 SSM vs the paper's APF, with and without haptics", BANNER,
             "seeds %s; same cell, robot task and worker model as experiment 3; S_p(0) = %.3f m" % (
                 m["seeds"], m["sp0_m"]), "",
             "%-*s " % (w, "metric") + " ".join("%17s" % c for c in conds), "-" * (w + 18 * len(conds))]
    for label, key, unit, sc, dg in _E4_ROWS:
        cells = []
        for c in conds:
            st = m["summary"][c][key]
            if st["n"] == 0:
                cells.append("%17s" % "-")
                continue
            txt = ("%." + str(dg) + "f") % (st["mean"] * sc)
            if st["n"] > 1:
                txt += (" +- %." + str(dg) + "f") % (st["sd"] * sc)
            cells.append("%17s" % (txt + (" " + unit if unit else "")))
        lines.append("%-*s " % (w, label) + " ".join(cells))
    incomplete = [c for c in conds if not all(r[c]["completed"] for r in m["runs"])]
    if incomplete:
        lines.append("runs that did not finish the task: " + ", ".join(incomplete))
    lines.append("violation: the robot moving while the separation is below S_p for its actual speed")
    return "\n".join(lines)


def plot_exp4_pareto(m: dict, path: str | Path) -> str:
    """Safety against productivity: task time vs minimum distance and vs
    time in separation violation, per seed (small) and mean (large)."""
    conds = m["conditions"]
    colors = dict(zip(conds, ("tab:purple", "tab:blue", "tab:orange", "tab:green", "tab:red")))
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2))
    for ax, (key, lab, sc) in zip(axes, (("min_distance_m", "minimum distance (cm), higher is safer", 100.0),
                                         ("violation_s", "time in separation violation (s), lower is safer", 1.0))):
        for c in conds:
            xs = [r[c]["task_time_s"] for r in m["runs"]]
            ys = [r[c][key] * sc for r in m["runs"]]
            ax.plot(xs, ys, "o", ms=3, alpha=0.5, color=colors[c])
            ax.plot([np.nanmean(xs)], [np.nanmean(ys)], "o", ms=10, color=colors[c], label=c)
        ax.set_xlabel("task time (s), lower is more productive")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Experiment 4: safety vs productivity (Pareto view)", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.95))
    return _finish(fig, path)


# --- radio link sweep ----------------------------------------------------------------------------


def link_table(m: dict) -> str:
    """Effects per link setting, then the latency at which haptics stop helping."""
    keys = EFFECT_METRICS
    head = "%-12s %8s %11s " % ("setting", "value", "latency ms") + " ".join(
        "%15s" % ("D " + lab[:12]) for _, lab, *_ in keys)
    lines = ["CoHaptics experiment 3: the haptics effects against the radio link (renderer -> RecyGlide)", BANNER,
             "seeds %s; link model: connection events, jitter, loss, dropout bursts (assumed, not measured)"
             % (m["seeds"],), "", head, "-" * len(head)]
    for r in m["settings"]:
        val = "" if not math.isfinite(r["value"]) else "%.3g" % r["value"]
        cells = " ".join("%15s" % (_f(r["effects"][k]["sim"]["delta"], sc, dg) + " " + u) for k, _, u, sc, dg, _ in keys)
        lines.append("%-12s %8s %11.0f %s" % (r["parameter"], val, r["mean_one_way_latency_ms"], cells))
    lines.append("-" * len(head))
    for k, lab, *_ in keys:
        th = m["thresholds"][k]
        gone = th["no_benefit_at_latency_ms"]
        half = th["half_benefit_at_latency_ms"]
        lines.append("%-30s haptics stop helping at %s; half the benefit left at %s" % (
            "D " + lab + ":", "%.0f ms" % gone if gone is not None else "> %.0f ms (not within the sweep)" % th["max_latency_ms"],
            "%.0f ms" % half if half is not None else "> %.0f ms" % th["max_latency_ms"]))
    return "\n".join(lines)


def plot_link(m: dict, path: str | Path) -> str:
    """Each effect against the mean one-way latency (top) and the loss (bottom)."""
    keys = EFFECT_METRICS
    fig, axes = plt.subplots(2, len(keys), figsize=(3.6 * len(keys), 6.4), squeeze=False)
    ideal = m["settings"][0]
    for j, (k, lab, u, sc, dg, _) in enumerate(keys):
        for i, par in enumerate(("latency_ms", "loss")):
            rows = [r for r in m["settings"] if r["parameter"] == par]
            xs = [r["mean_one_way_latency_ms"] if par == "latency_ms" else r["value"] for r in rows]
            ys = [r["effects"][k]["sim"]["delta"] * sc for r in rows]
            ax = axes[i, j]
            ax.plot(xs, ys, "o-", color="tab:orange", label="sim D with link")
            ax.axhline(ideal["effects"][k]["sim"]["delta"] * sc, color="k", ls="--", lw=1, label="ideal link")
            ax.axhline(ideal["effects"][k]["paper"]["delta"] * sc, color="tab:green", lw=1.2, label="paper")
            ax.axhline(0.0, color="0.5", lw=0.8)
            ax.set_xlabel("mean one-way latency (ms)" if par == "latency_ms" else "loss per connection event")
            if par == "latency_ms":
                ax.set_xscale("log")  # every setting has some latency (connection events)
            ax.set_title("D %s (%s)" % (lab, u), fontsize=9)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _finish(fig, path)
