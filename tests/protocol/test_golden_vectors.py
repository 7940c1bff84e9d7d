"""The codec against the golden vectors, under CPython and MicroPython."""

import json

import pytest

import cohaptics_protocol as P
from conftest import PROTOCOL, run_micropython

VECTORS = json.loads((PROTOCOL / "golden_vectors.json").read_text())


def _fields(op, args):
    names = P.COMMANDS[op][1]
    return {k: ([list(s) for s in v] if k == "segments" else v) for k, v in zip(names, args)}


@pytest.mark.parametrize("vec", VECTORS["commands"], ids=lambda v: v["name"])
def test_valid_command_decodes(vec):
    frame = bytes.fromhex(vec["hex"])
    op, seq, args = P.decode_command(frame)
    assert (op, seq, _fields(op, args)) == (vec["op"], vec["seq"], vec["fields"])
    # and the encoder produces exactly the same bytes
    values = [tuple(map(tuple, v)) if k == "segments" else v for k, v in vec["fields"].items()]
    assert P.encode_command(op, seq, *values) == frame


@pytest.mark.parametrize("vec", VECTORS["invalid_commands"], ids=lambda v: v["name"])
def test_invalid_command_error_code(vec):
    with pytest.raises(P.ProtocolError) as e:
        P.decode_command(bytes.fromhex(vec["hex"]))
    assert e.value.code == vec["error"]


@pytest.mark.parametrize("vec", VECTORS["events"], ids=lambda v: v["name"])
def test_event_decodes(vec):
    assert P.decode_event(bytes.fromhex(vec["hex"])) == vec["fields"]


@pytest.mark.parametrize("vec", VECTORS["envelopes"], ids=lambda v: v["name"])
def test_envelope(vec):
    env = bytes.fromhex(vec["hex"])
    assert P.wrap(bytes.fromhex(vec["frame"])) == env
    assert P.unwrap(env[:-1]).hex() == vec["frame"]
    assert P.EnvelopeReader().feed(env) == [bytes.fromhex(vec["frame"])]


@pytest.mark.parametrize("vec", VECTORS["invalid_envelopes"], ids=lambda v: v["name"])
def test_invalid_envelope(vec):
    env = bytes.fromhex(vec["hex"])
    with pytest.raises(P.ProtocolError) as e:
        P.unwrap(env[:-1])
    assert e.value.code == vec["error"]
    reader = P.EnvelopeReader()
    assert reader.feed(env) == [] and reader.bad == 1


def test_every_frame_fits_and_setpoint_is_small():
    for op, spec in P.COMMANDS.items():
        assert spec[0] <= P.MAX_FRAME
    assert P.COMMANDS[P.OP_SETPOINT][0] <= 6
    assert P.STATUS_LEN <= P.MAX_FRAME
    assert 2 + len(P.encode_caps_payload((9, 9, 9), 0)) <= P.MAX_FRAME


MP_SCRIPT = r"""
import json, struct
import cohaptics_protocol as P
V = json.load(open('protocol/golden_vectors.json'))
bad = 0
for v in V['commands']:
    f = bytes.fromhex(v['hex'])
    op, seq, args = P.decode_command(f)
    names = P.COMMANDS[op][1]
    got = {}
    for i in range(len(names)):
        a = args[i]
        got[names[i]] = [list(s) for s in a] if names[i] == 'segments' else a
    if op != v['op'] or seq != v['seq'] or got != v['fields']:
        print('MISMATCH', v['name']); bad += 1
    if op == P.OP_SETPOINT:
        out = [0, 0, 0, 0]
        if P.decode_setpoint_into(f, len(f), out) != 0 or out[1:] != [args[0], args[1], args[2]]:
            print('SETPOINT_INTO', v['name']); bad += 1
for v in V['invalid_commands']:
    try:
        P.decode_command(bytes.fromhex(v['hex']))
        print('NOERROR', v['name']); bad += 1
    except P.ProtocolError as e:
        if e.code != v['error']:
            print('WRONGCODE', v['name'], e.code); bad += 1
    f = bytes.fromhex(v['hex'])
    if len(f) and f[0] == P.OP_SETPOINT:
        code = P.decode_setpoint_into(f, len(f), [0, 0, 0, 0])
        if code != v['error']:
            print('SETPOINT_INTO_CODE', v['name'], code); bad += 1
for v in V['events']:
    if P.decode_event(bytes.fromhex(v['hex'])) != v['fields']:
        print('EVENT', v['name']); bad += 1
for v in V['envelopes']:
    e = bytes.fromhex(v['hex'])
    if P.wrap(bytes.fromhex(v['frame'])) != e or P.unwrap(e[:-1]) != bytes.fromhex(v['frame']):
        print('ENVELOPE', v['name']); bad += 1
    dst = bytearray(24)
    n = P.cobs_decode_into(e, len(e) - 1, dst)
    if bytes(dst[:n - 2]) != bytes.fromhex(v['frame']):
        print('COBS_INTO', v['name']); bad += 1
for v in V['invalid_envelopes']:
    try:
        P.unwrap(bytes.fromhex(v['hex'])[:-1])
        print('NOERROR', v['name']); bad += 1
    except P.ProtocolError as e:
        if e.code != v['error']:
            print('WRONGCODE', v['name'], e.code); bad += 1
n = len(V['commands']) + len(V['invalid_commands']) + len(V['events']) + len(V['envelopes']) + len(V['invalid_envelopes'])
print('checked', n, 'bad', bad)
"""


