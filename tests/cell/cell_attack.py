"""The age attack on the cell (issue 22 §2), measured physically.

A sender whose clock is ``skew`` seconds off and a TCP proxy on its link to
the router that holds every byte for ``delay(t)`` seconds (no key needed:
every authentic message arrives unchanged, just later). A true hand reaches
for the robot's TCP at 0.5 m/s, holds, withdraws, again and again; the
tracker sees the true hand, the robot sees whatever the bus delivers. Each
robot step is scored against the *true* hand: was the robot moving fast
beside it, was it in the position branch (no avoidance) well inside d_AT?

Everything runs in this process on loopback; the test thread steps every
node (so every step is scored) at about the control rate."""

from __future__ import annotations

import collections
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np

from cell_faults import Proxy
from cell_helpers import PERIOD, Cell, FixedHand, all_clear, client_bus

HAND_SPEED = 0.5  # m/s, the true hand's reach (issue 22's figure)
FAST = 0.1  # m/s: "moving" for the count
NEAR = 0.1  # m: "near the hand" for the count


class DelayProxy(Proxy):
    """Forwards 127.0.0.1:port -> 127.0.0.1:target, each chunk held for
    ``delay(now)`` s (in order: a shrinking delay never reorders bytes)."""

    def __init__(self, target: int, delay: Callable[[float], float] = lambda t: 0.0) -> None:
        self.delay = delay
        super().__init__(target)

    def _serve(self, a: socket.socket, b: socket.socket) -> None:
        for src, dst in ((a, b), (b, a)):
            q: collections.deque = collections.deque()
            cv = threading.Condition()
            threading.Thread(target=self._read, args=(src, q, cv), daemon=True).start()
            threading.Thread(target=self._write, args=(dst, q, cv), daemon=True).start()

    def _read(self, s: socket.socket, q: collections.deque, cv: threading.Condition) -> None:
        due = 0.0
        while not self._stop:
            try:
                data = s.recv(65536)
            except OSError:
                data = b""
            now = time.monotonic()
            due = max(due, now + self.delay(now))
            with cv:
                q.append((due, data))
                cv.notify()
            if not data:
                return

    def _write(self, s: socket.socket, q: collections.deque, cv: threading.Condition) -> None:
        while not self._stop:
            with cv:
                while not q:
                    cv.wait(0.05)
                    if self._stop:
                        return
                due, data = q[0]
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, 0.005))
                continue
            with cv:
                q.popleft()
            try:
                if not data:
                    s.shutdown(socket.SHUT_WR)
                    return
                s.sendall(data)
            except OSError:
                return


class TrueHand(FixedHand):
    """Reaches for ``target()`` (the TCP) at HAND_SPEED to ``closest`` m,
    holds, goes back to where it started; ``period`` s per round."""

    def __init__(self, start, target: Callable[[], np.ndarray], closest: float = 0.03,
                 reach_s: float = 1.6, hold_s: float = 0.8) -> None:
        super().__init__(start)
        self.start, self.target = np.asarray(start, float), target
        self.closest, self.reach_s, self.hold_s = closest, reach_s, hold_s
        self.t0: Optional[float] = None
        self.phase = "idle"

    def advance(self, now: float, dt: float) -> None:
        if self.t0 is None:
            return
        k = (now - self.t0) % (2 * self.reach_s + self.hold_s)
        goal = self.target() if k < self.reach_s + self.hold_s else self.start
        gap = goal - self.position
        dist = float(np.linalg.norm(gap))
        stop = self.closest if goal is not self.start else 0.0
        step = min(HAND_SPEED * dt, max(0.0, dist - stop))
        if dist > 1e-9:
            self.position = self.position + gap / dist * step


