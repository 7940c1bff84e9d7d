"""The simulated cell's node processes, built from a :class:`CellLayout`
out of the bus's own node classes (cohaptics.cell.robot/haptics/tracker):

* a **robot** node drives a :class:`SimRobot` whose kinematics are in the
  cell frame (:class:`CellKinematics`), on its own looped task
  (:class:`TaskGoals`);
* a **worker group** hosts a few workers, each a MODEL worker
  (:class:`SimWorker`), its haptics node and its emulated RecyGlide
  (``emu:``, real time). The model feels what the emulator rendered (servo
  pulses decoded), and its hand goes to the tracker as a mocap bridge would
  send it: CHP2 datagrams on loopback UDP, signed with the worker's bridge
  key, with the tracker's noise added;
* the **tracker** node reads those UDP streams through the mocap layer
  (guard, calibration, filter) and publishes each worker's points.

So the only shortcut against a real cell is the world itself: robots and
hands are simulated, everything from the mocap socket to the device's
firmware is the real code path.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any, Callable, Dict, Sequence

import numpy as np

from cohaptics.control import Goal
from cohaptics.mocap.pose_auth import PoseSigner, TrackerKey
from cohaptics.robot import SimRobot
from cohaptics.robot.kinematics import Kinematics
from cohaptics.sim.scenarios import TOOL_DOWN, ik_pose
from cohaptics.sim.worker import Percept

from .bus import BusConfig, Keys
from .config import CellKeys, HapticsNodeConfig, RobotNodeConfig, Roster
from .launcher import Control
from .world import CellLayout, RobotSpec, RobotTask, SimWorker

__all__ = ["TRACKER_NOISE", "CellKinematics", "TaskGoals", "roster_of", "sim_robot", "robot_node", "WorkerGroup",
           "tracker_node", "bridge_key_name", "bridge_keys", "paced"]

TRACKER_NOISE = 0.001  # m, sd per axis, as the simulated experiments' tracker


def bridge_key_name(worker: str) -> str:
    """The key-store name of worker ``w``'s (simulated) mocap bridge."""
    return "bridge." + worker


def bridge_keys(layout: CellLayout, store: Any = None) -> Dict[str, TrackerKey]:
    """Every worker's mocap bridge key from the key store (the run's own)."""
    from cohaptics.device import KeyStore

    ks = store if store is not None else KeyStore()
    return {w.name: TrackerKey(*ks.tracker(bridge_key_name(w.name))) for w in layout.workers}


def roster_of(layout: CellLayout) -> Roster:
    return Roster(tuple(w.name for w in layout.workers), tuple(r.name for r in layout.robots))


