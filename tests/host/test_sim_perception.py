"""The worker's vision (sim/perception.py, issue 23 §3): latency, fixations,
field of view, localisation error; and the seam: nothing the task worker
decides on comes from the true robot state except through that model."""

import math

import numpy as np
import pytest

from cohaptics.errors import ConfigError
from cohaptics.sim import runner
from cohaptics.sim.perception import Sighting, Vision, VisionParams, eyes_of
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.sim.worker import TaskWorker

DT = 0.01
EYE = np.array([-1.35, -0.15, 0.72])
EXACT = dict(angular_sd_deg=0.0, eccentricity_gain=0.0, depth_sd_rel=0.0)


def test_params_validate():
    assert VisionParams.from_dict(VisionParams().to_dict()) == VisionParams()
    with pytest.raises(ConfigError):
        VisionParams(fixation=0.0)
    with pytest.raises(ConfigError):
        VisionParams(latency=-0.1)
    with pytest.raises(ConfigError):
        VisionParams(field_half_angle_deg=200.0)


def test_the_worker_sees_where_the_robot_was_a_latency_ago_once_per_fixation():
    v = Vision(VisionParams(**EXACT), np.random.default_rng(0))
    gaze = np.array([-0.8, 0.0, 0.1])
    seen = []
    for k in range(1, 200):
        t = k * DT
        point = np.array([-0.8 + 0.1 * t, 0.0, 0.1])  # moving at 0.1 m/s
        s = v.observe(t, point, EYE, gaze)
        seen.append((t, s))
    times = sorted({s.t for _, s in seen if s is not None})
    assert np.allclose(np.diff(times), 0.30, atol=DT + 1e-9)  # one percept per fixation
    for t, s in seen:
        if s is not None and s.t == t and t > 0.11:  # a fresh percept: the point as it was latency ago
            assert s.position[0] == pytest.approx(-0.8 + 0.1 * (t - 0.10), abs=1e-9)
    t, s = seen[-1]
    assert t - s.t < 0.30 + 1e-9 and s.position[0] < -0.8 + 0.1 * t - 0.009  # stale between fixations


def test_out_of_the_field_of_view_nothing_is_seen():
    v = Vision(VisionParams(**EXACT), np.random.default_rng(0))
    gaze = np.array([-0.8, 0.0, 0.1])
    line = gaze - EYE
    side = np.cross(line, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    far_side = EYE + line + side * np.linalg.norm(line) * math.tan(math.radians(40.0))  # 40 deg off the gaze
    assert v.observe(0.0, far_side, EYE, gaze) is None
    v = Vision(VisionParams(**EXACT), np.random.default_rng(0))
    near_side = EYE + line + side * np.linalg.norm(line) * math.tan(math.radians(20.0))
    s = v.observe(0.0, near_side, EYE, gaze)
    assert s is not None and s.eccentricity_deg == pytest.approx(20.0, abs=1e-6)


def test_localisation_error_has_the_declared_size_and_grows_with_eccentricity():
    p = VisionParams()
    target = np.array([-0.75, -0.15, 0.12])
    dist = float(np.linalg.norm(target - EYE))

    def errors(gaze, n=1500):
        v = Vision(p, np.random.default_rng(1))
        out = []
        for k in range(n):
            s = v.observe(k * p.fixation, target, EYE, gaze)
            out.append(s.vector() - target)
        return np.array(out)

    central = errors(target)
    depth = (np.linalg.norm(central + target - EYE, axis=1) - dist) / dist
    assert np.std(depth) == pytest.approx(p.depth_sd_rel, rel=0.1)
    lateral_fovea = np.median(np.linalg.norm(central, axis=1))
    u = (target - EYE) / dist
    off_gaze = EYE + 0.7 * np.array([u[0], u[1] + 0.45, u[2]])  # some 25 deg away
    peripheral = errors(off_gaze)
    assert np.median(np.linalg.norm(peripheral, axis=1)) > lateral_fovea  # worse in the periphery
    assert lateral_fovea > 0.005  # never exact


def test_the_worker_refuses_the_true_state():
    from cohaptics.sim.scenarios import collab_worker_task
    from cohaptics.sim.worker import WorkerParams

    w = TaskWorker(WorkerParams(), collab_worker_task(), feedback=False, rng_task=np.random.default_rng(0),
                   rng_react=np.random.default_rng(1))
    with pytest.raises(TypeError, match="Sighting"):
        w.step(DT, DT, None, np.array([-0.8, 0.0, 0.2]))
    assert eyes_of(None, w)(0.0, np.zeros(3)) is None


def _spy(monkeypatch):
    """Record every argument the worker gets about the robot in a real run."""
    got = []
    step = TaskWorker.step

    def spy(self, t, dt, percept, sighting):
        got.append(sighting)
        return step(self, t, dt, percept, sighting)

    monkeypatch.setattr(TaskWorker, "step", spy)
    return got


def test_in_a_run_the_worker_gets_only_sightings_never_the_tcp(monkeypatch):
    got = _spy(monkeypatch)
    tr = runner.run_exp3("without", 2000, Exp3Scenario(max_time=40.0))
    seen = [s for s in got if s is not None]
    assert got and all(isinstance(s, Sighting) for s in seen)
    assert 0 < len(seen) < len(got)  # the robot is out of view part of the time
    # never the true TCP: every sighting is off the TCP of some step before it
    tcp = np.asarray(tr.tcp)
    t = np.asarray(tr.t)
    errs = []
    for s in seen[::50]:
        k = int(np.searchsorted(t, s.t - 0.10 - 1e-9))
        errs.append(float(np.min(np.linalg.norm(tcp[max(0, k - 2):k + 2] - s.vector(), axis=1))))
    assert min(errs) > 1e-4 and np.median(errs) > 0.005


def test_a_blind_worker_never_reacts_to_the_robot_without_haptics():
    scn = Exp3Scenario()
    seeing = runner.run_exp3("without", 2001, scn)
    blind = runner.run_exp3("without", 2001, scn.replace(vision=VisionParams(field_half_angle_deg=0.0)))
    assert seeing.info["visual_reactions"] > 0
    assert blind.info["visual_reactions"] == 0
