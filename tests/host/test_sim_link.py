"""The radio link model between renderer and emulated RecyGlide: frames move
only at connection events, lost events and bursts delay them, and the sweep
names the latency at which haptics stop helping."""

import numpy as np
import pytest

import cohaptics_protocol as P
from cohaptics.errors import ConfigError
from cohaptics.sim.link import LinkParams, RadioLink, run_link_sweep
from cohaptics.sim.runner import InProcessDevice
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.sweep_report import link_table



def _link(**kw):
    return RadioLink(InProcessDevice(), LinkParams(**kw), np.random.default_rng(1))


def _sp(seq):
    from cohaptics.control import HapticRenderer, RenderConfig

    return HapticRenderer(RenderConfig()).render(0.3).frame(seq)


def test_frames_move_only_at_connection_events():
    link = _link(interval_ms=30.0, jitter_ms=0.0)
    counts = []
    for k in range(30):  # 300 ms at 100 Hz
        link.send(_sp(k))
        link.advance(10)
        counts.append(link.frames)
    steps = np.diff([0] + counts)
    nz = np.nonzero(steps)[0]
    assert np.all(np.diff(nz) == 3) and np.all(steps[nz[1:]] == 3)  # one event per 30 ms, 3 frames each
    st = link.stats()
    assert st["delivered"] == link.frames and st["latency_max_ms"] <= 30.0 + 1e-9
    assert not link.errors  # every frame valid for the firmware


def test_latency_loss_and_bursts():
    link = _link(interval_ms=15.0, latency_ms=100.0, jitter_ms=0.0)
    link.send(_sp(0))
    link.advance(90)
    assert link.frames == 0
    link.advance(30)
    assert link.frames == 1 and 100.0 <= link.stats()["latency_mean_ms"] <= 115.0
    lossy = _link(interval_ms=10.0, loss=0.5, burst_rate_hz=2.0, burst_ms=200.0)
    for k in range(500):
        lossy.send(_sp(k & 0xFF))
        lossy.advance(10)
    st = lossy.stats()
    assert st["lost_events"] > 100 and st["bursts"] >= 1 and st["latency_max_ms"] >= 100.0
    with pytest.raises(ConfigError, match="interval_ms"):
        LinkParams(interval_ms=5.0)
    with pytest.raises(ConfigError, match="loss"):
        LinkParams(loss=1.0)


def test_link_sweep_small():
    m = run_link_sweep([0], scenario=Exp3Scenario(objects=1), latencies=(0.0, 400.0), losses=(0.5,),
                       progress=False)
    assert [r["parameter"] for r in m["settings"]] == ["ideal", "latency_ms", "latency_ms", "loss"]
    assert m["settings"][2]["mean_one_way_latency_ms"] > 400.0
    t = link_table(m)
    assert "MODEL" in t and "haptics stop helping at" in t
    assert set(m["thresholds"]) == {"min_distance_m", "share_under_d_at", "time_avoiding_s", "extra_path_m"}


def test_sweep_flags_are_for_experiment_3_only(tmp_path, capsys):
    from cohaptics.cli import main

    for flag in ("--link-sweep", "--sensitivity"):
        assert main(["experiment", "1", flag, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "experiment 3" in err


def test_threshold_is_where_the_benefit_is_gone_for_good():
    from cohaptics.sim.link import _thresholds

    def row(p, lat, d):
        return {"parameter": p, "mean_one_way_latency_ms": lat, "effects": {"k": {"sim": {"delta": d}}}}

    lat = [row("latency_ms", L, d) for L, d in ((0, 9), (100, 3), (200, 8), (400, 4), (800, -1), (1600, -2))]
    th = _thresholds([row("ideal", 0, 10)] + lat, ["k"])["k"]
    assert th["no_benefit_at_latency_ms"] == 800  # sign lost at 800 ms and beyond
    assert th["half_benefit_at_latency_ms"] == 400  # the dip at 100 ms does not count: 200 ms recovers
    th = _thresholds([row("ideal", 0, 10)] + lat[:-1] + [row("latency_ms", 1600, 2)], ["k"])["k"]
    assert th["no_benefit_at_latency_ms"] is None
