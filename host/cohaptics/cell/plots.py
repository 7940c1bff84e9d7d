"""Figures of a simulated cell run (matplotlib, Agg, PNG), each tagged with
cohaptics.sim.plots' MODEL note: the workers are models, not people."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cohaptics.sim import plots as sim_plots

from .cell_log import CellLog
from .metrics import decimate

__all__ = ["plot_cell_distance", "plot_cell_paths", "plot_cell"]


def plot_cell_distance(log: CellLog, path: str | os.PathLike, d_at: float, window: float) -> str:
    """d_RO over time, one panel per robot, one line per worker (10 Hz)."""
    plt = sim_plots.plt
    robots = list(log.robots)
    fig, axes = plt.subplots(len(robots), 1, figsize=(8, 2.2 * len(robots) + 0.6), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], robots):
        tr = decimate(log.robots[r])
        for i, w in enumerate(log.workers):
            ax.plot(tr.t, tr.d[:, i], lw=0.8, label=w)
        ax.axhline(d_at, color="red", lw=1.0, label="d_AT %.2f m" % d_at)
        ax.axhline(window, color="0.5", lw=0.8, ls=":", label="cue starts %.2f m" % window)
        seen = tr.d[np.isfinite(tr.d)]
        ax.set_ylim(0, max(1.5, 1.05 * float(seen.max())) if seen.size else 1.5)  # every pair in view
        ax.set_ylabel("%s d_RO (m)" % r)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=min(6, max(1, len(log.workers) + 2)))
    axes[-1, 0].set_xlabel("cell time (s)")
    fig.suptitle("Robot-worker distance per pair (red: d_AT = %.2f m)" % d_at, fontsize=11)
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    return sim_plots._finish(fig, path)


def plot_cell_paths(log: CellLog, path: str | os.PathLike) -> str:
    """Top view of every robot's TCP path (cell frame)."""
    plt = sim_plots.plt
    fig, ax = plt.subplots(figsize=(2.6 * max(2, len(log.robots)) + 1, 4.0))
    for r, tr in log.robots.items():
        ok = np.isfinite(tr.tcp).all(axis=1)
        ax.plot(tr.tcp[ok, 0], tr.tcp[ok, 1], lw=0.8, label=r)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, cell frame)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax.set_title("TCP paths, top view", fontsize=11)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return sim_plots._finish(fig, path)


def plot_cell(log: CellLog, out_dir: str | os.PathLike, d_at: float, window: float) -> list[str]:
    out = Path(out_dir)
    return [plot_cell_distance(log, out / "cell_distance.png", d_at, window),
            plot_cell_paths(log, out / "cell_paths.png")]
