"""Careless inputs to the `cohaptics` command line (issue 12 §9, issue 14
§3-§5): each gives one line saying what was wrong and what to do, exit 2, no
traceback, and changes nothing. Commands run in-process through
``cohaptics.cli.main`` against the in-process emulator (``emu:``, the
firmware's own code) unless a real subprocess is needed."""

import json
import logging
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from cohaptics.cli import main

ROOT = Path(__file__).resolve().parents[2]


def one_line(capsys, argv, *words, absent=()):
    """Run argv; assert exit 2 and one 'cohaptics ...: error:' line holding words."""
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (rc, err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("cohaptics ") and ": error: " in err, err
    for w in words:
        assert w in err, err
    for w in absent:
        assert w not in err, err
    return err


# --- issue 12 §9: crashes ------------------------------------------------------------------------------------------


def test_calibrate_help_prints_the_percent_sign(capsys):
    with pytest.raises(SystemExit) as e:
        main(["calibrate", "--help"])
    assert e.value.code == 0
    assert "more than 2 %)" in capsys.readouterr().out


@pytest.mark.parametrize("argv,words", [
    (["run", "--rate", "0", "--duration", "1"], ["--rate", "> 0", "1000"]),
    (["run", "--rate", "100000", "--duration", "1"], ["--rate", "1000"]),
    (["run", "--rate", "nan", "--duration", "1"], ["--rate"]),
    (["run", "--duration", "-1"], ["--duration", "> 0"]),
    (["info", "-d", "emu:", "--timeout", "0"], ["--timeout", "> 0"]),
    (["info", "-d", "emu:", "--timeout", "-1"], ["--timeout"]),
    (["scan", "--timeout", "0"], ["--timeout"]),
    (["render", "-d", "emu:", "--sweep", "0.3:0.1:0.1", "--step-time", "0"], ["--step-time", "> 0"]),
    (["render", "-d", "emu:", "--sweep", "0.3:0.1:0.1", "--step-time", "-1"], ["--step-time"]),
    (["render", "-d", "emu:", "--distance", "0.3", "--hold", "-3"], ["--hold", ">= 0"]),
    (["render", "-d", "emu:", "--sweep", "nan:0:0.1"], ["--sweep FROM"]),
    (["render", "-d", "emu:", "--sweep", "0.3:inf:0.1"], ["--sweep TO"]),
    (["pattern", "play", "pulse", "-d", "emu:", "--scale", "0"], ["--scale", "1..200", "plays nothing"]),
    (["pattern", "play", "pulse", "-d", "emu:", "--duration", "-1"], ["--duration"]),
    (["pattern", "watch", "-d", "emu:", "--duration", "0"], ["--duration"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0] in (
    "run", "info", "scan", "render", "pattern") else None)
def test_bad_numbers_are_one_line_before_anything_runs(capsys, argv, words):
    one_line(capsys, argv, *words)


def test_emulate_ble_on_a_busy_port_names_hci_bridge():
    pytest.importorskip("bumble")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "cohaptics", "emulate", "--ble", "--hci-bridge",
                               "tcp-server:127.0.0.1:%d" % port], capture_output=True, text=True, timeout=60,
                              cwd=str(ROOT))
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "--hci-bridge" in err and "in use" in err, err


def test_emulate_ble_bridge_defaults_to_loopback():
    from cohaptics.cli import build_parser

    args = build_parser().parse_args(["emulate", "--ble"])
    assert args.hci_bridge.startswith("tcp-server:127.0.0.1:")


# --- issue 14 §4: messages that mislead -------------------------------------------------------------------------------


def test_unknown_pattern_name_points_to_pattern_list(capsys):
    one_line(capsys, ["pattern", "play", "nosuch", "-d", "emu:"], "no built-in", "pattern list")


def test_empty_user_slot_says_empty(capsys):
    one_line(capsys, ["pattern", "play", "9", "-d", "emu:", "--no-view"], "slot 9", "empty", "--slot 9",
             absent=("error 5",))


def test_user_slot_name_below_the_user_range(capsys):
    one_line(capsys, ["pattern", "play", "user-3", "-d", "emu:", "--no-view"], "user-8..user-15")


def test_bad_calibration_file_never_suggests_overwriting_it(capsys, tmp_path):
    victim = tmp_path / "hostname"
    victim.write_text("myhost\n")
    err = one_line(capsys, ["run", "--calibration", str(victim), "--duration", "0.1", "--device", "none"],
                   "not valid JSON", "cohaptics calibrate")
    assert "--out %s" % victim not in err and "--out " + str(victim) not in err
    assert victim.read_text() == "myhost\n"


@pytest.mark.parametrize("doc,words,absent", [
    ({"segments": [{"ms": 0}]}, ["0 ms", "at least 1 ms"], ["split longer"]),
    ({"segments": [{"ms": 100, "m1": float("nan")}]}, ["NaN"], ["round it"]),
])
def test_pattern_value_hints_fit_the_mistake(capsys, tmp_path, doc, words, absent):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(doc))
    one_line(capsys, ["pattern", "play", str(f), "-d", "emu:"], *words, absent=absent)


def test_ahap_negative_duration_says_negative(capsys, tmp_path):
    f = tmp_path / "neg.ahap"
    f.write_text(json.dumps({"Pattern": [{"Event": {"Time": 0, "EventType": "HapticContinuous",
                                                    "EventDuration": -1}}]}))
    one_line(capsys, ["pattern", "play", str(f), "-d", "emu:"], "EventDuration -1 s is negative")


