"""A TCP proxy for the controller's ports that can stall the RTDE stream.

It listens on one loopback address and forwards every controller port to
another, byte for byte. :meth:`PausingProxy.pause` stops forwarding the
controller's RTDE data to the host (the connection stays open, as when a
switch buffers or a cable is half dead); :meth:`resume` lets it through.
It runs in a process of its own: ur_rtde's constructors hold the GIL, so
a proxy thread beside them could not forward their handshake.
"""
import multiprocessing
import selectors
import socket

from cohaptics.uremu import PORTS
from cohaptics.uremu.server import RTDE_PORT


class PausingProxy:
    def __init__(self, listen_host, target_host):
        ctx = multiprocessing.get_context("spawn")
        self._paused = ctx.Event()
        self._stop = ctx.Event()
        ready = ctx.Event()
        self._proc = ctx.Process(target=_serve, args=(listen_host, target_host, self._paused, self._stop, ready),
                                 daemon=True)
        self._proc.start()
        if not ready.wait(60.0):
            self._proc.kill()
            raise RuntimeError("the proxy did not start")

    def pause(self):
        self._paused.set()

    def resume(self):
        self._paused.clear()

    def close(self):
        self._stop.set()
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.kill()


def _serve(listen_host, target_host, paused, stop, ready):
    from cohaptics.uremu.process import raise_priority

    raise_priority()  # the network between host and controller is not what stalls here
    _Forwarder(listen_host, target_host, paused, stop).run(ready)


class _Forwarder:
    def __init__(self, listen_host, target_host, paused, stop):
        self.listen_host, self.target_host = listen_host, target_host
        self._sel = selectors.DefaultSelector()
        self._paused = paused
        self._stop = stop
        self._held = {}  # socket -> bytes held back while paused
        self._listeners = []
        for port in PORTS:
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((listen_host, port))
            s.listen(8)
            s.setblocking(False)
            self._sel.register(s, selectors.EVENT_READ, ("listen", port))
            self._listeners.append(s)

    def run(self, ready):
        ready.set()
        while not self._stop.is_set():
            for key, _ in self._sel.select(0.01):
                kind = key.data[0]
                if kind == "listen":
                    self._accept(key.fileobj, key.data[1])
                else:
                    self._pump(key.fileobj, *key.data[1:])
            if not self._paused.is_set():
                for dst, data in list(self._held.items()):
                    if data:
                        dst.sendall(data)
                    self._held[dst] = b""

    def _accept(self, listener, port):
        client, _ = listener.accept()
        upstream = socket.create_connection((self.target_host, port))
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # controller -> host on the RTDE port is the direction that stalls
        self._sel.register(client, selectors.EVENT_READ, ("pipe", upstream, False))
        self._sel.register(upstream, selectors.EVENT_READ, ("pipe", client, port == RTDE_PORT))

    def _pump(self, src, dst, stallable):
        try:
            data = src.recv(65536)
        except OSError:
            data = b""
        if not data:
            for s in (src, dst):
                try:
                    self._sel.unregister(s)
                except (KeyError, ValueError):
                    pass
                s.close()
            return
        if stallable and self._paused.is_set() or self._held.get(dst):
            self._held[dst] = self._held.get(dst, b"") + data
        else:
            dst.sendall(data)
