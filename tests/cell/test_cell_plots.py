"""The cell's distance figure (issue 24 §5.9): every pair in view however
far (a pair whose minimum is 3.1 m used to fall off a 1.5 m axis), and both
threshold lines labelled."""

import numpy as np

from cohaptics.cell import plots
from cohaptics.cell.cell_log import CellLog, RobotTrack
from cohaptics.sim import plots as sim_plots


def test_cell_distance_plot_shows_far_pairs_and_labels_both_lines(tmp_path, monkeypatch):
    t = np.arange(200) * 0.01
    far = np.column_stack([np.full(200, 3.1) + 0.2 * np.sin(t), np.linspace(0.2, 1.0, 200)])
    log = CellLog({"r1": RobotTrack(t, np.zeros((200, 3)), np.zeros(200, np.int8), far)}, ["w1", "w2"])
    seen = []
    real = sim_plots._finish
    monkeypatch.setattr(sim_plots, "_finish", lambda fig, path: (seen.append(fig), real(fig, path))[1])
    plots.plot_cell_distance(log, tmp_path / "d.png", d_at=0.3, window=0.4)
    ax = seen[0].axes[0]
    assert ax.get_ylim()[1] >= np.nanmax(far)
    labels = [h.get_label() for h in ax.get_lines()]
    assert "d_AT 0.30 m" in labels and "cue starts 0.40 m" in labels
    assert (tmp_path / "d.png").is_file()
