# Device configuration: defaults from the protocol's CONFIG_KEYS table and an
# atomic store (write a new file, then rename over the old one).
#
# File format: one line of JSON, a newline, then the CRC-16 of that line as
# four hex digits. A torn write fails the CRC and is never loaded.

import json

import cohaptics_protocol_core as P

ENOENT = 2  # errno on every MicroPython port and on POSIX

CONFIG_FILE = "recyglide.cfg"
TEMP_FILE = "recyglide.cfg.new"
FORMAT_VERSION = 1


def defaults(env=None):
    """The default config, each value moved into the envelope's limits (a
    factory envelope may exclude a protocol default, e.g. direction -1)."""
    cfg = {}
    limits = env["limits"] if env is not None else None
    for row in P.CONFIG_KEYS:
        v = row[4]
        if limits is not None:
            lo, hi = limits[row[0]]
            v = lo if v < lo else hi if v > hi else v
        cfg[row[0]] = v
    return cfg


def load_envelope(fs):
    """Return (envelope, ok). No file (ENOENT): the protocol's conservative
    default envelope, ok. A file that exists but cannot be read or parsed
    fails closed: the defaults with depth_max 0 (the contact may touch the
    contact line, never press), ok=False."""
    import json

    try:
        data = fs.read(P.ENVELOPE_FILE) if fs is not None else None
        if data is None:
            return P.default_envelope(), True
        return P.parse_envelope(json.loads(data)), True
    except Exception:
        env = P.default_envelope()
        env["depth_max"] = 0
        return env, False


class FileSystem:
    """The board's real filesystem (littlefs on ESP32: rename replaces
    atomically). The emulated hardware layer provides the same four calls."""

    def __init__(self, root=""):
        self.root = root

    def _p(self, name):
        return self.root + "/" + name if self.root else name

    def read(self, name):
        """The file's bytes, or None only if it definitely does not exist
        (ENOENT). Any other failure (a directory, EIO) raises OSError: the
        caller must not mistake an unreadable file for an absent one."""
        try:
            with open(self._p(name), "rb") as f:
                return f.read()
        except OSError as e:
            if e.args and e.args[0] == ENOENT:
                return None
            raise

    def write(self, name, data):
        with open(self._p(name), "wb") as f:
            f.write(data)

    def rename(self, old, new):
        import os

        try:
            os.rename(self._p(old), self._p(new))
        except OSError:
            # FAT refuses to rename onto an existing file: drop the old one;
            # load() falls back to the temp file if we are cut right here.
            os.remove(self._p(new))
            os.rename(self._p(old), self._p(new))

    def remove(self, name):
        import os

        try:
            os.remove(self._p(name))
        except OSError:
            pass


def encode(cfg, patterns):
    body = {"v": FORMAT_VERSION, "cfg": {}, "patterns": patterns}
    for k in cfg:
        body["cfg"][str(k)] = cfg[k]
    line = json.dumps(body).encode()
    return line + b"\n" + ("%04x" % P.crc16(line)).encode()


def decode(data, env=None):
    """Return (cfg, patterns) or raise ValueError for anything not ours,
    or for a value outside the protocol range or the envelope."""
    cut = data.rfind(b"\n")
    if cut < 0:
        raise ValueError("no checksum")
    line = data[:cut]
    if int(data[cut + 1:], 16) != P.crc16(line):
        raise ValueError("checksum mismatch")
    body = json.loads(line)
    if not isinstance(body, dict) or body.get("v") != FORMAT_VERSION:
        raise ValueError("foreign file")
    cfg = defaults(env)
    raw = body.get("cfg")
    if not isinstance(raw, dict):
        raise ValueError("no cfg")
    for k in raw:
        key = int(k)
        value = raw[k]
        if not isinstance(value, int) or P.check_config(key, value):
            raise ValueError("bad value for key %d" % key)
        if env is not None and P.check_envelope(env, key, value):
            raise ValueError("key %d outside the factory envelope" % key)
        cfg[key] = value
    patterns = body.get("patterns", [])
    if not isinstance(patterns, list):
        raise ValueError("bad patterns")
    return cfg, patterns


class ConfigStore:
    def __init__(self, fs, env=None):
        self.fs = fs
        self.env = env  # factory envelope the loaded values must lie in
        self.errors = 0  # load failures since boot

    def load(self):
        """Return (cfg, patterns, ok). Never raises: a missing, corrupt or
        foreign file, or one outside the envelope, gives defaults, ok=False
        and a bumped error counter."""
        for name in (CONFIG_FILE, TEMP_FILE):
            try:
                data = self.fs.read(name)
                if data is None:
                    continue
                cfg, patterns = decode(data, self.env)
                if self.env is not None and P.check_config_set(cfg, self.env):
                    continue
                return cfg, patterns, True
            except Exception:
                continue
        self.errors += 1
        return defaults(self.env), [], False

    def save(self, cfg, patterns):
        """Return 0 or ERR_STORAGE. The old file stays valid until rename."""
        try:
            self.fs.write(TEMP_FILE, encode(cfg, patterns))
            self.fs.rename(TEMP_FILE, CONFIG_FILE)
            return 0
        except Exception:
            return P.ERR_STORAGE
