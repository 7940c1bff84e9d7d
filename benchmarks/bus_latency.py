"""Issues 18 and 26 §3: tracker -> robot node -> haptics setpoint over the Zenoh bus (layout v2).

    python -m benchmarks.bus_latency            # every size (1/4/8 robots x 1/10/30 workers)
    python -m benchmarks.bus_latency --quick    # 1x1 and 4x10, fewer cycles
    python -m benchmarks --only bus             # the same rows in the benchmark table and results.json

The cell's real node classes (cohaptics.cell: TrackerNode, RobotNode,
HapticsNode), each with its own Zenoh client session, connected through a
router on 127.0.0.1 (scouting off), all in this process so one clock times
the whole path. One cycle, lock-step: the tracker publishes one POINTS
message for every worker (CHB2, echoing the robots' challenges); as soon as every robot's session has received it,
each robot node steps (guard, APF against all workers, SimRobot, sealed
state); as soon as every haptics session has every robot's state, each
haptics node steps (verify, choose the most critical robot, render the
setpoint; no device: the renderer's setpoint is the end of the path). The
cycle's latency is publish -> last setpoint.

Baseline: the same path in one process without the bus, as ``cohaptics
run`` does it: the guarded hand trackers, the APF controller on all points,
one renderer per worker. Ratio = bus / baseline (how much the bus costs).

Scaling: 1/4/8 robots x 1/10/30 workers. Because every node runs in this
one process on this 2-core machine, a cycle's latency *includes every
node's compute* (N robot steps and M haptics steps back to back); on a real
cell each robot's node has its own PC. "Deadline miss": a cycle longer than
the 10 ms control period. CPU per node: process CPU time of one step of one
robot node, and of one haptics node (their growth with workers/robots is
the per-node cost line).
"""

from __future__ import annotations

import gc
import threading
import time
from typing import Any, Dict, List, Optional

import numpy as np

from .common import Row, median, p99

PERIOD_S = 0.01
ROBOTS = (1, 4, 8)
WORKERS = (1, 10, 30)
TARGET = (4, 10)
TARGETS = {TARGET: 5.0, (1, 1): 2.0}  # p99 ms (issue 26 §3)


class _Held:
    """A tracked hand held still (a real PoseSource: sampled now)."""

    def __init__(self, position: np.ndarray) -> None:
        self.position = np.asarray(position, float)

    def read(self) -> Any:
        from cohaptics.mocap import PoseSample

        return PoseSample(time.monotonic(), self.position)

    def take_fault(self) -> None:
        return None

    def close(self) -> None:
        pass


def _hands(m: int, seed: int = 0) -> np.ndarray:
    """m hands 0.35-0.9 m in front of the UR10's home TCP (no free drive)."""
    rng = np.random.default_rng(seed)
    base = np.array([-0.6, -0.2, 0.4])
    return base + rng.uniform(-0.3, 0.3, size=(m, 3)) + np.array([0.0, 0.5, 0.0])


class _Counter:
    """Messages that reached one node's inbox, and when (perf_counter) each
    sender's newest one arrived: the inbox's observer, so the benchmark adds
    no subscriber (and no GIL hand-off) of its own to the path it times."""

    def __init__(self, inbox: Any) -> None:
        self.n = 0
        self.at: Dict[str, float] = {}
        self.cv = threading.Condition()
        inbox.observer = self._on

    def _on(self, name: str) -> None:
        t = time.perf_counter()
        with self.cv:
            self.n += 1
            self.at[name] = t
            self.cv.notify_all()

    def wait(self, n: int, timeout: float = 2.0) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: self.n >= n, timeout)


