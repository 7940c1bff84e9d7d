"""Pattern files on the host: the CoHaptics JSON format, AHAP import, limits.

Expected segments for the handwritten files in tests/data/ were worked out
by hand from the rules in cohaptics.patterns' docstring. The property test
checks imports against an independent reference model of the AHAP rules,
evaluated with the device's own interpolation formula.
"""

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import cohaptics_protocol as P
from cohaptics import patterns as pm
from cohaptics.errors import CohapticsError, PatternFileError
from cohaptics.patterns import (
    Pattern,
    builtin_names,
    example_names,
    load_example,
    load_pattern,
    pattern_from_ahap,
    pattern_from_dict,
    save_pattern,
)

DATA = Path(__file__).resolve().parent.parent / "data"


def one_line(e):
    msg = str(e.value)
    assert "\n" not in msg and msg
    return msg


def ahap(*entries, **top):
    doc = {"Version": 1.0, "Pattern": list(entries)}
    doc.update(top)
    return doc


def cont(t, d=None, i=None, s=None, **extra):
    ev = {"Time": t, "EventType": "HapticContinuous"}
    if d is not None:
        ev["EventDuration"] = d
    params = []
    if i is not None:
        params.append({"ParameterID": "HapticIntensity", "ParameterValue": i})
    if s is not None:
        params.append({"ParameterID": "HapticSharpness", "ParameterValue": s})
    if params:
        ev["EventParameters"] = params
    ev.update(extra)
    return {"Event": ev}


def tap(t, i=None, s=None, **extra):
    e = cont(t, None, i, s, **extra)
    e["Event"]["EventType"] = "HapticTransient"
    return e


def param(t, v):
    return {"Parameter": {"ParameterID": "HapticIntensityControl", "Time": t, "ParameterValue": v}}


def curve(t, *pts):
    return {"ParameterCurve": {"ParameterID": "HapticIntensityControl", "Time": t,
                               "ParameterCurveControlPoints": [{"Time": a, "ParameterValue": b} for a, b in pts]}}


def segs(doc):
    return pattern_from_ahap(doc).segments


# --- Pattern ------------------------------------------------------------------------


def test_pattern_too_many_segments_message():
    with pytest.raises(PatternFileError) as e:
        Pattern("x", [(10, 0, 0, 0, 0)] * 23)
    assert one_line(e) == ("pattern 'x' has 23 segments; the device holds at most %d: "
                           "shorten it or split it into several patterns" % P.MAX_SEGMENTS)


@pytest.mark.parametrize("segments, loops, needle", [
    ([], 1, "has no segments"),
    ([(0, 0, 0, 0, 0)], 1, "segments[0]: duration 0 ms is out of range 1..65535"),
    ([(10, 0, 0, 0, 0), (65536, 0, 0, 0, 0)], 1, "segments[1]: duration 65536 ms"),
    ([(10, 0, 101, 0, 0)], 1, "segments[0]: m1 end 101 % is out of range 0..100 %"),
    ([(10, 0, 0, -1, 0)], 1, "m2 start -1 %"),
    ([(10, 0, 0, 0, 0.5)], 1, "0.5 is not a whole number"),
    ([(10, 0, 0, 0, True)], 1, "True is not a whole number"),
    ([(10, 0, 0, 0)], 1, "expected 5 values"),
    ([5], 1, "expected (duration_ms"),
    ([(10, 0, 0, 0, 0)], 255, "loops 255 is out of range 0..254"),
    ([(10, 0, 0, 0, 0)], -1, "loops -1"),
])
def test_pattern_rejects(segments, loops, needle):
    with pytest.raises(PatternFileError) as e:
        Pattern("p", segments, loops)
    assert needle in one_line(e)


def test_pattern_limits_come_from_the_protocol():
    Pattern("edge", [(65535, 100, 0, 0, 100)] * P.MAX_SEGMENTS, pm.LOOPS_MAX)
    assert pm.LOOPS_MAX == P.LOOPS_DEFAULT - 1 == 254
    assert issubclass(PatternFileError, CohapticsError)
    with pytest.raises(PatternFileError):
        Pattern("", [(1, 0, 0, 0, 0)])