class CellKinematics(Kinematics):
    """A UR's kinematics with its base placed at ``base`` (a translation) in
    the cell frame: poses come out in the cell frame. A translation leaves
    the geometric Jacobian as it is."""

    def __init__(self, base: Sequence[float], **kw: Any) -> None:
        super().__init__(**kw)
        self.base = np.asarray(base, dtype=float)

    def fk(self, q: Sequence[float]) -> np.ndarray:
        T = super().fk(q).copy()
        T[:3, 3] += self.base
        return T

    def fk_jacobian(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        T, J = super().fk_jacobian(q)
        T = T.copy()
        T[:3, 3] += self.base
        return T, J


class TaskGoals:
    """A robot's :class:`RobotTask` as the robot node's goal source
    (``goal(tcp, now)`` as :class:`cohaptics.cycle.ControlCycle` asks it, cell
    frame in and out; the task's time from ``clock``, as before the cycle)."""

    def __init__(self, spec: RobotSpec, clock: Callable[[], float] = time.monotonic) -> None:
        self.spec, self.task, self.clock = spec, RobotTask(spec), clock
        self._base = np.asarray(spec.base, dtype=float)

    def goal(self, tcp: np.ndarray, now: float | None = None) -> Goal:
        g = self.task.goal(np.asarray(tcp, float) - self._base, self.clock())
        vel = None if g.velocity is None else np.asarray(g.velocity, float)
        return Goal(np.asarray(g.position, float) + self._base, vel, g.orientation)


def sim_robot(spec: RobotSpec) -> SimRobot:
    """A SimRobot at its task's start, kinematics in the cell frame."""
    kin = CellKinematics(spec.base)
    q0 = ik_pose(Kinematics(), spec.start(), TOOL_DOWN)
    return SimRobot(q0=q0, kinematics=kin)


def robot_node(layout: CellLayout, name: str, bus: BusConfig, keys: Keys, ck: CellKeys, **config: Any) -> Any:
    """The robot node of robot ``name`` (a RobotNode, not started)."""
    from cohaptics.sim.scenarios import sim_apf_config

    from .robot import RobotNode

    spec = layout.robot(name)
    cfg = RobotNodeConfig(name, roster_of(layout), **config)
    return RobotNode(bus, keys, cfg, sim_robot(spec), ck, goals=TaskGoals(spec), apf=sim_apf_config(allow_empty=True))


class WorkerGroup:
    """Workers ``names`` of the layout in one process: per worker a MODEL
    worker, its haptics node on an ``emu:`` RecyGlide and a CHP2 sender to
    the tracker's UDP port ``ports[w]``. :meth:`step` is one 10 ms step of
    all of them."""

    def __init__(self, layout: CellLayout, names: Sequence[str], bus: BusConfig, keys: Keys, ck: CellKeys,
                 ports: Dict[str, int], bridge_keys: Dict[str, TrackerKey], device: str = "emu:") -> None:
        from .haptics import HapticsNode

        roster = roster_of(layout)
        self.workers = {w: SimWorker(layout.worker(w), layout) for w in names}
        self.nodes = {w: HapticsNode(bus, keys, HapticsNodeConfig(w, roster), device, ck.robot, ck.haptics[w])
                      for w in names}
        self.signers = {w: PoseSigner(bridge_keys[w]) for w in names}
        self.ports = {w: int(ports[w]) for w in names}
        self.rng = {w: np.random.default_rng(layout.worker(w).seed ^ 0x5EED) for w in names}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.t0 = time.monotonic()

    def start(self) -> "WorkerGroup":
        for n in self.nodes.values():
            n.start()
        return self

    def _percept(self, w: str) -> Percept:
        dev = self.nodes[w].device
        emu = getattr(dev, "emulator", None)
        if emu is not None and hasattr(emu, "rendered"):
            r = emu.rendered()
            return Percept(r.position_mm, r.depth_mm, float(r.m1), float(r.m2))
        st = getattr(dev, "status", None)  # a device we cannot look inside: what it reports
        return Percept(st.position_mm, st.depth_mm, float(st.m1), float(st.m2)) if st is not None else Percept()

    def _tcp(self, w: str) -> np.ndarray | None:
        node = self.nodes[w]
        if node.last is None or node.last[0].robot is None:
            return None
        tcp = node.views[node.last[0].robot].body.get("tcp")
        return None if tcp is None else np.asarray(tcp, float)

    def step(self, dt: float) -> None:
        now = time.monotonic()
        for w, node in self.nodes.items():
            node.step()
            hand = self.workers[w].step(now - self.t0, dt, self._percept(w), self._tcp(w))
            seen = hand + self.rng[w].normal(0.0, TRACKER_NOISE, 3)
            self.sock.sendto(self.signers[w].packet(now, seen), ("127.0.0.1", self.ports[w]))

    def result(self) -> Dict[str, Any]:
        out = {}
        for w, sw in self.workers.items():
            info = sw.info()
            info["haptics_steps"] = self.nodes[w].steps
            out[w] = info
        return out

    def close(self) -> None:
        for n in self.nodes.values():
            n.close()
        self.sock.close()


def tracker_node(layout: CellLayout, bus: BusConfig, keys: Keys, ck: CellKeys, ports: Dict[str, int],
                 bridge_keys: Dict[str, TrackerKey]) -> Any:
    """The cell's tracker node: one CHP2 UDP source per worker (loopback),
    each behind the mocap layer's guard, calibration (identity: the world
    is in the cell frame) and filter.

    One clock for the node and its sources (live.ControllerClock): the node
    reads the time once per step and judges every worker's sample at it,
    while a UDP source stamps a sample when it is read, later in the step;
    under load the last workers' samples would lie "in the future" (the
    guard allows 5 ms) and be refused. With the shared clock a sample is
    stamped with the step that reads it."""
    from cohaptics.cycle import ControllerClock
    from cohaptics.mocap import HandTracker
    from cohaptics.mocap.sources import UdpPoseSource

    from .tracker import TrackerNode

    clock = ControllerClock()
    # freshness=None: the simulated bridges send CHP2 over loopback in this
    # machine (no path to sit on); a real bridge's --hand udp: source is CHP3.
    trackers = {w.name: HandTracker(UdpPoseSource(int(ports[w.name]), key=bridge_keys[w.name], clock=clock,
                                                  freshness=None))
                for w in layout.workers}
    return TrackerNode(bus, keys, trackers, ck.tracker, robots=[r.name for r in layout.robots], clock=clock)


def paced(control: Control, rate_hz: float, step: Callable[[float], None]) -> Dict[str, int]:
    """Call ``step(dt)`` at ``rate_hz`` until ``control.stopped``; late
    cycles are counted as deadline misses and not bursted."""
    from cohaptics.cycle import Pacer

    pacer = Pacer(1.0 / rate_hz)
    took: list = []
    while not control.stopped:
        now = pacer.begin()[0]
        step(pacer.period)
        took.append(time.monotonic() - now)
        time.sleep(pacer.wait_s())
    misses = pacer.misses
    took.sort()
    p99 = took[min(len(took) - 1, int(0.99 * len(took)))] if took else math.nan
    return {"steps": len(took), "deadline_misses": misses, "step_p99_ms": 1e3 * p99,
            "step_max_ms": 1e3 * took[-1] if took else math.nan}


def free_udp_ports(n: int) -> list[int]:
    """n UDP ports on 127.0.0.1 free right now (the kernel's picks)."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])

