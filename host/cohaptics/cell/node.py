"""What every cell node shares: a Zenoh session, a liveliness token, a paced loop.

A node is used in-process (tests, the one-process baseline) as::

    node.start(); node.step(); ...; node.close()

or as a process with :meth:`Node.run` (blocking; paced at ``rate_hz`` by the
one :class:`cohaptics.cycle.Pacer`: late cycles counted, never bursted).
``step()`` never blocks on the bus: Zenoh's callbacks only store bytes, the
step reads them.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable, Optional

from cohaptics.cycle import Pacer
from cohaptics.timing import RATE_HZ

from .bus import BusConfig, BusError, Keys, open_session

__all__ = ["Node", "Router"]


class Node:
    """Base of the cell's nodes. Subclasses set ``kind`` and implement
    :meth:`_declare` (subscribers, publishers) and :meth:`step`."""

    kind = "node"

    def __init__(self, bus: BusConfig, keys: Keys, name: str, *, rate_hz: float = RATE_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.bus, self.keys, self.name = bus, keys, name
        self.rate_hz = float(rate_hz)
        self.clock = clock
        self.session: Any = None
        self._token: Any = None
        self._decl: list = []
        self.steps = 0
        self.deadline_misses = 0

    @property
    def started(self) -> bool:
        return self.session is not None

    def start(self) -> "Node":
        """Join the bus, declare everything, then announce liveliness."""
        if self.session is not None:
            return self
        self.session = open_session(self.bus)
        try:
            self._declare(self.session)
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.kind, self.name))
        except BaseException:
            self.close()
            raise
        return self

    def _declare(self, session: Any) -> None:
        """Declare subscribers/publishers; keep handles with :meth:`_keep`."""

    def _keep(self, handle: Any) -> Any:
        self._decl.append(handle)
        return handle

    def step(self) -> None:
        raise NotImplementedError

    def _require_started(self) -> None:
        if self.session is None:
            raise BusError("%s node %s is not started (call start())" % (self.kind, self.name))

    def run(self, duration: Optional[float] = None, stop: Optional[threading.Event] = None) -> None:
        """Start, step at ``rate_hz`` until ``duration`` s or ``stop``, then close."""
        self.start()
        try:
            pacer = Pacer(1.0 / self.rate_hz, duration=duration, stop=stop)
            while pacer.running():
                self.deadline_misses += pacer.begin()[2]
                self.step()
                time.sleep(pacer.wait_s())
        finally:
            self.close()

    def _close_extra(self) -> None:
        """Subclass clean-up before the session closes (stop the robot...)."""

    def close(self) -> None:
        """Leave the bus (the token goes with the session). Idempotent."""
        try:
            self._close_extra()
        finally:
            session, self.session = self.session, None
            self._decl.clear()
            self._token = None
            if session is not None:
                try:
                    session.close()
                except Exception:  # a session already torn down by Zenoh
                    pass

    def __enter__(self) -> "Node":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Router:
    """The cell's Zenoh router: a session in router mode listening on the
    bus's endpoints; every node connects to it as a client. start()/close()/run()."""

    def __init__(self, bus: BusConfig) -> None:
        if bus.mode != "router" or not bus.listen:
            raise BusError("the router needs mode='router' and a listen endpoint")
        self.bus = bus
        self.session: Any = None

    def start(self) -> "Router":
        if self.session is None:
            self.session = open_session(self.bus)
        return self

    def run(self, duration: Optional[float] = None, stop: Optional[threading.Event] = None) -> None:
        self.start()
        try:
            t0 = time.monotonic()
            while (duration is None or time.monotonic() - t0 < duration) and not (stop is not None and stop.is_set()):
                time.sleep(0.05)
        finally:
            self.close()

    def close(self) -> None:
        session, self.session = self.session, None
        if session is not None:
            session.close()

    def __enter__(self) -> "Router":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()