def test_pattern_normalises_and_chunks():
    p = Pattern("n", [[100, 1, 2, 3, 4], (50, 0, 0, 0, 0), (25, 9, 9, 9, 9)], 0)
    assert p.segments == [(100, 1, 2, 3, 4), (50, 0, 0, 0, 0), (25, 9, 9, 9, 9)]
    assert p.duration_ms == 175
    assert p.chunks() == [(0, ((100, 1, 2, 3, 4), (50, 0, 0, 0, 0))), (2, ((25, 9, 9, 9, 9),))]
    for first, chunk in p.chunks():  # every chunk is a frame the protocol accepts
        frame = P.encode_command(P.OP_DEFINE, 1, P.USER_SLOT_FIRST, len(p.segments), first, p.loops, chunk)
        assert P.decode_command(frame)[2][4] == chunk


def test_warnings_are_not_part_of_equality():
    a = Pattern("w", [(1, 0, 0, 0, 0)])
    b = Pattern("w", [(1, 0, 0, 0, 0)], warnings=["clamped something"])
    assert a == b


# --- CoHaptics JSON format ------------------------------------------------------------


def test_sample_file_every_segment_form():
    p = load_pattern(DATA / "pattern_ok.json")
    assert p.name == "sample"
    assert p.description == "every way to write a segment"
    assert p.loops == 3
    assert p.segments == [
        (200, 0, 100, 0, 0),  # explicit ramps
        (100, 40, 40, 0, 0),  # constant shorthand, m2 defaults to off
        (50, 0, 0, 100, 20),  # 50.0 is whole; m1 defaults to off
        (300, 0, 0, 0, 0),  # silence
        (120, 10, 20, 30, 40),  # raw device list
    ]
    assert p.warnings == []


def test_defaults_name_from_stem_and_one_loop(tmp_path):
    f = tmp_path / "buzz-short.json"
    f.write_text('{"segments": [{"ms": 100, "m1": 50}]}')
    p = load_pattern(f)
    assert (p.name, p.loops, p.segments) == ("buzz-short", 1, [(100, 50, 50, 0, 0)])
    assert load_pattern(f, name="other").name == "other"


def test_sample_file_too_many_segments():
    with pytest.raises(PatternFileError) as e:
        load_pattern(DATA / "pattern_too_many.json")
    msg = one_line(e)
    assert msg.startswith(str(DATA / "pattern_too_many.json") + ": ")
    assert msg.endswith("pattern 'x' has 23 segments; the device holds at most 16: "
                        "shorten it or split it into several patterns")


def test_sample_file_unknown_key_is_reported():
    with pytest.raises(PatternFileError) as e:
        load_pattern(DATA / "pattern_unknown_key.json")
    assert 'unknown key "loop" (allowed: name, description, loops, segments' in one_line(e)


@pytest.mark.parametrize("doc, needle", [
    ([], "expected a JSON object"),
    ({"name": "a"}, 'no "segments" list'),
    ({"segments": {}}, '"segments" must be a list'),
    ({"segments": [{"m1": 40}]}, 'segments[0]: no "ms"'),
    ({"segments": [{"ms": 10, "m3": 40}]}, 'segments[0]: unknown key "m3" (allowed: ms, m1, m2)'),
    ({"segments": [{"ms": 10, "m1": 40.5}]}, '"m1" must be a whole number, got 40.5'),
    ({"segments": [{"ms": "10"}]}, '"ms" must be a whole number, got "10"'),
    ({"segments": [{"ms": 10, "m1": [1, 2, 3]}]}, "a number or [start, end]"),
    ({"segments": [[10, 0, 0]]}, "[ms, m1_start, m1_end, m2_start, m2_end], got 3 values"),
    ({"segments": ["x"]}, "segments[0]: expected an object"),
    ({"segments": [{"ms": 10, "m2": [0, 140]}]}, "segments[0]: m2 end 140 % is out of range"),
    ({"segments": [{"ms": 70000}]}, "duration 70000 ms is out of range 1..65535"),
    ({"loops": 300, "segments": [{"ms": 10}]}, "loops 300 is out of range 0..254"),
    ({"loops": 1.5, "segments": [{"ms": 10}]}, '"loops" must be a whole number'),
    ({"name": 3, "segments": [{"ms": 10}]}, '"name" must be text'),
    ({"segments": []}, "has no segments"),
])
def test_format_errors_are_one_clear_line(tmp_path, doc, needle):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(PatternFileError) as e:
        load_pattern(f)
    msg = one_line(e)
    assert needle in msg
    assert msg.startswith(str(f))


