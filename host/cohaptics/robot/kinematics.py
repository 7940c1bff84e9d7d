"""UR10 / UR10e kinematics: DH forward kinematics, geometric Jacobian,
singularity measures, damped least-squares inverse and joint-speed scaling.

Frame conventions
-----------------
* **Base frame** (``base``): frame 0 of Universal Robots' standard DH table,
  i.e. the frame the UR controller calls ``base`` (teach pendant "Base"
  feature). Origin on the joint-1 axis at the mounting surface, z up along the
  joint-1 axis. At q = 0 the arm lies stretched along **-x** and the flange
  sits at y = -(d4 + d6). ROS ``base_link`` is this frame rotated 180 deg about
  z (x and y negated); convert before feeding ROS data in.
* **Flange frame** (``tool0``): DH frame 6, z out of the tool flange. This is
  the pose the robot reports with a zero TCP offset.
* **TCP**: the flange frame composed with a constant offset ``T_flange_tcp``
  (a 4x4 homogeneous transform, see :func:`tcp_offset`).
* Jacobians are geometric, expressed in the base frame, rows ``[v; omega]``
  (linear velocity of the chosen point, then angular velocity), columns
  joints 1..6. Units: m, rad, s.

DH convention: ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
``theta_i = q_i`` (UR's joint zero is the DH zero).

Speed
-----
The functions on the 100 Hz control path (:func:`fk_jacobian`,
:func:`dls_solve`, :func:`scale_joint_speeds`, :func:`orientation_error`,
:func:`singularity`) work on plain Python floats and build each numpy result
once: on 3- and 6-element arrays numpy's per-call overhead (~0.5-1 us per
operation) costs far more than the arithmetic itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from operator import truediv
from typing import Sequence

import numpy as np

from cohaptics.numeric import all_finite

__all__ = [
    "URModel",
    "UR10",
    "UR10E",
    "MODELS",
    "get_model",
    "tcp_offset",
    "pose_to_matrix",
    "matrix_to_pose",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "orientation_error",
    "fk_frames",
    "fk",
    "jacobian",
    "fk_jacobian",
    "Singularity",
    "singularity",
    "DLSResult",
    "dls_solve",
    "dls_gain_bound",
    "scale_joint_speeds",
    "Kinematics",
]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class URModel:
    """Kinematic parameters of one UR arm (standard DH, SI units)."""

    name: str
    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]
    qd_max: tuple[float, ...]  # joint speed limits, rad/s
    q_min: tuple[float, ...] = (-2 * math.pi,) * 6
    q_max: tuple[float, ...] = (2 * math.pi,) * 6
    # Precomputed cos/sin of alpha (filled in __post_init__).
    _ca: tuple[float, ...] = field(default=(), repr=False, compare=False)
    _sa: tuple[float, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        for nm in ("d", "a", "alpha", "qd_max", "q_min", "q_max"):
            if len(getattr(self, nm)) != 6:
                raise ValueError("URModel.%s must have 6 entries" % nm)
        ca = tuple(0.0 if abs(math.cos(x)) < 1e-15 else math.cos(x) for x in self.alpha)
        sa = tuple(0.0 if abs(math.sin(x)) < 1e-15 else math.sin(x) for x in self.alpha)
        object.__setattr__(self, "_ca", ca)
        object.__setattr__(self, "_sa", sa)

    @property
    def qd_max_array(self) -> np.ndarray:
        return np.array(self.qd_max, dtype=float)


# Joint speed limits (design section 2): 120 deg/s base and shoulder, 180 deg/s
# elbow and wrists.
_QD_MAX = (120 * _DEG, 120 * _DEG, 180 * _DEG, 180 * _DEG, 180 * _DEG, 180 * _DEG)
_HALF_PI = math.pi / 2

UR10 = URModel(
    name="UR10",
    d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
    a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
    alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    qd_max=_QD_MAX,
)
UR10E = URModel(
    name="UR10e",
    d=(0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
    a=(0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
    alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    qd_max=_QD_MAX,
)
MODELS = {"ur10": UR10, "ur10e": UR10E}


def get_model(name: str) -> URModel:
    """Look a model up by name (``"ur10"`` or ``"ur10e"``, any case)."""
    try:
        return MODELS[name.lower()]
    except KeyError:
        raise ValueError("unknown robot model %r: use one of %s" % (name, ", ".join(sorted(MODELS)))) from None


# --- rotations and poses -----------------------------------------------------


def rotvec_to_matrix(rv: Sequence[float]) -> np.ndarray:
    """Axis-angle vector (UR's rx, ry, rz) to a 3x3 rotation matrix."""
    rv = np.asarray(rv, dtype=float)
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.eye(3)
    k = rv / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix to an axis-angle vector (angle in [0, pi])."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        return _matrix_to_rotvec_np(R)
    # Float arithmetic on R.tolist() (speed, see module doc).
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = (r00 + r11 + r22 - 1.0) * 0.5
    wx = r21 - r12
    wy = r02 - r20
    wz = r10 - r01
    s = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)  # sin(theta), accurate for small angles
    if s > 1e-6 or c > 0.0:
        # th / sin(th) -> 1 as th -> 0, so this stays exact for tiny rotations.
        f = 0.5 if s < 1e-300 else math.atan2(s, c) / (2.0 * s)
        return np.array((wx * f, wy * f, wz * f))
    return _matrix_to_rotvec_np(R)  # theta ~ pi: rare, the numpy version


