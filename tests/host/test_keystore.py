"""The key store under concurrent writers, symlinks, loose modes and bad bytes (issue 12 §6),
and its tracker namespace with ``cohaptics keys``."""

import json
import multiprocessing as mp
import os
import stat
import subprocess
import sys
import warnings

import pytest

from cohaptics.device.keystore import KeyStore, KeyStoreWarning
from cohaptics.errors import ConfigError

WRITERS, KEYS_EACH = 4, 50


def _writer(path, w):
    store = KeyStore(path)
    for k in range(KEYS_EACH):
        store.put(bytes([0xA0 + w, 0, k, 0]), bytes([w]) * 16 + bytes([k]) * 16, "w%d" % w)


def test_concurrent_writer_processes_lose_nothing(tmp_path):
    path = tmp_path / "keys.json"
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_writer, args=(str(path), w)) for w in range(WRITERS)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    data = json.loads(path.read_text())  # valid JSON
    assert len(data["devices"]) == WRITERS * KEYS_EACH
    store = KeyStore(path)
    for w in range(WRITERS):
        for k in range(KEYS_EACH):
            assert store.get(bytes([0xA0 + w, 0, k, 0])) == bytes([w]) * 16 + bytes([k]) * 16
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert sorted(os.listdir(tmp_path)) == ["keys.json", "keys.json.lock"]  # no temporary file left


def test_store_behind_a_symlink_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "elsewhere.json"
    KeyStore(target).put(b"\1\2\3\4", bytes(32))
    before = target.read_bytes()
    link = tmp_path / "keys.json"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match="symbolic link"):
        KeyStore(link).get(b"\1\2\3\4")
    with pytest.raises(ConfigError, match="symbolic link"):
        KeyStore(link).put(b"\5\6\7\x08", bytes(32))
    assert target.read_bytes() == before and link.is_symlink()


def test_planted_temp_file_symlink_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    path = tmp_path / "keys.json"
    (tmp_path / "keys.json.tmp").symlink_to(victim)  # where a fixed temp name would be
    KeyStore(path).put(b"\1\2\3\4", bytes(32))
    assert victim.read_text() == "precious"
    assert KeyStore(path).get(b"\1\2\3\4") == bytes(32)


def test_readable_store_warns_once_and_writes_keep_0600(tmp_path):
    path = tmp_path / "keys.json"
    store = KeyStore(path)
    store.put(b"\1\2\3\4", bytes(32))
    os.chmod(path, 0o644)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        store.get(b"\1\2\3\4")
        store.get(b"\1\2\3\4")
    hits = [w for w in caught if issubclass(w.category, KeyStoreWarning)]
    assert len(hits) == 1 and "chmod 600" in str(hits[0].message)
    old = os.umask(0)
    try:
        store.put(b"\5\6\7\x08", bytes(32))
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600


def test_non_utf8_store_is_a_config_error(tmp_path):
    path = tmp_path / "keys.json"
    path.write_bytes(b'{"format": "cohaptics-keys", "version": 1, "devices": {}, "x": "\xff\xfe"}')
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match="not UTF-8"):
        KeyStore(path).get(b"\1\2\3\4")


def test_tracker_namespace_is_separate_from_devices(tmp_path):
    store = KeyStore(tmp_path / "keys.json")
    store.put(b"\1\2\3\4", bytes(32), "bench")
    ident, secret, name = store.new_tracker("hand")
    assert len(ident) == 4 and len(secret) == 32 and name == "hand"
    assert store.tracker("hand") == (ident, secret, "hand") == store.tracker(ident.hex())
    assert store.get(ident) is None and store.get(b"\1\2\3\4") == bytes(32)  # never a device key
    with pytest.raises(ConfigError, match="exists already"):
        store.new_tracker("hand")
    with pytest.raises(ConfigError, match="letters, digits"):
        store.new_tracker("left hand")
    store.remove_tracker("hand")
    with pytest.raises(ConfigError, match="cohaptics keys tracker new hand"):
        store.tracker("hand")
    assert store.trackers() == [] and store.get(b"\1\2\3\4") == bytes(32)


def test_cli_keys_tracker_new_writes_a_private_key_file(tmp_path):
    from cohaptics.mocap.pose_auth import TrackerKey

    env = dict(os.environ, COHAPTICS_KEYS=str(tmp_path / "keys.json"))
    out = tmp_path / "hand.key"
    run = lambda *a: subprocess.run([sys.executable, "-m", "cohaptics", "keys", "tracker", *a],  # noqa: E731
                                    capture_output=True, text=True, timeout=60, env=env)
    proc = run("new", "hand", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600
    key = TrackerKey.load(out)
    assert KeyStore(tmp_path / "keys.json").tracker("hand")[:2] == (key.id, key.secret)
    proc = run("list")
    assert proc.stdout.split() == [key.id.hex(), "hand"] and key.secret.hex() not in proc.stdout
    proc = run("new", "hand")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "exists already" in proc.stderr
