import json
import math
import os
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.cli import calibrate as cli
from cohaptics.mocap.calibration import (
    FORMAT_VERSION,
    CalibrationError,
    CalibrationWarning,
    RigidFit,
    fit_rigid,
)


def random_rotation(rng):
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_angle(R):
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))


def make_pairs(rng, n=12, noise=0.0, spread=0.5):
    R = random_rotation(rng)
    t = rng.uniform(-2, 2, 3)
    a = rng.uniform(-spread, spread, (n, 3))
    b = a @ R.T + t + rng.normal(0, noise, (n, 3))
    return R, t, a, b


# Tolerance: 12 points over a 1 m cube with 1 mm (1 sigma per axis) noise gives
# a rotation error of order 1e-3 rad; we allow 0.2 deg and 2 mm.
ROT_TOL = math.radians(0.2)
TRANS_TOL = 0.002


@pytest.mark.parametrize("seed", range(20))
def test_recovers_known_transform_from_noisy_pairs(seed):
    rng = np.random.default_rng(seed)
    R, t, a, b = make_pairs(rng, noise=0.001)
    fit = fit_rigid(a, b)
    assert rot_angle(fit.R.T @ R) < ROT_TOL
    assert np.linalg.norm(fit.t - t) < TRANS_TOL
    assert np.linalg.det(fit.R) == pytest.approx(1.0, abs=1e-12)
    assert fit.n_points == 12
    res = np.linalg.norm(a @ fit.R.T + fit.t - b, axis=1)
    np.testing.assert_allclose(fit.residuals, res)
    assert fit.rms == pytest.approx(math.sqrt(np.mean(res ** 2)))
    assert fit.max_residual == pytest.approx(res.max())
    assert 0.0005 < fit.rms < 0.003  # about sqrt(3) mm for 1 mm per axis


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 20))
def test_exact_pairs_recovered_exactly(seed, n):
    rng = np.random.default_rng(seed)
    R, t, a, b = make_pairs(rng, n=n)
    fit = fit_rigid(a, b)
    np.testing.assert_allclose(fit.R, R, atol=1e-9)
    np.testing.assert_allclose(fit.t, t, atol=1e-9)
    assert fit.max_residual < 1e-9


def test_apply_is_vectorised_and_matches_pointwise():
    rng = np.random.default_rng(1)
    R, t, a, b = make_pairs(rng)
    fit = fit_rigid(a, b)
    pts = rng.uniform(-1, 1, (5, 7, 3))
    out = fit.apply(pts)
    assert out.shape == (5, 7, 3)
    np.testing.assert_allclose(out[2, 3], fit.R @ pts[2, 3] + fit.t)
    np.testing.assert_allclose(fit.apply(pts[0, 0]), R @ pts[0, 0] + t, atol=1e-9)
    np.testing.assert_allclose(fit.inverse().apply(fit.apply(pts)), pts, atol=1e-12)
    with pytest.raises(ValueError):
        fit.apply(np.zeros((4, 2)))


def test_orientation_transform_matches_rotation_matrix():
    rng = np.random.default_rng(2)
    R, t, a, b = make_pairs(rng)
    fit = fit_rigid(a, b)
    q = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])  # 0.6 rad about z in the tracker frame
    qb = fit.apply_orientation(q)
    w, x, y, z = qb
    Rq = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    Rz = np.array([[math.cos(0.6), -math.sin(0.6), 0], [math.sin(0.6), math.cos(0.6), 0], [0, 0, 1]])
    np.testing.assert_allclose(Rq, R @ Rz, atol=1e-9)


def test_reflection_case_gives_proper_rotation():
    # Coplanar points: the plain SVD solution may be a reflection; the fix
    # must pick the rotation, and for exact data recover it exactly.
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(40):
        R = random_rotation(rng)
        t = rng.uniform(-1, 1, 3)
        a = np.c_[rng.uniform(-0.5, 0.5, (4, 2)), np.zeros(4)]
        b = a @ R.T + t
        fit = fit_rigid(a, b)
        assert np.linalg.det(fit.R) == pytest.approx(1.0)
        np.testing.assert_allclose(fit.R, R, atol=1e-9)
        hits += fit.reflection_fixed
    assert hits > 0  # the case was really exercised