def test_file_level_errors(tmp_path):
    with pytest.raises(PatternFileError) as e:
        load_pattern(tmp_path / "missing.json")
    assert "no such file" in one_line(e)
    with pytest.raises(PatternFileError) as e:
        load_pattern(tmp_path)
    assert "directory" in one_line(e)
    f = tmp_path / "latin1.json"
    f.write_bytes(b'{"name": "caf\xe9", "segments": []}')
    with pytest.raises(PatternFileError) as e:
        load_pattern(f)
    assert "UTF-8" in one_line(e)
    with pytest.raises(PatternFileError) as e:
        load_pattern(DATA / "ahap_broken.ahap")
    assert one_line(e) == "%s: not valid JSON (line 5 column 5: Expecting ',' delimiter): fix the syntax" % (
        DATA / "ahap_broken.ahap")


seg_st = st.tuples(st.integers(1, 65535), *[st.integers(0, 100)] * 4)


@given(st.lists(seg_st, min_size=1, max_size=16), st.integers(0, 254), st.text(min_size=1, max_size=20))
def test_json_round_trip(segments, loops, name):
    p = Pattern(name, segments, loops)
    text = p.to_json()
    assert pattern_from_dict(json.loads(text)) == p


def test_save_and_load(tmp_path):
    p = Pattern("saved", [(10, 0, 100, 5, 5), (20, 7, 7, 0, 0)], 0, "d")
    save_pattern(p, tmp_path / "s.json")
    assert load_pattern(tmp_path / "s.json") == p


# --- dispatch -------------------------------------------------------------------------------


def test_dispatch_on_extension_and_content(tmp_path):
    doc = ahap(tap(0.0))
    as_json = tmp_path / "from-apple.json"
    as_json.write_text(json.dumps(doc))
    assert load_pattern(as_json).segments == [(50, 100, 100, 100, 100)]  # AHAP content in .json
    other = tmp_path / "noext"
    other.write_text(json.dumps({"segments": [{"ms": 5}]}))
    assert load_pattern(other).segments == [(5, 0, 0, 0, 0)]
    wrong = tmp_path / "ours.ahap"
    wrong.write_text(json.dumps({"segments": [{"ms": 5}]}))
    with pytest.raises(PatternFileError) as e:
        load_pattern(wrong)
    assert 'not an AHAP file: expected an object with a "Pattern" list' in one_line(e)


def test_builtin_names_map_to_protocol_slots():
    names = builtin_names()
    assert names == {name: slot for slot, name in P.SLOT_NAMES.items()}
    assert sorted(names.values()) == list(range(1, P.BUILTIN_SLOTS + 1))
    assert names["pulse"] == P.SLOT_PULSE and names["link-lost"] == P.SLOT_LINK_LOST


def test_example_patterns_load_and_fit_the_device():
    names = example_names()
    assert {"heartbeat", "alternate", "fade-out", "knock"} <= set(names)
    for n in names:
        p = load_example(n)
        assert p.name == n and p.description and p.warnings == []
        for first, chunk in p.chunks():
            P.encode_command(P.OP_DEFINE, 0, P.USER_SLOT_FIRST, len(p.segments), first, p.loops, chunk)
    assert load_example("heartbeat").segments == [(80, 90, 90, 90, 90), (120, 0, 0, 0, 0),
                                                  (100, 70, 0, 70, 0), (700, 0, 0, 0, 0)]
    with pytest.raises(PatternFileError) as e:
        load_example("nope")
    assert "heartbeat" in one_line(e)


# --- AHAP: handwritten files ---------------------------------------------------------------


def test_ahap_transients_only():
    p = load_pattern(DATA / "ahap_transient.ahap")
    assert p.name == "ahap_transient" and p.loops == 1
    assert p.segments == [
        (50, 80, 80, 80, 80),  # 0.8 at sharpness 0.5: 50 ms
        (150, 0, 0, 0, 0),
        (40, 100, 100, 100, 100),  # sharpness 1.0: 40 ms
        (260, 0, 0, 0, 0),
        (50, 100, 100, 100, 100),  # Apple defaults: intensity 1.0, sharpness 0.5
    ]
    assert p.warnings == []


