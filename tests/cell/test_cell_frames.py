"""Every geometry a robot node publishes is in the cell frame: a robot whose
base sits away from the cell origin publishes its links there too, not in
its own base frame (where the DH chain lives)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("zenoh")

from cohaptics.cell.bus import BusConfig, Keys  # noqa: E402
from cohaptics.cell.config import CellKeys, RobotNodeConfig, Roster  # noqa: E402
from cohaptics.cell.robot import RobotNode  # noqa: E402
from cohaptics.cell.simnodes import CellKinematics  # noqa: E402
from cohaptics.robot import SimRobot  # noqa: E402


def test_links_of_an_offset_robot_are_in_the_cell_frame():
    roster = Roster(("w1",), ("r2",))
    ck = CellKeys.generate(roster)
    base = np.array([4.8, 0.5, 0.0])
    robot = SimRobot(kinematics=CellKinematics(base))
    node = RobotNode(BusConfig(connect=("tcp/127.0.0.1:9",)), Keys("cell"), RobotNodeConfig("r2", roster), robot,
                     ck)  # not started: decide() needs no bus
    try:
        body = node.state_body(node.decide(0.0))
        links, tcp = np.array(body["links"]), np.array(body["tcp"])
        assert links.shape == (7, 3)
        assert np.allclose(links[0], base)  # frame 0 is the robot's base
        assert np.allclose(links[-1], tcp, atol=1e-9)  # no TCP offset: flange == TCP, both in the cell frame
    finally:
        robot.close()