class BusCell:
    """N robot nodes, M haptics nodes and one tracker node on a router."""

    def __init__(self, robots: int, workers: int) -> None:
        from cohaptics.cell.bus import BusConfig, Keys
        from cohaptics.cell.config import CellKeys, HapticsNodeConfig, RobotNodeConfig, Roster
        from cohaptics.cell.haptics import HapticsNode
        from cohaptics.cell.node import Router
        from cohaptics.cell.robot import RobotNode
        from cohaptics.cell.simnodes import free_tcp_port
        from cohaptics.cell.tracker import TrackerNode
        from cohaptics.mocap import HandTracker
        from cohaptics.robot import SimRobot

        ep = "tcp/127.0.0.1:%d" % free_tcp_port()
        self.router = Router(BusConfig((ep,), (), "router")).start()
        bus, keys = BusConfig((), (ep,)), Keys("bench")
        names = tuple("w%d" % j for j in range(workers))
        # One haptics host for every worker (one HEALTH message per host and step).
        roster = Roster(names, tuple("r%d" % i for i in range(robots)), hosts={"h0": names})
        ck = CellKeys.generate(roster)
        hands = _hands(workers)
        self.tracker = TrackerNode(bus, keys, {w: HandTracker(_Held(hands[j])) for j, w in enumerate(roster.workers)},
                                   ck.tracker, robots=roster.robots)
        # Lock-step cycles hold every node for the others: ages and round
        # trips would be faults; generous limits keep the nominal path timed.
        self.robots = [RobotNode(bus, keys, RobotNodeConfig(r, roster, max_age=1.0, health_max_age=10.0, max_rtt=1.0),
                                 SimRobot(), ck) for r in roster.robots]
        self.haptics = [HapticsNode(bus, keys, HapticsNodeConfig(names, roster, state_max_age=1.0, max_rtt=1.0),
                                    None, ck.robot, ck.haptics["h0"])]
        for n in [self.tracker, *self.robots, *self.haptics]:
            n.start()
        self.points_in = [_Counter(r.inbox) for r in self.robots]
        self.states_in = [_Counter(h.inbox) for h in self.haptics]
        self.m, self.k = 1, 0  # POINTS messages per cycle: one per tracker (v1: one per worker)
        self.robot_cpu: List[float] = []
        self.haptics_cpu: List[float] = []

    def cycle(self) -> tuple[float, float]:
        """One lock-step cycle: (worst path, whole cycle) in s, nan if a
        message was lost. A path tracker -> robot i -> haptics j is the
        points' arrival at i (after the tracker's step), i's step, i's
        state's arrival at j and j's step: what it takes when every node has
        its own core. The whole cycle runs every node here, one after another (bus waits included)."""
        self.k += 1
        t0 = time.perf_counter()
        self.tracker.step()
        if not all(c.wait(self.m * self.k) for c in self.points_in):
            return float("nan"), float("nan")
        hop1 = [max(c.at.values()) - t0 for c in self.points_in]
        done, took, n = [], [], len(self.robots)
        for i, r in enumerate(self.robots):
            a, c0 = time.perf_counter(), time.process_time()
            r.step()
            done.append(time.perf_counter())
            took.append(done[-1] - a)
            self.robot_cpu.append(time.process_time() - c0)
            # Each state's arrival is awaited before the next robot steps:
            # its callback needs the GIL, which the next step would hold.
            if not all(c.wait(n * (self.k - 1) + i + 1) for c in self.states_in):
                return float("nan"), float("nan")
        worst = 0.0
        for h, c in zip(self.haptics, self.states_in):
            a, c0 = time.perf_counter(), time.process_time()
            h.step()
            own = time.perf_counter() - a
            self.haptics_cpu.append(time.process_time() - c0)
            for i, r in enumerate(self.robots):
                worst = max(worst, hop1[i] + took[i] + (c.at[r.name] - done[i]) + own)
        return worst, time.perf_counter() - t0

    def close(self) -> None:
        for n in [*self.haptics, *self.robots, self.tracker]:
            n.close()
        self.router.close()


def baseline_cycle(robots: int, workers: int):
    """The one-process path: trackers -> APF per robot -> renderer per worker."""
    from cohaptics.control import APFConfig, APFController, HandSample, HapticRenderer
    from cohaptics.live import GoalCycler, default_goals
    from cohaptics.mocap import HandTracker
    from cohaptics.robot import SimRobot

    hands = _hands(workers)
    trackers = [HandTracker(_Held(h)) for h in hands]
    sims = [SimRobot() for _ in range(robots)]
    ctrls = [APFController(APFConfig(allow_empty=True), s.kinematics) for s in sims]
    goals = [GoalCycler(default_goals(s)) for s in sims]
    renderers = [HapticRenderer() for _ in range(workers)]

    def cycle() -> float:
        t0 = time.perf_counter()
        now = time.monotonic()
        ests = [t.update(now) for t in trackers]
        pts = np.array([e.position if e.ok else (np.nan,) * 3 for e in ests])
        hand = HandSample(pts) if all(e.ok for e in ests) else HandSample.invalid("position unknown")
        best = [(np.inf, None)] * workers
        for s, c, g in zip(sims, ctrls, goals):
            st = s.read_state()
            out = c.step(st, hand, g.goal(st.tcp_position), PERIOD_S)
            s.apply(out.qd, PERIOD_S, free_drive=out.free_drive, stop=out.protective_stop)
            d = np.linalg.norm(pts - out.tcp_position, axis=1)
            best = [min(b, (float(d[j]), out.branch.value)) for j, b in enumerate(best)]
        for r, (d, mode) in zip(renderers, best):
            r.render(d, mode)
        return time.perf_counter() - t0
    return cycle


