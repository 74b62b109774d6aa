"""The test TCP proxy itself, against a real echo server on loopback: it forwards, a
blackhole holds bytes without losing them, a cut closes connections and refuses new ones,
and a restore listens again on the same port."""

import socket
import threading

import pytest

from tests.integration.tcp_proxy import TcpProxy

pytestmark = pytest.mark.integration


@pytest.fixture
def echo_port():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(8)

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            threading.Thread(target=echo, args=(conn,), daemon=True).start()

    def echo(conn):
        with conn:
            while True:
                try:
                    data = conn.recv(4096)
                except OSError:
                    return
                if not data:
                    return
                conn.sendall(data)

    threading.Thread(target=serve, daemon=True).start()
    yield server.getsockname()[1]
    server.close()


def roundtrip(sock, data, timeout_s=2.0):
    sock.settimeout(timeout_s)
    sock.sendall(data)
    got = b""
    while len(got) < len(data):
        chunk = sock.recv(4096)
        if not chunk:
            break
        got += chunk
    return got


def test_forwards_blackholes_without_loss_cuts_and_restores(echo_port):
    with TcpProxy("127.0.0.1", echo_port) as proxy:
        port = proxy.port
        client = socket.create_connection(("127.0.0.1", port))
        assert roundtrip(client, b"hello") == b"hello"

        proxy.blackhole()
        client.sendall(b"held")
        client.settimeout(0.3)
        with pytest.raises(TimeoutError):
            client.recv(4096)  # nothing comes back while blackholed
        assert proxy.connections() == 1  # the connection is still open
        proxy.restore()
        client.settimeout(2.0)
        assert client.recv(4096) == b"held"  # delivered, not lost

        proxy.cut()
        client.settimeout(2.0)
        assert client.recv(4096) == b""  # closed by the cut
        client.close()
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", port), timeout=1.0)

        proxy.restore()
        assert proxy.port == port
        again = socket.create_connection(("127.0.0.1", port))
        assert roundtrip(again, b"back") == b"back"
        again.close()
        assert proxy.accepted == 2
