"""Per-device and per-tracker secrets.

``cohaptics flash`` provisions a board with a random 32-byte secret and a
4-byte device id and records the pair here; :func:`cohaptics.device.connect`
looks the key up by the id the device announces in its challenge.
``cohaptics keys tracker new NAME`` makes a tracker bridge's key (a separate
namespace: a tracker key signs hand poses, see cohaptics.mocap.pose_auth).

The store is one JSON file, ``$COHAPTICS_KEYS`` or
``~/.config/cohaptics/keys.json``, mode 0600::

    {"format": "cohaptics-keys", "version": 1,
     "devices": {"c0ffee01": {"key": "<64 hex digits>", "label": "bench A"}},
     "trackers": {"0a1b2c3d": {"key": "<64 hex digits>", "name": "hand"}}}

("trackers" is optional, so older SDKs still read the devices.) Writers take
an exclusive ``fcntl`` lock on the sidecar ``keys.json.lock`` for the whole
read-modify-write, write a uniquely named temporary file in the same
directory (``O_EXCL | O_NOFOLLOW``, mode 0600), fsync it and rename it over
the store, so concurrent writers lose nothing and a reader never sees half a
file. The store is never opened through a symlink. A store that group or
others can read still works but warns once.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import stat
import warnings
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import ConfigError

__all__ = ["KeyStore", "KeyStoreWarning", "default_path", "new_identity", "secret_file"]

FORMAT = "cohaptics-keys"
VERSION = 1
TRACKER_ID_LEN = 4
TRACKER_KEY_LEN = 32
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}\Z")
_warned: set = set()


class KeyStoreWarning(UserWarning):
    """The key store is readable by other users."""


def default_path() -> Path:
    env = os.environ.get("COHAPTICS_KEYS")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "cohaptics" / "keys.json"


def new_identity() -> Tuple[bytes, bytes]:
    """A fresh (device id, secret) pair from the OS's CSPRNG."""
    return secrets.token_bytes(P.DEVICE_ID_LEN), secrets.token_bytes(P.SECRET_LEN)


def secret_file(device_id: bytes, secret: bytes) -> bytes:
    """The ``secret.key`` content for the board (firmware/recyglide/auth.py)."""
    return json.dumps({"id": bytes(device_id).hex(), "key": bytes(secret).hex()}).encode()


def _check_entries(entries: dict, id_len: int, key_len: int) -> None:
    for ident, entry in entries.items():
        if len(bytes.fromhex(ident)) != id_len or len(bytes.fromhex(entry["key"])) != key_len:
            raise ValueError