def _matrix_to_rotvec_np(R: np.ndarray) -> np.ndarray:
    # Reference version of matrix_to_rotvec, also used near theta = pi.
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * float(np.linalg.norm(w))  # sin(theta), accurate for small angles
    th = math.atan2(s, c)
    if s > 1e-6 or c > 0.0:
        return w * (0.5 if s < 1e-300 else th / (2.0 * s))
    # theta ~ pi: axis from the symmetric part.
    B = (R + np.eye(3)) * 0.5
    i = int(np.argmax(np.diag(B)))
    k = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    if w @ k < 0:
        k = -k
    return k * th


def pose_to_matrix(pose: Sequence[float]) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, axis-angle rad) to a 4x4 transform."""
    p = np.asarray(pose, dtype=float)
    if p.shape != (6,):
        raise ValueError("a pose has 6 numbers [x, y, z, rx, ry, rz], got shape %s" % (p.shape,))
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(p[3:])
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """4x4 transform to a UR pose ``[x, y, z, rx, ry, rz]``."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], matrix_to_rotvec(T[:3, :3])])


def tcp_offset(xyz: Sequence[float] = (0.0, 0.0, 0.0), rotvec: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """TCP offset ``T_flange_tcp`` from a translation (m, flange frame) and an
    axis-angle rotation, the same numbers as the UR "TCP" setting."""
    return pose_to_matrix(list(xyz) + list(rotvec))


def orientation_error(R_goal: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (base frame) of the rotation that takes R to R_goal;
    an angular velocity along it turns R towards R_goal."""
    # ndarray.dot: less call overhead than @ on 3x3.
    return matrix_to_rotvec(np.asarray(R_goal).dot(np.asarray(R).T))


# --- forward kinematics and Jacobian ------------------------------------------


def _as_q(q: Sequence[float]) -> list[float]:
    # q as 6 Python floats; np.asarray is free for a float64 array.
    qa = np.asarray(q, dtype=float)
    if qa.shape != (6,):
        raise ValueError("joint vector must have 6 entries, got shape %s" % (qa.shape,))
    return qa.tolist()


_Frame = tuple[float, float, float, float, float, float, float, float, float, float, float, float]
_NAN_FRAME: _Frame = (math.nan,) * 12  # type: ignore[assignment]


def _chain(model: URModel, q: list[float]) -> list[_Frame]:
    """DH frames 0..6 as float 12-tuples ``(x, y, z axes, origin)``, all in
    the base frame: the chain product in scalar arithmetic (speed).

    With ``A_i = Rz(q) Tz(d) Tx(a) Rx(alpha)`` the next frame's axes are
    ``x' = c x + s y``, ``y' = ca u + sa z``, ``z' = ca z - sa u`` with
    ``u = c y - s x``, and its origin ``p' = p + a x' + d z``."""
    cos, sin = math.cos, math.sin
    xx, xy, xz, yx, yy, yz, zx, zy, zz = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    frames = [(xx, xy, xz, yx, yy, yz, zx, zy, zz, px, py, pz)]
    for k, (qi, d, a, ca, sa) in enumerate(zip(q, model.d, model.a, model._ca, model._sa)):
        if not math.isfinite(qi):
            # NaN in, NaN out, as the matrix product gave: skipping the zero
            # terms below would otherwise leave parts of the pose finite.
            frames += [_NAN_FRAME] * (6 - k)
            break
        c = cos(qi)
        s = sin(qi)
        ux = c * yx - s * xx
        uy = c * yy - s * xy
        uz = c * yz - s * xz
        xx = c * xx + s * yx
        xy = c * xy + s * yy
        xz = c * xz + s * yz
        # Skipping the exact zeros of the UR table (a or d = 0, alpha = 0)
        # changes no result, only saves float operations.
        if d:
            px += d * zx
            py += d * zy
            pz += d * zz
        if a:
            px += a * xx
            py += a * xy
            pz += a * xz
        if sa == 0.0 and ca == 1.0:
            yx = ux
            yy = uy
            yz = uz
        else:
            yx, zx = ca * ux + sa * zx, ca * zx - sa * ux
            yy, zy = ca * uy + sa * zy, ca * zy - sa * uy
            yz, zz = ca * uz + sa * zz, ca * zz - sa * uz
        frames.append((xx, xy, xz, yx, yy, yz, zx, zy, zz, px, py, pz))
    return frames


def _frame_matrix(f: _Frame) -> np.ndarray:
    xx, xy, xz, yx, yy, yz, zx, zy, zz, px, py, pz = f
    # np.fromiter with a known count: the cheapest list -> array here.
    return np.fromiter((xx, yx, zx, px, xy, yy, zy, py, xz, yz, zz, pz, 0.0, 0.0, 0.0, 1.0), float, 16).reshape(4, 4)


def fk_frames(model: URModel, q: Sequence[float]) -> np.ndarray:
    """All DH frames: array (7, 4, 4), frame 0 (base, identity) .. 6 (flange)."""
    flat: list[float] = []
    for xx, xy, xz, yx, yy, yz, zx, zy, zz, px, py, pz in _chain(model, _as_q(q)):
        flat += (xx, yx, zx, px, xy, yy, zy, py, xz, yz, zz, pz, 0.0, 0.0, 0.0, 1.0)
    return np.fromiter(flat, float, 112).reshape(7, 4, 4)


def fk(model: URModel, q: Sequence[float], tcp: np.ndarray | None = None) -> np.ndarray:
    """Pose (4x4, base frame) of the flange, or of the TCP if ``tcp`` (a 4x4
    ``T_flange_tcp``) is given."""
    T = _frame_matrix(_chain(model, _as_q(q))[6])
    return T if tcp is None else T @ tcp


def fk_jacobian(model: URModel, q: Sequence[float], tcp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the flange/TCP and the geometric Jacobian at that point, from
    one pass of the DH chain: ``(T (4, 4), J (6, 6))``."""
    frames = _chain(model, _as_q(q))
    T = _frame_matrix(frames[6])
    if tcp is None:
        ex, ey, ez = frames[6][9:]
    else:
        T = T.dot(tcp)  # ndarray.dot: less call overhead than @ on 4x4
        ex, ey, ez = T[:3, 3].tolist()
    # Column i: [z_i x (p_e - p_i); z_i], gathered column-major, then one
    # array and a transposed copy (C order, like every other result here).
    cols: list[float] = []
    for i in range(6):
        _, _, _, _, _, _, zx, zy, zz, px, py, pz = frames[i]
        rx = ex - px
        ry = ey - py
        rz = ez - pz
        cols += (zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx, zx, zy, zz)
    return T, np.fromiter(cols, float, 36).reshape(6, 6).T.copy()


def jacobian(model: URModel, q: Sequence[float], tcp: np.ndarray | None = None) -> np.ndarray:
    """6x6 geometric Jacobian in the base frame (rows ``[v; omega]``) of the
    flange, or of the TCP when ``tcp`` is given."""
    return fk_jacobian(model, q, tcp)[1]


# --- singularities -------------------------------------------------------------


@dataclass(frozen=True)
class Singularity:
    """How close a configuration is to each UR singularity.

    ``det J = a2 a3 sin(q3) sin(q5) (a2 cos q2 + a3 cos(q2+q3) + d5 sin(q2+q3+q4))``
    for the UR family, so each factor is a measure of one singularity type:

    * ``elbow = |sin q3|``: upper arm and forearm aligned (stretched/folded);
    * ``wrist = |sin q5|``: joint 4 and joint 6 axes parallel;
    * ``shoulder`` (m): distance of the wrist point from the plane through the
      joint-1 and joint-2 axes (wrist over the base axis).

    ``near`` lists the types below their thresholds, nearest first.
    ``sigma_min`` is the smallest singular value of the full 6x6 Jacobian at
    the requested point (mixed units, as used by the DLS damping).
    """

    sigma_min: float
    elbow: float
    wrist: float
    shoulder: float
    near: tuple[str, ...]

    @property
    def nearest(self) -> str | None:
        return self.near[0] if self.near else None


def singularity(
    model: URModel,
    q: Sequence[float],
    tcp: np.ndarray | None = None,
    *,
    elbow_threshold: float = 0.1,
    wrist_threshold: float = 0.1,
    shoulder_threshold: float = 0.05,
    J: np.ndarray | None = None,
    sigma_min: float | None = None,
) -> Singularity:
    """Singularity measure of configuration ``q`` (see :class:`Singularity`).
    Pass ``J`` (or its ``sigma_min``) when already computed to skip that work."""
    q = _as_q(q)
    if sigma_min is not None:
        smin = float(sigma_min)
    else:
        if J is None:
            J = jacobian(model, q, tcp)
        smin = _sigma_min(J)
    elbow = abs(math.sin(q[2]))
    wrist = abs(math.sin(q[4]))
    shoulder = abs(
        model.a[1] * math.cos(q[1]) + model.a[2] * math.cos(q[1] + q[2]) + model.d[4] * math.sin(q[1] + q[2] + q[3])
    )
    if elbow >= elbow_threshold and wrist >= wrist_threshold and shoulder >= shoulder_threshold:
        return Singularity(smin, elbow, wrist, shoulder, ())  # the usual case, kept cheap
    ratios = []
    if elbow < elbow_threshold:
        ratios.append((elbow / elbow_threshold, "elbow"))
    if wrist < wrist_threshold:
        ratios.append((wrist / wrist_threshold, "wrist"))
    if shoulder < shoulder_threshold:
        ratios.append((shoulder / shoulder_threshold, "shoulder"))
    ratios.sort()
    return Singularity(smin, elbow, wrist, shoulder, tuple(n for _, n in ratios))


# --- damped least squares --------------------------------------------------------


@dataclass(frozen=True)
class DLSResult:
    qd: np.ndarray  # (6,) joint speeds, rad/s
    sigma_min: float  # smallest singular value of J
    damping: float  # lambda actually used (0 away from singularities)


def _linalg_gufuncs():
    """The LAPACK gufuncs behind np.linalg.svd(compute_uv=False) and
    np.linalg.solve, or (None, None).

    On a 6x6 matrix the public wrappers (type checks, an errstate context)
    cost more than LAPACK itself: svd values 6.7 us vs 3.8 us, solve 3.8 us vs
    1.0 us. The module is private to numpy (these names are numpy >= 2), so
    take it only if it is there and agrees with the public functions."""
    try:
        from numpy.linalg import _umath_linalg

        svdvals, solve1 = _umath_linalg.svd, _umath_linalg.solve1
        M = np.arange(36.0).reshape(6, 6) % 7.0 + 3.0 * np.eye(6)
        b = np.arange(6.0) - 2.5
        if np.allclose(svdvals(M), np.linalg.svd(M, compute_uv=False), rtol=1e-13, atol=0.0) and np.allclose(
            solve1(M, b), np.linalg.solve(M, b), rtol=1e-13, atol=0.0
        ):
            return svdvals, solve1
    except Exception:  # any numpy without them: use the public functions
        pass
    return None, None


_svdvals, _solve1 = _linalg_gufuncs()
_EYE6 = np.eye(6)
# Damped case: qd = (J^T J + lam2 I)^-1 J^T xd (the same vector as the SVD
# sum) is solved from the normal equations while their condition number
# (s_max^2 + lam2) / (s_min^2 + lam2) stays below this, i.e. a relative error
# below ~1e-12; beyond it (only for a tiny lambda_max) the SVD formula is used.
# With the defaults (lambda_max = 0.05) the bound is ~2500 for a UR Jacobian.
_NORMAL_EQ_COND_MAX = 1e4


def _gufunc_ok(J: object) -> bool:
    # The gufunc paths take a finite float64 6x6 J; anything else (and a
    # non-finite J, where numpy.linalg.svd raises or warns) goes through the
    # public functions, so edge cases behave exactly as before.
    return (
        _svdvals is not None
        and type(J) is np.ndarray
        and J.shape == (6, 6)
        and J.dtype == np.float64
        and all_finite(J)
    )


def _sigma_min(J: np.ndarray) -> float:
    """Smallest singular value of J."""
    if _gufunc_ok(J):
        return float(_svdvals(J)[-1])
    return float(np.linalg.svd(J, compute_uv=False)[-1])


def _dls_svd(J: np.ndarray, xd: np.ndarray, lambda_max: float, eps: float) -> DLSResult:
    # Reference implementation: the SVD sum, any shape and dtype numpy takes.
    U, s, Vt = np.linalg.svd(J)
    smin = float(s[-1])
    if smin < eps:
        lam2 = (1.0 - (smin / eps) ** 2) * lambda_max * lambda_max
    else:
        lam2 = 0.0
    gains = s / (s * s + lam2) if lam2 > 0.0 else 1.0 / s
    qd = Vt.T @ (gains * (U.T @ xd))
    return DLSResult(qd, smin, math.sqrt(lam2))


def dls_solve(J: np.ndarray, xd: np.ndarray, lambda_max: float = 0.05, eps: float = 0.08) -> DLSResult:
    """Damped least-squares solution of ``J qd = xd``.

    Damping switches on only near singularities (Nakamura / Chiaverini):
    ``lambda^2 = (1 - (sigma_min/eps)^2) lambda_max^2`` when the smallest
    singular value ``sigma_min < eps``, else 0 (the exact inverse). The result
    is the SVD sum ``qd = sum sigma_i / (sigma_i^2 + lambda^2) v_i u_i^T xd``,
    so the gain of every direction is bounded (see :func:`dls_gain_bound`).
    """
    # Speed: sigma_min from the singular values alone (no U, V), then one
    # LAPACK solve: J qd = xd undamped, the normal equations damped. Kept the
    # SVD values rather than sqrt(eigvalsh(J^T J)): hardly cheaper (4.1 us vs
    # 3.8 us with the gufuncs) and that loses sigma_min below ~1e-8.
    if not (type(xd) is np.ndarray and xd.shape == (6,) and xd.dtype == np.float64 and _gufunc_ok(J)):
        return _dls_svd(J, xd, lambda_max, eps)
    s = _svdvals(J).tolist()  # descending
    smin = s[5]
    if smin < eps:
        lam2 = (1.0 - (smin / eps) ** 2) * lambda_max * lambda_max
    else:
        lam2 = 0.0
    if lam2 > 0.0:
        if not s[0] * s[0] + lam2 <= _NORMAL_EQ_COND_MAX * (smin * smin + lam2) < math.inf:
            return _dls_svd(J, xd, lambda_max, eps)
        Jt = J.T  # ndarray.dot: less call overhead than @ on 6x6
        qd = _solve1(Jt.dot(J) + lam2 * _EYE6, Jt.dot(xd))
    elif smin > 1e-8 * s[0]:
        qd = _solve1(J, xd)  # J^-1 xd: the undamped SVD sum (LU is accurate this far from singular)
    else:
        return _dls_svd(J, xd, lambda_max, eps)  # (nearly) singular and undamped: the SVD sum as before
    return DLSResult(qd, smin, math.sqrt(lam2))


def dls_gain_bound(lambda_max: float = 0.05, eps: float = 0.08) -> float:
    """Upper bound of ``|qd| / |xd|`` for :func:`dls_solve` with these
    parameters, over every Jacobian (singular or not)."""
    # sigma >= eps: gain 1/sigma <= 1/eps. sigma < eps: f(s) = s / (s^2 (1 - l^2/e^2) + l^2),
    # maximal at s* = l / sqrt(1 - l^2/e^2) with value 1 / (2 l sqrt(1 - l^2/e^2)).
    r = 1.0 - (lambda_max / eps) ** 2
    if r <= 0.0:
        peak = 1.0 / eps  # f is increasing on [0, eps)
    else:
        s_star = lambda_max / math.sqrt(r)
        peak = 1.0 / (2.0 * lambda_max * math.sqrt(r)) if s_star < eps else 1.0 / eps
    return max(1.0 / eps, peak)


def scale_joint_speeds(qd: np.ndarray, qd_max: Sequence[float] | np.ndarray) -> tuple[np.ndarray, float]:
    """Shrink the whole joint-speed vector (direction kept) so that no joint
    exceeds its limit. Returns ``(scaled qd, scale)`` with ``scale <= 1``.
    Non-finite input gives zero speeds and scale 0."""
    qd = np.asarray(qd, dtype=float)
    # Float arithmetic on lists (speed); anything unusual (other shapes, a
    # non-positive or NaN limit, a sum overflowing) takes the numpy version.
    if qd.ndim == 1:
        v = qd.tolist()
        lim = qd_max.tolist() if type(qd_max) is np.ndarray else qd_max
        try:
            ok = len(lim) == len(v) > 0 and min(lim) > 0.0 and math.isfinite(sum(lim))
        except TypeError:
            ok = False
        if ok:
            if not math.isfinite(sum(v)):
                return _scale_joint_speeds_np(qd, qd_max)  # non-finite (or huge) speeds
            ratio = max(map(truediv, map(abs, v), lim))
            if ratio <= 1.0:
                return qd, 1.0
            s = 1.0 / ratio
            # Clip the rounding of each product so that |out| <= lim holds exactly.
            return np.array([m if (y := x * s) > m else -m if y < -m else y for x, m in zip(v, lim)]), s
    return _scale_joint_speeds_np(qd, qd_max)


def _scale_joint_speeds_np(qd: np.ndarray, qd_max: Sequence[float] | np.ndarray) -> tuple[np.ndarray, float]:
    # Reference version of scale_joint_speeds, for the cases the list code skips.
    lim = np.asarray(qd_max, dtype=float)
    if not np.all(np.isfinite(qd)):
        return np.zeros_like(qd), 0.0
    ratio = float(np.max(np.abs(qd) / lim))
    if ratio <= 1.0:
        return qd, 1.0
    s = 1.0 / ratio
    out = qd * s
    # Guard the rounding of the product so that |out| <= lim holds exactly.
    np.clip(out, -lim, lim, out=out)
    return out, s


class Kinematics:
    """A model plus a TCP offset: the kinematics one robot cell uses."""

    def __init__(self, model: URModel = UR10, tcp: np.ndarray | None = None) -> None:
        self.model = model
        self.tcp = None if tcp is None else np.asarray(tcp, dtype=float)
        if self.tcp is not None and self.tcp.shape != (4, 4):
            raise ValueError("tcp offset must be a 4x4 transform (see tcp_offset())")

    def fk(self, q: Sequence[float]) -> np.ndarray:
        return fk(self.model, q, self.tcp)

    def jacobian(self, q: Sequence[float]) -> np.ndarray:
        return jacobian(self.model, q, self.tcp)

    def fk_jacobian(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        return fk_jacobian(self.model, q, self.tcp)

    def singularity(self, q: Sequence[float], **kw) -> Singularity:
        return singularity(self.model, q, self.tcp, **kw)

    def __repr__(self) -> str:
        return "Kinematics(%s, tcp=%s)" % (self.model.name, None if self.tcp is None else matrix_to_pose(self.tcp).round(4).tolist())