@dataclass
class Score:
    """One attacked (or clean) run against the true hand."""

    steps: int = 0
    fast_near: int = 0  # robot >= FAST m/s with the true hand < NEAR m away
    closest_moving: float = float("inf")  # closest true distance while moving >= FAST
    position_inside: int = 0  # position branch while the true distance < d_AT - hand travel in max age
    stops: int = 0  # steps the robot halted
    accepted_late: int = 0  # steps the points were accepted after the detection bound (onset + max age + period)
    detected_after: Optional[float] = None  # s from the delay's onset (over max_age) to the first fault
    haptics_err: List[float] = field(default_factory=list)  # rendered d - true d when rendered 2 cm farther (m)
    haptics_far_late: int = 0  # such steps after the detection bound plus a state's max age and a period
    reasons: collections.Counter = field(default_factory=collections.Counter)


def run_attack(*, skew: float = 0.0, delay: Callable[[float], float] = lambda t: 0.0, seconds: float = 8.0,
               onset: float = 1.0, skew_sender: Optional[Callable[[Cell, float], None]] = None,
               max_age: float = 0.07, d_at: float = 0.30) -> Score:
    """Warm the cell up (the sender's clock already ``skew`` off: a constant
    offset, not a step), then run ``seconds`` with the hand reaching; the
    proxy's delay is ``delay(t - attack start)``; ``onset``: when delay(t)
    first exceeds max_age."""
    holder: dict = {}
    cell = Cell(workers=("w1",), robots=("r1",), tracker=False)
    proxy = DelayProxy(cell.port, lambda now: delay(now - holder["t0"]) if "t0" in holder else 0.0)
    robot = cell.robots["r1"]
    tcp0 = robot.robot.read_state().tcp_position.copy()
    hand = TrueHand(tcp0 + [0.0, 0.0, 0.7], lambda: robot.robot.read_state().tcp_position)
    cell.hands = {"w1": hand}
    tracker = cell.make_tracker()
    tracker.bus = client_bus(proxy.port)
    cell.tracker = tracker
    score = Score()
    if skew_sender is not None:
        skew_sender(cell, skew)
    try:
        cell.start()
        _pump_until(cell, hand, lambda: all_clear(cell), 15.0)
        t0 = holder["t0"] = hand.t0 = time.monotonic()
        last = t0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            hand.advance(now, now - last)
            last = now
            _score_step(cell, hand, now - t0, score, onset, max_age, d_at)
            time.sleep(max(0.0, PERIOD - (time.monotonic() - now)))
    finally:
        cell.close()
        proxy.close()
    return score


def _pump_until(cell: Cell, hand: TrueHand, pred: Callable[[], bool], timeout: float) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        for n in cell.nodes:
            n.step()
        if pred():
            return
        time.sleep(PERIOD)
    raise AssertionError("the cell did not come up clear")


def _score_step(cell: Cell, hand: TrueHand, t: float, s: Score, onset: float, max_age: float, d_at: float) -> None:
    robot = cell.robots["r1"]
    cell.tracker.step()
    before = robot.robot.read_state().tcp_position.copy()
    robot.step()
    st = robot.last
    after = robot.robot.read_state().tcp_position
    speed = float(np.linalg.norm(after - before)) / PERIOD
    true_d = float(np.linalg.norm(hand.position - after))
    s.steps += 1
    if st.halted:
        s.stops += 1
    fault = bool(st.unknown) or st.halted
    for why in st.unknown.values():
        s.reasons[why.split(":")[0]] += 1
    if speed >= FAST:
        s.closest_moving = min(s.closest_moving, true_d)
        if true_d < NEAR:
            s.fast_near += 1
    if st.out.branch.value == "position" and not st.halted and true_d < d_at - HAND_SPEED * max_age:
        s.position_inside += 1
    if t >= onset and s.detected_after is None and st.unknown:
        s.detected_after = t - onset
    late = t >= onset + max_age + PERIOD
    if late and not st.unknown:
        s.accepted_late += 1
    # The device renders the newest state it may use: up to a state's max age
    # (and a period) after the robot's last acceptable points.
    late_render = t >= onset + 2 * (max_age + PERIOD)
    for h in cell.haptics.values():
        h.step()
        c = h.last[0]
        rendered = 0.0 if c.d is None else c.d
        if rendered > true_d + 0.02:
            s.haptics_err.append(rendered - true_d)
            s.haptics_far_late += late_render