def measure(robots: int, workers: int, cycles: int) -> Dict[str, float]:
    cell = BusCell(robots, workers)
    gc_on = gc.isenabled()
    try:
        for _ in range(20):  # warm up: every route declared, every code path hot
            cell.cycle()
        cell.robot_cpu.clear()
        cell.haptics_cpu.clear()
        gc.disable()
        both = np.array([cell.cycle() for _ in range(cycles)])
    finally:
        if gc_on:
            gc.enable()
        cell.close()
    base = baseline_cycle(robots, workers)
    for _ in range(20):
        base()
    b = np.array([base() for _ in range(cycles)])
    lat, whole = both[:, 0], both[:, 1]
    ok = np.isfinite(lat)
    good, whole = lat[ok], whole[ok]
    nan = float("nan")
    return {"p50_ms": 1e3 * median(good) if good.size else nan, "p99_ms": 1e3 * p99(good) if good.size else nan,
            "lost": int(np.count_nonzero(~ok)), "misses": int(np.count_nonzero(good > PERIOD_S)),
            "serial_p50_ms": 1e3 * median(whole) if whole.size else nan,
            "serial_misses": int(np.count_nonzero(whole > PERIOD_S)), "cycles": int(cycles),
            "base_p50_ms": 1e3 * median(b), "base_p99_ms": 1e3 * p99(b),
            "robot_cpu_ms": 1e3 * median(cell.robot_cpu), "haptics_cpu_ms": 1e3 * median(cell.haptics_cpu)}


def rows(quick: bool = False) -> list[Row]:
    """The latency rows at every size, then the per-node cost lines."""
    cycles = 60 if quick else 400
    sizes = [(1, 1), TARGET] if quick else [(n, m) for n in ROBOTS for m in WORKERS]
    res = {s: measure(*s, cycles) for s in sizes}
    out: list[Row] = []
    for (n, m), r in res.items():
        limit = TARGETS.get((n, m))
        target = limit is not None
        met = (r["p99_ms"] <= limit and r["misses"] == 0 and r["lost"] == 0) if target else None
        out.append(Row(18, "bus tracker->setpoint %dx%d p99" % (n, m), r["p99_ms"], "ms", r["base_p99_ms"],
                       "same path, one process, no bus", r["base_p99_ms"] / r["p99_ms"] if r["p99_ms"] else None,
                       "p99 <= %g ms, no misses at %dx%d" % (limit, n, m) if target else "", met,
                       "p50 %.2f ms (baseline %.2f); worst path > 10 ms in %d of %d cycles, %d lost; all nodes "
                       "serially in one process: p50 %.1f ms, %d cycles > 10 ms; CPU/step: robot node %.2f ms, "
                       "haptics node %.3f ms" % (r["p50_ms"], r["base_p50_ms"], r["misses"], r["cycles"], r["lost"],
                                                 r["serial_p50_ms"], r["serial_misses"], r["robot_cpu_ms"],
                                                 r["haptics_cpu_ms"]), extra=r))
    out += _linearity_rows(res)
    return out


def _linearity_rows(res: Dict[tuple, Dict[str, float]]) -> list[Row]:
    """Robot node CPU per step against workers (at the fewest robots):
    linear means cost(M) <= 1.1 * M/M0 * cost(M0) + the fixed part."""
    n0 = min(n for n, _ in res)
    ms = sorted(m for n, m in res if n == n0)
    if len(ms) < 2:
        return []
    c = {m: res[(n0, m)]["robot_cpu_ms"] for m in ms}
    fixed = max(0.0, c[ms[0]] - (c[ms[1]] - c[ms[0]]) / (ms[1] - ms[0]) * ms[0])
    rows_: list[Row] = []
    for m in ms[1:]:
        per_w0 = (c[ms[1]] - fixed) / ms[1]
        linear = c[m] <= 1.1 * (fixed + per_w0 * m) + 0.05
        rows_.append(Row(18, "robot node CPU/step, %d workers" % m, c[m], "ms", c[ms[0]],
                         "%d worker%s" % (ms[0], "" if ms[0] == 1 else "s"), c[m] / c[ms[0]] if c[ms[0]] else None,
                         "linear in workers", linear, "fixed part %.3f ms, %.3f ms per worker" % (fixed, per_w0)))
    return rows_


# --- the robot node's step in instructions (callgrind Ir: stable under load) --------------------------------------


