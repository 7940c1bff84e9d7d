"""Robot node: one robot, every worker in the roster, the APF against all of them.

Each step: read every tracker's newest POINTS (one message for all its
workers, :class:`PointsFeed`) into each worker's :class:`WorkerFeed` (guarded:
stale by measured age, missing, NaN, jump, bad MAC, replay, flood, delay,
unmeasured age). If any worker of
the roster is "position unknown", the step is a protective stop, in that
same step (so within one control period). Otherwise the APF controller runs
against all points of all workers. Then the haptics-lost policy: a worker
within ``near_m`` of the TCP whose haptics node is not alive (liveliness
token gone) or does not report cues confirmed holds the robot (``slow`` by
default: the one policy of :mod:`cohaptics.cycle`, as in the live loop). The
step is one :class:`cohaptics.cycle.ControlCycle`. The output goes to the RobotBackend,
and the node publishes its state (struct-packed, :func:`cohaptics.cell.bus.encode_state`,
sealed with the robot's key; the frame echoes the haptics hosts' challenges)
and its challenges (``echo/robot/<r>/...``) for the next points and reports:

``{"v": 2, "robot": r, "t": monotonic s, "tcp": [x,y,z], "links": [[x,y,z] x 7],
"branch": str, "stop": bool, "v_tcp": [vx,vy,vz], "nearest": worker|null, "reason": str|null, "haptics_lost": [workers],
"workers": {w: {"d": m|null, "mode": branch|null}}}``

Every geometry (tcp, links, v_tcp) is in the cell frame, at the q the step
decided on. ``d`` is w's distance to the TCP (null: position unknown);
``mode`` is the robot's branch when w is the nearest worker or the robot is
stopped (``protective_stop``), else null (the renderer derives it from d).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from cohaptics.control import APFConfig, APFController, Branch, HandSample
from cohaptics.cycle import ControlCycle, GoalCycler, HapticsGuard, default_goals
from cohaptics.robot import RobotBackend
from cohaptics.robot.kinematics import fk_frames

from .bus import (BUS_VERSION, KIND_STATE, BusConfig, BusError, Challenges, Inbox, Keys, Sealer, echo_subscriber,
                  encode_state, zenoh_put)
from .config import CellKeys, RobotNodeConfig
from .echo import Challenger, EchoBook
from .feeds import HealthFeed, HostFeed, PointsFeed
from .node import Node

__all__ = ["RobotNode", "RobotStep", "cell_links"]


def cell_links(kinematics: Any, q: Any, tcp_pose: Optional[np.ndarray] = None) -> np.ndarray:
    """The (7,3) joint-frame origins in the frame ``kinematics.fk`` reports
    (the cell frame). The DH chain is in the robot's own base frame; the
    placement a kinematics applies (e.g. :class:`cohaptics.cell.simnodes.CellKinematics`)
    is read off its own fk (``tcp_pose``: that fk at ``q``, if already known),
    so links and TCP share one frame by construction."""
    frames = fk_frames(kinematics.model, q)
    own = frames[6] if kinematics.tcp is None else frames[6] @ kinematics.tcp  # TCP, base frame
    cell = kinematics.fk(q) if tcp_pose is None else tcp_pose  # TCP, cell frame
    rot = cell[:3, :3] @ own[:3, :3].T  # placement = cell @ inv(own), both rigid
    return frames[:, :3, 3] @ rot.T + (cell[:3, 3] - rot @ own[:3, 3])


@dataclass
class RobotStep:
    """What one step decided (for tests, metrics and the state message)."""

    out: Any
    unknown: Dict[str, str]
    distances: Dict[str, Optional[float]]
    haptics_lost: Dict[str, str]
    halted: bool
    qd: np.ndarray
    owners: List[str] = field(default_factory=list)  # worker of each APF point (out.nearest indexes it)
    state: Any = None  # the RobotState the step decided on (its q and TCP go into the state message)


class _WorkerHands:
    """The robot node's estimate stage: every worker's guarded points as one
    HandSample (position unknown for one: the sample is invalid)."""

    def __init__(self, node: "RobotNode") -> None:
        self.node = node
        self.owners: List[str] = []
        self.points: Dict[str, np.ndarray] = {}
        self.unknown: Dict[str, str] = {}

    def update(self, now: float) -> HandSample:
        hand, self.owners, self.points, self.unknown = self.node._hands(now)
        return hand


class _NearWorkersCues:
    """The robot node's cue source: a worker within ``near_m`` of the TCP
    whose haptics node is not alive or not confirming cues."""

    def __init__(self, node: "RobotNode") -> None:
        self.node = node
        self.distances: Dict[str, Optional[float]] = {}
        self.lost_workers: Dict[str, str] = {}

    def lost(self, now: float, state: Any, out: Any) -> Optional[str]:
        node = self.node
        self.distances = node._distances(node._hands_in.points, state.tcp_position)
        self.lost_workers = node._haptics_lost(now, self.distances)
        return "; ".join(self.lost_workers.values()) if self.lost_workers else None

    def describe(self) -> str:
        return "cues confirmed"


@dataclass
class RobotNodeStats:
    steps: int = 0
    protective_stops: int = 0
    haptics_lost_steps: int = 0
    unknown_steps: Dict[str, int] = field(default_factory=dict)
    last_reason: Optional[str] = None


class RobotNode(Node):
    """Drives ``robot`` (a RobotBackend) for the cell; see the module docstring.

    cell_keys (:class:`cohaptics.cell.config.CellKeys`): ``tracker[t]``
    checks tracker node t's points (the roster says which workers it
    publishes), ``haptics[h]`` haptics host h's cue reports (by default one
    host per worker), ``robot[name]`` seals this node's state (its clock's
    skew does not matter: receivers measure ages with their challenges)."""

    kind = "robot"

    def __init__(self, bus: BusConfig, keys: Keys, config: RobotNodeConfig, robot: RobotBackend,
                 cell_keys: CellKeys, *, goals: Optional[GoalCycler] = None, apf: Optional[APFConfig] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, keys, config.name, rate_hz=config.rate_hz, clock=clock)
        point_keys, haptics_keys = cell_keys.tracker, cell_keys.haptics
        if config.name not in cell_keys.robot:
            raise BusError("robot node %s has no robot key to seal its state" % config.name)
        robot_key = cell_keys.robot[config.name]
        roster = config.roster
        missing = [t for t in roster.tracker_names if t not in point_keys]
        missing += [h for h in roster.host_names if h not in haptics_keys]
        if missing:
            raise BusError("robot node %s has no tracker or haptics key for %s" % (config.name, ", ".join(missing)))
        self.config, self.robot = config, robot
        self.apf = apf if apf is not None else APFConfig(allow_empty=True)
        self.controller = APFController(self.apf, robot.kinematics)
        self.goals = goals if goals is not None else GoalCycler(default_goals(robot))
        workers = roster.workers
        self.challenger = Challenger(clock, max_rtt=config.max_rtt)
        self.trackers = {t: PointsFeed(t, point_keys[t], keys.points(t), roster.workers_of(t), roster.points,
                                       self.challenger.stream(("tracker", t)), max_age=config.max_age)
                         for t in roster.tracker_names}
        self.feeds = {w: f for t in self.trackers.values() for w, f in t.workers.items()}
        self.feeds = {w: self.feeds[w] for w in workers}  # roster order
        self.hosts = {h: HostFeed(h, haptics_keys[h], keys.health(h), self.challenger.stream(("haptics", h)))
                      for h in roster.host_names}
        self.health = {w: HealthFeed(w, self.hosts[roster.host_of(w)], max_age=config.health_max_age)
                       for w in workers}
        self._points, self._reports = Inbox(roster.tracker_names, clock), Inbox(roster.host_names, clock)
        self._sealer = Sealer(robot_key)
        self._echoes = EchoBook(clock)
        self._challenges = Challenges(keys, "robot", config.name, self.challenger)
        self._state_key = keys.state(config.name)
        self._pub: Any = None
        self.stats = RobotNodeStats()
        self.last: Optional[RobotStep] = None
        self._hands_in = _WorkerHands(self)
        self._cues = _NearWorkersCues(self)
        guard = HapticsGuard(self._cues, config.policy, config.slow_fraction)
        self._cycle = ControlCycle(robot, self._hands_in, self.controller, self.goals, guard,
                                   period=1.0 / config.rate_hz)

    @property
    def inbox(self) -> Inbox:
        """The newest POINTS message per tracker (set ``inbox.observer`` to time arrivals)."""
        return self._points

    def _declare(self, session: Any) -> None:
        k = self.keys
        self._keep(self._points.subscriber(session, "%s/tracker/*/points" % k.base, k))
        self._keep(self._reports.subscriber(session, "%s/haptics/*/health" % k.base, k))
        self._keep(echo_subscriber(session, k, "haptics", self._echoes, self.config.roster.host_names, "robot",
                                   self.name))
        self._keep(session.liveliness().declare_subscriber(k.alive("haptics"), self._on_alive, history=True))
        self._pub = self._keep(session.declare_publisher(self._state_key))
        self._challenges.declare(session, self._keep)

    def _on_alive(self, sample: Any) -> None:
        feed = self.hosts.get(self.keys.name_of(sample.key_expr))
        if feed is not None:
            feed.alive = sample.kind == zenoh_put()

    def _hands(self, now: float) -> tuple:
        """(HandSample, owners, per-worker points, unknown reasons)."""
        pts: Dict[str, np.ndarray] = {}
        unknown: Dict[str, str] = {}
        for t, points in self.trackers.items():
            points.take(*self._points.take(t), now)
        for w, feed in self.feeds.items():
            p, why = feed.judge(now)
            if p is None:
                unknown[w] = why or "position unknown"
            else:
                pts[w] = p
        if unknown:
            why = "; ".join("%s: %s" % kv for kv in sorted(unknown.items()))
            return HandSample.invalid("position unknown: " + why), [], pts, unknown
        owners = [w for w, p in pts.items() for _ in range(len(p))]
        arr = np.vstack(list(pts.values())) if pts else np.zeros((0, 3))
        return HandSample(arr), owners, pts, unknown

    def _haptics_lost(self, now: float, dist: Dict[str, Optional[float]]) -> Dict[str, str]:
        lost = {}
        for h, host in self.hosts.items():
            host.take(*self._reports.take(h), now)
        for w, feed in self.health.items():
            d = dist.get(w)
            if d is not None and d <= self.config.near_m:
                why = feed.lost(now)
                if why is not None:
                    lost[w] = why
        return lost

    def decide(self, now: float) -> RobotStep:
        """One control step without the bus output: points -> APF -> policy -> robot."""
        cyc = self._cycle.step(now)
        hands, cues = self._hands_in, self._cues
        out, halt, lost = cyc.out, cyc.halt, cues.lost_workers
        self._book(out, hands.unknown, lost, halt)
        step = RobotStep(out, hands.unknown, cues.distances, lost, halt, np.zeros(6) if halt else np.asarray(cyc.qd),
                         hands.owners, cyc.state)
        self.last = step
        return step

    def _distances(self, pts: Dict[str, np.ndarray], tcp: np.ndarray) -> Dict[str, Optional[float]]:
        """Each worker's distance to the TCP (its nearest point; None: unknown), one vector op for all."""
        dist: Dict[str, Optional[float]] = dict.fromkeys(self.feeds)
        if pts:
            d = np.sqrt(((np.vstack(list(pts.values())) - tcp) ** 2).sum(axis=1)).tolist()
            i = 0
            for w, p in pts.items():
                dist[w] = min(d[i:i + len(p)])
                i += len(p)
        return dist

    def _book(self, out: Any, unknown: Dict[str, str], lost: Dict[str, str], halt: bool) -> None:
        s = self.stats
        s.steps += 1
        if halt:
            s.protective_stops += 1
            s.last_reason = out.reason if out.protective_stop else "haptics lost: %s" % "; ".join(lost.values())
        if lost:
            s.haptics_lost_steps += 1
        for w in unknown:
            s.unknown_steps[w] = s.unknown_steps.get(w, 0) + 1

    def state_body(self, step: RobotStep) -> Dict[str, Any]:
        """The JSON body of this node's state message (module docstring)."""
        out = step.out
        st = step.state if step.state is not None else self.robot.read_state()
        links = cell_links(self.robot.kinematics, st.q, st.tcp_pose)
        nearest = step.owners[out.nearest] if 0 <= out.nearest < len(step.owners) else None
        workers = {}
        for w, d in step.distances.items():
            mode = Branch.PROTECTIVE_STOP.value if d is None or out.protective_stop else (
                out.branch.value if w == nearest else None)
            workers[w] = {"d": d, "mode": mode}
        return {"v": BUS_VERSION, "robot": self.name, "t": self.clock(), "tcp": [float(x) for x in out.tcp_position],
                "links": [[float(x) for x in p] for p in links], "branch": out.branch.value, "stop": bool(step.halted),
                "v_tcp": [float(x) for x in out.v_tcp], "nearest": nearest,
                "reason": out.reason or None, "haptics_lost": sorted(step.haptics_lost), "workers": workers}

    def step(self) -> None:
        self._require_started()
        step = self.decide(self.clock())
        body = encode_state(self.state_body(step))
        self._pub.put(self._sealer.seal(KIND_STATE, self._state_key, body, self._echoes.take()))
        self._challenges.publish()
        self.steps += 1

    def _close_extra(self) -> None:
        # Whatever ends the node, the arm stops first.
        try:
            self.robot.stop()
        finally:
            self._pub = None
            self._challenges.close()