def test_ahap_continuous_with_curve():
    p = load_pattern(DATA / "ahap_continuous_curve.ahap")
    assert p.segments == [
        (100, 0, 0, 0, 0),  # gap before the event
        (400, 0, 80, 0, 80),  # 0.8 x control 0 -> 1
        (600, 80, 40, 80, 40),  # 0.8 x control 1 -> 0.5
    ]


def test_ahap_mixed():
    p = load_pattern(DATA / "ahap_mixed.ahap")
    assert p.segments == [
        (200, 50, 50, 50, 50),
        (60, 100, 100, 50, 50),  # motor-1 tap (sharpness 0: 60 ms) over the buzz: max
        (140, 50, 50, 50, 50),
        (200, 25, 25, 25, 25),  # intensity control 0.5 from 0.4 s
        (200, 0, 0, 0, 0),
        (200, 0, 0, 30, 30),  # motor-2 tail, 0.6 x 0.5
    ]
    assert p.warnings == [
        "Pattern[3]: HapticSharpnessControl ignored: only HapticIntensityControl is rendered",
        "Pattern[5]: AudioCustom ignored: the device has no audio",
    ]


def test_ahap_clamping_is_warned():
    p = load_pattern(DATA / "ahap_clamped.ahap")
    # 1.4 -> 1.0 from 0 (Time -0.05 clamped) to 0.25 s; control -0.2 -> 0 from
    # 0.1 s silences the rest, including the tap at 0.5 s (40 ms at sharpness 1).
    assert p.segments == [(100, 100, 100, 100, 100), (440, 0, 0, 0, 0)]
    assert p.warnings == [
        "Pattern[0]: Time -0.05 s clamped to 0",
        "Pattern[0].EventParameters[0]: HapticIntensity 1.4 clamped to 1",
        "Pattern[1]: HapticIntensityControl -0.2 clamped to 0",
        "Pattern[2].EventParameters[0]: HapticSharpness 2 clamped to 1",
    ]


def test_ahap_unsupported_event_type_names_the_entry():
    with pytest.raises(PatternFileError) as e:
        load_pattern(DATA / "ahap_bad_eventtype.ahap")
    assert one_line(e) == ("%s: Pattern[3]: EventType 'HapticBuzz' is not supported "
                           "(use HapticTransient or HapticContinuous)" % (DATA / "ahap_bad_eventtype.ahap"))


def test_ahap_too_large():
    with pytest.raises(PatternFileError) as e:
        load_pattern(DATA / "ahap_too_many.ahap")
    assert one_line(e).endswith(
        "pattern 'ahap_too_many' needs 39 segments even after merging within 5 %; "
        "the device holds at most 16: use fewer events, gaps or control points")


def test_ahap_wobbly_ramp_is_simplified_within_tolerance():
    path = DATA / "ahap_wobbly_ramp.ahap"
    p = load_pattern(path)
    assert len(p.segments) == P.MAX_SEGMENTS
    assert p.duration_ms == 2000
    assert len(p.warnings) == 1 and p.warnings[0].startswith("simplified from 20 to 16 segments")
    doc = json.loads(path.read_text())
    for t in range(2000):
        want = ref_levels(doc, t)
        got = device_levels(p.segments, t)
        for w, g in zip(want, got):
            assert -1.5 - pm.SIMPLIFY_TOLERANCE_PCT < g - w <= 0.5 + pm.SIMPLIFY_TOLERANCE_PCT


# --- AHAP: rules -------------------------------------------------------------------------


@pytest.mark.parametrize("sharpness, ms", [(0.0, 60), (0.25, 55), (0.5, 50), (0.75, 45), (1.0, 40), (None, 50)])
def test_transient_length_follows_sharpness(sharpness, ms):
    assert segs(ahap(tap(0.0, 0.5, sharpness))) == [(ms, 50, 50, 50, 50)]


def test_continuous_defaults():
    p = pattern_from_ahap(ahap(cont(0.0)))
    assert p.segments == [(1000, 100, 100, 100, 100)]
    assert p.warnings == ["Pattern[0]: HapticContinuous has no EventDuration; 1 s used"]