class KeyStore:
    """The host's record of device and tracker secrets (see the module docstring)."""

    def __init__(self, path: Optional[os.PathLike] = None) -> None:
        self.path = Path(path) if path is not None else default_path()

    # ------------------------------------------------------------- reading

    def _open_text(self) -> Optional[str]:
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise ConfigError("key store %s is a symbolic link; refusing to follow it: replace it with the "
                                  "file itself" % self.path) from None
            raise ConfigError("cannot read key store %s: %s" % (self.path, e.strerror)) from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # before fdopen, which refuses a directory with a traceback
            os.close(fd)
            raise ConfigError("key store %s is not a regular file (COHAPTICS_KEYS names the key file itself): "
                              "move it away or point COHAPTICS_KEYS at a file" % self.path)
        with os.fdopen(fd, "rb") as f:
            if st.st_mode & 0o077 and str(self.path) not in _warned:
                _warned.add(str(self.path))
                warnings.warn("key store %s is readable by other users (mode %03o): run chmod 600 on it"
                              % (self.path, st.st_mode & 0o777), KeyStoreWarning, stacklevel=4)
            data = f.read()
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError("key store %s is not UTF-8 text: restore it from a backup, or move it away and "
                              "re-flash the devices" % self.path) from None

    def _read(self) -> Dict[str, Dict[str, dict]]:
        """{"devices": {...}, "trackers": {...}}, validated."""
        text = self._open_text()
        if text is None:
            return {"devices": {}, "trackers": {}}
        try:
            data = json.loads(text)
            if data.get("format") != FORMAT or data.get("version") != VERSION:
                raise ValueError
            devices, trackers = data["devices"], data.get("trackers", {})
            _check_entries(devices, P.DEVICE_ID_LEN, P.SECRET_LEN)
            _check_entries(trackers, TRACKER_ID_LEN, TRACKER_KEY_LEN)
            if len({e["name"] for e in trackers.values()}) != len(trackers):
                raise ValueError
            return {"devices": devices, "trackers": trackers}
        except (ValueError, KeyError, TypeError, AttributeError):
            raise ConfigError("key store %s is not a valid cohaptics key file: restore it from a backup, "
                              "or move it away and re-flash the devices" % self.path) from None

    # ------------------------------------------------------------- writing

    @contextlib.contextmanager
    def _locked(self) -> Iterator[Dict[str, Dict[str, dict]]]:
        """Exclusive read-modify-write: yields the content, writes it back on success."""
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        lock = self.path.with_name(self.path.name + ".lock")
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as e:
            raise ConfigError("cannot lock key store %s: %s" % (self.path, e.strerror)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            data = self._read()
            yield data
            self._write(data)
        finally:
            os.close(fd)  # releases the lock

    def _write(self, data: Dict[str, Dict[str, dict]]) -> None:
        body = json.dumps({"format": FORMAT, "version": VERSION, **data}, indent=1).encode()
        tmp = self.path.with_name(".%s.%s.tmp" % (self.path.name, secrets.token_hex(8)))
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        try:
            try:
                os.fchmod(fd, 0o600)  # whatever the umask
                os.write(fd, body)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)  # replaces a symlink itself, never its target
            dfd = os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dfd)  # the rename survives a power cut
            finally:
                os.close(dfd)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    # ------------------------------------------------------------- devices

    def get(self, device_id: bytes) -> Optional[bytes]:
        """The secret of ``device_id``, or None if this host has none."""
        entry = self._read()["devices"].get(bytes(device_id).hex())
        return bytes.fromhex(entry["key"]) if entry else None

    def ids(self) -> List[bytes]:
        """The device ids this host holds keys for."""
        return [bytes.fromhex(k) for k in self._read()["devices"]]

    def put(self, device_id: bytes, secret: bytes, label: str = "") -> None:
        """Record (or replace) a device's secret; the file stays mode 0600."""
        if len(device_id) != P.DEVICE_ID_LEN or len(secret) != P.SECRET_LEN:
            raise ConfigError("a device id is %d bytes and a secret %d bytes" % (P.DEVICE_ID_LEN, P.SECRET_LEN))
        with self._locked() as data:
            data["devices"][bytes(device_id).hex()] = {"key": bytes(secret).hex(), "label": label}

    # ------------------------------------------------------------ trackers

    def trackers(self) -> List[Tuple[bytes, str]]:
        """(id, name) of every tracker key, sorted by name."""
        items = self._read()["trackers"].items()
        return sorted(((bytes.fromhex(i), e["name"]) for i, e in items), key=lambda t: t[1])

    def tracker(self, name: str) -> Tuple[bytes, bytes, str]:
        """(id, secret, name) of the tracker key called ``name`` (or with that hex id)."""
        for ident, e in self._read()["trackers"].items():
            if name in (e["name"], ident):
                return bytes.fromhex(ident), bytes.fromhex(e["key"]), e["name"]
        raise ConfigError("no tracker key %r in %s: create one with 'cohaptics keys tracker new %s'"
                          % (name, self.path, name if _NAME.match(name) else "NAME"))

    def new_tracker(self, name: str) -> Tuple[bytes, bytes, str]:
        """Make and record a fresh tracker key called ``name``; (id, secret, name)."""
        if not _NAME.match(name):
            raise ConfigError("tracker name %r: use 1-64 letters, digits, '.', '_' or '-'" % name)
        ident, secret = secrets.token_bytes(TRACKER_ID_LEN), secrets.token_bytes(TRACKER_KEY_LEN)
        with self._locked() as data:
            trackers = data["trackers"]
            if any(e["name"] == name for e in trackers.values()):
                raise ConfigError("a tracker key %r exists already in %s: pick another name, or "
                                  "'cohaptics keys tracker remove %s' first" % (name, self.path, name))
            trackers[ident.hex()] = {"key": secret.hex(), "name": name}
        return ident, secret, name

    def remove_tracker(self, name: str) -> None:
        """Forget the tracker key ``name``; ConfigError if there is none."""
        ident = self.tracker(name)[0].hex()
        with self._locked() as data:
            if data["trackers"].pop(ident, None) is None:
                raise ConfigError("no tracker key %r in %s" % (name, self.path))