def test_golden_vectors_under_micropython():
    out = run_micropython(MP_SCRIPT)
    total = sum(len(VECTORS[k]) for k in ("commands", "invalid_commands", "events", "envelopes", "invalid_envelopes"))
    assert out.strip().splitlines()[-1] == "checked %d bad 0" % total, out


def test_setpoint_decode_does_not_allocate_under_micropython():
    out = run_micropython(r"""
import micropython
import cohaptics_protocol as P
buf = bytearray(bytes.fromhex('0105a60e1402'))
out = [0, 0, 0, 0]
def run(k):
    s = 0
    for i in range(k):
        buf[1] = i & 0xFF
        s += P.decode_setpoint_into(buf, 6, out)
    return s
run(10)
micropython.heap_lock()
try:
    r = run(10000)
finally:
    micropython.heap_unlock()
print('ok', r, out[1], out[2], out[3])
""")
    assert out.split() == ["ok", "0", "3750", "20", "2"]


AUTH_SCRIPT = r"""
import json
import cohaptics_protocol as P
A = json.load(open('protocol/golden_vectors.json'))['auth']
h = bytes.fromhex
K = h(A['secret'])
T = P.auth_transcript(h(A['device_id']), h(A['device_nonce']), h(A['host_nonce']))
res = [P.encode_auth_hello(5, h(A['host_nonce'])).hex() == A['hello'],
       P.encode_challenge(5, h(A['device_id']), h(A['device_nonce'])).hex() == A['challenge'],
       P.host_proof(K, T).hex() == A['host_proof'],
       P.device_proof(K, T).hex() == A['device_proof'],
       P.session_key(K, T).hex() == A['session_key']]
c = P.Cmac(P.session_key(K, T), P.default_aes())
for s in A['sealed']:
    res.append(P.seal(c, h(s['frame']), s['ctr']).hex() == s['hex'])
# sealed events: the tag binds the reply to the counter of the command it answers
for e in A['sealed_events']:
    f = h(e['event'])
    s = P.seal_reply(c, f, e['ctr'])
    res.append(s.hex() == e['hex'] and P.open_reply(c, s, e['ctr']) == f
               and P.open_reply(c, s, e['ctr'] + 1) is None and P.open_reply(c, f, e['ctr']) is None)
st = A['sealed_status']
a = st['args']
buf = bytearray(P.SEALED_STATUS_LEN + P.TAG_LEN)
P.pack_sealed_status_into(buf, c, a['seq'], a['state'], a['flags'], a['position'], a['depth'], a['m1'], a['m2'],
                          a['slot'], a['frame_errors'], a['envelope_errors'], a['battery'], a['up_s'], a['up_ms'])
bad = bytearray(buf)
bad[6] = 0  # a relay rewrites motor 1 to 0 %
res.append(bytes(buf).hex() == st['hex'] and P.decode_event(P.open_status(c, bytes(buf))) == st['fields']
           and P.open_status(c, bytes(bad)) is None)
print(res)
"""


def test_auth_vectors_cpython():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(AUTH_SCRIPT, {})
    assert buf.getvalue().strip() == str([True] * 11)


def test_auth_vectors_micropython():
    assert run_micropython(AUTH_SCRIPT).strip() == str([True] * 11)
