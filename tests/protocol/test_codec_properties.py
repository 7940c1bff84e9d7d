"""Property tests of the codec: round trips, and random bytes never raise
anything but ProtocolError."""

from hypothesis import given, settings, strategies as st

import cohaptics_protocol as P

seq = st.integers(0, 255)
segment = st.tuples(st.integers(1, 0xFFFF), *[st.integers(0, P.INTENSITY_MAX)] * 4)


@given(seq, st.integers(0, P.POS_MAX), st.integers(0, P.DEPTH_MAX),
       st.sampled_from([P.VIB_OFF, P.VIB_KEEP] + list(range(1, P.N_SLOTS))))
def test_setpoint_round_trip(s, pos, depth, vib):
    f = P.encode_setpoint(s, pos, depth, vib)
    assert len(f) == 6
    assert P.decode_command(f) == (P.OP_SETPOINT, s, (pos, depth, vib))
    out = [0, 0, 0, 0]
    assert P.decode_setpoint_into(f, len(f), out) == 0 and out == [s, pos, depth, vib]


@given(seq, st.integers(P.USER_SLOT_FIRST, P.USER_SLOT_LAST), st.lists(segment, min_size=1, max_size=P.MAX_SEGMENTS),
       st.integers(0, 255))
def test_pattern_chunks_round_trip(s, slot, segs, loops):
    got = []
    for first, chunk in P.split_pattern(segs):
        f = P.encode_command(P.OP_DEFINE, s, slot, len(segs), first, loops, chunk)
        assert len(f) <= P.MAX_FRAME
        op, _, args = P.decode_command(f)
        assert args[:4] == (slot, len(segs), first, loops)
        got.extend(args[4])
    assert got == [tuple(x) for x in segs]


@given(st.binary(max_size=40))
def test_envelope_round_trip(data):
    env = P.wrap(data)
    assert env.count(0) == 1 and env[-1] == 0
    if 1 <= len(data) <= P.MAX_FRAME:
        assert P.unwrap(env[:-1]) == data


@settings(max_examples=2000)
@given(st.binary(max_size=30))
def test_random_bytes_only_raise_protocol_error(data):
    for fn in (P.decode_command, P.decode_event, P.unwrap):
        try:
            fn(data)
        except P.ProtocolError as e:
            assert e.code in P.ERROR_NAMES
    out = [0, 0, 0, 0]
    code = P.decode_setpoint_into(data, len(data), out)
    assert code == 0 or code in P.ERROR_NAMES


@given(st.binary(max_size=80))
def test_envelope_reader_never_raises(data):
    reader = P.EnvelopeReader()
    for frame in reader.feed(data):
        assert 1 <= len(frame)


def test_encoder_refuses_out_of_range():
    import pytest

    with pytest.raises(P.ProtocolError) as e:
        P.encode_setpoint(0, P.POS_MAX + 1, 0, 0)
    assert e.value.code == P.ERR_OUT_OF_RANGE
    with pytest.raises(P.ProtocolError) as e:
        P.encode_command(P.OP_PLAY, 0, 0, 100, 1)
    assert e.value.code == P.ERR_BAD_SLOT


def test_caps_decoded_by_length():
    full = P.encode_caps_payload((1, 2, 3), P.CAP_PERSIST)
    assert P.decode_caps_payload(full + b"\x99\x98")["servos"] == 2  # newer device: extra bytes ignored
    short = P.decode_caps_payload(full[:P.CAPS_MIN_LEN])
    assert short["flags"] == P.CAP_PERSIST and "n_slots" not in short