def test_mirrored_data_never_yields_a_reflection():
    rng = np.random.default_rng(4)
    R, t, a, b = make_pairs(rng)
    a_mirror = a * np.array([1.0, 1.0, -1.0])  # left-handed tracker frame
    fit = fit_rigid(a_mirror, b)
    assert np.linalg.det(fit.R) == pytest.approx(1.0)
    assert fit.reflection_fixed
    assert fit.rms > 0.01  # no rotation explains a mirror: the residual shows it


@pytest.mark.parametrize("a, b, words", [
    (np.zeros((2, 3)), np.zeros((2, 3)), "at least 3"),
    (np.zeros((3, 3)), np.zeros((4, 3)), "pair up"),
    (np.zeros((3, 2)), np.zeros((3, 2)), "(N, 3)"),
    (np.ones((5, 3)), np.ones((5, 3)) * 2, "coincide"),
    (np.outer(np.arange(5.0), [1, 2, 3]), np.outer(np.arange(5.0), [3, 2, 1]), "collinear"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, float("nan")]], np.eye(3), "NaN"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0], [0, float("inf"), 0]], "pair(s) 3"),
    ("abc", np.eye(3), "point"),
])
def test_degenerate_inputs_raise_clear_error(a, b, words):
    with pytest.raises(CalibrationError) as e:
        fit_rigid(a, b)
    assert words in str(e.value)


def test_nearly_collinear_noise_is_rejected():
    rng = np.random.default_rng(5)
    a = np.outer(np.linspace(0, 1, 6), [1, 0, 0]) + rng.normal(0, 1e-5, (6, 3))
    with pytest.raises(CalibrationError, match="collinear"):
        fit_rigid(a, a + 1)


def test_scale_is_only_a_unit_check():
    rng = np.random.default_rng(6)
    R, t, a, b = make_pairs(rng, noise=0.0005)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = fit_rigid(a, b, with_scale=True)
    assert fit.scale == pytest.approx(1.0, abs=0.01)
    assert fit.scale_ok
    assert fit_rigid(a, b).scale is None
    # tracker in mm, base in m: scale 0.001 must warn, and is not applied
    with pytest.warns(CalibrationWarning, match="mm vs m"):
        fit_mm = fit_rigid(a * 1000, b, with_scale=True)
    assert fit_mm.scale == pytest.approx(0.001, rel=0.01)
    assert not fit_mm.scale_ok
    assert np.linalg.det(fit_mm.R) == pytest.approx(1.0)
    assert fit_mm.rms > 1.0


def test_json_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    R, t, a, b = make_pairs(rng, noise=0.001)
    fit = fit_rigid(a, b, with_scale=True)
    path = tmp_path / "calib.json"
    fit.save(path)
    d = json.loads(path.read_text())
    assert d["version"] == FORMAT_VERSION and d["format"] == "cohaptics-calibration"
    back = RigidFit.load(path)
    np.testing.assert_array_equal(back.R, fit.R)
    np.testing.assert_array_equal(back.t, fit.t)
    np.testing.assert_array_equal(back.residuals, fit.residuals)
    assert (back.rms, back.max_residual, back.scale, back.n_points) == (fit.rms, fit.max_residual, fit.scale, 12)
    np.testing.assert_array_equal(back.apply(a), fit.apply(a))
    assert not list(tmp_path.glob("*.tmp"))  # atomic write left nothing behind


def _valid_dict():
    return RigidFit.identity().to_dict()


