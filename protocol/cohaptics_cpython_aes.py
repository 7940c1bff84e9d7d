"""``cryptolib.aes`` for CPython: the host SDK, and the firmware when it runs
in-process (emulators, tests). A board has its own ``cryptolib`` and never
holds this file.

A leaf: it imports no protocol module, so the device core
(``cohaptics_protocol_core.default_aes``) can fall back to it without
importing the host module built on top of the core.
"""

__all__ = ["CpythonAes"]


class CpythonAes:
    """cryptolib.aes stand-in for CPython (ECB only) on the `cryptography`
    package; MicroPython uses its own cryptolib."""

    def __init__(self, key, mode):
        from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

        if mode != 1:
            raise ValueError("only ECB (mode 1) is provided")
        self._enc = Cipher(algorithms.AES(bytes(key)), modes.ECB()).encryptor()

    def encrypt(self, in_buf, out_buf):
        out_buf[:] = self._enc.update(bytes(in_buf))
