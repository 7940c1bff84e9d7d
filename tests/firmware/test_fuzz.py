"""Fuzzing the frame handler: hypothesis-generated frames and envelopes in
CPython, the deterministic mutation fuzzer (tests/mp/fuzz_driver.py) under
the MicroPython unix port, the regression vectors, and proof that the
harness's checks fail on a broken device; the same for a provisioned,
auth-required device (tests/mp/fuzz_auth.py: forged, replayed and unsealed
frames and handshake junk, alone and against a legitimate host).

Open firmware bugs are the vectors with "known_bug" in
tests/data/fuzz_regressions.json: they are strict xfails here, and the
fuzzer counts their exact signature apart (known_hits) so that everything
else still has to be clean. The soak run is tools/fuzz_soak.py.
"""

import json
import struct
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cohaptics_protocol as P
from conftest import ROOT, run_micropython
from recyglide import device as device_mod
from recyglide.device import Device
from recyglide.link_serial import SerialLink
from recyglide.patterns import Player

sys.path.insert(0, str(ROOT / "tests" / "mp"))
import fuzz_driver as F  # noqa: E402

REGRESSIONS = ROOT / "tests" / "data" / "fuzz_regressions.json"
VECTORS = json.loads(REGRESSIONS.read_text())["vectors"]
KNOWN = tuple(sorted({v["known_bug"] for v in VECTORS if v.get("known_bug")}))
MP_SEED = 20260101
MP_FRAMES = 25000
SUMMARY_KEYS = ("frames", "envelopes", "bad_envelopes", "repl_requests", "probes", "violations", "crashes",
                "kinds", "known_hits", "rebuilds", "reboots", "saves", "uploads", "uploads_committed",
                "state_ticks", "replies", "digest")


def report(summary):
    lines = []
    for r in summary["records"][:5]:
        lines.append("%s %s: %s\n  steps %s" % (r["class"], r["kind"], r["detail"], json.dumps(r["steps"])))
    return "\n".join(lines)


def assert_clean(summary):
    assert summary["crashes"] == 0 and summary["violations"] == 0, report(summary)


# --- hypothesis: frames and envelopes in CPython ------------------------------------------
u8 = st.integers(0, 255)
u16 = st.one_of(st.sampled_from([0, 1, 7500, 7501, 0x7FFF, 0xFFFF]), st.integers(0, 0xFFFF))
pct = st.one_of(st.sampled_from([0, 100, 101, 255]), st.integers(0, 101))
ops = st.sampled_from(sorted(P.COMMANDS) + [0x00, 0x0C, 0x10, 0x1F, 0x80, 0x81, 0xFF])
segment = st.tuples(st.one_of(st.sampled_from([0, 1, 65535]), st.integers(0, 0xFFFF)), pct, pct, pct, pct)
cfg_row = st.sampled_from(P.CONFIG_KEYS)
cfg_edges = sorted({v for r in P.CONFIG_KEYS for v in (r[2] - 1, r[2], r[3], r[3] + 1, r[4])})

frames = st.one_of(
    st.binary(max_size=24),
    st.builds(lambda op, seq, body: bytes((op, seq)) + body, ops, u8, st.binary(max_size=20)),
    st.builds(lambda s, p, d, v: struct.pack("<BBHBB", P.OP_SETPOINT, s, p, d, v), u8, u16,
              st.one_of(st.sampled_from([0, 40, 41]), u8), st.one_of(st.sampled_from([0, 7, 8, 15, 16, 255]), u8)),
    st.builds(lambda s, a, b, d: struct.pack("<BBBBH", P.OP_VIBRATE, s, a, b, d), u8, pct, pct, u16),
    st.builds(lambda s, sl, sc, lo: bytes((P.OP_PLAY, s, sl, sc, lo)), u8,
              st.one_of(st.integers(0, 16), u8), st.one_of(st.integers(0, 201), u8), u8),
    st.builds(lambda s, sl, tot, fi, lo, segs: bytes(F.define_raw(s, sl, tot, fi, lo, segs)), u8,
              st.integers(0, 16), st.integers(0, 17), st.integers(0, 17), u8, st.lists(segment, max_size=3)),
    st.builds(lambda s, k: bytes((P.OP_GET_CONFIG, s, k)), u8, st.integers(0, 24)),
    st.builds(lambda s, k, v: bytes(F.set_config_raw(s, k, v)), u8, st.integers(0, 23),
              st.one_of(st.sampled_from(cfg_edges), st.integers(-2 ** 31, 2 ** 31 - 1))),
    cfg_row.flatmap(lambda r: st.builds(lambda s, v: bytes(F.set_config_raw(s, r[0], v)), u8, st.integers(r[2], r[3]))),
    st.builds(lambda op, s: bytes((op, s)), st.sampled_from([P.OP_STOP, P.OP_SAVE_CONFIG, P.OP_HEARTBEAT,
                                                          P.OP_GET_CAPS, P.OP_GET_STATUS]), u8),
)