@pytest.mark.parametrize("content, words", [
    ("{not json", "not valid JSON (line 1"),
    ("", "not valid JSON"),
    ("[1, 2, 3]", "not a CoHaptics calibration"),
    (json.dumps({"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]}), "not a CoHaptics calibration"),
    (json.dumps({**_valid_dict(), "version": 99}), "newer than this software"),
    (json.dumps({**_valid_dict(), "version": "1"}), "version"),
    (json.dumps({**_valid_dict(), "units": "mm"}), "metres"),
    (json.dumps({k: v for k, v in _valid_dict().items() if k != "t"}), "missing field 't'"),
    (json.dumps({**_valid_dict(), "R": [[1, 0], [0, 1]]}), "3x3"),
    (json.dumps({**_valid_dict(), "R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}), "not a rotation"),
    (json.dumps({**_valid_dict(), "R": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}), "not a rotation"),
    (json.dumps({**_valid_dict(), "t": ["a", 0, 0]}), "must be numbers"),
    (json.dumps({**_valid_dict(), "t": [float("nan"), 0, 0]}), "NaN"),
])
def test_corrupt_or_foreign_file_gives_one_clear_error(tmp_path, content, words):
    path = tmp_path / "calib.json"
    path.write_text(content)
    with pytest.raises(CalibrationError) as e:
        RigidFit.load(path)
    msg = str(e.value)
    assert words in msg
    assert str(path) in msg and "\n" not in msg


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(CalibrationError, match="not found.*cohaptics calibrate"):
        RigidFit.load(tmp_path / "nope.json")
    p = tmp_path / "bin.json"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError):
        RigidFit.load(p)


# ------------------------------------------------------------------- the CLI


def write_pairs(path, a, b, names=None):
    lines = ["# pairs measured at the TCP", ("name," if names else "") + "tx,ty,tz,bx,by,bz"]
    for i, (p, q) in enumerate(zip(a, b)):
        lines.append((names[i] + "," if names else "") + ",".join("%.9f" % v for v in [*p, *q]))
    path.write_text("\n".join(lines) + "\n")


def test_cli_fits_prints_and_writes(tmp_path, capsys):
    rng = np.random.default_rng(8)
    R, t, a, b = make_pairs(rng, n=6, noise=0.001)
    csv_path = tmp_path / "pairs.csv"
    write_pairs(csv_path, a, b, names=["p%d" % i for i in range(6)])
    out_path = tmp_path / "calib.json"
    rc = cli.main([str(csv_path), "--out", str(out_path), "--scale-check"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert err == ""
    fit = RigidFit.load(out_path)
    assert rot_angle(fit.R.T @ R) < math.radians(0.5)
    assert "R (tracker -> base):" in out
    assert "RMS residual: %.3f mm" % (fit.rms * 1000) in out
    assert "max residual: %.3f mm" % (fit.max_residual * 1000) in out
    for i in range(6):
        assert "p%d" % i in out
        assert "%8.3f" % (fit.residuals[i] * 1000) in out
    assert "scale (unit check, not applied)" in out and "OK" in out
    assert "wrote %s" % out_path in out


@pytest.mark.parametrize("content, words", [
    ("tx,ty,tz,bx,by\n1,2,3,4,5\n", "lacks column(s) bz"),
    ("tx,ty,tz,bx,by,bz\n0,0,0,0,0,0\n1,0,0,1,0,0\n0,1,x,0,1,0\n", "line 4: column tz is not a number"),
    ("tx,ty,tz,bx,by,bz\n0,0,0,0,0,0\n1,0,0\n", "line 3: 3 fields"),
    ("tx,ty,tz,bx,by,bz\n0,0,0,0,0,0\n1,0,0,1,0,0\n", "at least 3"),
    ("tx,ty,tz,bx,by,bz\n0,0,0,0,0,0\n1,0,0,1,0,0\n0,1,nan,0,1,0\n", "line 4: column tz is nan"),
    ("", "empty file"),
])
def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, content, words):
    csv_path = tmp_path / "pairs.csv"
    csv_path.write_text(content)
    out_path = tmp_path / "calib.json"
    rc = cli.main([str(csv_path), "--out", str(out_path)])
    _, err = capsys.readouterr()
    assert rc == 2
    assert words in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out_path.exists()


def test_cli_missing_file_and_bad_fit_not_written(tmp_path, capsys):
    assert cli.main([str(tmp_path / "none.csv"), "--out", str(tmp_path / "c.json")]) == 2
    assert "cannot open" in capsys.readouterr().err
    # mm vs m: huge residual -> refused, nothing written
    rng = np.random.default_rng(9)
    R, t, a, b = make_pairs(rng, n=5)
    csv_path = tmp_path / "pairs.csv"
    write_pairs(csv_path, a * 1000, b)
    out_path = tmp_path / "c.json"
    rc = cli.main([str(csv_path), "--out", str(out_path), "--scale-check"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert "WARNING" in out and "exceeds --max-rms" in err and err.count("\n") == 1
    assert not out_path.exists()


def test_cli_register_adds_subcommand():
    import argparse

    parser = argparse.ArgumentParser(prog="cohaptics")
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    args = parser.parse_args(["calibrate", "p.csv", "--out", "x.json", "--scale-check"])
    assert (args.pairs, args.out, args.scale_check, args.func) == ("p.csv", "x.json", True, cli.run)


# ------------------------------------------------- issue 12 §9, issue 14 §3-§4


def test_huge_coordinates_are_a_calibration_error_not_linalgerror():
    rng = np.random.default_rng(3)
    _, _, a, b = make_pairs(rng)
    for scale in (1e300, 1e7):
        with pytest.raises(CalibrationError, match="beyond .* m; give points in metres"):
            fit_rigid(a * scale, b)
        with pytest.raises(CalibrationError, match="point pair"):
            fit_rigid(a, b * scale)


def test_millimetre_points_still_reach_the_unit_check():
    rng = np.random.default_rng(4)
    _, _, a, b = make_pairs(rng)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        fit = fit_rigid(a * 1000.0, b, with_scale=True)
    assert not fit.scale_ok and any(issubclass(x.category, CalibrationWarning) for x in w)


def test_bom_in_pairs_csv_and_calibration_json(tmp_path, capsys):
    rng = np.random.default_rng(5)
    _, _, a, b = make_pairs(rng)
    pairs = tmp_path / "pairs.csv"
    write_pairs(pairs, a, b)
    pairs.write_bytes(b"\xef\xbb\xbf" + pairs.read_bytes())  # Notepad's "UTF-8"
    ta, tb, _ = cli.read_pairs(pairs)
    np.testing.assert_allclose(ta, a, atol=1e-9)
    out = tmp_path / "calib.json"
    fit_rigid(a, b).save(out)
    out.write_bytes(b"\xef\xbb\xbf" + out.read_bytes())
    np.testing.assert_allclose(RigidFit.load(out).R, fit_rigid(a, b).R)


def test_not_json_never_suggests_overwriting_the_input(tmp_path):
    p = tmp_path / "hostname"
    p.write_text("myhost\n")
    with pytest.raises(CalibrationError) as e:
        RigidFit.load(p)
    msg = str(e.value)
    assert "not valid JSON" in msg and "--out %s" % p not in msg and "--out NEW.json" in msg


def test_cli_refuses_to_write_over_its_own_pairs_file(tmp_path, capsys):
    rng = np.random.default_rng(6)
    _, _, a, b = make_pairs(rng)
    pairs = tmp_path / "pairs.csv"
    write_pairs(pairs, a, b)
    before = pairs.read_bytes()
    import argparse

    args = cli.register(argparse.ArgumentParser().add_subparsers()).parse_args([str(pairs), "--out", str(pairs)])
    assert cli.run(args) == 2
    err = capsys.readouterr().err
    assert "pairs file itself" in err and len(err.strip().splitlines()) == 1
    assert pairs.read_bytes() == before


def test_endless_line_is_refused_not_read_into_memory(tmp_path):
    """/dev/zero has no newline: csv would read it without end. A finite
    file with a 100 KiB line shows the same limit."""
    p = tmp_path / "pairs.csv"
    p.write_text("tx,ty,tz,bx,by,bz," + "x" * 100_000 + "\n")
    with pytest.raises(CalibrationError, match="longer than 64 KiB"):
        cli.read_pairs(p)
    if os.path.exists("/dev/zero"):
        with pytest.raises(CalibrationError, match="longer than 64 KiB"):
            cli.read_pairs("/dev/zero")
