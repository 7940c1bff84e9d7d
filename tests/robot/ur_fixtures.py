"""Fixtures for the real ur_rtde library against the emulated controller
(imported by the test modules: a conftest.py here would take the module
name `conftest` from tests/conftest.py; the platform skip is there).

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
