"""A followed body that never appears (a typo in ?bodies=) is named at the
end of the run, with what the tracker does stream, and `cohaptics run`
exits 1 instead of 0 after a run spent in protective stop."""

import numpy as np

from cohaptics.cli import run as run_cli
from cohaptics.mocap.bodies import BodyFrame, BodySource


class _Tracker:
    def __init__(self, source):
        self.source = source


def _source(bodies, streamed, frames=5):
    src = BodySource("natnet", bodies, clock=lambda: 0.0)
    src.session_started()
    for n in range(frames):
        src.deposit(BodyFrame(n, {name: (np.zeros(3), np.array([1.0, 0, 0, 0])) for name in streamed}))
        src.read_bodies()
    return src


def test_a_body_that_never_appeared_is_named_with_what_the_tracker_streams():
    src = _source(["wrist", "nothere"], ["wrist", "elbow"])
    line = src.never_seen()
    assert line is not None and "'nothere'" in line and "5 natnet frames" in line
    assert "elbow" in line and "'wrist'" not in line and "\n" not in line


def test_no_line_when_every_body_was_tracked_or_no_frame_came():
    assert _source(["wrist"], ["wrist", "elbow"]).never_seen() is None
    assert _source(["wrist"], ["wrist"], frames=0).never_seen() is None


def test_run_reports_it_as_an_error_line(capsys):
    missing = run_cli._print_pose_stream(_Tracker(_source(["wrist", "nothere"], ["wrist"])))
    assert "natnet: 5 frames" in capsys.readouterr().out
    assert "never appeared" in missing
