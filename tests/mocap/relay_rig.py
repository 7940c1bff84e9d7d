"""An on-path relay between a signed tracker bridge and the live loop (issue 22 §2).

Everything real but the time: ``run_live`` with a SimRobot, the real
UdpPoseSource behind the real guard, the real tracker-side sender, and a
relay with real loopback UDP sockets in between that forwards every
authentic datagram unchanged, only later. Time is virtual (one float that
the loop's ``on_cycle`` advances by one period, in tracker steps of 2 ms),
so the figures are the same on a loaded machine. Loopback delivery is
synchronous on Linux, so "delivered at virtual time t" means "readable".

The true hand reaches for the TCP at HAND_SPEED, holds close by, withdraws,
and again. The sender stamps with its own clock (SENDER_OFFSET off the
host's); the relay's delay(t) is a profile (none, a ramp, a step).

Measured per cycle, against the TRUE hand:
  near_moving    the robot moves >= 0.1 m/s with the true hand < 0.1 m away;
  closest        the closest true distance while the robot moves >= 0.1 m/s;
  blind_position the position branch (no avoidance) while the true distance
                 is below d_AT minus what the hand covers in the maximum age;
  detect_s       from the first cycle whose newest delivered pose is truly
                 older than the maximum age to the first protective stop;
  too_old_used   cycles that acted (no protective stop) on a pose truly
                 older than the maximum age.

``python tests/mocap/relay_rig.py`` prints the table of issue 22 §2 for the
CHP3 path and for the unbounded CHP2 path (receive-stamped, as before).
"""

from __future__ import annotations

import asyncio
import math
import socket
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cohaptics.control.apf import Branch
from cohaptics.control.config import APFConfig
from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, default_goals, run_live
from cohaptics.mocap import HandTracker
from cohaptics.mocap.pose_auth import PoseSender, PoseSigner, TrackerKey
from cohaptics.mocap.sources import UdpPoseSource
from cohaptics.robot.sim import SimRobot

PERIOD = 0.01
TRACKER_STEP = 0.002  # a 500 Hz bridge
HAND_SPEED = 0.5  # m/s, the true hand's reach
SENDER_OFFSET = 1000.0  # the bridge's monotonic clock minus the host's
EPOCH = 1.7e9  # both wall clocks (NTP-synchronised): host virtual time + EPOCH
MOVING = 0.1  # m/s
NEAR = 0.1  # m


def no_delay(t: float) -> float:
    return 0.0


def ramp_to(top: float, start: float = 2.0, over: float = 4.0) -> Callable[[float], float]:
    return lambda t: top * min(1.0, max(0.0, (t - start) / over))


def step_to(top: float, at: float = 2.0) -> Callable[[float], float]:
    return lambda t: top if t >= at else 0.0


class VirtualTime:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Relay:
    """Forwards every datagram both ways, each ``delay(t)`` after it came, in
    order (``challenges_only``: only those from the receiver are delayed)."""

    def __init__(self, time: VirtualTime, receiver: tuple, delay: Callable[[float], float],
                 challenges_only: bool = False) -> None:
        self.time, self.receiver, self.delay, self.challenges_only = time, receiver, delay, challenges_only
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.sender: tuple | None = None
        self.queues: dict[bool, list[tuple[float, bytes, tuple]]] = {True: [], False: []}  # keyed "to the sender"
        self.forwarded = 0

    def pump(self) -> None:
        now = self.time()
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except BlockingIOError:
                break
            upstream = addr == self.receiver
            if not upstream:
                self.sender = addr
            dest = self.sender if upstream else self.receiver
            if dest is None:
                continue
            q = self.queues[upstream]
            due = now + (self.delay(now) if upstream or not self.challenges_only else 0.0)
            if q:
                due = max(due, q[-1][0])  # a relay keeps each direction's order
            q.append((due, data, dest))
        for q in self.queues.values():
            while q and q[0][0] <= now + 1e-9:
                _, data, dest = q.pop(0)
                self.sock.sendto(data, dest)
                self.forwarded += 1

    def close(self) -> None:
        self.sock.close()


