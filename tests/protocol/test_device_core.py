"""The protocol split (issue 13 §4): the board gets only the device core
(cohaptics_protocol_core); the host module cohaptics_protocol re-exports it
and adds the host extras without redefining anything. The core alone, on
the real MicroPython unix port with nothing else on its path, reproduces
every golden vector the device side produces or checks."""

import os
import subprocess

import cohaptics_protocol as P
import cohaptics_protocol_core as C
from cohaptics_cpython_aes import CpythonAes
from conftest import PROTOCOL, ROOT, micropython_exe
from cohaptics.emu.mp_port import has_native_emitter, strip_native

HOST_ONLY = ("encode_command", "encode_setpoint", "split_pattern", "decode_event", "decode_caps_payload",
             "cobs_decode", "unwrap", "EnvelopeReader", "seal", "encode_auth_hello",
             "encode_auth_prove", "open_reply", "open_status", "sealed_uptime_newer", "envelope_json",
             "SLOT_NAMES", "STATE_NAMES", "STATUS_FIELDS", "CAPS_FIELDS", "SEALED_STATUS_FIELDS")


def test_host_module_reexports_the_core_and_redefines_nothing():
    core = {n: v for n, v in vars(C).items() if not n.startswith("__")}
    public = [n for n in core if not n.startswith("_")]
    assert public and all(getattr(P, n) is core[n] for n in public)
    # every name both modules hold is the core's object: one definition
    assert [n for n, v in vars(P).items() if n in core and v is not core[n]] == []


def test_the_core_leaves_the_host_extras_out():
    assert [n for n in HOST_ONLY if hasattr(C, n)] == []
    assert all(hasattr(P, n) for n in HOST_ONLY)
    # CPython: the stand-in from its own leaf module (the core imports no host module)
    assert C.default_aes() is CpythonAes and not hasattr(C, "CpythonAes")


CORE_SCRIPT = r"""
import json
try:
    import cohaptics_protocol
    print('HOST MODULE IMPORTABLE')
except ImportError:
    pass
import cohaptics_protocol_core as P
V = json.load(open('protocol/golden_vectors.json'))
h = bytes.fromhex
bad = []
n = 0
for v in V['commands']:
    op, seq, args = P.decode_command(h(v['hex']))
    names = P.COMMANDS[op][1]
    got = {}
    for i in range(len(names)):
        got[names[i]] = [list(s) for s in args[i]] if names[i] == 'segments' else args[i]
    n += 1
    if (op, seq, got) != (v['op'], v['seq'], v['fields']):
        bad.append(v['name'])
for v in V['invalid_commands']:
    n += 1
    try:
        P.decode_command(h(v['hex']))
        bad.append(v['name'])
    except P.ProtocolError as e:
        if e.code != v['error']:
            bad.append(v['name'])
for v in V['envelopes']:
    e = h(v['hex'])
    dst = bytearray(P.MAX_ENVELOPE)
    k = P.cobs_decode_into(e, len(e) - 1, dst)
    n += 1
    if P.wrap(h(v['frame'])) != e or bytes(dst[:k - 2]) != h(v['frame']) \
            or P.crc16(dst, k - 2) != dst[k - 2] | (dst[k - 1] << 8):
        bad.append(v['name'])
for v in V['events']:
    f = v['fields']
    ev = f['event']
    if ev == 'status':
        out = bytearray(P.STATUS_LEN)
        P.pack_status_into(out, f['seq'], f['state'], f['flags'], f['position'], f['depth'], f['m1'], f['m2'],
                           f['slot'], f['frame_errors'], f['envelope_errors'], f['battery'], f['uptime_ms'])
    elif ev == 'error':
        out = P.encode_error(f['seq'], f['code'], f['op'])
    elif ev == 'ack':
        out = P.encode_ack(f['seq'], f['op'])
    elif ev == 'config':
        out = P.encode_config_value(f['seq'], f['key'], f['value'])
    elif ev == 'caps' and 'stroke' in f:
        out = P.encode_caps(f['seq'], P.encode_caps_payload((f['fw_major'], f['fw_minor'], f['fw_patch']),
                            f['flags'], (f['proto_major'], f['proto_minor']), f['stroke'], f['depth_max']))
    else:
        continue  # a record only a newer device sends
    n += 1
    if bytes(out).hex() != v['hex']:
        bad.append(v['name'])
A = V['auth']
K = h(A['secret'])
T = P.auth_transcript(h(A['device_id']), h(A['device_nonce']), h(A['host_nonce']))
c = P.Cmac(P.session_key(K, T), P.default_aes())
ok = [P.encode_challenge(5, h(A['device_id']), h(A['device_nonce'])).hex() == A['challenge'],
      P.host_proof(K, T).hex() == A['host_proof'], P.device_proof(K, T).hex() == A['device_proof'],
      P.session_key(K, T).hex() == A['session_key']]
for e in A['sealed_events']:
    ok.append(P.seal_reply(c, h(e['event']), e['ctr']).hex() == e['hex'])
a = A['sealed_status']['args']
buf = bytearray(P.SEALED_STATUS_LEN + P.TAG_LEN)
P.pack_sealed_status_into(buf, c, a['seq'], a['state'], a['flags'], a['position'], a['depth'], a['m1'], a['m2'],
                          a['slot'], a['frame_errors'], a['envelope_errors'], a['battery'], a['up_s'], a['up_ms'])
ok.append(bytes(buf).hex() == A['sealed_status']['hex'])
n += len(ok)
for i in range(len(ok)):
    if not ok[i]:
        bad.append('auth %d' % i)
print('checked', n, 'bad', bad)
"""


def test_device_core_alone_reproduces_the_device_vectors_under_micropython(tmp_path):
    exe = micropython_exe()
    text = (PROTOCOL / "cohaptics_protocol_core.py").read_text()
    (tmp_path / "cohaptics_protocol_core.py").write_text(text if has_native_emitter(exe) else strip_native(text))
    env = dict(os.environ, MICROPYPATH=str(tmp_path))  # the core and nothing else
    out = subprocess.run([exe, "-X", "heapsize=4M", "-c", CORE_SCRIPT], capture_output=True, text=True,
                         timeout=120, env=env, cwd=str(ROOT))
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[-1].startswith("checked ") and lines[-1].endswith(" bad []"), lines
    assert int(lines[-1].split()[1]) >= 40 and len(lines) == 1, lines
