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

from .effects import EFFECT_METRICS, RATIO_BAND  # noqa: E402
from .plots import _finish  # noqa: E402
from .report import BANNER, _jsonable  # noqa: E402
from .worker import MODEL_NOTICE  # noqa: E402

__all__ = ["sensitivity_table", "plot_sensitivity", "write_sweep"]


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
