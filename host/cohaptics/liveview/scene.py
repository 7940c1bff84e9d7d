"""The 3D scene of one control cycle, as a foxglove ``SceneUpdate``.

Everything is in the robot's base frame (``FRAME``, metres): the robot's
links are the capsules the whole-body distance uses (``robot_segments``, so
the view shows exactly the geometry the safety code measures), drawn as
thick lines with a joint sphere at each end; the TCP; each tracked point;
and around each tracked point the d_AT and d_ACT spheres (the controller
avoids inside d_AT and hands over to free drive inside d_ACT), so "the TCP is
inside a sphere" reads as "that branch is active".

Each entity has a fixed id, so every update replaces the previous one and
nothing accumulates in the viewer; points that disappear are deleted.
"""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np
from foxglove.messages import (Color, LinePrimitive, LinePrimitiveLineType, Point3, Pose, Quaternion,
                               SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive, Timestamp,
                               Vector3)

from cohaptics.robot.capsules import robot_segments
from cohaptics.robot.kinematics import Kinematics

__all__ = ["FRAME", "ENTITY_ROBOT", "ENTITY_TCP", "point_entity_id", "scene_update", "SceneBuilder"]

FRAME = "base"  # the robot's base frame; every pose the loop reports is in it
ENTITY_ROBOT = "robot"
ENTITY_TCP = "tcp"
TCP_DIAMETER = 0.04

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_LINK = Color(r=0.55, g=0.6, b=0.68, a=1.0)
_TCP = Color(r=1.0, g=0.55, b=0.0, a=1.0)
_HAND = Color(r=0.1, g=0.45, b=1.0, a=1.0)
_HAND_LOST = Color(r=0.5, g=0.5, b=0.5, a=0.6)
_AT = Color(r=1.0, g=0.85, b=0.0, a=0.12)   # d_AT: avoidance
_ACT = Color(r=1.0, g=0.1, b=0.1, a=0.22)   # d_ACT: free drive


def point_entity_id(i: int) -> str:
    """The entity id of tracked point ``i`` (its sphere and its two threshold spheres)."""
    return "point/%d" % i


def _sphere(p: Sequence[float], diameter: float, color: Color) -> SpherePrimitive:
    pose = Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=_IDENTITY)
    return SpherePrimitive(pose=pose, size=Vector3(x=diameter, y=diameter, z=diameter), color=color)


def _robot(kin: Kinematics, q: np.ndarray, stamp: Timestamp) -> SceneEntity:
    starts, ends, radii = robot_segments(kin, q)
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=float(2.0 * r), scale_invariant=False,
                           points=[Point3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                                   Point3(x=float(b[0]), y=float(b[1]), z=float(b[2]))], color=_LINK)
             for a, b, r in zip(starts, ends, radii)]
    joints = [_sphere(a, float(2.0 * r), _LINK) for a, r in zip(starts, radii)]
    return SceneEntity(timestamp=stamp, frame_id=FRAME, id=ENTITY_ROBOT, lines=lines, spheres=joints)


def scene_update(kin: Kinematics, q: np.ndarray, tcp: np.ndarray, points: np.ndarray, tracker_ok: bool,
                 wall: float, *, zones: Tuple[float, float], gone: Sequence[int] = ()) -> SceneUpdate:
    """The scene at joint angles ``q`` with TCP ``tcp`` and tracked points
    ``points`` ((N, 3), base frame; NaN rows are not drawn), each drawn with
    its ``zones`` = (d_AT, d_ACT) spheres; ``gone``: point indices drawn
    before and absent now (deleted)."""
    d_at, d_act = zones
    sec = int(wall)
    stamp = Timestamp(sec=sec, nsec=int((wall - sec) * 1e9))
    entities: List[SceneEntity] = [
        _robot(kin, q, stamp),
        SceneEntity(timestamp=stamp, frame_id=FRAME, id=ENTITY_TCP, spheres=[_sphere(tcp, TCP_DIAMETER, _TCP)])]
    for i, p in enumerate(points):
        if not np.all(np.isfinite(p)):
            continue
        spheres = [_sphere(p, 0.05, _HAND if tracker_ok else _HAND_LOST),
                   _sphere(p, 2.0 * d_at, _AT), _sphere(p, 2.0 * d_act, _ACT)]
        entities.append(SceneEntity(timestamp=stamp, frame_id=FRAME, id=point_entity_id(i), spheres=spheres))
    deletions = [SceneEntityDeletion(timestamp=stamp, id=point_entity_id(i)) for i in gone]
    return SceneUpdate(deletions=deletions, entities=entities)


class SceneBuilder:
    """Builds successive scenes and remembers which points were drawn, so a
    point that vanishes (tracker lost, a body gone) is deleted, not frozen."""

    def __init__(self, kin: Kinematics, d_at: float, d_act: float) -> None:
        self.kin, self.d_at, self.d_act = kin, float(d_at), float(d_act)
        self._drawn: set = set()

    def update(self, q: np.ndarray, tcp: np.ndarray, points: Optional[np.ndarray], tracker_ok: bool,
               wall: float) -> SceneUpdate:
        pts = np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3)
        now = {i for i, p in enumerate(pts) if np.all(np.isfinite(p))}
        gone = sorted(self._drawn - now)
        self._drawn = now
        return scene_update(self.kin, q, tcp, pts, tracker_ok, wall, zones=(self.d_at, self.d_act), gone=gone)