class ReachingHand:
    """Reaches for the TCP at HAND_SPEED to ``close`` m, holds ``hold`` s, withdraws to ``far`` m, holds, repeats."""

    def __init__(self, start: np.ndarray, close: float = 0.05, far: float = 0.6, hold: float = 1.0) -> None:
        self.pos = np.array(start, dtype=float)
        self.close, self.far, self.hold = close, far, hold
        self.phase, self.since = "reach", 0.0

    def step(self, tcp: np.ndarray, t: float, dt: float) -> np.ndarray:
        d = tcp - self.pos
        dist = float(np.linalg.norm(d))
        u = d / dist if dist > 1e-9 else np.zeros(3)
        if self.phase == "reach":
            self.pos += u * min(HAND_SPEED * dt, max(0.0, dist - self.close))
            if dist <= self.close + 1e-6:
                self.phase, self.since = "hold_close", t
        elif self.phase == "hold_close" and t - self.since >= self.hold:
            self.phase = "withdraw"
        elif self.phase == "withdraw":
            self.pos -= u * HAND_SPEED * dt
            if dist >= self.far:
                self.phase, self.since = "hold_far", t
        elif self.phase == "hold_far" and t - self.since >= self.hold / 2:
            self.phase = "reach"
        return self.pos


@dataclass
class Figures:
    cycles: int = 0
    near_moving: int = 0
    closest: float = math.inf
    blind_position: int = 0
    too_old_used: int = 0
    stops: int = 0
    received: int = 0
    refused: int = 0
    first_too_old: float | None = None
    first_stop_after: float | None = None
    reasons: dict = field(default_factory=dict)

    @property
    def detect_s(self) -> float | None:
        if self.first_too_old is None or self.first_stop_after is None:
            return None
        return self.first_stop_after - self.first_too_old

    def row(self) -> str:
        return ("near_moving %d, closest %.1f cm, blind_position %d, too_old_used %d, refused %d of %d, stops %d, "
                "detect %s" % (self.near_moving, self.closest * 100, self.blind_position, self.too_old_used,
                               self.refused, self.received, self.stops,
                               "-" if self.detect_s is None else "%.3f s" % self.detect_s))


class Bridge:
    """The tracker side: one signed pose per TRACKER_STEP of the true hand, to the relay."""

    def __init__(self, make_sender: Callable, time: VirtualTime, dest: tuple) -> None:
        self.time = time
        self.sender = make_sender(dest, lambda: time() + SENDER_OFFSET, lambda: time() + EPOCH)
        self.made: dict[float, float] = {}  # sender stamp -> true host time it was made

    def send(self, pos: np.ndarray) -> None:
        ts = self.time() + SENDER_OFFSET
        self.sender.send(ts, pos)


def run(make_source: Callable, make_sender: Callable, delay: Callable[[float], float], *,
        seconds: float = 10.0, max_age: float = 0.04, cfg: APFConfig | None = None,
        delay_challenges_only: bool = False) -> Figures:
    """One run; make_source(clock, wall) -> UdpPoseSource bound on loopback;
    make_sender(dest, clock, wall) -> an object with send(ts, pos)."""
    cfg = cfg or APFConfig()
    vt = VirtualTime()
    source: UdpPoseSource = make_source(vt, lambda: vt() + EPOCH)
    relay = Relay(vt, source.address, delay, delay_challenges_only)
    bridge = Bridge(make_sender, vt, relay.address)
    robot = SimRobot()
    tcp = robot.read_state().tcp_position.copy()
    hand = ReachingHand(tcp + np.array([0.6, 0.0, 0.0]))
    fig = Figures()
    blind_below = cfg.d_at - HAND_SPEED * max_age
    last_tcp = [tcp]
    steps = int(round(PERIOD / TRACKER_STEP))

    def on_cycle(out) -> None:
        now = vt()
        tcp_now = robot.read_state().tcp_position.copy()
        speed = float(np.linalg.norm(tcp_now - last_tcp[0])) / PERIOD
        last_tcp[0] = tcp_now
        true_d = float(np.linalg.norm(hand.pos - tcp_now))
        fig.cycles += 1
        fig.near_moving += speed >= MOVING and true_d < NEAR
        if speed >= MOVING:
            fig.closest = min(fig.closest, true_d)
        fig.blind_position += out.branch is Branch.POSITION and true_d < blind_below
        stopped = out.branch is Branch.PROTECTIVE_STOP
        fig.stops += stopped
        if stopped:
            fig.reasons[tracker.verdict.code] = fig.reasons.get(tracker.verdict.code, 0) + 1
        latest = source._latest  # what this cycle's read returned (read() itself would challenge)
        too_old = latest is not None and now - (latest.source_t - SENDER_OFFSET) > max_age
        fig.too_old_used += too_old and not stopped
        if too_old and fig.first_too_old is None:
            fig.first_too_old = now
        if fig.first_too_old is not None and fig.first_stop_after is None and stopped:
            fig.first_stop_after = now
        for _ in range(steps):  # the world between this cycle and the next
            vt.t += TRACKER_STEP
            bridge.send(hand.step(tcp_now, vt.t, TRACKER_STEP))
            relay.pump()

    tracker = HandTracker(source)
    try:
        asyncio.run(run_live(robot, tracker, None, goals=GoalCycler(default_goals(robot)),
                             spec=LiveSpec(config=cfg, duration=seconds), clock=vt,
                             hooks=LiveHooks(on_cycle=on_cycle)))
    finally:
        tracker.close()
        relay.close()
        close = getattr(bridge.sender, "close", None)
        if close is not None:
            close()
    fig.received, fig.refused = source.stats.received, source.stats.received - source.stats.accepted
    return fig


