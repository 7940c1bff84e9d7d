"""Faults on the bus (issue 18): a tracker publishing NaN or jumps, a flood of
pose messages, a forger, a partition, a restarted router. In each: no robot
moves while any rostered worker is unknown, and everything recovers.

Nodes run in this process (stepped by the test, so every step is checked);
the router of the restart test is its own process, killed with SIGKILL."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.robot import SimRobot

from cell_faults import Proxy, RawTracker, kill9, spawn, wait_for
from cell_helpers import PERIOD, Cell, FixedHand, all_clear, free_port

TCP = SimRobot().read_state().tcp_position
NEAR = TCP + [0.0, 0.0, 0.5]


class Watch:
    """Steps the nodes and checks the safety rule after every robot step:
    a robot with an unknown worker halted in that step and did not move."""

    def __init__(self, cell: Cell, extra=()) -> None:
        self.cell, self.extra = cell, list(extra)
        self.reasons: set = set()
        self.halted_steps = 0

    def step(self) -> None:
        for x in self.extra:
            x.step()
        if self.cell.tracker is not None:
            self.cell.tracker.step()
        for r in self.cell.robots.values():
            q0 = r.robot.read_state().q.copy()
            r.step()
            if r.last.unknown:
                assert r.last.halted, "robot drove with %s unknown" % r.last.unknown
                assert np.array_equal(r.robot.read_state().q, q0), "robot moved with %s unknown" % r.last.unknown
                self.halted_steps += 1
                self.reasons.update(why.split(":")[0] for why in r.last.unknown.values())
        for h in self.cell.haptics.values():
            h.step()

    def run(self, seconds: float, until=None) -> bool:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.step()
            if until is not None and until():
                return True
            time.sleep(PERIOD)
        return until is None

    def until(self, pred, what: str, seconds: float = 5.0) -> None:
        assert self.run(seconds, pred), "timed out waiting for " + what


def unknown_because(cell: Cell, code: str) -> bool:
    r = cell.robots["r1"].last
    return r is not None and any(why.startswith(code) for why in r.unknown.values())


@pytest.fixture
def raw_cell():
    made = []

    def make(**kw):
        c = Cell(workers=("w1",), robots=("r1",), tracker=False, hands={"w1": FixedHand(NEAR)}, **kw).start()
        raw = RawTracker(c.port, c.kx, "w1", c.keys.tracker["tracker"], NEAR)
        made.append((c, raw))
        return c, raw, Watch(c, [raw])
    yield make
    for c, raw in made:
        raw.close()
        c.close()


def test_a_tracker_publishing_nan_or_jumps_stops_the_robot_until_fresh_valid_points(raw_cell):
    c, raw, w = raw_cell()
    w.until(lambda: all_clear(c), "the cell to run")
    raw.position = np.full(3, np.nan)
    w.until(lambda: unknown_because(c, "nonfinite"), "NaN to stop the robot")
    w.run(0.2)
    raw.position = NEAR.copy()
    w.until(lambda: all_clear(c), "recovery after NaN")
    raw.position = NEAR + [1.0, 0.0, 0.0]  # a relocalised marker: a metre in 10 ms
    w.until(lambda: unknown_because(c, "jump"), "the jump to stop the robot")
    w.until(lambda: all_clear(c), "recovery after consistent points")
    assert w.halted_steps > 0 and {"nonfinite", "jump"} <= w.reasons


def test_a_flood_of_pose_messages_and_a_forger_stop_the_robot_and_it_recovers(raw_cell):
    c, raw, w = raw_cell()
    w.until(lambda: all_clear(c), "the cell to run")
    raw.burst = 200
    w.until(lambda: unknown_because(c, "flood"), "the flood to stop the robot")
    raw.burst = 1
    w.until(lambda: all_clear(c), "recovery after the flood")
    forger = RawTracker(c.port, c.kx, "w1", TrackerKey.generate(), NEAR + [0.3, 0.0, 0.0])
    w.extra.append(forger)
    try:
        w.until(lambda: unknown_because(c, "other_sender"), "the forged points to be refused")
        assert c.robots["r1"].last.distances["w1"] is None  # the forged pose is never used
    finally:
        w.extra.remove(forger)
        forger.close()
    w.until(lambda: all_clear(c), "recovery after the forger left")


def test_a_partitioned_robot_node_stops_on_stale_data_and_recovers(raw_cell):
    port = free_port()
    proxy = Proxy(port)
    try:
        c, raw, w = raw_cell(port=port, robot_ports={"r1": proxy.port})
        w.until(lambda: all_clear(c), "the cell to run")
        proxy.cut = True
        w.until(lambda: unknown_because(c, "stale"), "the cut-off robot to see stale points")
        w.until(lambda: c.haptics["w1"].last[0].d is None, "the worker's device to warn of the lost robot")
        w.run(0.3)  # the partition lasts; the watch checks the robot stays put
        proxy.cut = False  # queued old points arrive first: they are stale, not used
        w.until(lambda: all_clear(c) and c.haptics["w1"].last[0].d is not None, "recovery after the partition")
    finally:
        proxy.close()


def test_a_killed_and_restarted_router_stops_every_robot_until_the_bus_is_back():
    port = free_port()
    spec = {"kind": "router", "bus": {"listen": ["tcp/127.0.0.1:%d" % port], "mode": "router"}}
    router = spawn(spec)
    c = None
    try:
        c = Cell(workers=("w1", "w2"), robots=("r1", "r2"), router=False, port=port,
                 hands={"w1": FixedHand(NEAR), "w2": FixedHand(TCP + [0.0, 0.4, 0.6])})
        wait_for(lambda: _starts(c), what="the nodes to join the router", procs=[router])
        w = Watch(c)
        w.until(lambda: all_clear(c), "the cell to run", seconds=8.0)
        kill9(router)
        w.until(lambda: all(r.last.unknown for r in c.robots.values()), "every robot to stop")
        w.run(0.3)
        router = spawn(spec)
        w.until(lambda: all_clear(c), "recovery after the router restarted", seconds=10.0)
        assert "stale" in w.reasons
    finally:
        if c is not None:
            c.close()
        kill9(router)


def _starts(c: Cell) -> bool:
    try:
        for n in c.nodes:
            n.start()
        return True
    except Exception:
        return False
