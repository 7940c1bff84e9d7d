"""`cohaptics analyze` for every recording (issue 24 §4): experiment 1, real
runs labelled as real (table and figure tags), time from each run's start
and y ranges that hold the data, a no-worker baseline that had a hand in
it warned about, the README's own command, and hostile files: a chunk
that claims or hides a huge size is refused before or while it is
decompressed (memory and time bounded), and small malformed files give
one-line errors (a hypothesis fuzz)."""

import io
import json
import resource
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import RecordBuilder
from mcap.records import Chunk, DataEnd, Footer, Header
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from cohaptics.cli import main
from cohaptics.record import RecordingError, read_recording
from cohaptics.record import schemas as S
from cohaptics.sim import plots
from cohaptics.sim.recorded import analyze_recordings
from cohaptics.sim.runner import run_experiment
from cohaptics.sim.scenarios import Exp1Scenario

ROOT = Path(__file__).resolve().parents[2]


def _table(out: str) -> str:
    return out.split("\n\nfigures:")[0].split("\n\nreport:")[0].strip()


def test_experiment_1_recording_is_analysed_to_the_printed_table(tmp_path, capsys):
    from cohaptics.sim.report import format_table

    path = tmp_path / "exp1.mcap"
    scn = Exp1Scenario().replace(duration=8.0)
    res = run_experiment(1, [0], scenario=scn, progress=False, record=str(path))
    printed = format_table(res.metrics)
    assert main(["analyze", str(path), "--out", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert _table(out) == _table(printed)
    assert (tmp_path / "figs" / "exp1_boxplot.png").is_file()


def _record_run(tmp_path, name, *extra):
    path = tmp_path / ("%s.mcap" % name)
    assert main(["run", "--robot", "sim", "--mocap", "sim", "--duration", "1.5", "--record", str(path)]
                + list(extra)) == 0
    return path


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("real")
    return (_record_run(tmp, "with", "--device", "emu:"),
            _record_run(tmp, "without", "--device", "none", "--condition", "without"),
            _record_run(tmp, "none", "--device", "none", "--condition", "none"))


def test_real_runs_are_labelled_as_recorded_runs_in_the_table_and_the_figures(real_runs, tmp_path, capsys,
                                                                              monkeypatch):
    with_, without, none = real_runs
    seen = []
    real_finish = plots._finish

    def spy(fig, path):  # what each figure says in its corner, and its axes
        seen.append((plots._TAG.get(), [(ax.get_xlim(), ax.get_ylim(), ax.get_title()) for ax in fig.axes]))
        return real_finish(fig, path)
    monkeypatch.setattr(plots, "_finish", spy)
    capsys.readouterr()
    assert main(["analyze", str(with_), str(without), "--baseline", str(none), "--out", str(tmp_path / "f")]) == 0
    out = capsys.readouterr().out
    assert "RECORDED RUNS" in out and "runs D (rel.)" in out
    assert "SIMULATION" not in out and "sim D" not in out and "MODEL" not in out
    assert seen and all(tag.startswith("recorded runs: robot sim") for tag, _ in seen)
    titles = [title for _, axes in seen for _, _, title in axes]
    assert not any("nan" in title for title in titles)
    for _, axes in seen:
        for xlim, _, _ in axes:
            assert xlim[0] < 5.0  # time from the run's start, not the monotonic clock's (hours since boot)


def test_distance_plot_holds_every_sample(tmp_path, monkeypatch):
    limits = []
    real_finish = plots._finish
    monkeypatch.setattr(plots, "_finish", lambda fig, path: (limits.append(fig.axes[0].get_ylim()),
                                                            real_finish(fig, path))[1])
    t = 5000.0 + np.arange(50) * 0.1
    plots.plot_distance({"with": {"t": t, "d": np.linspace(0.2, 3.1, 50)}}, tmp_path / "d.png")
    assert limits[0][0] == 0.0 and limits[0][1] >= 3.1


def test_a_baseline_with_a_hand_in_it_is_warned_about(real_runs, tmp_path, capsys):
    with_, without, none = real_runs
    assert main(["analyze", str(with_), str(without), "--baseline", str(none), "--out", str(tmp_path / "f")]) == 0
    err = capsys.readouterr().err
    assert "baseline" in err and "tracked a hand" in err and "nobody in the cell" in err


def test_the_readmes_analyze_commands_work(tmp_path, capsys):
    """The README's record-and-analyse block, run as written (durations shortened)."""
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Record and analyse a run (MCAP)")[1].split("```sh")[1].split("```")[0]
    lines = [ln.split("#")[0].split() for ln in block.strip().splitlines()]
    runs = [ln for ln in lines if ln[:2] == ["cohaptics", "run"]]
    analyze = next(ln for ln in lines if ln[:2] == ["cohaptics", "analyze"] and "--out" in ln)
    for argv in runs:
        argv = [a if a != "30" else "1" for a in argv[1:]]
        argv = [str(tmp_path / a) if a.endswith(".mcap") else a for a in argv]
        assert main(argv) == 0
    argv = [str(tmp_path / a) if a.endswith(".mcap") or a == "figs" else a for a in analyze[1:]]
    capsys.readouterr()
    assert main(argv) == 0, capsys.readouterr().err
    assert "RECORDED RUNS" in capsys.readouterr().out and (tmp_path / "figs").is_dir()


# --- hostile and malformed files --------------------------------------------------------------


def _mcap_with_chunk(data: bytes, compression: str, declared: int) -> bytes:
    b = RecordBuilder()
    Header(profile=S.FORMAT, library="test").write(b)
    Chunk(compression=compression, data=data, message_end_time=0, message_start_time=0, uncompressed_crc=0,
          uncompressed_size=declared).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return MCAP0_MAGIC + b.end() + MCAP0_MAGIC


def _zstd_zeros(n_mb: int) -> bytes:
    import zstandard

    c = zstandard.ZstdCompressor().compressobj()
    zeros = bytes(1 << 20)
    return b"".join([c.compress(zeros) for _ in range(n_mb)] + [c.flush()])


@pytest.mark.parametrize("declared", [1500 << 20, 1000])  # says 1.5 GB; says 1 kB and holds 300 MB
def test_a_zstd_bomb_is_refused_within_bounded_memory_and_time(tmp_path, declared, capsys):
    bomb = _zstd_zeros(300)
    path = tmp_path / "bomb.mcap"
    path.write_bytes(_mcap_with_chunk(bomb, "zstd", declared))
    assert path.stat().st_size < 30_000
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB
    t0 = time.process_time()
    assert main(["analyze", str(path)]) == 2
    assert time.process_time() - t0 < 5.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # < 200 MB more at peak
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "chunk" in err and "Traceback" not in err


def test_an_empty_file_says_it_is_empty(tmp_path, capsys):
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert main(["analyze", str(tmp_path / "empty.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "is empty (0 bytes)" in err and "()" not in err and len(err.splitlines()) == 1


def _small_recording(meta: dict, analysis: dict | None = None, raw: bytes | None = None) -> bytes:
    """A tiny MCAP with one run_start event (``meta`` its fields) and one analysis message."""
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start(profile=S.FORMAT)
    sid = w.register_schema("cohaptics.Event", "jsonschema", b"{}")
    ev = w.register_channel(S.EVENT_TOPIC, "json", sid)
    an = w.register_channel(S.ANALYSIS_TOPIC, "json", sid)
    w.add_message(ev, 0, json.dumps({"t": 0, "wall": 0, "kind": "run_start", "fields": meta}).encode(), 0)
    if analysis is not None or raw is not None:
        w.add_message(an, 1, raw if raw is not None else json.dumps(analysis).encode(), 1)
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize("meta, analysis, raw", [
    ({"period_s": 0, "experiment": "exp3", "condition": "with"}, None, None),          # ZeroDivisionError once
    ({"n_points": "two"}, None, None),
    ({"n_points": 10 ** 9}, None, None),
    ({"log_hz": -1}, None, None),
    ({"n_points": 1}, {"n": 3, "t": "AAAA"}, None),                                     # a batch that does not fit
    ({"n_points": 1}, None, b"[" * 100_000 + b"]" * 100_000),                          # RecursionError once
    ({"n_points": 1}, None, b"\xff\xfe not json"),
])
def test_malformed_small_files_are_one_line_errors(tmp_path, capsys, meta, analysis, raw):
    path = tmp_path / "bad.mcap"
    path.write_bytes(_small_recording(meta, analysis, raw))
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and str(path) in err


_VALID = _small_recording({"n_points": 1, "experiment": "exp3", "condition": "with"})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(
    st.binary(max_size=400),
    st.tuples(st.integers(0, len(_VALID) - 1), st.binary(min_size=1, max_size=8)).map(
        lambda p: _VALID[:p[0]] + p[1] + _VALID[p[0] + len(p[1]):]),
    st.integers(0, len(_VALID)).map(lambda n: _VALID[:n]),
))
def test_fuzzed_small_files_never_raise_anything_but_recording_error(tmp_path, data):
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(data)
    try:
        rec = read_recording(path, log_hz=True)
    except RecordingError as e:
        assert "\n" not in str(e)
        return
    try:
        analyze_recordings([path])
    except Exception as e:  # noqa: BLE001 - what analyze may say: a one-line CohapticsError
        from cohaptics.errors import CohapticsError

        assert isinstance(e, CohapticsError) and "\n" not in str(e), repr(e)
    assert isinstance(rec.runs, list)
