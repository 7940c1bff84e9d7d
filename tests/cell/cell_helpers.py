"""Helpers for the cell tests: a router on a free loopback port, nodes as clients.

Everything runs on 127.0.0.1 with scouting off (cohaptics.cell.bus)."""

from __future__ import annotations

import socket
import time
from typing import Callable, Iterable, Sequence

import numpy as np

from cohaptics.cell.bus import BusConfig, Keys
from cohaptics.cell.config import CellKeys, HapticsNodeConfig, RobotNodeConfig, Roster
from cohaptics.cell.haptics import HapticsNode
from cohaptics.cell.node import Router
from cohaptics.cell.robot import RobotNode
from cohaptics.cell.tracker import TrackerNode
from cohaptics.mocap import HandTracker, PoseSample, PoseSource
from cohaptics.robot import SimRobot

PERIOD = 0.01


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router_bus(port: int) -> BusConfig:
    return BusConfig(listen=("tcp/127.0.0.1:%d" % port,), mode="router")


def client_bus(port: int) -> BusConfig:
    return BusConfig(connect=("tcp/127.0.0.1:%d" % port,))


class FixedHand(PoseSource):
    """A hand held at ``position`` (settable), sampled now: a real PoseSource."""

    def __init__(self, position: Sequence[float], clock: Callable[[], float] = time.monotonic) -> None:
        self.position = np.asarray(position, dtype=float)
        self.clock = clock

    def read(self) -> PoseSample:
        return PoseSample(self.clock(), self.position.copy())


def pump(nodes: Iterable, seconds: float, until: Callable[[], bool] | None = None) -> None:
    """Step every node at ~100 Hz for ``seconds`` (or until ``until()``)."""
    nodes = list(nodes)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        for n in nodes:
            n.step()
        if until is not None and until():
            return
        time.sleep(PERIOD)


def all_clear(c: "Cell") -> bool:
    """Every robot sees every worker, all cued, none halted."""
    return all(n.last is not None and not n.last.unknown and not n.last.haptics_lost and not n.last.halted
               for n in c.robots.values())


class Cell:
    """Router + one tracker node + robot nodes + haptics nodes, in this process."""

    def __init__(self, workers=("w1",), robots=("r1",), hands=None, devices="emu:", *, tracker=True,
                 router=True, port=None, robot_ports=None, keys=None, **robot_kw) -> None:
        self.port = port or free_port()
        self.roster = Roster(tuple(workers), tuple(robots))
        self.keys = keys or CellKeys.generate(self.roster)
        self.kx = Keys("test")
        self.router = Router(router_bus(self.port)).start() if router else None
        self.hands = hands or {w: FixedHand([0.6 + 0.5 * i, 0.9, 0.3]) for i, w in enumerate(workers)}
        self.tracker = self.make_tracker() if tracker else None
        self.robot_kw = robot_kw
        ports = robot_ports or {}
        self.robots = {r: self.make_robot(r, ports.get(r)) for r in robots}
        self.haptics = {w: self.make_haptics(w, devices) for w in workers} if devices else {}

    def make_tracker(self, hands=None) -> TrackerNode:
        hands = hands or self.hands
        return TrackerNode(client_bus(self.port), self.kx, {w: HandTracker(h) for w, h in hands.items()},
                           self.keys.tracker, robots=self.roster.robots)

    def make_robot(self, r: str, port: int | None = None) -> RobotNode:
        cfg = RobotNodeConfig(r, self.roster, **self.robot_kw)
        return RobotNode(client_bus(port or self.port), self.kx, cfg, SimRobot(), self.keys)

    def make_haptics(self, w: str, device="emu:") -> HapticsNode:
        return HapticsNode(client_bus(self.port), self.kx, HapticsNodeConfig(w, self.roster), device,
                           self.keys.robot, self.keys.haptics[w])

    @property
    def nodes(self) -> list:
        return [n for n in (self.tracker, *self.robots.values(), *self.haptics.values()) if n is not None]

    def start(self) -> "Cell":
        for n in self.nodes:
            n.start()
        return self

    def close(self) -> None:
        for n in self.nodes:
            n.close()
            robot = getattr(n, "robot", None)
            if robot is not None:
                robot.close()
        if self.router is not None:
            self.router.close()
