"""UR10/UR10e kinematics against independent checks."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.robot.kinematics import (
    UR10,
    UR10E,
    Kinematics,
    dls_gain_bound,
    dls_solve,
    fk,
    fk_frames,
    get_model,
    jacobian,
    matrix_to_pose,
    matrix_to_rotvec,
    orientation_error,
    pose_to_matrix,
    rotvec_to_matrix,
    scale_joint_speeds,
    singularity,
    tcp_offset,
)

MODELS = [UR10, UR10E]
joint = st.floats(-math.pi, math.pi, allow_nan=False)
qs = st.lists(joint, min_size=6, max_size=6).map(np.array)


def _skew_inv(W):
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def fd_jacobian(model, q, tcp=None, h=1e-6):
    """Central differences of FK: linear part from positions, angular part
    from dR R^T (both independent of the analytic Jacobian)."""
    J = np.zeros((6, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        Tp, Tm = fk(model, q + dq, tcp), fk(model, q - dq, tcp)
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        R = fk(model, q, tcp)[:3, :3]
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ R.T
        J[3:, i] = _skew_inv(W)
    return J


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_fk_zero_closed_form(model):
    # At q = 0 the arm is stretched along -x: x = a2 + a3, y = -(d4 + d6),
    # z = d1 - d5; flange z axis along -y, x axis along base x.
    d, a = model.d, model.a
    T = fk(model, np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [a[1] + a[2], -(d[3] + d[5]), d[0] - d[4]], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_fk_ur10_known_numbers():
    T = fk(UR10, np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-1.1843, -0.256141, 0.0116], atol=1e-9)
    T = fk(UR10E, np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-1.18425, -0.2907, 0.06085], atol=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_fk_upright_closed_form(model):
    # q2 = -pi/2: upper arm and forearm straight up (a2 + a3 now along +z);
    # q2 + q3 + q4 = -pi turns the wrist-2 segment d5 from pointing down (as
    # at q = 0) to pointing up. Derived by hand from the DH table.
    d, a = model.d, model.a
    q = np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])
    T = fk(model, q)
    np.testing.assert_allclose(T[:3, 3], [0.0, -(d[3] + d[5]), d[0] - a[1] - a[2] + d[4]], atol=1e-12)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_base_rotation_rotates_everything(model):
    q = np.array([0.3, -1.2, 1.1, -0.4, 0.9, 0.2])
    T0 = fk(model, q)
    q2 = q.copy()
    q2[0] += 0.7
    Rz = rotvec_to_matrix([0, 0, 0.7])
    np.testing.assert_allclose(fk(model, q2)[:3, 3], Rz @ T0[:3, 3], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(q=qs)
def test_jacobian_matches_finite_differences(q):
    for model in MODELS:
        np.testing.assert_allclose(jacobian(model, q), fd_jacobian(model, q), atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(q=qs)
def test_jacobian_with_tcp_offset(q):
    tcp = tcp_offset([0.02, -0.01, 0.15], [0.1, 0.2, -0.3])
    J = jacobian(UR10, q, tcp)
    np.testing.assert_allclose(J, fd_jacobian(UR10, q, tcp), atol=1e-6)
    # Same angular part as the flange; linear part shifted by omega x r.
    Jf = jacobian(UR10, q)
    r = fk(UR10, q, tcp)[:3, 3] - fk(UR10, q)[:3, 3]
    np.testing.assert_allclose(J[3:], Jf[3:], atol=1e-12)
    np.testing.assert_allclose(J[:3], Jf[:3] - np.cross(r, Jf[3:].T).T, atol=1e-12)


def test_tcp_offset_composes():
    q = np.array([0.1, -1.5, 1.4, -1.2, -1.6, 0.4])
    tcp = tcp_offset([0, 0, 0.2])
    T = fk(UR10, q, tcp)
    Tf = fk(UR10, q)
    np.testing.assert_allclose(T[:3, 3], Tf[:3, 3] + 0.2 * Tf[:3, 2], atol=1e-12)
    kin = Kinematics(UR10, tcp)
    np.testing.assert_allclose(kin.fk(q), T)


@settings(max_examples=50, deadline=None)
@given(q=qs)
def test_singularity_measures_factor_det_j(q):
    # det J = a2 a3 * (sin q3) * (sin q5) * (signed shoulder term): checked
    # against numpy's determinant, an independent computation.
    for model in MODELS:
        s = singularity(model, q)
        det = abs(np.linalg.det(jacobian(model, q)))
        expected = abs(model.a[1] * model.a[2]) * s.elbow * s.wrist * s.shoulder
        assert det == pytest.approx(expected, rel=1e-7, abs=1e-12)


def test_shoulder_measure_is_distance_to_plane():
    q = np.array([0.4, -2.0, 2.0, -1.2, -1.5708, 0.0])
    F = fk_frames(UR10, q)
    nrm = np.cross(F[0][:3, 2], F[1][:3, 2])
    nrm /= np.linalg.norm(nrm)
    dist = abs(nrm @ (F[5][:3, 3] - F[1][:3, 3]))
    assert singularity(UR10, q).shoulder == pytest.approx(dist, abs=1e-12)


SINGULAR = {
    "elbow": np.array([0.2, -1.3, 0.0, -1.0, -1.2, 0.3]),
    "wrist": np.array([0.2, -1.9, 1.7, -1.0, 0.0, 0.3]),
}


def _shoulder_singular_q(model):
    # choose q3 so that a2 c2 + a3 c23 = r = 3 cm (< d5), then q4 so that
    # r + d5 s234 = 0: the wrist point sits over the base axis
    q2, r = -1.0, 0.03
    c23 = (r - model.a[1] * math.cos(q2)) / model.a[2]
    q3 = -math.acos(c23) - q2
    q4 = math.asin(-r / model.d[4]) - q2 - q3
    return np.array([0.5, q2, q3, q4, -1.3, 0.2])


def test_shoulder_construction_is_singular():
    q = _shoulder_singular_q(UR10)
    # the construction needs |r| <= d5 to be solvable
    s = singularity(UR10, q)
    assert s.shoulder < 1e-9
    assert s.near[0] == "shoulder"


@pytest.mark.parametrize("kind", ["elbow", "wrist", "shoulder"])
def test_singularity_detected(kind):
    q = _shoulder_singular_q(UR10) if kind == "shoulder" else SINGULAR[kind]
    s = singularity(UR10, q)
    assert kind in s.near
    assert s.sigma_min < 1e-6
    # and away from it nothing is near
    assert singularity(UR10, np.array([0.0, -2.0, 2.0, -1.5708, -1.5708, 0.0])).near == ()


@pytest.mark.parametrize("kind", ["elbow", "wrist", "shoulder"])
def test_dls_bounded_near_singularities(kind):
    q0 = _shoulder_singular_q(UR10) if kind == "shoulder" else SINGULAR[kind]
    bound = dls_gain_bound(0.05, 0.08)
    rng = np.random.default_rng(7)
    for off in [0.0, 1e-6, 1e-4, 1e-3, 1e-2, 0.05]:
        q = q0.copy()
        q[{"elbow": 2, "wrist": 4, "shoulder": 3}[kind]] += off
        J = jacobian(UR10, q)
        for _ in range(20):
            xd = rng.normal(size=6)
            res = dls_solve(J, xd, 0.05, 0.08)
            assert np.all(np.isfinite(res.qd))
            assert np.linalg.norm(res.qd) <= bound * np.linalg.norm(xd) * (1 + 1e-9)
        if off <= 1e-3:
            assert res.damping > 0.0  # damping is on near the singularity


def test_dls_exact_away_from_singularities():
    q = np.array([0.0, -2.0, 2.0, -1.5708, -1.5708, 0.0])
    J = jacobian(UR10, q)
    xd = np.array([0.1, -0.05, 0.02, 0.0, 0.01, 0.0])
    res = dls_solve(J, xd)
    assert res.damping == 0.0
    np.testing.assert_allclose(J @ res.qd, xd, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=6, max_size=6))
def test_speed_scaling_never_exceeds_limits(v):
    qd = np.array(v)
    lim = UR10.qd_max_array
    out, s = scale_joint_speeds(qd, lim)
    assert np.all(np.abs(out) <= lim)
    assert 0.0 <= s <= 1.0
    # direction kept: out is s * qd
    np.testing.assert_allclose(out, s * qd, rtol=1e-12, atol=1e-12)
    if np.all(np.abs(qd) <= lim):
        assert s == 1.0 and np.array_equal(out, qd)
    else:
        assert np.max(np.abs(out) / lim) == pytest.approx(1.0)


def test_speed_scaling_nonfinite_gives_zero():
    out, s = scale_joint_speeds(np.array([1.0, np.nan, 0, 0, 0, 0]), UR10.qd_max)
    assert s == 0.0 and not np.any(out)


def test_joint_speed_limits_from_design():
    deg = math.pi / 180
    for m in MODELS:
        np.testing.assert_allclose(m.qd_max, [120 * deg] * 2 + [180 * deg] * 4)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3))
def test_rotvec_roundtrip(rv):
    R = rotvec_to_matrix(rv)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(R)), R, atol=1e-9)
    T = pose_to_matrix([0.1, 0.2, 0.3] + list(rv))
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-9)


def test_orientation_error_direction():
    R = rotvec_to_matrix([0, 0, 0.3])
    err = orientation_error(np.eye(3), R)
    np.testing.assert_allclose(err, [0, 0, -0.3], atol=1e-12)


def test_model_lookup_and_bad_input():
    assert get_model("UR10e") is UR10E
    with pytest.raises(ValueError, match="unknown robot model"):
        get_model("ur5")
    with pytest.raises(ValueError, match="6 entries"):
        fk(UR10, np.zeros(5))