def _node_child(workers: int, steps: int, one_host: bool) -> None:
    """Under callgrind: one robot node stepped in-process, fed each step what a
    cell delivers (its tracker's POINTS and its hosts' HEALTH, echoing its
    newest challenge); os.getppid() marks each step's own part."""
    import os

    from cohaptics.cell import bus as B
    from cohaptics.cell.config import CellKeys, RobotNodeConfig, Roster
    from cohaptics.cell.robot import RobotNode
    from cohaptics.robot import SimRobot

    names = tuple("w%d" % j for j in range(workers))
    roster = Roster(names, ("r0", "r1", "r2", "r3"), hosts={"h0": names} if one_host else None)
    ck, kx = CellKeys.generate(roster), B.Keys("bench")
    node = RobotNode(B.BusConfig(connect=("tcp/127.0.0.1:9",)), kx,
                     RobotNodeConfig("r0", roster, max_age=10.0, health_max_age=10.0, max_rtt=10.0), SimRobot(), ck)

    class _Put:
        raw = b""

        def put(self, raw: bytes) -> None:
            self.raw = raw

    class _Session:
        def declare_publisher(self, key: str) -> _Put:
            return _Put()
    node.session, node._pub = object(), _Put()  # no bus: the step's own work only
    node._challenges.declare(_Session(), lambda h: h)
    for host in node.hosts.values():
        host.alive = True
    hands = _hands(workers)
    tracker = B.Sealer(ck.tracker["tracker"])
    hosts = {h: B.Sealer(ck.haptics[h]) for h in roster.host_names}

    def deliver() -> None:  # each sender echoes the newest nonce the robot sent it
        def echo(kind: str, name: str) -> list:
            got = B.decode_challenge(node._challenges._pubs[(kind, name)].raw)
            return [got[1]] if got else []
        body = B.encode_points(time.monotonic(), dict(zip(names, hands)), 1)
        node._points.put("tracker", tracker.seal(B.KIND_POINTS, kx.points("tracker"), body, echo("tracker", "tracker")))
        for h, sealer in hosts.items():
            rep = [{"worker": w, "cued": True, "reason": "cues confirmed", "robot": "r0", "d": 0.5}
                   for w in roster.workers_on(h)]
            node._reports.put(h, sealer.seal(B.KIND_HEALTH, kx.health(h), B.encode_health(rep), echo("haptics", h)))
    for _ in range(30):
        deliver()
        node.step()
    os.getppid()
    for _ in range(steps):
        deliver()
        os.getppid()
        node.step()
        os.getppid()
    if node.last.unknown or node.last.haptics_lost:
        raise SystemExit("the measured steps were not on the nominal path: %s" % node.last.unknown)


def node_ir(workers: int, one_host: bool, steps: int = 40) -> float:
    """Ir of one robot-node step (median-free: callgrind counts are exact to ~0.1 %)."""
    import sys

    from .instructions import callgrind

    cmd = [sys.executable, "-m", "benchmarks.bus_latency", "--node-child", str(workers), str(steps),
           "one" if one_host else "each"]
    parts, _ = callgrind(cmd, marker="getppid")
    per_step = parts[2::2][:steps]
    return sum(per_step) / len(per_step)


V1_ROBOT_STEP_IR = {1: 1.21e6, 10: 3.41e6}  # layout v1 (4bd37fc), the same step under the same script


def ir_rows(quick: bool = False) -> list[Row]:
    """The robot node's step in Ir: one health host for all workers against
    one per worker (v1's message pattern) in this run; v1's own figure in the note."""
    out = []
    for m in (1, 10):
        one, each = node_ir(m, True), node_ir(m, False)
        out.append(Row(26, "robot node step, %d worker%s, Ir" % (m, "" if m == 1 else "s"), one, "Ir", each,
                       "same step, a HEALTH message per worker", each / one, "<= 0.5 x layout v1's %.2fM Ir"
                       % (V1_ROBOT_STEP_IR[m] / 1e6), one <= 0.5 * V1_ROBOT_STEP_IR[m],
                       "layout v1 took %.2fM Ir for the same step (measured once, commit 4bd37fc): %.0f %% of it"
                       % (V1_ROBOT_STEP_IR[m] / 1e6, 100.0 * one / V1_ROBOT_STEP_IR[m])))
    return out


def main(argv: Optional[List[str]] = None) -> int:
    import argparse

    from .common import format_table

    p = argparse.ArgumentParser(prog="python -m benchmarks.bus_latency", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="1x1 and 4x10 only, 60 cycles each (figures mean little)")
    p.add_argument("--instructions", action="store_true",
                   help="only the robot node's step in callgrind Ir (needs valgrind: apt-get install valgrind)")
    p.add_argument("--node-child", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.node_child:
        w, n, hosts = args.node_child
        _node_child(int(w), int(n), hosts == "one")
        return 0
    print(format_table(ir_rows(args.quick) if args.instructions else rows(args.quick)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
