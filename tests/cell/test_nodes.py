"""The cell's nodes in one process, each with its own Zenoh session on loopback:
a router, a tracker node, robot nodes (SimRobot) and haptics nodes (emu: devices)."""

from __future__ import annotations

import numpy as np
import pytest

from cohaptics.cell.haptics import Choice, choose
from cohaptics.robot import SimRobot

from cell_helpers import Cell, FixedHand, all_clear, pump

TCP = SimRobot().read_state().tcp_position


@pytest.fixture
def cell(request):
    made = []

    def make(**kw):
        c = Cell(**kw).start()
        made.append(c)
        return c
    yield make
    for c in made:
        c.close()


def test_every_robot_sees_every_worker_and_haptics_render_the_nearest(cell):
    hands = {"w1": FixedHand(TCP + [0.0, 0.0, 0.5]), "w2": FixedHand(TCP + [0.0, 0.0, 0.9])}
    c = cell(workers=("w1", "w2"), robots=("r1", "r2"), hands=hands)
    pump(c.nodes, 3.0, until=lambda: all_clear(c) and all(h.last and h.last[0].d for h in c.haptics.values()))
    assert all_clear(c)
    for r in c.robots.values():
        tcp = r.robot.read_state().tcp_position
        for w, h in hands.items():
            assert r.last.distances[w] == pytest.approx(np.linalg.norm(h.position - tcp), abs=0.01)
    for w, h in c.haptics.items():
        choice, sp = h.last
        assert choice.d == pytest.approx(min(r.last.distances[w] for r in c.robots.values()), abs=0.02)
        assert h.device.cue_health().cued


def test_a_rostered_worker_whose_tracker_never_appears_stops_the_robot(cell):
    c = cell(workers=("w1", "ghost"), robots=("r1",), hands={"w1": FixedHand(TCP + [0.0, 0.0, 0.9])})
    q0 = c.robots["r1"].robot.read_state().q.copy()
    pump(c.nodes, 0.5)
    r = c.robots["r1"]
    assert r.stats.protective_stops == r.stats.steps and "ghost" in r.last.unknown
    assert "w1" not in r.last.unknown  # w1 is seen; the stop is for the ghost
    assert np.allclose(r.robot.read_state().q, q0)
    assert c.haptics["ghost"].last[0].mode == "protective_stop"  # the ghost's device warns too


def test_a_near_hand_is_cued_on_the_workers_device(cell):
    c = cell(workers=("w1",), robots=("r1",), hands={"w1": FixedHand(TCP + [0.25, 0.0, 0.0])})
    pump(c.nodes, 3.0, until=lambda: all_clear(c) and c.haptics["w1"].last[1].cue)
    choice, sp = c.haptics["w1"].last
    assert sp.cue and sp.position_mm > 0 and choice.robot == "r1"


def test_a_near_worker_without_cues_slows_the_robot(cell):
    """Haptics node up but its device cannot confirm cues: the slow policy."""
    hands = {"w1": FixedHand(TCP + [0.0, 0.0, 0.5])}
    c = cell(workers=("w1",), robots=("r1",), hands=hands, devices=None)
    h = c.make_haptics("w1", device=None).start()  # no device: reports cued false
    try:
        # (until its first echo the report's age is unmeasured: haptics lost too, for another reason)
        pump([*c.nodes, h], 5.0, until=lambda: bool(c.robots["r1"].last and "does not confirm cues" in
                                                     c.robots["r1"].last.haptics_lost.get("w1", "")
                                                     and not c.robots["r1"].last.unknown))
        r = c.robots["r1"]
        assert "does not confirm cues" in r.last.haptics_lost["w1"]
        assert not r.last.halted and r.stats.haptics_lost_steps > 0
        full = np.abs(r.last.out.qd).max()
        assert np.abs(r.last.qd).max() == pytest.approx(full * r.config.slow_fraction)
    finally:
        h.close()


def test_the_most_critical_robot_is_the_nearest_and_unknown_beats_all():
    views = {"a": Choice("a", 0.5, None), "b": Choice("b", 0.3, "position"), "c": Choice("c", 0.3, "collision_I")}
    assert choose(views).robot == "c"  # tie on d: the more severe branch
    views["d"] = Choice("d", None, "protective_stop")
    assert choose(views).robot == "d"  # cannot see the worker: warn
    assert choose({}).robot is None


def test_a_bad_node_spec_is_one_line_and_exit_2(capsys):
    from cohaptics.cell.spec import main

    assert main(['{"kind": "blimp", "bus": {"connect": ["tcp/127.0.0.1:1"]}}']) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "node kind 'blimp'" in err and "Traceback" not in err
    assert main(['{"kind": "robot", "bus": {"connect": ["tcp/10.1.1.1:7447"]}}']) == 2
    assert "not loopback" in capsys.readouterr().err
