"""Per-device secrets for authenticated RecyGlides.

``cohaptics flash`` provisions a board with a random 32-byte secret and a
4-byte device id and records the pair here; :func:`cohaptics.device.connect`
looks the key up by the id the device announces in its challenge.

The store is one JSON file, ``$COHAPTICS_KEYS`` or
``~/.config/cohaptics/keys.json``, mode 0600, written atomically::

    {"format": "cohaptics-keys", "version": 1,
     "devices": {"c0ffee01": {"key": "<64 hex digits>", "label": "bench A"}}}
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import cohaptics_protocol as P

from cohaptics.errors import ConfigError

__all__ = ["KeyStore", "default_path", "new_identity", "secret_file"]

FORMAT = "cohaptics-keys"
VERSION = 1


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


class KeyStore:
    """The host's record of device secrets (see the module docstring)."""

    def __init__(self, path: Optional[os.PathLike] = None) -> None:
        self.path = Path(path) if path is not None else default_path()

    def _read(self) -> Dict[str, dict]:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return {}
        except OSError as e:
            raise ConfigError("cannot read key store %s: %s" % (self.path, e.strerror)) from None
        try:
            data = json.loads(text)
            if data.get("format") != FORMAT or data.get("version") != VERSION:
                raise ValueError
            devices = data["devices"]
            for dev_id, entry in devices.items():
                if len(bytes.fromhex(dev_id)) != P.DEVICE_ID_LEN or len(bytes.fromhex(entry["key"])) != P.SECRET_LEN:
                    raise ValueError
            return devices
        except (ValueError, KeyError, TypeError, AttributeError):
            raise ConfigError("key store %s is not a valid cohaptics key file: restore it from a backup, "
                              "or move it away and re-flash the devices" % self.path) from None

    def get(self, device_id: bytes) -> Optional[bytes]:
        """The secret of ``device_id``, or None if this host has none."""
        entry = self._read().get(bytes(device_id).hex())
        return bytes.fromhex(entry["key"]) if entry else None

    def ids(self) -> List[bytes]:
        """The device ids this host holds keys for."""
        return [bytes.fromhex(k) for k in self._read()]

    def put(self, device_id: bytes, secret: bytes, label: str = "") -> None:
        """Record (or replace) a device's secret; the file stays mode 0600."""
        if len(device_id) != P.DEVICE_ID_LEN or len(secret) != P.SECRET_LEN:
            raise ConfigError("a device id is %d bytes and a secret %d bytes" % (P.DEVICE_ID_LEN, P.SECRET_LEN))
        devices = self._read()
        devices[bytes(device_id).hex()] = {"key": bytes(secret).hex(), "label": label}
        body = json.dumps({"format": FORMAT, "version": VERSION, "devices": devices}, indent=1)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.fchmod(fd, 0o600)  # also when the temp file already existed
            os.write(fd, body.encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
