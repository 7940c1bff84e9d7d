"""`cohaptics run --robot sim --mocap <vendor source> --device emu:` against
each loopback server (rigs.py): the same code path as a real cell, short.

The run ends on an event, not after a wall-clock window: once the loop has
run TRACKED_CYCLES cycles on both tracked bodies and the controller has
avoided one, the test sets the run's stop event (as Ctrl-C would, without
the signal, so the exit code is 0). A vendor client that is slow to start on
a loaded machine (the motioncapture child imports its library first) only
makes the run longer; LIMIT_S is a fail-safe, never the expected end."""

import dataclasses
import re

import pytest

from rigs import RIGS

from cohaptics.cli import main

# A wrist and an elbow 10-20 cm below the middle of the simulated robot's path
# (-0.43, -0.16, 0.59): close enough that the controller avoids them.
BODIES = {"wrist": (-0.43, -0.16, 0.49), "elbow": (-0.45, -0.1, 0.39)}


TRACKED_CYCLES = 100  # a second of control on both bodies
LIMIT_S = 120.0


def _stop_once_tracked(monkeypatch):
    """Wrap run_live: count the cycles with both bodies tracked, watch for
    the avoidance branch, set the run's stop event when both are seen."""
    from cohaptics import live

    real = live.run_live

    async def run_live(robot, tracker, device, **kw):
        stop, tracked, avoided = kw["stop"], [0], []
        update = tracker.update

        def counting(now):
            est = update(now)
            if est.ok and est.points is not None and len(est.points) == len(BODIES):
                tracked[0] += 1
            return est

        hooks = kw.get("hooks") or live.LiveHooks()
        theirs = hooks.on_cycle

        def on_cycle(out):
            if theirs is not None:
                theirs(out)
            if out.branch.value.startswith("collision_I"):
                avoided.append(True)
            if tracked[0] >= TRACKED_CYCLES and avoided:
                stop.set()

        tracker.update = counting
        kw["hooks"] = dataclasses.replace(hooks, on_cycle=on_cycle)
        return await real(robot, tracker, device, **kw)

    monkeypatch.setattr(live, "run_live", run_live)


@pytest.mark.parametrize("kind", sorted(RIGS))
def test_run_with_a_vendor_source(kind, capsys, tmp_path, monkeypatch):
    rig = RIGS[kind](BODIES)
    rec = tmp_path / "x.mcap"
    _stop_once_tracked(monkeypatch)
    try:
        rc = main(["run", "--robot", "sim", "--mocap", rig.spec(["wrist", "elbow"]), "--device", "emu:",
                   "--duration", "%g" % LIMIT_S, "--record", str(rec)])
    finally:
        rig.close()
    out = capsys.readouterr().out
    assert rc == 0, out
    _recorded_both_bodies(rec)
    frames = re.search(r"^(natnet|qtm|motioncapture:qualisys): (\d+) frames", out, re.M)
    assert frames and int(frames.group(2)) > 0, out
    # Once both bodies were tracked, the controller ran on them: it avoided the nearer one.
    dist = re.search(r"min hand distance ([0-9.]+) m", out)
    assert dist and 0.0 < float(dist.group(1)) < 0.3, out
    assert re.search(r"branches: .*collision_I", out), out


def _recorded_both_bodies(path):
    """The recording holds both bodies as tracked points, at the rigs' places."""
    import numpy as np

    from cohaptics.record import read_recording

    recording = read_recording(path)
    assert recording.complete and len(recording.runs) == 1, recording.note
    run = recording.runs[0]
    assert run.n_points == 2 and run.steps > 0
    pts = run.columns["points"].reshape(-1, 2, 3)
    ok = run.col("tracker_ok") == 1.0
    assert ok.any()
    seen = pts[ok][-1]
    assert np.allclose(seen, [BODIES["wrist"], BODIES["elbow"]], atol=0.02), seen