KEY = TrackerKey(bytes.fromhex("52454c41"), bytes(range(32, 64)), "relay")


class Chp3Bridge:
    """The real bridge end (PoseSender): signs, answers challenges."""

    def __init__(self, dest, clock, wall):
        self.sender = PoseSender(KEY, [dest], clock=clock, wall=wall)

    def send(self, ts, pos):
        self.sender.send(ts, pos)

    def close(self):
        self.sender.close()


class Chp2Bridge:
    """A CHP2 bridge as before CHP3: signed, one-way."""

    def __init__(self, dest, clock, wall):
        self.dest, self.signer = dest, PoseSigner(KEY, wall=wall)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, ts, pos):
        self.sock.sendto(self.signer.packet(ts, pos), self.dest)

    def close(self):
        self.sock.close()


def chp3_source(clock, wall):
    return UdpPoseSource(0, key=KEY, clock=clock, wall=wall)


def chp2_source(clock, wall):
    return UdpPoseSource(0, key=KEY, clock=clock, wall=wall, freshness=None)


ATTACKS = {"ramp to 1.5 s": ramp_to(1.5), "1.9 s at once": step_to(1.9)}


def table() -> str:
    """The issue's table, one block per path (markdown)."""
    cols = {"no delay": no_delay, **{"delay " + k: v for k, v in ATTACKS.items()}}
    out = []
    for name, src, bridge in (("CHP2, receive-stamped (before)", chp2_source, Chp2Bridge),
                              ("CHP3, echo-bounded (after)", chp3_source, Chp3Bridge)):
        figs = {c: run(src, bridge, d) for c, d in cols.items()}
        out.append("%s | %s |\n|---|%s" % (name, " | ".join(cols), "---|" * len(cols)))
        rows = [("cycles moving >= 0.1 m/s with the true hand < 0.1 m away", lambda f: "%d" % f.near_moving),
                ("closest true distance while moving", lambda f: "%.1f cm" % (f.closest * 100)),
                ("position-branch cycles, true distance < d_AT - 2 cm", lambda f: "%d" % f.blind_position),
                ("cycles acting on a pose truly older than 40 ms", lambda f: "%d" % f.too_old_used),
                ("protective-stop cycles (of %d)" % figs["no delay"].cycles, lambda f: "%d" % f.stops),
                ("packets not used (of those received)", lambda f: "%d of %d" % (f.refused, f.received)),
                ("detected after the true age first passed 40 ms",
                 lambda f: "-" if f.detect_s is None else "%.0f ms" % (f.detect_s * 1e3))]
        out += ["%s | %s |" % (label, " | ".join(get(figs[c]) for c in cols)) for label, get in rows]
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(table())