def test_overlap_takes_the_maximum_and_gaps_are_off():
    doc = ahap(cont(0.0, 0.3, 0.4), cont(0.1, 0.4, 0.9), cont(0.2, 0.05, 0.2), cont(0.7, 0.1, 0.3))
    assert segs(doc) == [(100, 40, 40, 40, 40), (400, 90, 90, 90, 90), (200, 0, 0, 0, 0), (100, 30, 30, 30, 30)]


def test_events_are_sorted_by_time():
    assert segs(ahap(tap(0.3), cont(0.0, 0.1, 0.5))) == [
        (100, 50, 50, 50, 50), (200, 0, 0, 0, 0), (50, 100, 100, 100, 100)]


def test_motor_extension_key():
    doc = ahap(cont(0.0, 0.1, 0.6, CohapticsMotor="m2"), cont(0.1, 0.1, 0.7, CohapticsMotor="m1"),
               cont(0.2, 0.1, 0.8, CohapticsMotor="both"))
    assert segs(doc) == [(100, 0, 0, 60, 60), (100, 70, 70, 0, 0), (100, 80, 80, 80, 80)]
    with pytest.raises(PatternFileError) as e:
        pattern_from_ahap(ahap(cont(0.0, 0.1, CohapticsMotor=3)))
    assert 'Pattern[0]: CohapticsMotor 3 is not one of "m1", "m2", "both"' in one_line(e)


def test_curve_holds_before_first_and_after_last_point():
    doc = ahap(cont(0.0, 1.0, 1.0), curve(0.0, (0.2, 0.4), (0.6, 0.8)))
    assert segs(doc) == [(200, 40, 40, 40, 40), (400, 40, 80, 40, 80), (400, 80, 80, 80, 80)]


def test_later_control_entry_overrides_a_curve():
    doc = ahap(cont(0.0, 1.0, 1.0), curve(0.0, (0.0, 0.0), (1.0, 1.0)), param(0.5, 0.2), param(0.5, 0.3))
    # the curve ramps 0 -> 0.5 until 0.5 s; then the second Parameter at 0.5 s wins
    assert segs(doc) == [(500, 0, 50, 0, 50), (500, 30, 30, 30, 30)]


def test_control_scales_transients_and_applies_before_any_control_as_one():
    doc = ahap(tap(0.0, 1.0), param(0.1, 0.5), tap(0.2, 1.0))
    assert segs(doc) == [(50, 100, 100, 100, 100), (150, 0, 0, 0, 0), (50, 50, 50, 50, 50)]


def test_unsorted_curve_points_are_sorted_with_a_warning():
    p = pattern_from_ahap(ahap(cont(0.0, 0.4, 1.0), curve(0.0, (0.4, 1.0), (0.0, 0.0))))
    assert p.segments == [(400, 0, 100, 0, 100)]
    assert p.warnings == ["Pattern[1]: control points sorted by Time"]


def test_long_events_are_split_and_exact_merges_done():
    assert segs(ahap(cont(0.0, 100.0, 0.5))) == [(50000, 50, 50, 50, 50)] * 2
    # two abutting equal events and a curve that is one straight line: one segment each
    assert segs(ahap(cont(0.0, 0.2, 0.5), cont(0.2, 0.3, 0.5))) == [(500, 50, 50, 50, 50)]
    doc = ahap(cont(0.0, 1.0, 1.0), curve(0.0, (0.0, 0.0), (0.5, 0.5), (1.0, 1.0)))
    assert segs(doc) == [(1000, 0, 100, 0, 100)]


def test_ignored_features_are_listed_once():
    doc = ahap({"Event": {"Time": 0, "EventType": "HapticContinuous", "EventDuration": 0.1, "Color": "red",
                          "EventParameters": [{"ParameterID": "AttackTime", "ParameterValue": 0.2},
                                              {"ParameterID": "Sustained", "ParameterValue": 1}]}},
               {"Event": {"Time": 0.1, "EventType": "AudioContinuous", "EventDuration": 0.1}},
               cont(0.1, 0.1, 1.0, EventParameters=[{"ParameterID": "AttackTime", "ParameterValue": 0.5}]),
               Version=2, Extra=1)
    p = pattern_from_ahap(doc)
    assert p.segments == [(200, 100, 100, 100, 100)]
    assert p.warnings == [
        'unknown key "Extra" ignored',
        "Version 2 is not the AHAP 1.0 this importer knows; read as 1.0",
        'Pattern[0]: unknown key "Color" ignored',
        "Pattern[0].EventParameters[0]: AttackTime ignored: the device plays flat segments",
        "Pattern[0].EventParameters[1]: Sustained ignored: the device plays flat segments",
        "Pattern[1]: AudioContinuous ignored: the device has no audio",
        "Pattern[2].EventParameters[0]: AttackTime ignored: the device plays flat segments",
    ]


