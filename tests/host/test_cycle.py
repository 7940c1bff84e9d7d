"""The one control cycle and the one pacer (cohaptics.cycle, issue 25):
the order of the stages, the haptics-lost policy written once and applied
mid-run, the pacer's deadline books, and the import direction (cell and
live use the cycle; the cycle uses neither)."""

import ast
from pathlib import Path

import numpy as np
import pytest

from cohaptics.control import Branch
from cohaptics.cycle import (ControlCycle, CycleError, HapticsGuard, HapticsLostPolicy, Pacer, check_slow_fraction)

HOST = Path(__file__).resolve().parents[2] / "host" / "cohaptics"


class _Out:
    def __init__(self, qd, stop=False, free=False):
        self.qd, self.protective_stop, self.free_drive, self.branch = np.asarray(qd, float), stop, free, Branch.POSITION
        self.d_ro = 1.0


class _Log(list):
    def robot(self):
        log = self

        class Robot:
            applied = []

            def read_state(self):
                log.append("state")

                class S:
                    tcp_position = np.zeros(3)
                return S()

            def apply(self, qd, dt, *, free_drive, stop):
                log.append("apply")
                Robot.applied.append((np.array(qd), dt, free_drive, stop))

            def after_apply(self, dt):
                log.append("after_apply")
        return Robot()


def _parts(log, lost_at=(), qd=(1.0,) * 6):
    class Hands:
        def update(self, now):
            log.append("estimate")
            return "hand"

    class Goals:
        def goal(self, tcp, now):
            log.append("goal")
            return "goal"

    class Ctrl:
        def step(self, state, hand, goal, dt):
            log.append("controller")
            assert (hand, goal) == ("hand", "goal")
            return _Out(qd)

    class Cues:
        def lost(self, now, state, out):
            log.append("cues")
            return "link down" if now in lost_at else None

        def describe(self):
            return "cues confirmed"

    class Display:
        def show(self, out):
            log.append("render")
            return "setpoint"
    return Hands(), Ctrl(), Goals(), Cues(), Display()


def _stage(log):
    def stage(state, hand, out):
        log.append("stage")
        return out
    return stage


@pytest.mark.parametrize("policy, judged_before_apply", [("slow", True), ("stop", True), ("ignore-unsafe", False)])
def test_the_cycle_runs_its_stages_in_the_declared_order(policy, judged_before_apply):
    log = _Log()
    robot = log.robot()
    hands, ctrl, goals, cues, display = _parts(log)
    cycle = ControlCycle(robot, hands, ctrl, goals, HapticsGuard(cues, policy), display=display,
                         stages=[_stage(log)], period=0.008)
    step = cycle.step(1.0)
    head = ["state", "estimate", "goal", "controller", "stage"]
    tail = ["apply", "after_apply", "render"]
    assert log == (head + ["cues"] + tail if judged_before_apply else head + tail + ["cues"])
    assert step.setpoint == "setpoint" and step.lost is None and robot.applied[0][1] == 0.008


@pytest.mark.parametrize("policy", list(HapticsLostPolicy))
def test_the_policy_acts_on_the_cycles_the_cues_are_lost_mid_run(policy):
    """Cues confirmed, lost for cycles 3..5 (a fault mid-run), back: the
    robot gets the policy's command on exactly those cycles, and the books
    count one event and three cycles."""
    log = _Log()
    robot = log.robot()
    lost = {3.0, 4.0, 5.0}
    hands, ctrl, goals, cues, display = _parts(log, lost_at=lost)
    changes = []
    guard = HapticsGuard(cues, policy, 0.25, on_change=lambda on, why: changes.append((on, why)))
    cycle = ControlCycle(robot, hands, ctrl, goals, guard, display=display, period=0.01)
    for k in range(8):
        cycle.step(float(k))
    for k, (qd, dt, free, stop) in enumerate(robot.applied):
        held = float(k) in lost
        if held and policy is HapticsLostPolicy.STOP:
            assert stop, k
        elif held and policy is HapticsLostPolicy.SLOW:
            assert not stop and np.allclose(qd, 0.25), k
        else:
            assert not stop and np.allclose(qd, 1.0), k
    books = guard.books
    assert (books.events, books.cycles, books.reason, books.policy) == (1, 3, "link down", policy.value)
    assert books.seconds == pytest.approx(0.03)
    assert changes == [(True, "link down"), (False, "cues confirmed")]


