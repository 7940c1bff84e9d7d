"""Figures of the simulated experiments (matplotlib, Agg backend, PNG).

Each function takes run traces (or their logs), writes one PNG and returns
its path. Every figure carries a note that the worker is a simulated model.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "MODEL_TAG",
    "figure_tag",
    "plot_distance",
    "plot_histogram",
    "plot_tcp_from_base",
    "plot_exp1_box",
    "plot_exp1_distance",
    "plot_exp2_paths",
    "is_png",
]

MODEL_TAG = "simulation - the worker is a MODEL, not a human subject"
_COLORS = {"none": "0.35", "without": "tab:blue", "with": "tab:orange", "static": "tab:blue"}
_LABELS = {"none": "no worker", "without": "without haptic feedback", "with": "with haptic feedback",
           "static": "static hand, no feedback"}


_TAG = contextvars.ContextVar("cohaptics_figure_tag", default=MODEL_TAG)


@contextlib.contextmanager
def figure_tag(tag: str):
    """Figures made inside say ``tag`` in their corner instead of MODEL_TAG
    (``cohaptics analyze`` of real runs: they are not a model)."""
    token = _TAG.set(tag)
    try:
        yield
    finally:
        _TAG.reset(token)


def _since_start(t: Any) -> np.ndarray:
    """Times relative to the run's first sample (a real run's clock is monotonic time since boot)."""
    t = np.asarray(t, float)
    return t - t[0] if t.size else t


def _finish(fig, path: str | os.PathLike) -> str:
    fig.text(0.995, 0.005, _TAG.get(), ha="right", va="bottom", fontsize=7, color="0.4", style="italic")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_distance(logs: dict, path: str | os.PathLike, *, d_at: float = 0.30, window: float = 0.40,
                  d_act: float = 0.10) -> str:
    """Robot-hand distance over time, one panel per condition, with the d_AT
    line (paper's Fig. 'ex3'). logs: condition -> log dict (t, d)."""
    conds = [c for c in ("without", "with", "static") if c in logs]
    fig, axes = plt.subplots(len(conds), 1, figsize=(8, 2.6 * len(conds) + 0.4), sharex=True, squeeze=False)
    for ax, c in zip(axes[:, 0], conds):
        t = _since_start(logs[c]["t"])
        d = np.asarray(logs[c]["d"], float)
        ax.plot(t, np.where(np.isfinite(d), d, np.nan), color=_COLORS[c], lw=0.9)
        top = max(1.0, 1.05 * float(np.max(d[np.isfinite(d)]))) if np.isfinite(d).any() else 1.0
        ax.axhline(d_at, color="red", lw=1.2, label="d_AT = %.2f m" % d_at)
        ax.axhline(window, color="0.5", lw=0.8, ls=":", label="cue starts (%.2f m)" % window)
        ax.axhline(d_act, color="red", lw=0.8, ls="--", label="d_ACT = %.2f m" % d_act)
        ax.set_ylim(0, top)  # at least 1 m, and every sample in view
        ax.set_ylabel("d_RO (m)")
        ax.set_title(_LABELS[c], fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Robot-hand distance, collaborative task (10 Hz log)", fontsize=11)
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    return _finish(fig, path)


def plot_histogram(logs: dict, path: str | os.PathLike, *, d_at: float = 0.30, window: float = 0.40,
                   bin_width: float = 0.025) -> str:
    """Histogram of the distance samples under the rendering window (paper's
    Fig. 'dmin5'), one panel per condition, same axes."""
    conds = [c for c in ("without", "with") if c in logs]
    bins = np.arange(0.0, window + 1e-9, bin_width)
    fig, axes = plt.subplots(1, len(conds), figsize=(4.2 * len(conds), 3.4), sharey=True, squeeze=False)
    for ax, c in zip(axes[0], conds):
        d = np.asarray(logs[c]["d"], float)
        d = d[np.isfinite(d) & (d < window)]
        ax.hist(d * 100, bins=bins * 100, color=_COLORS[c], edgecolor="white")
        ax.axvline(d_at * 100, color="red", lw=1.2)
        share = float(np.mean(d < d_at)) if d.size else float("nan")
        ax.set_title("%s\n%d samples < %.0f cm, %.0f %% < d_AT" % (_LABELS[c], d.size, window * 100, share * 100),
                     fontsize=9)
        ax.set_xlabel("d_RO (cm)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("samples (10 Hz)")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _finish(fig, path)


def plot_tcp_from_base(traces: dict, path: str | os.PathLike, path_m: Optional[Mapping[str, float]] = None,
                       path_source: str = "") -> str:
    """Distance of the TCP from the robot base over time for no worker /
    without / with haptics, trajectories 1-4 shaded (paper's Fig. 'u').

    path_m: the path length per condition to print, so the figure states the
    table's number (the report passes the metrics, from the 10 Hz log) and
    not a second one from the 100 Hz trace; ``path_source`` says where it
    comes from. Without it the length is measured on the trace."""
    from .metrics import path_length
    conds = [c for c in ("none", "without", "with") if c in traces]
    fig, axes = plt.subplots(len(conds), 1, figsize=(8, 2.3 * len(conds) + 0.4), sharex=True, squeeze=False)
    shades = ["#e8f0fe", "#fdf2e3", "#e9f7ec", "#f7e9f4"]
    for ax, c in zip(axes[:, 0], conds):
        tr = traces[c]
        t = _since_start(tr.t)
        r = np.linalg.norm(tr.tcp, axis=1)
        lab = tr.label
        for k in range(1, 5):
            idx = np.flatnonzero(lab == k)
            if idx.size:
                t0, t1 = t[idx[0]], t[idx[-1]]
                ax.axvspan(t0, t1, color=shades[k - 1], zorder=0)
                ax.text((t0 + t1) / 2, 0.02, str(k), ha="center", va="bottom", fontsize=9, color="0.3",
                        transform=ax.get_xaxis_transform())
        avoid = np.isin(tr.branch, (1, 2, 3))
        ax.plot(t, r, color=_COLORS[c], lw=0.9)
        if avoid.any():
            ax.plot(t, np.where(avoid, r, np.nan), color="red", lw=1.6, label="avoiding / FDCM")
            ax.legend(loc="upper right", fontsize=7)
        total = path_m[c] if path_m is not None and c in path_m else path_length(tr.tcp)
        timed = ", task time %.1f s" % tr.task_time if math.isfinite(tr.task_time) else ""  # real runs: not timed
        ax.set_title("%s: path %.2f m%s%s" % (_LABELS[c], total, path_source and " (%s)" % path_source, timed),
                     fontsize=9)
        ax.set_ylabel("|TCP| (m)")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("TCP distance from the robot base (trajectories 1-4: cube 1, cube 2, cylinder 1, cylinder 2)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    return _finish(fig, path)


def plot_exp1_box(distances: dict, path: str | os.PathLike) -> str:
    """Box plot of the distance kept for each rendering range (paper's Fig.
    'dmin2'). distances: d_SR (m) -> array of distances (m)."""
    keys = sorted(distances)
    fig, ax = plt.subplots(figsize=(6, 4))
    data = [np.asarray(distances[k], float) * 100 for k in keys]
    ax.boxplot(data, whis=1.5, showfliers=True, flierprops={"markersize": 2})
    ax.set_xticks(range(1, len(keys) + 1))
    ax.set_xticklabels(["case %d\nd_SR = %.0f cm" % (i + 1, k * 100) for i, k in enumerate(keys)], fontsize=8)
    ax.axhline(10, color="red", lw=0.8, ls="--", label="0.1 m")
    ax.set_ylabel("distance to the static point (cm)")
    ax.set_title("Experiment 1: blind circling guided by the rendered distance", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _finish(fig, path)


def plot_exp1_distance(logs: dict, path: str | os.PathLike) -> str:
    """Distance to the static point over time for each range (paper's Fig.
    'dmin3'). logs: d_SR -> log dict."""
    keys = sorted(logs)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for i, k in enumerate(keys):
        ax.plot(_since_start(logs[k]["t"]), np.asarray(logs[k]["d"]) * 100, lw=0.8, label="case %d (%.0f cm)" % (i + 1, k * 100))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("d_A (cm)")
    ax.legend(fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    ax.set_title("Experiment 1: distance to the static point", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _finish(fig, path)


def plot_exp2_paths(traces: dict, hand: Sequence[float], path: str | os.PathLike) -> str:
    """TCP paths A -> B with a static hand and with feedback (paper's Fig.
    'dmin1'): top view and side view."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
    for c in ("none", "static", "with"):
        if c not in traces:
            continue
        tr = traces[c]
        L = float(np.sum(np.linalg.norm(np.diff(tr.tcp, axis=0), axis=1)))
        ls = ":" if c == "none" else "-"
        lab = "%s (%.2f m)" % (_LABELS[c] if c != "none" else "no hand", L)
        ax1.plot(tr.tcp[:, 1], tr.tcp[:, 0], ls, color=_COLORS[c], label=lab)
        ax2.plot(tr.tcp[:, 1], tr.tcp[:, 2], ls, color=_COLORS[c], label=lab)
        if c == "with":
            ax1.plot(tr.hand[:, 1], tr.hand[:, 0], color=_COLORS[c], lw=0.6, alpha=0.6)
            ax2.plot(tr.hand[:, 1], tr.hand[:, 2], color=_COLORS[c], lw=0.6, alpha=0.6)
    h = np.asarray(hand, float)
    for ax, j in ((ax1, 0), (ax2, 2)):
        ax.plot(h[1], h[j], "k*", ms=10, label="hand (start)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("y (m)")
    ax1.set_ylabel("x (m)")
    ax2.set_ylabel("z (m)")
    ax1.set_title("top view", fontsize=9)
    ax2.set_title("side view", fontsize=9)
    ax2.legend(fontsize=7, loc="upper right")
    fig.suptitle("Experiment 2: TCP path A -> B around the worker's hand", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _finish(fig, path)


def is_png(path: str | os.PathLike) -> bool:
    """True if the file exists, is non-empty and starts with the PNG signature."""
    p = Path(path)
    if not p.is_file() or p.stat().st_size <= 8:
        return False
    with open(p, "rb") as fh:
        return fh.read(8) == b"\x89PNG\r\n\x1a\n"