def test_zero_baud_says_out_of_range(capsys):
    one_line(capsys, ["info", "-d", "serial:/dev/ttyUSB0@0"], "baud rate 0 is out of range", "@115200",
             absent=("must be a number",))


def test_demo_micropython_without_the_port_names_the_extra(capsys, monkeypatch, tmp_path):
    # No port on PATH, none beside the interpreter: as on a plain install.
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    one_line(capsys, ["demo", "--emulator", "micropython", "--out", str(tmp_path / "o")],
             "cohaptics[emu-mp]", absent=("cohaptics emulate",))
    assert not (tmp_path / "o").exists()


# --- issue 14 §2: AHAP warnings, §3: file size and BOM ---------------------------------------------------------------


def test_pattern_play_shows_every_ahap_warning(capsys, tmp_path):
    f = tmp_path / "warn.ahap"
    f.write_text(json.dumps({"Version": 1.0, "Colour": "red", "Pattern": [
        {"Event": {"Time": 0, "EventType": "HapticTransient", "Loud": 1,
                   "EventParameters": [{"ParameterID": "HapticIntensity", "ParameterValue": 1.7}]}},
        {"Event": {"Time": 0.1, "EventType": "AudioCustom"}},
        {"Event": {"Time": 0.2, "EventType": "HapticContinuous", "EventDuration": 0.1,
                   "EventParameters": [{"ParameterID": "AttackTime", "ParameterValue": 0.1}]}},
    ]}))
    from cohaptics.patterns import load_pattern

    expected = load_pattern(f).warnings
    assert len(expected) == 5
    rc = main(["pattern", "play", str(f), "-d", "emu:", "--no-view", "--duration", "0.05"])
    err = capsys.readouterr().err
    assert rc == 0, err
    warned = [line for line in err.splitlines() if line.startswith("cohaptics pattern: warning: ")]
    assert [w.split("warning: ", 1)[1] for w in warned] == expected


def test_pattern_play_refuses_an_endless_file(capsys):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    one_line(capsys, ["pattern", "play", "/dev/zero", "-d", "emu:"], "/dev/zero", "larger than")


def test_bom_pattern_plays(capsys, tmp_path):
    f = tmp_path / "bom.json"
    f.write_bytes(b"\xef\xbb\xbf" + json.dumps({"segments": [{"ms": 50, "m1": 40}]}).encode())
    assert main(["pattern", "play", str(f), "-d", "emu:", "--no-view", "--duration", "0.05"]) == 0, \
        capsys.readouterr().err


# --- issue 14 §5: help texts and quiet stderr ---------------------------------------------------------------------------


def _help(capsys, *argv):
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    return capsys.readouterr().out


def test_info_help_lists_every_connection_string(capsys):
    out = _help(capsys, "info")
    for spec in ("emu:", "emu:virtual", "emu:micropython", "serial:PATH[@BAUD]", "ble:NAME", "ble:AA:BB:CC:DD:EE:FF",
                 "bumble:usb:0", "bumble:virtual", "bumble:tcp-client:127.0.0.1:9100"):
        assert spec in out, spec


def test_pattern_watch_help_has_no_no_view(capsys):
    assert "--no-view" not in _help(capsys, "pattern", "watch")
    assert "--no-view" in _help(capsys, "pattern", "play")


def test_timeout_help_states_the_real_connect_timeout(capsys):
    from cohaptics.device.link import DeviceOptions

    real = DeviceOptions.__dataclass_fields__["connect_timeout"].default
    out = " ".join(_help(capsys, "info").split())
    assert "connecting waits up to %g s" % real in out


def test_bumble_no_subscriber_warning_is_kept_off_stderr(capsys, caplog):
    """After a device command the CLI filters exactly this bumble record.
    bumble's own GATT client code emits it (a notification on a handle with
    no subscriber); the Client is built without a connection because only
    that method is exercised."""
    bumble_gatt = pytest.importorskip("bumble.gatt_client")
    from bumble import att

    assert main(["info", "-d", "emu:"]) == 0
    capsys.readouterr()
    client = bumble_gatt.Client.__new__(bumble_gatt.Client)
    client.notification_subscribers = {}
    client.cached_values = {}
    with caplog.at_level(logging.WARNING, logger="bumble"):
        client.on_att_handle_value_notification(
            att.ATT_Handle_Value_Notification(attribute_handle=5, attribute_value=b"x"))
        logging.getLogger("bumble.gatt_client").warning("another bumble warning")
    msgs = [r.getMessage() for r in caplog.records]
    assert "another bumble warning" in msgs  # only that one record is filtered
    assert not any("no subscriber" in m for m in msgs)
    assert "no subscriber" not in capsys.readouterr().err


def test_info_with_a_tiny_timeout_over_serial_is_one_line_at_most():
    """22 GET_CONFIG requests with a 1 ms timeout over a real pty: the first
    timeout is the error; the requests still in flight must not surface as
    asyncio shutdown tracebacks."""
    from cohaptics.emu.pty import PtyEmulator

    with PtyEmulator("cpython") as emu:
        proc = subprocess.run([sys.executable, "-m", "cohaptics", "info", "-d", "serial:" + emu.path,
                               "--timeout", "0.001"], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    err = proc.stderr.strip()
    assert "Traceback" not in err and "unhandled exception" not in err, err
    assert proc.returncode in (0, 2) and len(err.splitlines()) <= 1, (proc.returncode, err)
