"""Rigid transform tracker frame -> robot base frame, fitted from point pairs.

Collect N >= 3 pairs: the tracker's reading ``a_i`` of a point and the same
point ``b_i`` in the robot base frame (e.g. the tracker held at the TCP at
N robot poses). ``fit_rigid`` finds R, t minimising sum |R a_i + t - b_i|^2
with the Kabsch/Umeyama SVD solution (Umeyama 1991), including the reflection
fix (det R = +1 always, also for coplanar points). Use points that span a
volume, or at least a plane, of the workspace you care about: the fit is only
as good as the points around the hand's working area.

Scale is never applied. With ``with_scale=True`` the Umeyama scale is
estimated too and only reported as a unit check: a scale off 1 by more than
2 % (e.g. 0.001 or 1000 for mm vs m) raises a CalibrationWarning.

The result saves as a small JSON file::

    {"format": "cohaptics-calibration", "version": 1,
     "from_frame": "tracker", "to_frame": "base", "units": "m",
     "R": [[...], [...], [...]], "t": [x, y, z],
     "rms": m, "max_residual": m, "residuals": [m, ...],
     "scale": null | s, "n_points": N, "created": ISO time, "source": "..."}
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cohaptics.errors import CohapticsError

__all__ = [
    "CalibrationError",
    "CalibrationWarning",
    "FORMAT",
    "FORMAT_VERSION",
    "RigidFit",
    "SCALE_TOLERANCE",
    "fit_rigid",
    "load",
]

FORMAT = "cohaptics-calibration"
FORMAT_VERSION = 1
SCALE_TOLERANCE = 0.02  # unit check: warn beyond 2 %
# Degeneracy limits: points spread less than 1 um (coincident), or the second
# principal extent below 1e-3 of the first (collinear: rotation about the line
# would be decided by noise).
_MIN_SPREAD = 1e-6
_MIN_PLANARITY = 1e-3
_ORTHO_TOL = 1e-6  # tolerance on R^T R = I and det R = 1 when loading
# Coordinates beyond 1000 km are no tracker reading in metres or millimetres;
# refusing them also keeps the covariance below float overflow (1e300 -> inf
# -> LinAlgError in the SVD).
_MAX_COORD_M = 1e6


class CalibrationError(CohapticsError, ValueError):
    """A calibration could not be fitted, read or used; the message says why and what to do."""


class CalibrationWarning(UserWarning):
    """A fit succeeded but looks suspicious (e.g. the unit check failed)."""


def _as_points(a: ArrayLike, name: str) -> np.ndarray:
    try:
        p = np.array(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError("%s: not numeric point data" % name) from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise CalibrationError("%s: expected an (N, 3) array of points, got shape %s" % (name, p.shape))
    return p


def _check_spread(centred: np.ndarray, name: str) -> None:
    _, sv, axes = np.linalg.svd(centred, full_matrices=False)
    s = sv / math.sqrt(len(centred))  # RMS spread along each principal axis
    if s[0] < _MIN_SPREAD:
        raise CalibrationError("%s: all points coincide; measure points spread over the workspace" % name)
    if s[1] < _MIN_PLANARITY * s[0]:
        along = centred @ axes[0]
        off = np.linalg.norm(centred - np.outer(along, axes[0]), axis=1)
        raise CalibrationError("%s: points are collinear (at most %.3g mm off a line, along which they span "
                               "%.3g mm), so the rotation about that line is undetermined; add points off the line"
                               % (name, 1000 * off.max(), 1000 * np.ptp(along)))


def _rotation_angle_axis(R: np.ndarray) -> tuple[float, np.ndarray]:
    c = (np.trace(R) - 1.0) / 2.0
    angle = math.acos(max(-1.0, min(1.0, c)))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(v)
    if n > 1e-9:
        return angle, v / n
    if angle < 1e-6:
        return 0.0, np.array([0.0, 0.0, 1.0])
    # 180 degrees: axis from the symmetric part.
    M = (R + np.eye(3)) / 2.0
    axis = M[int(np.argmax(np.diag(M)))]
    return angle, axis / np.linalg.norm(axis)


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), Shepperd's method."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternion arrays (..., 4) in w, x, y, z order."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


@dataclass(frozen=True, eq=False)
class RigidFit:
    """p_base = R @ p_tracker + t, with fit statistics (metres).

    residuals: per-pair distance |R a_i + t - b_i| of the fitted pairs.
    scale: the Umeyama scale if it was estimated (unit check only, never
    applied), else None. reflection_fixed: the plain SVD solution was a
    reflection and was corrected to a rotation.
    """

    R: np.ndarray
    t: np.ndarray
    rms: float = 0.0
    max_residual: float = 0.0
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale: float | None = None
    n_points: int = 0
    reflection_fixed: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def identity(cls) -> "RigidFit":
        """The transform for a source that already reports in the base frame."""
        return cls(np.eye(3), np.zeros(3))

    @property
    def scale_ok(self) -> bool:
        """False when a fitted scale differs from 1 by more than 2 %."""
        return self.scale is None or abs(self.scale - 1.0) <= SCALE_TOLERANCE

    @property
    def rotation_angle_axis(self) -> tuple[float, np.ndarray]:
        """Rotation of R as (angle in radians, unit axis)."""
        return _rotation_angle_axis(self.R)

    @property
    def quaternion(self) -> np.ndarray:
        """Rotation of R as a unit quaternion (w, x, y, z)."""
        return _matrix_to_quat(self.R)

    def apply(self, points: ArrayLike) -> np.ndarray:
        """Tracker-frame point(s), shape (3,) or (..., 3), to the base frame."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError("apply() needs points with a last dimension of 3, got shape %s" % (p.shape,))
        return p @ self.R.T + self.t

    def apply_orientation(self, quats: ArrayLike) -> np.ndarray:
        """Tracker-frame orientation(s) (w, x, y, z), shape (4,) or (..., 4), to the base frame."""
        q = np.asarray(quats, dtype=np.float64)
        if q.shape[-1:] != (4,):
            raise ValueError("apply_orientation() needs quaternions (w, x, y, z), got shape %s" % (q.shape,))
        return _quat_mul(np.broadcast_to(self.quaternion, q.shape), q)

    def transform_sample(self, sample):
        """A PoseSample in the tracker frame -> the same sample in the base frame."""
        q = None if sample.orientation is None else self.apply_orientation(sample.orientation)
        return replace(sample, position=self.apply(sample.position), orientation=q)

    def inverse(self) -> "RigidFit":
        """The base -> tracker transform (statistics are not carried over)."""
        return RigidFit(self.R.T.copy(), -self.R.T @ self.t)

    # ----------------------------------------------------------------- JSON

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "from_frame": "tracker",
            "to_frame": "base",
            "units": "m",
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "rms": self.rms,
            "max_residual": self.max_residual,
            "residuals": np.asarray(self.residuals).tolist(),
            "scale": self.scale,
            "n_points": self.n_points,
            "reflection_fixed": self.reflection_fixed,
        }
        d.update(self.meta)
        d.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        return d

    def save(self, path: str | Path) -> None:
        """Write the JSON file atomically (a crash leaves the old file or the new one)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2) + "\n"
        try:
            fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent or ".")
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as fh:
                    fh.write(text)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
            except BaseException:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
                raise
        except OSError as e:
            raise CalibrationError("%s: cannot write calibration (%s)" % (path, e.strerror or e)) from None

    @classmethod
    def from_dict(cls, d: Any, source: str = "calibration") -> "RigidFit":
        redo = "re-run `cohaptics calibrate pairs.csv --out FILE`"
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise CalibrationError("%s: not a CoHaptics calibration file (no \"format\": \"%s\"); "
                                   "pass the file written by `cohaptics calibrate`" % (source, FORMAT))
        v = d.get("version")
        if not isinstance(v, int) or isinstance(v, bool):
            raise CalibrationError("%s: missing or bad \"version\"; %s" % (source, redo))
        if v > FORMAT_VERSION:
            raise CalibrationError("%s: calibration format version %d is newer than this software (%d); "
                                   "update cohaptics or %s" % (source, v, FORMAT_VERSION, redo))
        if v < 1:
            raise CalibrationError("%s: bad calibration format version %d; %s" % (source, v, redo))
        if d.get("units", "m") != "m":
            raise CalibrationError("%s: units %r, only metres (\"m\") are supported; %s"
                                   % (source, d.get("units"), redo))
        try:
            R = np.array(d["R"], dtype=np.float64)
            t = np.array(d["t"], dtype=np.float64)
        except KeyError as e:
            raise CalibrationError("%s: missing field %s; %s" % (source, e, redo)) from None
        except (TypeError, ValueError):
            raise CalibrationError("%s: \"R\" and \"t\" must be numbers; %s" % (source, redo)) from None
        if R.shape != (3, 3) or t.shape != (3,):
            raise CalibrationError("%s: \"R\" must be 3x3 and \"t\" 3 numbers, got shapes %s and %s; %s"
                                   % (source, R.shape, t.shape, redo))
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise CalibrationError("%s: \"R\" or \"t\" contains NaN or inf; %s" % (source, redo))
        if np.abs(R.T @ R - np.eye(3)).max() > _ORTHO_TOL or abs(np.linalg.det(R) - 1.0) > _ORTHO_TOL:
            raise CalibrationError("%s: \"R\" is not a rotation matrix (orthonormal, det +1); the file was "
                                   "edited or damaged; %s" % (source, redo))
        try:
            residuals = np.array(d.get("residuals", []), dtype=np.float64).reshape(-1)
            rms = float(d.get("rms", 0.0))
            max_res = float(d.get("max_residual", 0.0))
            scale = None if d.get("scale") is None else float(d["scale"])
            n_points = int(d.get("n_points", len(residuals)))
        except (TypeError, ValueError):
            raise CalibrationError("%s: fit statistics are not numbers; %s" % (source, redo)) from None
        meta = {k: d[k] for k in ("created", "source") if k in d}
        return cls(R, t, rms, max_res, residuals, scale, n_points, bool(d.get("reflection_fixed", False)), meta)

    @classmethod
    def load(cls, path: str | Path) -> "RigidFit":
        """Read a file written by save(); any problem raises one CalibrationError."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8-sig")  # Notepad writes a BOM
        except FileNotFoundError:
            raise CalibrationError("%s: calibration file not found; create it with "
                                   "`cohaptics calibrate pairs.csv --out %s`" % (path, path)) from None
        except (OSError, UnicodeDecodeError) as e:
            raise CalibrationError("%s: cannot read calibration (%s)" % (path, e)) from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            # Never suggest --out PATH here: PATH may be any file the user
            # passed by mistake (/etc/hostname), and pasting that overwrites it.
            raise CalibrationError("%s: not valid JSON (line %d column %d: %s); pass the file written by "
                                   "`cohaptics calibrate`, or write a new one with "
                                   "`cohaptics calibrate pairs.csv --out NEW.json`" % (path, e.lineno, e.colno, e.msg)
                                   ) from None
        return cls.from_dict(d, str(path))


