"""The factory envelope from the host side: `cohaptics flash` provisions
factory.json (shown by --dry-run, checked by the codec the firmware uses),
and `cohaptics config set` outside it is one clear line, exit 2, with the
device (the in-process emulator: the firmware's own code) unchanged."""

import json

import cohaptics_protocol as P
from test_cli import cli, ok, one_line_error


def test_flash_dry_run_shows_the_default_envelope():
    out = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run"))
    assert ":factory.json" in out and "factory envelope, defaults" in out
    line = [ln for ln in out.splitlines() if ln.startswith('#    {"depth_max"')][0]
    assert P.parse_envelope(json.loads(line[5:])) == P.default_envelope()


def test_flash_dry_run_shows_a_given_envelope(tmp_path):
    f = tmp_path / "env.json"
    f.write_text(json.dumps({"v": 1, "depth_max": 25, "limits": {"s1_trim_ddeg": [-80, 80]}}))
    out = ok(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--envelope", f))
    line = [ln for ln in out.splitlines() if ln.startswith('#    {"depth_max"')][0]
    env = P.parse_envelope(json.loads(line[5:]))
    assert env["depth_max"] == 25 and env["limits"][P.CFG_S1_TRIM] == (-80, 80)


def test_flash_refuses_a_bad_envelope_in_one_line(tmp_path):
    f = tmp_path / "env.json"
    f.write_text(json.dumps({"v": 1, "limits": {"s1_pulse_max_us": [500, 3000]}}))
    one_line_error(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--envelope", f),
                   "s1_pulse_max_us", "500..2600", "got 3000")
    one_line_error(cli("flash", "--port", "/dev/ttyUSB7", "--dry-run", "--envelope", tmp_path / "none.json"),
                   "cannot read the envelope file")


def test_config_set_outside_the_envelope_is_one_line():
    one_line_error(cli("config", "set", "-d", "emu:", "contact_y_um=60000"), "contact_y_um=60000",
                   "factory envelope", "nothing changed")
    one_line_error(cli("config", "set", "-d", "emu:", "s1_pulse_min_us=2500"), "s1_pulse_min_us=2500",
                   "conflicts", "nothing changed")
    assert ok(cli("config", "set", "-d", "emu:", "s1_trim_ddeg=40")).strip() == "s1_trim_ddeg=40"


def test_config_list_shows_the_default_envelope():
    out = ok(cli("config", "list"))
    assert "default factory envelope" in out
    assert [ln.split()[-1] for ln in out.splitlines() if ln.startswith("s1_trim_ddeg")] == ["-50..50"]
