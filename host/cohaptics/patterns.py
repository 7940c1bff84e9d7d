"""Vibration pattern files: the CoHaptics JSON format and Apple AHAP import.

A :class:`Pattern` is what one RecyGlide pattern slot holds: 1..MAX_SEGMENTS
(16) linear segments ``(duration_ms, m1_start, m1_end, m2_start, m2_end)``
with durations 1..65535 ms and intensities 0..100 %, played ``loops`` times
(0 = forever, 1..254; 255 is the wire's "slot default" marker). Intensities
are logical: the device maps 1..100 % onto each motor's useful range with its
``m1_threshold_pct`` / ``m2_threshold_pct`` config, so 0 is the only "off".
A segment's value ramps linearly from start to end; ``end`` is reached only as
the start of the next segment (see ``firmware/recyglide/patterns.py``).

CoHaptics pattern format (``.json``)
------------------------------------
One UTF-8 JSON object per file::

    {
      "name": "heartbeat",
      "description": "two beats, then a pause",
      "loops": 0,
      "segments": [
        {"ms": 80,  "m1": 90, "m2": 90},
        {"ms": 120},
        {"ms": 200, "m1": [70, 0], "m2": [70, 0]},
        [600, 0, 0, 0, 0]
      ]
    }

``name``
    Text; default: the file name without its extension.
``description``
    Text, optional, for people.
``loops``
    Whole number 0..254; 0 plays forever. Default 1 (play once).
``segments``
    Required list of 1..16 segments. A segment is an object with

    ``ms``  required, whole number 1..65535: duration in milliseconds;
    ``m1``, ``m2``  motor 1 / motor 2 intensity in percent, either
    ``[start, end]`` (a linear ramp) or one number for a constant level;
    default 0 (off).

    or the raw device form ``[ms, m1_start, m1_end, m2_start, m2_end]``.

All numbers must be whole (``40`` or ``40.0``, not ``40.5``). Keys starting
with ``_`` are comments and ignored; any other unknown key is an error, so a
typo such as ``"loop"`` cannot silently fall back to a default. Every problem
is reported as one :class:`~cohaptics.errors.PatternFileError` line naming the
file, the entry and what to do.

Apple AHAP import (``.ahap``)
-----------------------------
Core Haptics pattern files (``{"Version": 1.0, "Pattern": [...]}``, times in
seconds) are mapped onto one device pattern as follows.

* **Events.** ``HapticContinuous`` plays for ``EventDuration`` at
  ``HapticIntensity`` (0..1 -> 0..100 %). ``HapticTransient`` becomes a pulse
  of ``TRANSIENT_MS`` (50 ms) at its intensity; ``HapticSharpness`` changes
  the pulse length by up to +-10 ms (sharpness 1.0 -> 40 ms, 0.5 -> 50 ms,
  0.0 -> 60 ms): coin motors cannot render frequency, a sharper tap is
  rendered shorter and crisper. Sharpness of continuous events is ignored.
* **Defaults** (Apple's): HapticIntensity 1.0, HapticSharpness 0.5. A
  continuous event without ``EventDuration`` lasts 1.0 s (with a warning).
  ``Time`` is required. ``Version`` is optional.
* **Intensity control.** ``HapticIntensityControl`` multiplies the intensity
  of every event, as in Core Haptics. A ``Parameter`` sets the factor from its
  ``Time`` on; a ``ParameterCurve`` interpolates linearly between its control
  points (times relative to the curve's ``Time``), holds its first value until
  the first point and its last value after the last point. The most recently
  started control entry wins (same time: the later entry in the file). The
  factor is 1.0 before the first control entry. Segments are split at every
  control point, so ramps are rendered exactly.
* **Overlap.** Where events overlap, each motor gets the maximum of their
  intensities (then times the control factor).
* **Gaps** between events become off segments, including a gap before the
  first event. The pattern ends where the last event ends; it plays once
  (``loops`` = 1), change it with ``dataclasses.replace``.
* **Motors.** Both motors are driven equally. The extension key
  ``"CohapticsMotor": "m1" | "m2" | "both"`` inside an ``Event`` routes that
  event to one motor (Core Haptics itself does not know this key).
* **Time** is rounded to whole milliseconds (half up); an event that starts
  before 0 is cut at 0.
* **Clamping.** Out-of-range intensity, sharpness or control values are
  clamped into 0..1 and negative times to 0; a negative ``EventDuration``
  skips its event. Each clamp or skip adds a line to ``Pattern.warnings``
  (``cohaptics pattern play`` prints them). Ignored features (audio events,
  sharpness control, attack/decay/release, ``Sustained``, unknown keys) are
  reported there too.
* **Size.** Adjacent segments that form one straight line are merged without
  loss. If more than 16 segments remain, neighbours are merged greedily
  (smallest error first) as long as the merged line stays within
  ``SIMPLIFY_TOLERANCE_PCT`` (5 percentage points) of the original at every
  original breakpoint; this adds a warning. If it still does not fit, a
  PatternFileError says so.
* **Errors** name the 0-based entry, e.g. ``Pattern[3]: EventType
  'HapticBuzz' is not supported (use HapticTransient or HapticContinuous)``.

``load_pattern(path)`` picks the reader from the extension (``.ahap``) or,
for ``.json`` and anything else, from the content (an object with a
``"Pattern"`` list is AHAP). It reads at most ``MAX_FILE_BYTES`` (1 MiB) and
skips a UTF-8 byte order mark. See also ``docs/patterns.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import cohaptics_protocol as P

from cohaptics.device.validate import DURATION_MAX_MS, LOOPS_MAX, check_loops, check_segments
from cohaptics.errors import PatternFileError

__all__ = [
    "Pattern",
    "PatternFileError",
    "load_pattern",
    "save_pattern",
    "pattern_from_dict",
    "pattern_from_ahap",
    "builtin_names",
    "example_names",
    "load_example",
    "DURATION_MAX_MS",
    "MAX_FILE_BYTES",
    "LOOPS_MAX",
    "TRANSIENT_MS",
    "SIMPLIFY_TOLERANCE_PCT",
]

Segment = tuple[int, int, int, int, int]

MAX_FILE_BYTES = 1 << 20  # a 16-segment pattern is < 2 KiB; AHAP exports stay far below 1 MiB
DEFAULT_LOOPS = 1

TRANSIENT_MS = 50  # transient pulse at sharpness 0.5
TRANSIENT_SHARPNESS_SPAN_MS = 20  # sharpness 0 -> +10 ms, 1 -> -10 ms
DEFAULT_CONTINUOUS_S = 1.0
SIMPLIFY_TOLERANCE_PCT = 5.0
_EPS = 1e-6  # percent; float noise when merging collinear segments


def _round(x: float) -> int:
    """Round half up (Python's round() is half-to-even)."""
    return int(math.floor(x + 0.5))


# --- the pattern ------------------------------------------------------------------


@dataclass
class Pattern:
    """One device pattern. Validated on construction (PatternFileError).

    ``warnings`` lists what an import clamped, ignored or simplified; it is
    not part of equality.
    """

    name: str
    segments: list[Segment]
    loops: int = DEFAULT_LOOPS
    description: str = ""
    warnings: list[str] = field(default_factory=list, compare=False, repr=False)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field against the protocol limits; normalise the
        segments to tuples of ints. Raises PatternFileError."""
        if not isinstance(self.name, str) or not self.name:
            raise PatternFileError("pattern name must be a non-empty text, got %r: give the pattern a name" % (self.name,))
        where = "pattern %r" % self.name
        check_loops(self.loops, where + ": loops", PatternFileError)
        self.segments = check_segments(self.segments, where, PatternFileError)

    @property
    def duration_ms(self) -> int:
        """Length of one pass in ms."""
        return sum(s[0] for s in self.segments)

    def chunks(self) -> list[tuple[int, tuple[Segment, ...]]]:
        """DEFINE chunks ``[(first, segs), ...]`` (cohaptics_protocol.split_pattern)."""
        return P.split_pattern(self.segments)

    def to_dict(self) -> dict[str, Any]:
        """The pattern in the CoHaptics JSON format (constant ramps shortened)."""
        segs = []
        for d, a1, b1, a2, b2 in self.segments:
            segs.append({"ms": d, "m1": a1 if a1 == b1 else [a1, b1], "m2": a2 if a2 == b2 else [a2, b2]})
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["loops"] = self.loops
        out["segments"] = segs
        return out

    def to_json(self) -> str:
        """JSON text, one segment per line."""
        d = self.to_dict()
        segs = d.pop("segments")
        head = json.dumps(d, ensure_ascii=False)[:-1]
        body = ",\n".join("    " + json.dumps(s) for s in segs)
        return head + ',\n  "segments": [\n' + body + "\n  ]\n}\n"


def builtin_names() -> dict[str, int]:
    """Names of the device's read-only built-in slots -> slot number,
    from cohaptics_protocol.SLOT_NAMES (e.g. ``"pulse" -> 4``)."""
    return {name: slot for slot, name in sorted(P.SLOT_NAMES.items())}


# --- CoHaptics JSON format ------------------------------------------------------------

_TOP_KEYS = ("name", "description", "loops", "segments")
_SEG_KEYS = ("ms", "m1", "m2")


def _whole(value: Any, where: str, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PatternFileError("%s: %s must be a whole number, got %s" % (where, what, json.dumps(value)))
    if isinstance(value, float):
        if not math.isfinite(value):
            raise PatternFileError("%s: %s must be a whole number, got %s: NaN and Infinity are not numbers here"
                                   % (where, what, json.dumps(value)))
        if value != int(value):
            raise PatternFileError("%s: %s must be a whole number, got %r: round it" % (where, what, value))
        value = int(value)
    return value


def _unknown(data: Mapping[str, Any], allowed: Sequence[str]) -> list[str]:
    return [k for k in data if k not in allowed and not str(k).startswith("_")]


def _level(value: Any, where: str, what: str) -> tuple[int, int]:
    if isinstance(value, list):
        if len(value) != 2:
            raise PatternFileError("%s: %s must be a number or [start, end], got a list of %d"
                                   % (where, what, len(value)))
        return _whole(value[0], where, what + " start"), _whole(value[1], where, what + " end")
    v = _whole(value, where, what)
    return v, v


def pattern_from_dict(data: Any, *, name: str | None = None, source: str = "pattern",
                      default_name: str = "pattern") -> Pattern:
    """Build a Pattern from the decoded CoHaptics JSON format.

    ``name`` overrides the file's ``"name"``, ``default_name`` is used when
    neither gives one; ``source`` prefixes messages.
    """
    if not isinstance(data, dict):
        raise PatternFileError('%s: expected a JSON object with "segments", got %s: see docs/patterns.md'
                               % (source, type(data).__name__))
    bad = _unknown(data, _TOP_KEYS)
    if bad:
        raise PatternFileError("%s: unknown key %s (allowed: %s; keys starting with _ are comments)"
                               % (source, json.dumps(bad[0]), ", ".join(_TOP_KEYS)))
    if "segments" not in data:
        raise PatternFileError('%s: no "segments" list: add at least one segment, e.g. {"ms": 100, "m1": 50}'
                               % source)
    file_name = data.get("name")
    if file_name is not None and not isinstance(file_name, str):
        raise PatternFileError('%s: "name" must be text, got %s' % (source, json.dumps(file_name)))
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise PatternFileError('%s: "description" must be text, got %s' % (source, json.dumps(desc)))
    loops = _whole(data.get("loops", DEFAULT_LOOPS), source, '"loops"')
    raw = data["segments"]
    if not isinstance(raw, list):
        raise PatternFileError('%s: "segments" must be a list, got %s' % (source, type(raw).__name__))
    segs: list[Segment] = []
    for i, s in enumerate(raw):
        where = "%s: segments[%d]" % (source, i)
        if isinstance(s, list):
            if len(s) != 5:
                raise PatternFileError("%s: a list segment is [ms, m1_start, m1_end, m2_start, m2_end], got %d values"
                                       % (where, len(s)))
            segs.append(tuple(_whole(v, where, label) for v, label in
                              zip(s, ("ms", "m1 start", "m1 end", "m2 start", "m2 end"))))
            continue
        if not isinstance(s, dict):
            raise PatternFileError('%s: expected an object like {"ms": 100, "m1": 50} or a list of 5, got %s'
                                   % (where, json.dumps(s)))
        bad = _unknown(s, _SEG_KEYS)
        if bad:
            raise PatternFileError("%s: unknown key %s (allowed: %s)" % (where, json.dumps(bad[0]), ", ".join(_SEG_KEYS)))
        if "ms" not in s:
            raise PatternFileError('%s: no "ms": give the duration in milliseconds, e.g. "ms": 100' % where)
        ms = _whole(s["ms"], where, '"ms"')
        m1 = _level(s.get("m1", 0), where, '"m1"')
        m2 = _level(s.get("m2", 0), where, '"m2"')
        segs.append((ms, m1[0], m1[1], m2[0], m2[1]))
    final = name if name is not None else (file_name if file_name else default_name)
    try:
        return Pattern(final, segs, loops, desc)
    except PatternFileError as e:
        if source == "pattern":
            raise
        raise PatternFileError("%s: %s" % (source, e)) from None


# --- AHAP import ------------------------------------------------------------------------

_EVENT_KEYS = ("Time", "EventType", "EventDuration", "EventParameters", "EventWaveformPath",
               "EventWaveformUseVolumeEnvelope", "EventWaveformLoopEnabled", "CohapticsMotor")
_AUDIO_EVENTS = ("AudioCustom", "AudioContinuous")
_EVENT_PARAMS_USED = ("HapticIntensity", "HapticSharpness")
_EVENT_PARAMS_IGNORED = ("AttackTime", "DecayTime", "ReleaseTime", "Sustained",
                         "AudioVolume", "AudioPan", "AudioPitch", "AudioBrightness")
_CONTROL_USED = "HapticIntensityControl"
_CONTROL_IGNORED = ("HapticSharpnessControl", "HapticAttackTimeControl", "HapticDecayTimeControl",
                    "HapticReleaseTimeControl", "AudioVolumeControl", "AudioPanControl", "AudioPitchControl",
                    "AudioBrightnessControl", "AudioAttackTimeControl", "AudioDecayTimeControl",
                    "AudioReleaseTimeControl")
_MOTORS = {"m1": (True, False), "m2": (False, True), "both": (True, True)}


class _Warnings:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, line: str) -> None:
        if line not in self.lines:
            self.lines.append(line)


def _number(value: Any, where: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PatternFileError("%s: %s must be a number, got %s" % (where, what, json.dumps(value)))
    return float(value)


def _clamp01(value: float, where: str, what: str, warn: _Warnings) -> float:
    if 0.0 <= value <= 1.0:
        return value
    c = min(1.0, max(0.0, value))
    warn.add("%s: %s %g clamped to %g" % (where, what, value, c))
    return c


def _time_ms(value: Any, where: str, what: str, warn: _Warnings) -> int:
    t = _number(value, where, what)
    if t < 0:
        warn.add("%s: %s %g s clamped to 0" % (where, what, t))
        t = 0.0
    if t * 1000.0 > P.MAX_SEGMENTS * DURATION_MAX_MS:
        raise PatternFileError("%s: %s %g s is beyond the longest device pattern (%d s): shorten the pattern"
                               % (where, what, t, P.MAX_SEGMENTS * DURATION_MAX_MS // 1000))
    return _round(t * 1000.0)


def _obj(value: Any, where: str, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise PatternFileError("%s: %s must be an object, got %s" % (where, what, json.dumps(value)))
    return value


class _Event:
    __slots__ = ("start", "end", "level", "motors")

    def __init__(self, start: int, end: int, level: float, motors: tuple[bool, bool]) -> None:
        self.start, self.end, self.level, self.motors = start, end, level, motors


def _parse_event(ev: dict[str, Any], where: str, warn: _Warnings) -> _Event | None:
    for k in ev:
        if k not in _EVENT_KEYS:
            warn.add("%s: unknown key %s ignored" % (where, json.dumps(k)))
    kind = ev.get("EventType")
    if kind is None:
        raise PatternFileError("%s: Event has no EventType (use HapticTransient or HapticContinuous)" % where)
    if kind in _AUDIO_EVENTS:
        warn.add("%s: %s ignored: the device has no audio" % (where, kind))
        return None
    if kind not in ("HapticTransient", "HapticContinuous"):
        raise PatternFileError("%s: EventType %s is not supported (use HapticTransient or HapticContinuous)"
                               % (where, _quote(kind)))
    if "Time" not in ev:
        raise PatternFileError('%s: Event has no Time: add "Time": seconds from the start of the pattern' % where)
    start = _time_ms(ev["Time"], where, "Time", warn)
    intensity, sharpness = 1.0, 0.5
    params = ev.get("EventParameters", [])
    if not isinstance(params, list):
        raise PatternFileError("%s: EventParameters must be a list, got %s" % (where, json.dumps(params)))
    for j, p in enumerate(params):
        pw = "%s.EventParameters[%d]" % (where, j)
        p = _obj(p, pw, "an event parameter")
        pid = p.get("ParameterID")
        if pid in _EVENT_PARAMS_IGNORED:
            warn.add("%s: %s ignored: the device plays flat segments" % (pw, pid))
            continue
        if pid not in _EVENT_PARAMS_USED:
            raise PatternFileError("%s: ParameterID %s is not supported (use HapticIntensity or HapticSharpness)"
                                   % (pw, _quote(pid)))
        if "ParameterValue" not in p:
            raise PatternFileError("%s: %s has no ParameterValue: add a value 0..1" % (pw, pid))
        v = _clamp01(_number(p["ParameterValue"], pw, pid), pw, pid, warn)
        if pid == "HapticIntensity":
            intensity = v
        else:
            sharpness = v
    motor = ev.get("CohapticsMotor", "both")
    if motor not in _MOTORS:
        raise PatternFileError('%s: CohapticsMotor %s is not one of "m1", "m2", "both"' % (where, json.dumps(motor)))
    if kind == "HapticTransient":
        length = _round(TRANSIENT_MS + (0.5 - sharpness) * TRANSIENT_SHARPNESS_SPAN_MS)
        return _Event(start, start + length, intensity, _MOTORS[motor])
    if "EventDuration" in ev:
        dur = _number(ev["EventDuration"], where, "EventDuration")
    else:
        dur = DEFAULT_CONTINUOUS_S
        warn.add("%s: HapticContinuous has no EventDuration; %g s used" % (where, dur))
    if dur < 0:
        warn.add("%s: EventDuration %g s is negative; event skipped" % (where, dur))
        return None
    end = _time_ms(_number(ev["Time"], where, "Time") + dur, where, "Time + EventDuration", warn)
    if end <= start:
        warn.add("%s: EventDuration %g s is shorter than 1 ms; event skipped" % (where, dur))
        return None
    return _Event(start, end, intensity, _MOTORS[motor])


def _quote(v: Any) -> str:
    return "'%s'" % v if isinstance(v, str) else json.dumps(v)


def _parse_control(kind: str, c: dict[str, Any], where: str, warn: _Warnings) -> tuple[int, list[tuple[int, float]]] | None:
    """(start_ms, [(abs_ms, factor), ...]) for an intensity control entry,
    None for an ignored parameter."""
    pid = c.get("ParameterID")
    if pid in _CONTROL_IGNORED:
        warn.add("%s: %s ignored: only HapticIntensityControl is rendered" % (where, pid))
        return None
    if pid != _CONTROL_USED:
        raise PatternFileError("%s: ParameterID %s is not supported (use HapticIntensityControl)" % (where, _quote(pid)))
    allowed = ("ParameterID", "Time", "ParameterValue") if kind == "Parameter" else \
        ("ParameterID", "Time", "ParameterCurveControlPoints")
    for k in c:
        if k not in allowed:
            warn.add("%s: unknown key %s ignored" % (where, json.dumps(k)))
    if "Time" not in c:
        raise PatternFileError('%s: %s has no Time: add "Time": seconds from the start of the pattern' % (where, kind))
    start = _time_ms(c["Time"], where, "Time", warn)
    t0 = _number(c["Time"], where, "Time")
    if kind == "Parameter":
        if "ParameterValue" not in c:
            raise PatternFileError("%s: Parameter has no ParameterValue: add a factor 0..1" % where)
        v = _clamp01(_number(c["ParameterValue"], where, "ParameterValue"), where, pid, warn)
        return start, [(start, v)]
    pts = c.get("ParameterCurveControlPoints")
    if not isinstance(pts, list) or not pts:
        raise PatternFileError('%s: ParameterCurve needs a non-empty "ParameterCurveControlPoints" list' % where)
    out = []
    for j, p in enumerate(pts):
        pw = "%s.ParameterCurveControlPoints[%d]" % (where, j)
        p = _obj(p, pw, "a control point")
        for key in ("Time", "ParameterValue"):
            if key not in p:
                raise PatternFileError("%s: control point has no %s" % (pw, key))
        rel = _number(p["Time"], pw, "Time")
        if rel < 0:
            warn.add("%s: Time %g s clamped to 0 (control point times are relative to the curve)" % (pw, rel))
            rel = 0.0
        t = _time_ms(t0 + rel, pw, "curve Time + Time", warn)
        out.append((t, _clamp01(_number(p["ParameterValue"], pw, "ParameterValue"), pw, pid, warn)))
    if any(out[k][0] > out[k + 1][0] for k in range(len(out) - 1)):
        warn.add("%s: control points sorted by Time" % where)
        out.sort(key=lambda q: q[0])  # stable: equal times keep file order
    return start, out


def _control_pieces(entries: list[tuple[int, list[tuple[int, float]]]], end: int) -> list[tuple[int, int, float, float]]:
    """The intensity factor on [0, end) as contiguous linear pieces
    (a, b, value at a, value just before b)."""
    entries = sorted(entries, key=lambda e: e[0])  # stable: a later entry wins a tie
    pieces: list[tuple[int, int, float, float]] = []

    def put(a: int, b: int, va: float, vb: float, lo: int, hi: int) -> None:
        # clip the linear piece (a, b) to [lo, hi)
        x, y = max(a, lo), min(b, hi)
        if y <= x:
            return
        span = b - a

        def at(t: int) -> float:
            return va if va == vb or span == 0 else va + (vb - va) * (t - a) / span

        pieces.append((x, y, at(x), at(y)))

    first = entries[0][0] if entries else end
    put(0, first, 1.0, 1.0, 0, end)
    for i, (s, pts) in enumerate(entries):
        hi = min(end, entries[i + 1][0] if i + 1 < len(entries) else end)
        knots = [(s, pts[0][1])] + pts + [(max(hi, pts[-1][0]), pts[-1][1])]
        for (ta, va), (tb, vb) in zip(knots, knots[1:]):
            if tb > ta:
                put(ta, tb, va, vb, s, hi)
    return pieces


class _Seg:
    """A float segment plus the original breakpoints it covers (relative
    time, left and right value per motor) to measure simplification error."""

    __slots__ = ("d", "v", "pts")

    def __init__(self, d: int, v: tuple[float, float, float, float], pts: list | None = None) -> None:
        self.d = d
        self.v = v  # m1 start, m1 end, m2 start, m2 end (percent)
        self.pts = pts if pts is not None else []

    def joined(self, o: "_Seg") -> "_Seg":
        a, b = self.v, o.v
        joint = (self.d, a[1], b[0], a[3], b[2])
        shifted = [(p[0] + self.d, p[1], p[2], p[3], p[4]) for p in o.pts]
        return _Seg(self.d + o.d, (a[0], b[1], a[2], b[3]), self.pts + [joint] + shifted)

    def error(self) -> float:
        """Largest distance between this segment's line and the original."""
        worst = 0.0
        for t, l1, r1, l2, r2 in self.pts:
            f = t / self.d
            y1 = self.v[0] + (self.v[1] - self.v[0]) * f
            y2 = self.v[2] + (self.v[3] - self.v[2]) * f
            worst = max(worst, abs(y1 - l1), abs(y1 - r1), abs(y2 - l2), abs(y2 - r2))
        return worst


def _collinear(a: _Seg, b: _Seg) -> bool:
    if a.d + b.d > DURATION_MAX_MS:
        return False
    for k in (0, 2):
        if abs(a.v[k + 1] - b.v[k]) > _EPS:
            return False
        if abs((a.v[k + 1] - a.v[k]) / a.d - (b.v[k + 1] - b.v[k]) / b.d) * (a.d + b.d) > _EPS:
            return False
    return True


def _merge_lossless(segs: list[_Seg]) -> list[_Seg]:
    out: list[_Seg] = []
    for s in segs:
        if out and _collinear(out[-1], s):
            out[-1] = out[-1].joined(s)
        else:
            out.append(s)
    return out


def _simplify(segs: list[_Seg], limit: int, tol: float) -> list[_Seg]:
    """Greedy: merge the neighbour pair with the smallest error until the
    pattern fits or no merge stays within tol."""
    segs = list(segs)

    def cost(i: int) -> float:
        a, b = segs[i], segs[i + 1]
        if a.d + b.d > DURATION_MAX_MS:
            return math.inf
        return a.joined(b).error()

    costs = [cost(i) for i in range(len(segs) - 1)]
    while len(segs) > limit and costs:
        i = min(range(len(costs)), key=costs.__getitem__)
        if costs[i] > tol:
            break
        segs[i:i + 2] = [segs[i].joined(segs[i + 1])]
        del costs[i]
        if i < len(costs):
            costs[i] = cost(i)
        if i > 0:
            costs[i - 1] = cost(i - 1)
    return segs


def _split_long(segs: list[_Seg]) -> list[_Seg]:
    out: list[_Seg] = []
    for s in segs:
        n = -(-s.d // DURATION_MAX_MS)
        if n == 1:
            out.append(s)
            continue
        edges = [s.d * k // n for k in range(n + 1)]
        for a, b in zip(edges, edges[1:]):
            fa, fb = a / s.d, b / s.d
            v = s.v
            out.append(_Seg(b - a, (v[0] + (v[1] - v[0]) * fa, v[0] + (v[1] - v[0]) * fb,
                                    v[2] + (v[3] - v[2]) * fa, v[2] + (v[3] - v[2]) * fb)))
    return out


def _int_segments(segs: list[_Seg]) -> list[Segment]:
    out: list[Segment] = []
    for s in segs:
        v = tuple(min(P.INTENSITY_MAX, max(0, _round(x))) for x in s.v)
        seg = (s.d,) + v
        if out:
            p = out[-1]
            # exact integer merge: continuous and equal slope (same device output)
            if (p[0] + seg[0] <= DURATION_MAX_MS and p[2] == seg[1] and p[4] == seg[3]
                    and (p[2] - p[1]) * seg[0] == (seg[2] - seg[1]) * p[0]
                    and (p[4] - p[3]) * seg[0] == (seg[4] - seg[3]) * p[0]):
                out[-1] = (p[0] + seg[0], p[1], seg[2], p[3], seg[4])
                continue
        out.append(seg)
    return out


def _render(events: list[_Event], controls: list[tuple[int, list[tuple[int, float]]]]) -> list[_Seg]:
    end = max(e.end for e in events)
    pieces = _control_pieces(controls, end)
    cuts = {0, end}
    for e in events:
        cuts.add(e.start)
        cuts.add(e.end)
    for a, b, _, _ in pieces:
        cuts.add(a)
        cuts.add(b)
    cuts_sorted = sorted(t for t in cuts if 0 <= t <= end)
    events = sorted(events, key=lambda e: e.start)
    active: list[_Event] = []
    nxt = 0
    pi = 0
    segs: list[_Seg] = []
    for x, y in zip(cuts_sorted, cuts_sorted[1:]):
        while nxt < len(events) and events[nxt].start <= x:
            active.append(events[nxt])
            nxt += 1
        active = [e for e in active if e.end > x]
        b1 = max([e.level for e in active if e.motors[0]], default=0.0)
        b2 = max([e.level for e in active if e.motors[1]], default=0.0)
        while pieces[pi][1] <= x:
            pi += 1
        a, b, va, vb = pieces[pi]
        c0 = va + (vb - va) * (x - a) / (b - a)
        c1 = va + (vb - va) * (y - a) / (b - a)
        segs.append(_Seg(y - x, (100.0 * b1 * c0, 100.0 * b1 * c1, 100.0 * b2 * c0, 100.0 * b2 * c1)))
    return segs


def pattern_from_ahap(data: Any, *, name: str = "ahap", source: str = "AHAP") -> Pattern:
    """Convert a decoded AHAP document into a Pattern (rules in the module
    docstring). ``source`` prefixes messages."""
    warn = _Warnings()

    def fail(msg: str) -> PatternFileError:
        return PatternFileError("%s: %s" % (source, msg))

    if not isinstance(data, dict) or not isinstance(data.get("Pattern"), list):
        raise fail('not an AHAP file: expected an object with a "Pattern" list')
    for k in data:
        if k not in ("Version", "Metadata", "Pattern"):
            warn.add("unknown key %s ignored" % json.dumps(k))
    version = data.get("Version", 1.0)
    if isinstance(version, bool) or not isinstance(version, (int, float)) or version != 1:
        warn.add("Version %s is not the AHAP 1.0 this importer knows; read as 1.0" % json.dumps(version))
    events: list[_Event] = []
    controls: list[tuple[int, list[tuple[int, float]]]] = []
    try:
        for i, entry in enumerate(data["Pattern"]):
            where = "Pattern[%d]" % i
            if not isinstance(entry, dict) or len(entry) != 1:
                raise PatternFileError('%s: expected an object with exactly one of "Event", "Parameter", '
                                       '"ParameterCurve"' % where)
            (kind, body), = entry.items()
            if kind == "Event":
                ev = _parse_event(_obj(body, where, "Event"), where, warn)
                if ev is not None:
                    events.append(ev)
            elif kind in ("Parameter", "ParameterCurve"):
                c = _parse_control(kind, _obj(body, where, kind), where, warn)
                if c is not None:
                    controls.append(c)
            else:
                raise PatternFileError("%s: %s is not supported (use Event, Parameter or ParameterCurve)"
                                       % (where, _quote(kind)))
    except PatternFileError as e:
        raise fail(str(e)) from None
    if not events:
        skipped = [w for w in warn.lines if w.endswith("skipped") or w.endswith("has no audio")]
        if skipped:  # say why, not just that nothing is left
            raise fail("no haptic events left to play: %s" % "; ".join(skipped[:3]))
        raise fail("no haptic events (HapticTransient or HapticContinuous): nothing to play")
    segs = _merge_lossless(_render(events, controls))
    n_before = len(segs)
    if n_before > P.MAX_SEGMENTS:
        segs = _simplify(segs, P.MAX_SEGMENTS, SIMPLIFY_TOLERANCE_PCT)
    merged_err = max((s.error() for s in segs), default=0.0)
    segs = _split_long(segs)
    ints = _int_segments(segs)
    if len(ints) > P.MAX_SEGMENTS:
        raise fail("pattern %r needs %d segments even after merging within %g %%; the device holds at most %d: "
                   "use fewer events, gaps or control points" % (name, len(ints), SIMPLIFY_TOLERANCE_PCT,
                                                                  P.MAX_SEGMENTS))
    if n_before > P.MAX_SEGMENTS:
        warn.add("simplified from %d to %d segments (largest deviation %.1f %% intensity)"
                 % (n_before, len(ints), merged_err))
    pat = Pattern(name, ints, 1)
    pat.warnings = warn.lines
    return pat


# --- files ------------------------------------------------------------------------------


def _read_text(path: Path) -> str:
    """The file as text, at most MAX_FILE_BYTES (a device file such as
    /dev/zero would otherwise be read without end); a UTF-8 BOM is skipped."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise PatternFileError("%s: no such file: check the path" % path) from None
    except IsADirectoryError:
        raise PatternFileError("%s: is a directory, not a pattern file" % path) from None
    except OSError as e:
        raise PatternFileError("%s: cannot read (%s)" % (path, e.strerror or e)) from None
    if len(raw) > MAX_FILE_BYTES:
        raise PatternFileError("%s: larger than %d KiB, not a pattern file: check the path"
                               % (path, MAX_FILE_BYTES // 1024))
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise PatternFileError("%s: not UTF-8 text: save it as UTF-8 JSON" % path) from None


def _read_json(path: Path) -> Any:
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise PatternFileError("%s: not valid JSON (line %d column %d: %s): fix the syntax"
                               % (path, e.lineno, e.colno, e.msg)) from None
    except RecursionError:
        raise PatternFileError("%s: JSON nested too deeply" % path) from None


def load_pattern(path: str | Path, *, name: str | None = None) -> Pattern:
    """Read a pattern file: ``.ahap`` is Apple AHAP; otherwise the content
    decides (an object with a ``"Pattern"`` list is AHAP, else the CoHaptics
    format). The name defaults to the file's ``"name"`` (CoHaptics format)
    or its stem. A bare name that is not a file here but names a shipped
    example (``"heartbeat"``, ``"heartbeat.json"``, ``"alert.ahap"``) loads
    that example, as the CLI does; a file of that name wins. Raises
    PatternFileError (one line) on any problem."""
    path = Path(path)
    example = _shipped_example(path)
    if example is not None:
        pat = load_example(example)
        if name is not None:
            pat.name = name
        return pat
    data = _read_json(path)
    is_ahap = path.suffix.lower() == ".ahap" or (isinstance(data, dict) and "Pattern" in data and "segments" not in data)
    if is_ahap:
        return pattern_from_ahap(data, name=name or path.stem, source=str(path))
    return pattern_from_dict(data, name=name, source=str(path), default_name=path.stem)


def save_pattern(pattern: Pattern, path: str | Path) -> None:
    """Write the pattern in the CoHaptics JSON format."""
    Path(path).write_text(pattern.to_json(), encoding="utf-8")


# --- examples shipped with the package ---------------------------------------------------


def _examples_dir() -> Any:
    return resources.files("cohaptics") / "data" / "patterns"


def example_names() -> list[str]:
    """Names of the example patterns in cohaptics/data/patterns/: a CoHaptics
    JSON example by its stem (``heartbeat``), an AHAP example by its file
    name (``alert.ahap``)."""
    names = []
    for p in _examples_dir().iterdir():
        if p.name.endswith(".json"):
            names.append(p.name[:-5])
        elif p.name.endswith(".ahap"):
            names.append(p.name)
    return sorted(names)


def _shipped_example(path: Path) -> Optional[str]:
    """The example a bare, absent file name refers to, else None."""
    if path.is_file() or len(path.parts) != 1:
        return None
    names = example_names()
    for candidate in (path.name, path.stem if path.suffix.lower() == ".json" else None):
        if candidate in names:
            return candidate
    return None


def load_example(name: str) -> Pattern:
    """Load an example pattern by name (see example_names()). An AHAP
    example's description is its ``Metadata.Description``."""
    if name not in example_names():
        raise PatternFileError("no example pattern %r (examples: %s)" % (name, ", ".join(example_names())))
    is_ahap = name.endswith(".ahap")
    with resources.as_file(_examples_dir() / (name if is_ahap else name + ".json")) as p:
        pat = load_pattern(p, name=name if is_ahap else None)
        if is_ahap:
            meta = _read_json(p).get("Metadata")
            desc = meta.get("Description") if isinstance(meta, dict) else None
            if isinstance(desc, str):
                pat.description = desc
    return pat