def load(path: str | Path) -> RigidFit:
    """Shorthand for RigidFit.load."""
    return RigidFit.load(path)


def fit_rigid(tracker_pts: ArrayLike, base_pts: ArrayLike, with_scale: bool = False) -> RigidFit:
    """Fit base = R @ tracker + t from (N, 3) point pairs, N >= 3 (metres).

    Raises CalibrationError for fewer than 3 pairs, mismatched shapes,
    non-finite values, or coincident/collinear points. With ``with_scale``
    the Umeyama scale is estimated and reported (never applied); a scale off
    by more than 2 % warns with CalibrationWarning.
    """
    a = _as_points(tracker_pts, "tracker points")
    b = _as_points(base_pts, "base points")
    if len(a) != len(b):
        raise CalibrationError("got %d tracker points but %d base points; they must pair up" % (len(a), len(b)))
    n = len(a)
    if n < 3:
        raise CalibrationError("need at least 3 point pairs, got %d; measure more points" % n)
    bad = ~(np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1))
    if bad.any():
        rows = ", ".join(str(i + 1) for i in np.flatnonzero(bad)[:10])
        raise CalibrationError("point pair(s) %s contain NaN or inf; remeasure or remove them" % rows)
    huge = (np.abs(a).max(axis=1) > _MAX_COORD_M) | (np.abs(b).max(axis=1) > _MAX_COORD_M)
    if huge.any():
        rows = ", ".join(str(i + 1) for i in np.flatnonzero(huge)[:10])
        raise CalibrationError("point pair(s) %s have a coordinate beyond %g m; give points in metres "
                               "(or mm, with --scale-check) and remove the bad ones" % (rows, _MAX_COORD_M))
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - mu_a, b - mu_b
    _check_spread(ac, "tracker points")
    _check_spread(bc, "base points")
    sigma = bc.T @ ac / n
    U, D, Vt = np.linalg.svd(sigma)
    S = np.ones(3)
    reflection = np.linalg.det(U) * np.linalg.det(Vt) < 0
    if reflection:
        S[2] = -1.0
    R = (U * S) @ Vt
    t = mu_b - R @ mu_a
    scale = None
    if with_scale:
        var_a = float((ac ** 2).sum() / n)
        scale = float((D * S).sum() / var_a)
    res = np.linalg.norm(a @ R.T + t - b, axis=1)
    fit = RigidFit(R, t, float(math.sqrt(np.mean(res ** 2))), float(res.max()), res, scale, n, bool(reflection))
    if not fit.scale_ok:
        warnings.warn("calibration unit check: tracker-to-base scale is %.4g, not 1 (+-%d %%); the tracker and "
                      "base points are probably in different units (mm vs m?)" % (scale, SCALE_TOLERANCE * 100),
                      CalibrationWarning, stacklevel=2)
    return fit
