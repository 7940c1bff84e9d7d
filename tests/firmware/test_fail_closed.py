"""The firmware fails closed: a secret.key that exists but cannot be read
(a directory, an I/O error) keeps authentication required and impossible;
only a definitely absent file (ENOENT) means an open board. The real
FileSystem class, on a real directory, under CPython and MicroPython."""

import cohaptics_protocol as P
from conftest import run_micropython
from recyglide import auth as fw_auth
from recyglide import config
from recyglide.device import Device
from recyglide.hal_emu import EmuHal


class _FailingFS(config.FileSystem):
    """The real FileSystem whose open() hits an I/O error (EIO): flash
    corruption cannot be produced on a test machine, so it is injected."""

    def read(self, name):
        raise OSError(5, "EIO")


def _refuses_actuation(loaded):
    dev = Device(EmuHal(), None, secret=loaded)
    assert dev.caps and P.decode_caps_payload(dev.caps)["flags"] & P.CAP_AUTH_REQUIRED
    r = P.decode_event(bytes(dev.handle(P.encode_setpoint(1, 0, 0, 0), 6)))
    return r["code"] == P.ERR_NOT_AUTHENTICATED


def test_secret_key_directory_fails_closed(tmp_path):
    (tmp_path / fw_auth.SECRET_FILE).mkdir()
    loaded = fw_auth.load_secret(config.FileSystem(str(tmp_path)))
    assert loaded is not None and loaded[1] is None
    assert _refuses_actuation(loaded)


def test_secret_key_io_error_fails_closed(tmp_path):
    loaded = fw_auth.load_secret(_FailingFS(str(tmp_path)))
    assert loaded is not None and loaded[1] is None
    assert _refuses_actuation(loaded)


def test_only_an_absent_secret_key_means_open(tmp_path):
    assert fw_auth.load_secret(config.FileSystem(str(tmp_path))) is None


def test_unreadable_secret_key_fails_closed_under_micropython(tmp_path):
    d = tmp_path / "dir"
    (d / fw_auth.SECRET_FILE).mkdir(parents=True)
    (tmp_path / "none").mkdir()
    out = run_micropython(
        "from recyglide import auth, config\n"
        "print(auth.load_secret(config.FileSystem(%r)))\n"
        "print(auth.load_secret(config.FileSystem(%r)))\n" % (str(d), str(tmp_path / "none")))
    assert out.split("\n")[:2] == ["(b'\\x00\\x00\\x00\\x00', None)", "None"]
