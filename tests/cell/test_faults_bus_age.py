"""Issue 22 §2 and §3 on the cell bus (layout v2): ages are measured, keys are per cell.

The attack: a sender clock ±1.8 s off plus a TCP proxy that holds every
byte of that sender's link for 1.5 s (stepped mid-run, or ramped). Layout v1
read it as zero transit: 0 protective stops, the robot at full speed beside
the hand. Each run is scored against the *true* hand and against a run
without the attack (cell_attack.py). Every time bound is checked at every
control step after it, on that step's own clock: a step either sees the
fault or the test fails, however loaded the machine is.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from cohaptics.cell.bus import open_session
from cohaptics.robot import SimRobot

from cell_attack import DelayProxy, run_attack
from cell_helpers import PERIOD, Cell, FixedHand, all_clear, client_bus, pump

MAX_AGE = 0.07  # the derived default at 100 Hz: 2 periods + the 50 ms round-trip bound
TCP = SimRobot().read_state().tcp_position


def _skew_tracker(cell, skew):
    cell.tracker._sealer.wall = lambda: time.time() + skew


@pytest.fixture(scope="module")
def clean():
    return run_attack(max_age=MAX_AGE)


def _no_worse_than(attacked, clean):
    assert attacked.fast_near <= clean.fast_near, (attacked.fast_near, clean.fast_near)
    assert attacked.position_inside == 0
    assert attacked.accepted_late == 0, "points accepted after the delay exceeded max age + one period"
    assert attacked.haptics_far_late == 0, "the device rendered the robot farther than it truly was"


@pytest.mark.parametrize("skew", [1.8, -1.8])
def test_a_skewed_sender_behind_a_delaying_proxy_stops_the_robot_in_time(clean, skew):
    onset = 1.0
    s = run_attack(skew=skew, delay=lambda t: 1.5 if t >= onset else 0.0, onset=onset, skew_sender=_skew_tracker,
                   max_age=MAX_AGE)
    _no_worse_than(s, clean)
    # Detected at the first step after onset + max age + one period (accepted_late == 0 above, judged on
    # each step's own clock, so it holds however late a loaded machine runs the steps).
    assert s.stops > 0 and s.detected_after is not None
    assert set(s.reasons) & {"stale", "slow_echo", "no_echo"}


def test_a_delay_ramped_to_1_5_s_is_caught_once_it_exceeds_max_age(clean):
    """No gap in the stream for a staleness check to see: only the measured age can."""
    rate = 0.5  # s of delay per s
    onset = 1.0 + MAX_AGE / rate
    s = run_attack(skew=1.8, delay=lambda t: min(1.5, max(0.0, (t - 1.0) * rate)), onset=onset,
                   skew_sender=_skew_tracker, max_age=MAX_AGE)
    _no_worse_than(s, clean)
    assert s.stops > 0


class _Stepper:
    """Steps every node, scoring each step of a robot or haptics node at the
    time it started (``score(node, t)``; the step's own clock read is later)."""

    def __init__(self, cell):
        self.cell = cell

    def run(self, seconds, score):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for n in self.cell.nodes:
                t = time.monotonic()
                n.step()
                if n is not self.cell.tracker:
                    score(n, t)
            time.sleep(PERIOD)


@pytest.mark.parametrize("skew", [1.8, -1.8])
def test_a_dead_haptics_node_is_noticed_within_0_1_s_despite_the_skew(skew):
    c = Cell(workers=("w1",), robots=("r1",), hands={"w1": FixedHand(TCP + [0.0, 0.0, 0.5])})
    h = c.haptics["w1"]
    h._sealer.wall = lambda: time.time() + skew
    c.start()
    try:
        pump(c.nodes, 15.0, lambda: all_clear(c))
        r = c.robots["r1"]
        dead = time.monotonic()
        late = []
        c.haptics.pop("w1")  # it stops stepping: no more reports, its session (and token) stay
        # A protective stop (points late on a loaded host) is stricter than haptics-lost: also safe.
        _Stepper(c).run(0.4, lambda n, now: late.append(now - dead) if n is r and now - dead > 0.1 and "w1" not in
                        r.last.haptics_lost and not r.last.halted else None)
        assert not late, "robot steps %.3f s after the haptics node died still saw it cued" % late[0]
        assert r.last.halted or r.last.haptics_lost["w1"].startswith(("haptics report of w1 is",
                                                                        "haptics report refused"))
    finally:
        c.haptics["w1"] = h
        c.close()


def test_a_delayed_robot_state_is_not_rendered_and_the_robot_sees_the_stale_report():
    """States to haptics and reports to robots: both directions of one delayed link."""
    c = Cell(workers=("w1",), robots=("r1",), hands={"w1": FixedHand(TCP + [0.0, 0.0, 0.5])}, devices=None)
    holder = {}
    proxy = DelayProxy(c.port, lambda now: 1.5 if "onset" in holder and now >= holder["onset"] else 0.0)
    h = c.make_haptics("w1")
    h.bus = client_bus(proxy.port)
    c.haptics["w1"] = h
    r = c.robots["r1"]
    r._sealer.wall = lambda: time.time() + 1.8
    c.start()
    bad = []
    try:
        pump(c.nodes, 15.0, lambda: all_clear(c))
        onset = holder["onset"] = time.monotonic()

        def score(n, now):
            if now - onset > MAX_AGE + PERIOD:
                if n is r and "w1" not in r.last.haptics_lost and not r.last.halted:
                    bad.append("robot took a %.3f s old report" % (now - onset))
                if n is h and h.last[0].d is not None:
                    bad.append("device rendered d=%.3f from a delayed state" % h.last[0].d)
        _Stepper(c).run(0.6, score)
        assert not bad, bad[:3]
        assert h.last[0].mode == "protective_stop"
    finally:
        c.close()
        proxy.close()


def test_cell_a_points_are_refused_by_cell_b_even_under_the_same_keys():
    """Issue 22 §3: the tag binds the cell and the key expression."""
    a = Cell(workers=("w1",), robots=("r1",), devices=None)
    b = Cell(workers=("w1",), robots=("r1",), devices=None, tracker=False, router=False, port=a.port, keys=a.keys)
    b.kx = type(a.kx)("cellB")
    b.robots = {"r1": b.make_robot("r1")}
    relay = open_session(client_bus(a.port))
    pub = relay.declare_publisher(b.kx.points("tracker"))
    sub = relay.declare_subscriber(a.kx.points("tracker"), lambda s: pub.put(s.payload.to_bytes()))
    try:
        a.start()
        b.start()
        rb = b.robots["r1"]
        pump([*a.nodes, *b.nodes], 15.0, lambda: all_clear(a) and rb.last is not None and
             "bad_mac" in rb.last.unknown.get("w1", ""))
        assert all_clear(a), "cell A runs on its own points"
        assert rb.last.halted and "bad_mac" in rb.last.unknown["w1"]
        assert rb.feeds["w1"].guards[0].faults["bad_mac"] > 0
    finally:
        sub.undeclare()
        relay.close()
        b.close()
        a.close()


def test_the_age_limits_derive_from_the_period_and_the_round_trip():
    from cohaptics.cell.config import HapticsNodeConfig, RobotNodeConfig, Roster

    cfg = RobotNodeConfig("r1", Roster(("w1",), ("r1",)))
    assert cfg.max_age == pytest.approx(MAX_AGE) and cfg.health_max_age == pytest.approx(MAX_AGE)
    slow = RobotNodeConfig("r1", Roster(("w1",), ("r1",)), rate_hz=50.0, max_rtt=0.01)  # 2 x 20 ms + 10 ms
    assert slow.max_age == pytest.approx(0.05)
    assert HapticsNodeConfig("w1", Roster(("w1",), ("r1",))).state_max_age == pytest.approx(MAX_AGE)
    assert np.isclose(RobotNodeConfig("r1", Roster(("w1",), ("r1",)), max_age=0.03).max_age, 0.03)