FUZZ_SETTINGS = settings(max_examples=150, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ_SETTINGS
@given(st.lists(st.tuples(frames, st.sampled_from(F.DTS), st.booleans()), max_size=30))
def test_hypothesis_frames_keep_every_invariant(steps):
    h = F.Harness(KNOWN)
    for f, dt, junk in steps:
        # junk: the frame sits in a longer buffer; handle() must stop at n
        h.feed(bytearray(f), dt, bytearray(b"\xa5\x5a\x01") if junk else None)
    h.probe(F.Rng(len(steps) + 1))
    assert_clean(h.summary())


chunks = st.one_of(
    frames.filter(lambda f: len(f) <= 21).map(P.wrap),
    st.binary(max_size=30),
    st.sampled_from([b"\x00", b"\x00\x0d\x03", b"\x0d", b"\x00" * 3]),
)


@FUZZ_SETTINGS
@given(st.lists(st.tuples(chunks, st.booleans()), max_size=12), st.sampled_from([0, 10, 600]))
def test_hypothesis_envelope_streams_keep_every_invariant(parts, dt):
    h = F.Harness(KNOWN)
    for data, service in parts:
        h.feed_bytes(bytearray(data), dt, service)
    h.feed_bytes(bytearray(b"\x00") + P.wrap(P.encode_command(P.OP_HEARTBEAT, 1)), dt)
    h.probe(F.Rng(3))
    assert_clean(h.summary())


# --- the mutation fuzzer under MicroPython --------------------------------------------------
MP_RUN = "import json, fuzz_driver as F\nprint(json.dumps(F.run(%d, %d, known=%r, epoch_len=%d)))"


def test_mutation_fuzzer_under_micropython():
    out = run_micropython(MP_RUN % (MP_SEED, MP_FRAMES, KNOWN, 12500), timeout=300)
    s = json.loads(out.strip().splitlines()[-1])
    assert s["frames"] >= 20000
    assert_clean(s)
    assert set(s["known_hits"]) <= set(KNOWN)
    # the run reached what it claims to fuzz
    assert all(s["state_ticks"]), s["state_ticks"]  # idle, active and safe
    assert all(s["replies"]), s["replies"]  # none, status, error, ack, config, caps
    assert s["probes"] >= s["frames"] // 100 - 2
    assert s["rebuilds"] >= 1 and s["saves"] >= 1 and s["reboots"] >= 1
    assert s["uploads_committed"] >= 100
    assert s["envelopes"] > 1000 and 0 < s["bad_envelopes"] < s["envelopes"]
    assert s["repl_requests"] == 0  # a fed stream never idles inside an envelope: no break


def test_fuzzer_is_identical_on_both_interpreters():
    seed, n = 99, 4000
    py = F.run(seed, n, known=KNOWN, epoch_len=2000)
    mp = json.loads(run_micropython(MP_RUN % (seed, n, KNOWN, 2000)).strip().splitlines()[-1])
    assert {k: mp[k] for k in SUMMARY_KEYS} == {k: py[k] for k in SUMMARY_KEYS}


def test_rng_and_mutations_are_deterministic():
    a = F.Rng(5)
    b = F.Rng(5)
    assert [a.next() for _ in range(100)] == [b.next() for _ in range(100)]
    assert F.fuzz_frames(3, 300) == F.fuzz_frames(3, 300)
    lengths = {len(f) for f in F.fuzz_frames(3, 3000)}
    assert 0 in lengths and max(lengths) > P.MAX_FRAME  # truncation and extension happen


# --- regression vectors ---------------------------------------------------------------------
def _vector_params():
    for v in VECTORS:
        marks = []
        if v.get("known_bug"):
            marks.append(pytest.mark.xfail(strict=True, raises=AssertionError, reason="open firmware bug %s: %s"
                                           % (v["known_bug"], F.KNOWN_BUGS.get(v["known_bug"], ""))))
        yield pytest.param(v, id=v["name"], marks=marks)


@pytest.mark.parametrize("vec", list(_vector_params()))
def test_regression_vector(vec):
    others = tuple(k for k in KNOWN if k != vec.get("known_bug"))
    s = F.run_vector(vec, others)
    for key, want in vec.get("expect", {}).items():
        assert s[key] == want, key
    assert_clean(s)


def test_regression_vectors_under_micropython():
    script = ("import json, fuzz_driver as F\n"
              "for v in json.loads(open(%r).read())['vectors']:\n"
              "    s = F.run_vector(v, %r)\n"
              "    print(json.dumps([v['name'], s['violations'], s['crashes'], s['known_hits'], s['digest']]))\n"
              % (str(REGRESSIONS), KNOWN))
    rows = [json.loads(line) for line in run_micropython(script).strip().splitlines()]
    assert [r[0] for r in rows] == [v["name"] for v in VECTORS]
    for v, (name, violations, crashes, known_hits, digest) in zip(VECTORS, rows):
        py = F.run_vector(v, KNOWN)
        assert (violations, crashes) == (0, 0), name
        assert (known_hits, digest) == (py["known_hits"], py["digest"]), name


# --- the harness must notice a broken device ---------------------------------------------------
def _pulse_out_of_range(monkeypatch):
    orig = Device.tick

    def tick(self, now):
        orig(self, now)
        self.pulse[0] = self.servos.pulse_limits_ns(0)[1] + 1
        self.hal.servo(0, self.pulse[0])

    monkeypatch.setattr(Device, "tick", tick)


def _internal_fault(monkeypatch):
    orig = Player.play

    def play(self, slot, scale, loops, now):
        if slot == P.SLOT_PULSE:
            raise ZeroDivisionError("injected")
        return orig(self, slot, scale, loops, now)

    monkeypatch.setattr(Player, "play", play)


def _error_with_side_effect(monkeypatch):
    orig = Device._error

    def error(self, buf, n, code):
        self.position = 1234
        return orig(self, buf, n, code)

    monkeypatch.setattr(Device, "_error", error)


def _ignored_setpoint(monkeypatch):
    monkeypatch.setattr(Device, "_apply_setpoint", lambda self: 0)


def _motor_over_100(monkeypatch):
    monkeypatch.setattr(device_mod, "threshold_map", lambda i, t: 101 if i else 0)


def _tick_raises(monkeypatch):
    orig = Player.tick

    def tick(self, now, out):
        if self.playing_slot == P.SLOT_DOUBLE_PULSE:
            raise IndexError("injected")
        orig(self, now, out)

    monkeypatch.setattr(Player, "tick", tick)


def _bad_envelope_uncounted(monkeypatch):
    monkeypatch.setattr(SerialLink, "_bad", lambda self: None)


def _no_reply(monkeypatch):
    orig = Device.handle

    def handle(self, buf, n):
        return None if n and buf[0] == P.OP_HEARTBEAT else orig(self, buf, n)

    monkeypatch.setattr(Device, "handle", handle)


@pytest.mark.parametrize("breakage, kind", [
    (_pulse_out_of_range, "servo_range"),
    (_internal_fault, "internal_error"),
    (_error_with_side_effect, "error_changed_state"),
    (_ignored_setpoint, "probe_target"),
    (_motor_over_100, "motor_range"),
    (_tick_raises, "tick_raised"),
    (_bad_envelope_uncounted, "bad_envelope_not_counted"),
    (_no_reply, "no_reply"),
], ids=lambda x: getattr(x, "__name__", x))
def test_harness_catches_a_broken_device(monkeypatch, breakage, kind):
    breakage(monkeypatch)
    s = F.run(11, 3000, known=KNOWN)
    assert s["kinds"].get(kind), s["kinds"]
    assert any(r["steps"] for r in s["records"])  # findings come with their inputs


# --- the authenticated device (tests/mp/fuzz_auth.py) -------------------------------------------
from recyglide import auth as auth_mod  # noqa: E402

AUTH_SEED = 20261218
AUTH_FRAMES = 4000
AUTH_KEYS = SUMMARY_KEYS + ("auth",)
MP_AUTH_RUN = ("import json, fuzz_driver as F\n"
               "for m in ('auth', 'legit'):\n"
               "    print(json.dumps(F.run(%d, %d, known=%r, epoch_len=%d, mode=m)))")
# every branch of the session model the auth run must reach
AUTH_REACHED = ("sealed_ok", "not_authenticated", "auth_failed", "replay", "bad_state", "rate_limited",
                "too_short", "too_long", "unknown_opcode", "read_only", "challenges", "logins", "proofs_wrong",
                "session_drops_hello", "login_waits")


def _auth_runs(seed, frames, epoch_len):
    out = run_micropython(MP_AUTH_RUN % (seed, frames, KNOWN, epoch_len), timeout=300)
    return [json.loads(line) for line in out.strip().splitlines()[-2:]]


def test_auth_fuzzer_under_micropython():
    auth, legit = _auth_runs(AUTH_SEED, AUTH_FRAMES, 2000)
    for s in (auth, legit):
        assert s["frames"] >= AUTH_FRAMES
        assert_clean(s)
    a = auth["auth"]
    assert all(a[k] for k in AUTH_REACHED), {k: a[k] for k in AUTH_REACHED}
    assert auth["uploads_committed"] > 0 and all(auth["state_ticks"])
    g = legit["auth"]
    assert g["legit_applied"] > g["legit_sent"] // 2 and g["session_drops_hello"] > 0
    # a legitimate setpoint was refused only after the attacker ended the session
    # (a hello, or bad tags if the device ends sessions on them) or a power cycle
    assert g["legit_refused"] <= g["session_drops_hello"] + g["session_ends_device"] + legit["reboots"] + 1
    assert legit["state_ticks"][P.STATE_SAFE] > 0  # locked out by the attacker: safe, not stuck active


def test_auth_fuzzer_is_identical_on_both_interpreters():
    seed, n = 99, 1500
    mp = _auth_runs(seed, n, 750)
    for m, got in zip(("auth", "legit"), mp):
        py = F.run(seed, n, known=KNOWN, epoch_len=750, mode=m)
        assert {k: got[k] for k in AUTH_KEYS} == {k: py[k] for k in AUTH_KEYS}, m


def _verify_accepts_any_tag(monkeypatch):
    orig = auth_mod.Auth.verify

    def verify(self, buf, n):
        err = orig(self, buf, n)
        return 0 if err == P.ERR_AUTH_FAILED else err

    monkeypatch.setattr(auth_mod.Auth, "verify", verify)


def _replay_accepted(monkeypatch):
    orig = auth_mod.Auth.verify

    def verify(self, buf, n):
        err = orig(self, buf, n)
        return 0 if err == P.ERR_REPLAY else err

    monkeypatch.setattr(auth_mod.Auth, "verify", verify)


def _hello_keeps_session(monkeypatch):
    orig = auth_mod.Auth.hello

    def hello(self, seq, nonce, now):
        cmac, last = self.cmac, self.last_ctr
        err, reply = orig(self, seq, nonce, now)
        self.cmac, self.last_ctr = cmac, last
        return err, reply

    monkeypatch.setattr(auth_mod.Auth, "hello", hello)


def _any_proof(monkeypatch):
    orig = auth_mod.Auth.prove

    def prove(self, seq, proof, now):
        t = self.transcript
        return orig(self, seq, P.host_proof(self.secret, t) if t is not None else proof, now)

    monkeypatch.setattr(auth_mod.Auth, "prove", prove)


def _no_lockout(monkeypatch):
    orig = auth_mod.Auth.hello

    def hello(self, seq, nonce, now):
        self.locked_at = None
        return orig(self, seq, nonce, now)

    monkeypatch.setattr(auth_mod.Auth, "hello", hello)


def _status_keeps_watchdog_quiet(monkeypatch):
    orig = Device._command

    def command(self, buf, n):
        r = orig(self, buf, n)
        if n == 2 and buf[0] == P.OP_GET_STATUS:
            self.last_rx = self.hal.ticks_ms()
        return r

    monkeypatch.setattr(Device, "_command", command)


def _open_when_provisioned(monkeypatch):
    monkeypatch.setattr(auth_mod, "load_secret", lambda fs: None)


@pytest.mark.parametrize("breakage, mode, kind", [
    (_verify_accepts_any_tag, "auth", "unauth_state_change"),
    (_verify_accepts_any_tag, "legit", "auth_reply"),
    (_replay_accepted, "auth", "auth_reply"),
    (_hello_keeps_session, "legit", "authenticated_flag_without_session"),
    (_any_proof, "auth", "auth_reply"),
    (_no_lockout, "auth", "hello_during_lockout"),
    (_status_keeps_watchdog_quiet, "legit", "unauth_state_change"),
    (_open_when_provisioned, "auth", "auth_not_required"),
], ids=lambda x: getattr(x, "__name__", x))
def test_auth_harness_catches_a_broken_device(monkeypatch, breakage, mode, kind):
    breakage(monkeypatch)
    s = F.run(11, 3000, known=KNOWN, mode=mode)
    assert s["kinds"].get(kind), s["kinds"]
    assert any(r["steps"] and r.get("auth") for r in s["records"])