def test_a_loss_before_the_first_confirmation_holds_the_robot_but_is_no_event():
    log = _Log()
    robot = log.robot()
    hands, ctrl, goals, cues, display = _parts(log, lost_at={0.0, 1.0})
    guard = HapticsGuard(cues, "stop")
    cycle = ControlCycle(robot, hands, ctrl, goals, guard, display=display)
    for k in range(3):
        cycle.step(float(k))
    assert [a[3] for a in robot.applied] == [True, True, False]
    assert (guard.books.events, guard.books.cycles) == (0, 2)


def test_bad_policy_fraction_and_period_are_one_line_errors():
    with pytest.raises(CycleError, match="use slow, stop, ignore-unsafe"):
        HapticsLostPolicy.parse("brake")
    with pytest.raises(CycleError, match="0..1"):
        check_slow_fraction(1.5)
    with pytest.raises(CycleError, match="> 0"):
        Pacer(0.0)
    log = _Log()
    with pytest.raises(CycleError, match="> 0"):
        ControlCycle(log.robot(), *(_parts(log)[:3]), HapticsGuard(_parts(log)[3]), period=-1.0)


def test_the_pacer_counts_a_late_cycle_and_resynchronises_instead_of_bursting():
    t = [10.0]
    pacer = Pacer(0.01, clock=lambda: t[0], duration=1.0)
    now, late, missed = pacer.begin()
    assert (now, missed) == (10.0, False)
    t[0] = 10.004
    assert pacer.wait_s() == pytest.approx(0.006)  # due at 10.010
    t[0] = 10.035  # 25 ms late: a miss, and the next is due a period after now, not at 10.020
    now, late, missed = pacer.begin()
    assert missed and late == pytest.approx(0.025) and pacer.misses == 1
    assert pacer.worst_late_s == pytest.approx(0.025)
    assert pacer.wait_s() == pytest.approx(0.01)
    t[0] = 10.046  # 1 ms late: within a period, not a miss
    assert pacer.begin()[2] is False and pacer.misses == 1
    assert pacer.running()
    t[0] = 11.0
    assert not pacer.running()


def test_the_pacer_stops_on_its_event():
    class Stop:
        flag = False

        def is_set(self):
            return self.flag

    stop = Stop()
    pacer = Pacer(0.01, stop=stop)
    assert pacer.running()
    stop.flag = True
    assert not pacer.running()


def _imports(path: Path) -> set:
    """Every module a file imports, function-level imports included."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_the_cycle_sits_below_live_cell_and_sim_and_cell_does_not_import_live():
    below = _imports(HOST / "cycle.py")
    assert not {m for m in below if m.split(".")[:2] in (["cohaptics", "live"], ["cohaptics", "cell"],
                                                         ["cohaptics", "sim"], ["cohaptics", "cli"])}
    for path in sorted((HOST / "cell").rglob("*.py")):
        assert "cohaptics.live" not in _imports(path), path.name


def test_the_haptics_lost_policy_and_the_pacer_are_written_once():
    """Only cohaptics.cycle acts on a policy's value or paces a loop by
    resynchronising a schedule; the loops call it."""
    for path in sorted(HOST.rglob("*.py")):
        if path.name == "cycle.py":
            continue
        src = path.read_text(encoding="utf-8")
        rel = path.relative_to(HOST).as_posix()
        assert "is HapticsLostPolicy." not in src and "== HapticsLostPolicy." not in src, rel  # acting on it
        assert "next_t = now" not in src, rel  # the resynchronising pacer, written again