@pytest.mark.parametrize("entries, needle", [
    ([{"Event": {"EventType": "HapticTransient"}}], 'Pattern[0]: Event has no Time: add "Time"'),
    ([{"Event": {"Time": 0}}], "Pattern[0]: Event has no EventType"),
    ([tap(0), {"Event": {"Time": "soon", "EventType": "HapticTransient"}}], 'Pattern[1]: Time must be a number, got "soon"'),
    ([{"Event": {"Time": 0, "EventType": "HapticTransient",
                 "EventParameters": [{"ParameterID": "HapticIntensty", "ParameterValue": 1}]}}],
     "Pattern[0].EventParameters[0]: ParameterID 'HapticIntensty' is not supported"),
    ([{"Event": {"Time": 0, "EventType": "HapticTransient", "EventParameters": [{"ParameterID": "HapticIntensity"}]}}],
     "HapticIntensity has no ParameterValue"),
    ([{"Event": {"Time": 0, "EventType": "HapticTransient", "EventParameters": {}}}], "EventParameters must be a list"),
    ([tap(0), {"Event": {}, "Parameter": {}}], 'Pattern[1]: expected an object with exactly one of "Event"'),
    ([{"Haptic": {}}], "Pattern[0]: 'Haptic' is not supported (use Event, Parameter or ParameterCurve)"),
    ([tap(0), {"Parameter": {"ParameterID": "HapticIntensityControl", "Time": 0}}], "Pattern[1]: Parameter has no ParameterValue"),
    ([tap(0), {"Parameter": {"ParameterID": "HapticIntensityControl", "ParameterValue": 1}}], "Pattern[1]: Parameter has no Time"),
    ([tap(0), {"Parameter": {"ParameterID": "Loudness", "Time": 0, "ParameterValue": 1}}],
     "Pattern[1]: ParameterID 'Loudness' is not supported (use HapticIntensityControl)"),
    ([tap(0), {"ParameterCurve": {"ParameterID": "HapticIntensityControl", "Time": 0}}],
     'Pattern[1]: ParameterCurve needs a non-empty "ParameterCurveControlPoints" list'),
    ([tap(0), {"ParameterCurve": {"ParameterID": "HapticIntensityControl", "Time": 0,
                                  "ParameterCurveControlPoints": [{"Time": 0}]}}],
     "Pattern[1].ParameterCurveControlPoints[0]: control point has no ParameterValue"),
    ([tap(0), "x"], 'Pattern[1]: expected an object with exactly one of'),
    ([{"Event": "x"}], "Pattern[0]: Event must be an object"),
    ([cont(2000.0, 1.0)], "Pattern[0]: Time 2000 s is beyond the longest device pattern (1048 s)"),
    ([{"Event": {"Time": 0, "EventType": "AudioCustom"}}], "no haptic events"),
    ([], "no haptic events"),
])
def test_ahap_errors_name_the_entry(entries, needle):
    with pytest.raises(PatternFileError) as e:
        pattern_from_ahap(ahap(*entries), source="f.ahap")
    msg = one_line(e)
    assert msg.startswith("f.ahap: ")
    assert needle in msg


def test_not_ahap_at_all():
    for doc in ([], {"Pattern": {}}, {"Version": 1}):
        with pytest.raises(PatternFileError) as e:
            pattern_from_ahap(doc)
        assert "not an AHAP file" in one_line(e)


def test_zero_length_continuous_is_skipped_with_warning():
    p = pattern_from_ahap(ahap(cont(0.0, 0.0004), tap(0.1)))
    assert p.segments == [(100, 0, 0, 0, 0), (50, 100, 100, 100, 100)]
    assert p.warnings == ["Pattern[0]: EventDuration 0.0004 s is shorter than 1 ms; event skipped"]


# --- AHAP: property test against an independent model ----------------------------------------


def half_up(x):
    return math.floor(x + 0.5)


