"""Whole-body distance: the robot's links and the worker's forearm as capsules.

The paper measures TCP-to-hand only, but an elbow or forearm link can reach
the worker first. Robot links are capsules (segment + radius) on the UR10's
PHYSICAL link axes, not on the DH skeleton: UR's DH table folds the lateral
offsets of the shoulder, elbow and wrist joints into d4, so the upper arm of
the real arm runs ``SHOULDER_OFFSET`` (0.220941 m) beside the skeleton and
the forearm ``FOREARM_OFFSET`` (0.049041 m) beside it, along the joint axes.
The offsets are ur_description's (Universal Robots / ROS-Industrial,
``ur10.urdf.xacro``: shoulder_offset 0.220941, elbow_offset -0.1719, as in
the ``ur10_robot.urdf`` that the ``example-robot-data`` wheel ships; the
lateral offsets add up to the DH d4 = 0.163941). A capsule end is a DH frame
origin plus an offset along that frame's z (the next joint's axis). The last
capsule is the tool, flange -> TCP: the simulated cell configures a gripper
of ``sim.scenarios.TOOL_LENGTH`` as the TCP offset. The worker's forearm is
a capsule from the elbow to the wrist (the tracked point). Distances are
surface to surface (0 when the capsules touch or overlap) and computed for
all links at once (numpy, no Python loop over links).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .kinematics import Kinematics, fk_frames

__all__ = ["SHOULDER_OFFSET", "ELBOW_OFFSET", "FOREARM_OFFSET", "UR10_CAPSULES", "ARM_LINKS", "TOOL_LINK",
           "capsule_points", "segment_distances", "robot_segments", "elbow_point", "WholeBody", "whole_body_distance"]

SHOULDER_OFFSET = 0.220941  # m, ur_description ur10 shoulder_offset: upper-arm axis beside the DH skeleton
ELBOW_OFFSET = -0.1719  # m, ur_description ur10 elbow_offset: the forearm steps back towards the skeleton
FOREARM_OFFSET = SHOULDER_OFFSET + ELBOW_OFFSET  # 0.049041 m

# ((frame, offset along its z), (frame, offset), radius m); frame 7 is the
# TCP. Radii from the UR10's housings and tubes (UR10 data sheet drawing:
# base and shoulder housings ~0.15-0.16 m across, upper arm tube ~0.12 m,
# forearm ~0.09 m, wrists ~0.09 m) plus a few mm.
UR10_CAPSULES = (
    ((0, 0.0), (1, 0.0), 0.08),  # base column up to the shoulder-lift axis
    ((1, 0.0), (1, SHOULDER_OFFSET), 0.075),  # shoulder housing, along the lift axis
    ((1, SHOULDER_OFFSET), (2, SHOULDER_OFFSET), 0.065),  # upper arm tube
    ((2, SHOULDER_OFFSET), (2, FOREARM_OFFSET), 0.06),  # elbow housing, along the elbow axis
    ((2, FOREARM_OFFSET), (3, FOREARM_OFFSET), 0.05),  # forearm tube
    ((3, FOREARM_OFFSET), (4, 0.0), 0.045),  # wrist 1, along its axis to wrist 2
    ((4, 0.0), (5, 0.0), 0.045),  # wrist 2 -> wrist 3
    ((5, 0.0), (6, 0.0), 0.045),  # wrist 3 -> flange
    ((6, 0.0), (7, 0.0), 0.04),  # the tool: flange -> TCP
)
TOOL_LINK = len(UR10_CAPSULES) - 1
# The wrist links and the tool are "the TCP end" (within ~0.2 m of the TCP);
# base, shoulder, upper arm, elbow and forearm are the links the paper's
# TCP-only distance does not see.
ARM_LINKS = (0, 1, 2, 3, 4)


def segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest distance between segments p0-p1 and q0-q1, row by row
    (arrays (N, 3), broadcastable). Returns (distances (N,), s (N,)): s in
    [0, 1] is where on p0-p1 the closest point lies. Ericson, Real-Time
    Collision Detection, 5.1.9, vectorised; degenerate segments are points."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    eps = 1e-12
    a_ok, e_ok = a > eps, e > eps
    a_s, e_s = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    # general case: s from the infinite lines (0 when parallel), t follows
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    # t outside [0, 1]: clamp it, and s follows the clamped t
    t_lo, t_hi = t < 0.0, t > 1.0
    s = np.where(t_lo, np.clip(-c / a_s, 0.0, 1.0), np.where(t_hi, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate segments: q a point -> t = 0, s from p's line; p a point -> s = 0
    s = np.where(~e_ok, np.where(a_ok, np.clip(-c / a_s, 0.0, 1.0), 0.0), s)
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / e_s, 0.0, 1.0), t))
    s = np.where(~a_ok, 0.0, s)
    cp = p0 + d1 * s[..., None]
    cq = q0 + d2 * t[..., None]
    return np.linalg.norm(cp - cq, axis=-1), s


def capsule_points(kin: Kinematics, q: Sequence[float], ends: Sequence[tuple]) -> np.ndarray:
    """Points (N, 3) given as (DH frame 0..6 or 7 = TCP, offset m along that
    frame's z axis) at joint values q."""
    F = fk_frames(kin.model, q)
    tcp = F[6] @ kin.tcp if kin.tcp is not None else F[6]
    frames = np.concatenate([F, tcp[None]], axis=0)
    idx = np.array([e[0] for e in ends])
    off = np.array([e[1] for e in ends], dtype=float)
    return frames[idx, :3, 3] + frames[idx, :3, 2] * off[:, None]


def robot_segments(kin: Kinematics, q: Sequence[float], capsules=UR10_CAPSULES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts (L, 3), ends (L, 3), radii (L,)) of the robot's capsules at q."""
    pts = capsule_points(kin, q, [c[0] for c in capsules] + [c[1] for c in capsules])
    n = len(capsules)
    return pts[:n], pts[n:], np.array([c[2] for c in capsules], dtype=float)


def elbow_point(shoulder: np.ndarray, wrist: np.ndarray, upper: float = 0.30, fore: float = 0.27) -> np.ndarray:
    """The elbow of a two-link arm from shoulder to wrist, hanging as low as
    the link lengths allow (a relaxed arm at a table); a wrist beyond reach
    stretches the arm straight."""
    s = np.asarray(shoulder, float)
    w = np.asarray(wrist, float)
    v = w - s
    L = float(np.linalg.norm(v))
    if L < 1e-9:
        return s + np.array([0.0, 0.0, -upper])
    u = v / L
    if L >= upper + fore:
        return s + u * (upper * L / (upper + fore))
    x = (L * L + upper * upper - fore * fore) / (2.0 * L)  # along u from the shoulder
    h = math.sqrt(max(0.0, upper * upper - x * x))
    down = np.array([0.0, 0.0, -1.0]) - u * (-u[2])  # "down" without its component along u
    nd = float(np.linalg.norm(down))
    down = down / nd if nd > 1e-9 else np.array([1.0, 0.0, 0.0])
    return s + u * x + down * h


@dataclass(frozen=True)
class WholeBody:
    """The result of :func:`whole_body_distance`: the smallest surface
    distance (m), which robot link (index into the capsule list), where on
    the link (0..1), the TCP-to-forearm-capsule distance, and whether the
    closest robot part was an arm link (base, upper arm, forearm), not the
    wrist/tool end the TCP distance stands for."""

    distance: float
    link: int
    s: float
    tcp_distance: float

    @property
    def not_tcp(self) -> bool:
        return self.link in ARM_LINKS


def whole_body_distance(kin: Kinematics, q: Sequence[float], wrist: Sequence[float], elbow: Sequence[float], *,
                        forearm_radius: float = 0.04, capsules=UR10_CAPSULES) -> WholeBody:
    """Minimum distance between every robot capsule and the forearm capsule."""
    a, b, r = robot_segments(kin, q, capsules)
    w = np.asarray(wrist, float)[None, :]
    e = np.asarray(elbow, float)[None, :]
    d, s = segment_distances(a, b, e, w)
    d = np.maximum(0.0, d - r - forearm_radius)
    k = int(np.argmin(d))
    tcp_d, _ = segment_distances(b[TOOL_LINK:TOOL_LINK + 1], b[TOOL_LINK:TOOL_LINK + 1], e, w)
    tcp_surface = max(0.0, float(tcp_d[0]) - forearm_radius)
    return WholeBody(float(d[k]), k, float(s[k]), tcp_surface)
