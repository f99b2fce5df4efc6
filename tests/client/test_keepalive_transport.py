"""KeepAliveTransport against a raw HTTP server: one write per request, answers read later,
connections the server closed are replaced, failures become httpx's exceptions."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from spectator.client import KeepAliveTransport, RequestTimeout, RewardClient, TransportError


class RawServer:
    """Answers each request with ``reply(n)`` bytes; counts connections and writes."""

    def __init__(self, reply, close_after: bool = False, delay: float = 0.0) -> None:
        self.reply = reply
        self.close_after = close_after
        self.delay = delay
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.connections = 0
        self.requests: list[bytes] = []
        self.recv_calls: list[int] = []
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.connections += 1
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn: socket.socket) -> None:
        with conn:
            buffer, reads = b"", 0
            while True:
                while b"\r\n\r\n" not in buffer:
                    chunk = conn.recv(65536)
                    reads += 1
                    if not chunk:
                        return
                    buffer += chunk
                head, _, rest = buffer.partition(b"\r\n\r\n")
                length = 0
                for line in head.split(b"\r\n")[1:]:
                    name, _, value = line.partition(b":")
                    if name.strip().lower() == b"content-length":
                        length = int(value)
                while len(rest) < length:
                    rest += conn.recv(65536)
                    reads += 1
                with self.lock:
                    self.requests.append(head + b"\r\n\r\n" + rest[:length])
                    self.recv_calls.append(reads)
                    n = len(self.requests)
                buffer, reads = rest[length:], 0
                time.sleep(self.delay)
                conn.sendall(self.reply(n))
                if self.close_after:
                    return

    def close(self) -> None:
        self.sock.close()


def _json(n: int, extra: bytes = b"") -> bytes:
    body = json.dumps({"n": n}).encode()
    return (
        b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: %d\r\n%s\r\n%s"
        % (len(body), extra, body)
    )


@pytest.fixture
def raw_server() -> Iterator[RawServer]:
    server = RawServer(_json)
    yield server
    server.close()


def test_requests_reuse_one_connection_and_arrive_in_one_write(raw_server: RawServer) -> None:
    client = RewardClient(raw_server.url, retries=0)
    bodies = [
        client.request("POST", "/v1/x", {"t": t, "observations": [[0.5, 0.5]]}) for t in range(5)
    ]
    assert [b["n"] for b in bodies] == [1, 2, 3, 4, 5]
    assert raw_server.connections == 1
    assert raw_server.recv_calls == [1] * 5  # headers and body in one segment
    first = raw_server.requests[0]
    assert first.startswith(b"POST /v1/x HTTP/1.1\r\n")
    assert b"content-type: application/json" in first
    assert first.endswith(b'{"t":0,"observations":[[0.5,0.5]]}')
    client.close()


def test_answers_can_be_read_later_and_several_can_be_outstanding(raw_server: RawServer) -> None:
    client = RewardClient(raw_server.url, retries=0)
    calls = [client.start("POST", "/v1/y", {"i": i}) for i in range(3)]
    deadline = time.monotonic() + 5
    while len(raw_server.requests) < 3:  # all three left before any answer was read
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert raw_server.connections == 3
    assert sorted(c.result()["n"] for c in calls) == [1, 2, 3]
    assert client.request("GET", "/v1/z")["n"] == 4  # a connection given back is reused
    assert raw_server.connections == 3
    client.close()


def test_a_connection_the_server_closed_is_replaced_before_reuse() -> None:
    server = RawServer(_json, close_after=True)  # closes without saying so
    client = RewardClient(server.url, retries=0)
    for n in (1, 2, 3):
        assert client.request("GET", "/v1/z")["n"] == n
        time.sleep(0.05)  # the FIN arrives while the connection is idle
    assert server.connections == 3
    client.close()
    server.close()


def test_chunked_answers_and_connection_close_are_understood() -> None:
    def chunked(n: int) -> bytes:
        return (
            b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
            b"transfer-encoding: chunked\r\nconnection: close\r\n\r\n"
            b'4\r\n{"n"\r\n3\r\n: 7\r\n1\r\n}\r\n0\r\n\r\n'
        )

    server = RawServer(chunked, close_after=True)
    client = RewardClient(server.url, retries=0)
    assert client.request("GET", "/a") == {"n": 7}
    assert client.request("GET", "/b") == {"n": 7}
    assert server.connections == 2
    client.close()
    server.close()


def test_failures_are_httpx_errors_and_client_transport_errors() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    transport = KeepAliveTransport()
    with pytest.raises(httpx.ConnectError):
        transport.handle_request(httpx.Request("GET", f"http://127.0.0.1:{port}/"))
    with pytest.raises(TransportError):
        RewardClient(f"http://127.0.0.1:{port}", retries=0).models()
    slow = RawServer(_json, delay=1.0)
    client = RewardClient(slow.url, retries=0, timeout=httpx.Timeout(0.2))
    with pytest.raises(RequestTimeout):
        client.models()
    client.close()
    slow.close()
