"""Fixtures for the real ur_rtde library against the emulated controller.

Each test gets its own loopback address (ur_rtde fixes its ports), and the
controller runs in a process of its own (ur_rtde's constructors hold the
GIL: see cohaptics/uremu/process.py). Nothing leaves 127.0.0.0/8.
"""
import itertools
import os
import socket
import sys
import time

import pytest

from cohaptics.uremu import PORTS
from cohaptics.uremu.process import ControllerProcess

# The `ur` extra's marker (pyproject.toml): where the wheel exists it must be
# installed, so a missing library fails instead of skipping.
WHEEL_EXISTS = sys.version_info < (3, 13) and (
    (sys.platform == "linux" and os.uname().machine == "x86_64") or sys.platform == "win32")

try:
    import rtde_control  # noqa: F401
    import rtde_receive  # noqa: F401
    HAVE_UR_RTDE = True
except ImportError:
    HAVE_UR_RTDE = False


def pytest_collection_modifyitems(config, items):
    """Skip only where no wheel exists; elsewhere a missing ur_rtde fails
    (the back-end's one-line 'pip install cohaptics[ur]')."""
    if HAVE_UR_RTDE or WHEEL_EXISTS:
        return
    skip = pytest.mark.skip(reason="no ur_rtde wheel for this platform (pyproject.toml, the 'ur' extra)")
    for item in items:
        if "tests/robot/" in str(item.fspath).replace(os.sep, "/") and getattr(item.module, "NEEDS_UR_RTDE", True):
            item.add_marker(skip)


_next = itertools.count((os.getpid() * 7) % 200)


def _free(host):
    for port in PORTS:
        s = socket.socket()
        try:
            s.bind((host, port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_address():
    """A loopback address whose controller ports are all free."""
    for _ in range(250):
        host = "127.0.%d.%d" % (100 + next(_next) % 100, 2 + next(_next) % 250)
        if _free(host):
            return host
    pytest.fail("no free loopback address for an emulated UR controller")


@pytest.fixture
def address():
    return free_address()


@pytest.fixture
def controller(address):
    with ControllerProcess(address) as ctl:
        yield ctl


def wait_until(predicate, timeout=10.0, what="condition"):
    """Poll ``predicate`` (an event: ur_rtde's own state) until true."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail("timed out after %g s waiting for %s" % (timeout, what))
        time.sleep(0.002)
