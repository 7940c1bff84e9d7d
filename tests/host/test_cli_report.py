"""What `cohaptics demo` writes agrees with itself: the path lengths in
tcp_from_base.png are the table's (both from the 10 Hz log, and the figure
says so). The figure titles are read where matplotlib receives them."""

import re

import matplotlib.axes

from cohaptics.sim.report import format_table, write_outputs
from cohaptics.sim.runner import run_experiment
from cohaptics.sim.scenarios import Exp3Scenario


def test_tcp_figure_path_lengths_are_the_tables(tmp_path, monkeypatch):
    res = run_experiment(3, [0], scenario=Exp3Scenario(objects=1), progress=False)
    titles = []
    real = matplotlib.axes.Axes.set_title

    def spy(self, label, *a, **kw):
        titles.append(str(label))
        return real(self, label, *a, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "set_title", spy)
    write_outputs(res, tmp_path / "o", "test")
    m = res.metrics
    want = {"no worker": m["no_worker"]["path_m"], "without haptic feedback": m["runs"][0]["without"]["path_m"],
            "with haptic feedback": m["runs"][0]["with"]["path_m"]}
    got = {}
    for t in titles:
        hit = re.match(r"(no worker|without haptic feedback|with haptic feedback): path ([0-9.]+) m \(10 Hz log\)", t)
        if hit:
            got[hit.group(1)] = hit.group(2)
    assert got == {k: "%.2f" % v for k, v in want.items()}, titles
    table = format_table(res.metrics)
    for k in ("without haptic feedback", "with haptic feedback"):
        assert got[k] + " m" in table