def ref_levels(doc, t):
    """Intended (m1, m2) percent at ms t, straight from the documented rules."""
    base = [0.0, 0.0]
    controls = []
    for entry in doc["Pattern"]:
        kind, body = next(iter(entry.items()))
        if kind == "Event":
            params = {p["ParameterID"]: p["ParameterValue"] for p in body.get("EventParameters", [])}
            level = min(1.0, max(0.0, params.get("HapticIntensity", 1.0)))
            sharp = min(1.0, max(0.0, params.get("HapticSharpness", 0.5)))
            start = half_up(max(0.0, body["Time"]) * 1000)
            if body["EventType"] == "HapticTransient":
                end = start + half_up(50 + (0.5 - sharp) * 20)
            else:
                end = half_up((body["Time"] + body.get("EventDuration", 1.0)) * 1000)
            if start <= t < end:
                motor = body.get("CohapticsMotor", "both")
                for k, m in enumerate(("m1", "m2")):
                    if motor in (m, "both"):
                        base[k] = max(base[k], level)
        else:
            start = half_up(body["Time"] * 1000)
            if kind == "Parameter":
                pts = [(start, body["ParameterValue"])]
            else:
                pts = [(half_up((body["Time"] + p["Time"]) * 1000), p["ParameterValue"])
                       for p in body["ParameterCurveControlPoints"]]
            controls.append((start, pts))
    c = 1.0
    for start, pts in sorted(controls, key=lambda e: e[0]):
        if start > t:
            break
        if t <= pts[0][0]:
            c = pts[0][1]
        elif t >= pts[-1][0]:
            c = pts[-1][1]
        else:
            for (ta, va), (tb, vb) in zip(pts, pts[1:]):
                if ta <= t < tb:
                    c = va + (vb - va) * (t - ta) / (tb - ta)
    return base[0] * c * 100, base[1] * c * 100


def device_levels(segments, t):
    """The firmware's interpolation (patterns.py docstring) at ms t of one pass."""
    for d, a1, b1, a2, b2 in segments:
        if t < d:
            return a1 + (b1 - a1) * t // d, a2 + (b2 - a2) * t // d
        t -= d
    raise AssertionError("t beyond the pattern")


t10 = st.integers(0, 60).map(lambda k: k / 100)
level = st.integers(0, 100).map(lambda k: k / 100)
motor = st.sampled_from(["m1", "m2", "both"])


