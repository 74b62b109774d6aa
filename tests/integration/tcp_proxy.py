"""A small TCP proxy (standard library only) to put real link faults between a zenoh
session and its router: forward, *blackhole* (the connections stay open, nothing is
forwarded: what a radio out of range does to a TCP stream) and *cut* (every connection
closed, new ones refused: a cable pulled, an access point rebooting), and back.

Used by the link-fault tests and by ``benchmarks/soak.py``::

    proxy = TcpProxy("127.0.0.1", router_port)   # listens on a free loopback port
    proxy.start()
    ... connect a client to tcp/127.0.0.1:<proxy.port> ...
    proxy.blackhole(); proxy.restore(); proxy.cut(); proxy.restore()
    proxy.close()

Blackhole stops reading: bytes already sent by either side wait in the kernel's buffers
(or in a chunk the proxy read just before) and flow on :meth:`restore`, so the stream is
never corrupted (as TCP retransmission would deliver them after an outage).  Cut closes
the listening socket, so a new connection is refused (``ECONNREFUSED``), and closes both
ends of every forwarded connection; :meth:`restore` listens again on the same port.
Each state change records its ``time.monotonic()`` in :attr:`changed_s`.
"""

from __future__ import annotations

import socket
import threading
import time

FORWARD = "forward"
BLACKHOLE = "blackhole"
CUT = "cut"

#: bytes read per ``recv``
CHUNK_BYTES = 65536
#: how often a blocked pump or the acceptor looks at the state again, s
POLL_S = 0.02


class TcpProxy:
    """Forward TCP connections from ``listen_host:listen_port`` (0: a free port, see
    :attr:`port`) to ``target_host:target_port``, with blackhole and cut faults."""

    def __init__(self, target_host, target_port, listen_host="127.0.0.1", listen_port=0):
        self.target = (target_host, int(target_port))
        self.listen_host = listen_host
        self.port = int(listen_port)
        self.state = FORWARD
        self.changed_s = time.monotonic()
        self.accepted = 0  # connections accepted so far
        self._cond = threading.Condition()
        self._listener = None
        self._conns = []  # [(client socket, upstream socket)]
        self._threads = []
        self._closed = False

    # -- life cycle ---------------------------------------------------------------
    def start(self):
        """Listen (on a free port if ``listen_port`` was 0) and start forwarding."""
        self._listen()
        return self

    def close(self):
        """Stop everything: listener, connections, threads."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._drop_all()
        for thread in list(self._threads):
            thread.join(timeout=2.0)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    @property
    def endpoint(self):
        """The zenoh endpoint to connect to: ``tcp/<host>:<port>``."""
        return "tcp/%s:%d" % (self.listen_host, self.port)

    # -- faults ---------------------------------------------------------------------
    def blackhole(self):
        """Keep every connection open and forward nothing (new connections are accepted
        and held the same way)."""
        self._set(BLACKHOLE)

    def cut(self):
        """Close every connection and the listener: new connections are refused."""
        self._set(CUT)
        self._drop_all()

    def restore(self):
        """Forward again; after a cut, listen again on the same port."""
        with self._cond:
            was = self.state
        if was == CUT:
            self._listen()
        self._set(FORWARD)

    def connections(self):
        """Number of forwarded connections open now."""
        with self._cond:
            return len(self._conns)

    # -- internals --------------------------------------------------------------------
    def _set(self, state):
        with self._cond:
            self.state = state
            self.changed_s = time.monotonic()
            self._cond.notify_all()

    def _listen(self):
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.listen_host, self.port))
        listener.listen(64)
        listener.settimeout(POLL_S * 5)
        self.port = listener.getsockname()[1]
        with self._cond:
            self._listener = listener
        self._spawn(self._accept_loop, listener)

    def _spawn(self, target, *args):
        thread = threading.Thread(target=target, args=args, daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()]
        self._threads.append(thread)
        thread.start()

    def _drop_all(self):
        with self._cond:
            listener, self._listener = self._listener, None
            conns, self._conns = self._conns, []
        if listener is not None:
            _close(listener)
        for client, upstream in conns:
            _close(client)
            _close(upstream)

    def _accept_loop(self, listener):
        while True:
            with self._cond:
                if self._closed or self._listener is not listener:
                    return
            try:
                client, _addr = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return  # the listener was closed (cut or close)
            try:
                upstream = socket.create_connection(self.target, timeout=2.0)
            except OSError:
                _close(client)  # the router is down: the client sees the close
                continue
            for sock in (client, upstream):
                sock.settimeout(None)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._cond:
                if self._closed or self.state == CUT:
                    _close(client)
                    _close(upstream)
                    continue
                self._conns.append((client, upstream))
                self.accepted += 1
            self._spawn(self._pump, client, upstream)
            self._spawn(self._pump, upstream, client)

    def _hold(self):
        """Wait while blackholed; return False if the connection must end."""
        with self._cond:
            while self.state == BLACKHOLE and not self._closed:
                self._cond.wait(POLL_S)
            return not self._closed and self.state == FORWARD

    def _pump(self, src, dst):
        try:
            while self._hold():
                try:
                    data = src.recv(CHUNK_BYTES)
                except OSError:
                    break
                if not data:
                    break
                if not self._hold():
                    break
                try:
                    dst.sendall(data)
                except OSError:
                    break
        finally:
            self._forget(src, dst)

    def _forget(self, a, b):
        with self._cond:
            self._conns = [c for c in self._conns if a not in c and b not in c]
        _close(a)
        _close(b)


def _close(sock):
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass
