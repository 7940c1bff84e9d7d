"""A TCP proxy for the controller's ports that can stall the RTDE stream.

It listens on one loopback address and forwards every controller port to
another, byte for byte. :meth:`PausingProxy.pause` stops forwarding the
controller's RTDE data to the host (the connection stays open, as when a
switch buffers or a cable is half dead); :meth:`resume` lets it through.
"""
import selectors
import socket
import threading

from cohaptics.uremu import PORTS
from cohaptics.uremu.server import RTDE_PORT


class PausingProxy:
    def __init__(self, listen_host, target_host):
        self.listen_host, self.target_host = listen_host, target_host
        self._sel = selectors.DefaultSelector()
        self._paused = threading.Event()
        self._stop = threading.Event()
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
        self._thread = threading.Thread(target=self._run, daemon=True, name="pausing proxy")
        self._thread.start()

    def pause(self):
        self._paused.set()

    def resume(self):
        self._paused.clear()

    def close(self):
        self._stop.set()
        self._thread.join(5.0)
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()

    def _run(self):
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