@st.composite
def ahap_docs(draw, events=4, controls=2, points=4):
    entries = []
    for _ in range(draw(st.integers(1, events))):
        if draw(st.booleans()):
            entries.append(tap(draw(t10), draw(level), draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])),
                               CohapticsMotor=draw(motor)))
        else:
            entries.append(cont(draw(t10), draw(st.integers(1, 50).map(lambda k: k / 100)), draw(level),
                                CohapticsMotor=draw(motor)))
    for _ in range(draw(st.integers(0, controls))):
        if draw(st.booleans()):
            entries.append(param(draw(t10), draw(level)))
        else:
            times = sorted(draw(st.sets(st.integers(0, 40), min_size=1, max_size=points)))
            entries.append(curve(draw(t10), *[(k / 100, draw(level)) for k in times]))
    return ahap(*draw(st.permutations(entries)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(ahap_docs(), ahap_docs(events=10, controls=3, points=10)))
def test_import_matches_reference_model(doc):
    try:
        p = pattern_from_ahap(doc)
    except PatternFileError as e:
        assert "needs" in str(e)  # only "too large" may fail here
        return
    simplified = any(w.startswith("simplified") for w in p.warnings)
    tol = pm.SIMPLIFY_TOLERANCE_PCT if simplified else 0.0
    for t in range(p.duration_ms):
        want = ref_levels(doc, t)
        got = device_levels(p.segments, t)
        for w, g in zip(want, got):
            # endpoints rounded half up (+-0.5), then the device floors (-1)
            assert -1.5 - tol - 1e-9 < g - w <= 0.5 + tol + 1e-9, (t, want, got, p.segments)
    ends = []
    for entry in doc["Pattern"]:
        body = entry.get("Event")
        if body:
            start = half_up(body["Time"] * 1000)
            sharp = {q["ParameterID"]: q["ParameterValue"] for q in body.get("EventParameters", [])}.get(
                "HapticSharpness", 0.5)
            ends.append(start + half_up(50 + (0.5 - sharp) * 20) if body["EventType"] == "HapticTransient"
                        else half_up((body["Time"] + body["EventDuration"]) * 1000))
    assert p.duration_ms == max(ends)


# --- end to end: the firmware plays an imported pattern ---------------------------------------


def test_firmware_plays_imported_ahap():
    from recyglide.device import Device
    from recyglide.hal_emu import EmuHal

    p = replace(load_pattern(DATA / "ahap_mixed.ahap"), loops=1)
    hal = EmuHal()
    dev = Device(hal)
    slot = P.USER_SLOT_FIRST
    seq = 0
    for first, chunk in p.chunks():
        seq += 1
        frame = P.encode_command(P.OP_DEFINE, seq, slot, len(p.segments), first, p.loops, chunk)
        assert P.decode_event(bytes(dev.handle(frame, len(frame))))["event"] == "ack"
    frame = P.encode_command(P.OP_PLAY, seq + 1, slot, 100, P.LOOPS_DEFAULT)
    assert P.decode_event(bytes(dev.handle(frame, len(frame))))["event"] == "ack"
    start = hal.ticks_ms()
    seen = {}
    for t in range(0, p.duration_ms, 10):
        hal.now = start + t
        dev.tick(hal.now)
        if t % 100 == 50:
            seen[t] = tuple(dev.mix)
        if t % 100 == 90:  # keep the link watchdog quiet
            hb = P.encode_command(P.OP_HEARTBEAT, 0)
            dev.handle(hb, len(hb))
    assert seen == {50: (50, 50), 150: (50, 50), 250: (100, 50), 350: (50, 50), 450: (25, 25), 550: (25, 25),
                    650: (0, 0), 750: (0, 0), 850: (0, 30), 950: (0, 30)}


# --- issue 14 §3-§4: size cap, BOM, hints -----------------------------------------------------


def test_file_larger_than_the_cap_is_refused(tmp_path):
    f = tmp_path / "big.json"
    body = json.dumps({"segments": [{"ms": 100, "m1": 50}]})
    f.write_text(body + " " * pm.MAX_FILE_BYTES)  # valid JSON, but no pattern file is this large
    with pytest.raises(PatternFileError) as e:
        load_pattern(f)
    assert "larger than 1024 KiB" in one_line(e)
    f.write_text(body + " " * (pm.MAX_FILE_BYTES - len(body)))  # exactly at the cap: fine
    assert load_pattern(f).segments == [(100, 50, 50, 0, 0)]


@pytest.mark.parametrize("suffix,doc", [
    (".json", {"segments": [{"ms": 100, "m1": 50}]}),
    (".ahap", {"Pattern": [{"Event": {"Time": 0, "EventType": "HapticContinuous", "EventDuration": 0.1}}]}),
])
def test_utf8_bom_is_accepted(tmp_path, suffix, doc):
    f = tmp_path / ("bom" + suffix)
    f.write_bytes(b"\xef\xbb\xbf" + json.dumps(doc).encode())
    assert load_pattern(f).duration_ms == 100


@pytest.mark.parametrize("doc,needle,wrong", [
    ({"segments": [{"ms": 0}]}, "give at least 1 ms", "split longer"),
    ({"segments": [{"ms": 70000}]}, "split longer", "at least 1 ms"),
    ({"segments": [{"ms": 100, "m1": float("nan")}]}, "NaN and Infinity", "round it"),
    ({"segments": [{"ms": 100, "m1": float("inf")}]}, "NaN and Infinity", "round it"),
    ({"segments": [{"ms": 100, "m1": 40.5}]}, "round it", "NaN"),
])
def test_hints_fit_the_mistake(tmp_path, doc, needle, wrong):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(PatternFileError) as e:
        load_pattern(f)
    msg = one_line(e)
    assert needle in msg and wrong not in msg


def test_ahap_negative_duration_is_named():
    p = pattern_from_ahap(ahap(cont(0.0, -0.5), tap(0.1)))
    assert p.warnings == ["Pattern[0]: EventDuration -0.5 s is negative; event skipped"]
    with pytest.raises(PatternFileError) as e:
        pattern_from_ahap(ahap(cont(0.0, -0.5)), source="f.ahap")
    msg = one_line(e)
    assert msg == "f.ahap: no haptic events left to play: Pattern[0]: EventDuration -0.5 s is negative; event skipped"
