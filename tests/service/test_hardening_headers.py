"""Hardening, round 2, against a real ``spectator serve`` over raw sockets.

- Slow headers time out: a connection that sends nothing, or dribbles its request line and
  headers, is closed once ``SPECTATOR_HEADER_TIMEOUT_S`` has passed (here 1 s), while
  idle keep-alive connections, slow bodies and ordinary requests are not disturbed.
- A model version in non-ASCII digits is a 422 that leaves the keep-alive connection open
  (it was a 500, and uvicorn closed the connection under the client's next request).

The server runs in its own process group on a free port and is stopped by its PID.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import orjson
import pytest
from service_helpers import ServeProcess

pytestmark = pytest.mark.slow

TIMEOUT_S = 1.0


@pytest.fixture(scope="module")
def server(
    checkpoint_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServeProcess]:
    tmp = tmp_path_factory.mktemp("hardening-server")
    s = ServeProcess(checkpoint_dir, tmp, SPECTATOR_HEADER_TIMEOUT_S=str(TIMEOUT_S))
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


def _connect(server: ServeProcess) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _closed_by_peer(sock: socket.socket) -> bool:
    """Whether the server closed ``sock`` (EOF or reset), waiting at most a little."""
    sock.settimeout(0.05)
    try:
        return sock.recv(4096) == b""
    except TimeoutError:
        return False
    except ConnectionError:
        return True


def _wait_closed(sock: socket.socket) -> float:
    """Seconds until the server closes ``sock`` without a byte of answer."""
    start = time.monotonic()
    sock.settimeout(4 * TIMEOUT_S + 2)
    try:
        data = sock.recv(4096)
    except ConnectionResetError:
        data = b""
    assert data == b"", data
    return time.monotonic() - start


def _response(sock: socket.socket) -> tuple[int, dict[str, str], bytes]:
    """One HTTP/1.1 response read off ``sock`` (Content-Length framed)."""
    sock.settimeout(10)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed mid-response: {data!r}"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
    size = int(headers.get("content-length", "0"))
    while len(body) < size:
        chunk = sock.recv(65536)
        assert chunk, "connection closed mid-body"
        body += chunk
    return status, headers, body


def _get(path: str) -> bytes:
    return f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode()


# -- slow headers ----------------------------------------------------------------------------
def test_a_connection_dribbling_its_headers_is_closed_after_the_header_timeout(
    server: ServeProcess,
) -> None:
    request = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"X-Slow: a\r\n" * 40
    with _connect(server) as sock:
        start = time.monotonic()
        closed_after = None
        for byte in request:  # one byte every 50 ms: 25 s for the whole request
            try:
                sock.sendall(bytes([byte]))
            except (BrokenPipeError, ConnectionResetError):
                closed_after = time.monotonic() - start
                break
            if _closed_by_peer(sock):
                closed_after = time.monotonic() - start
                break
            if time.monotonic() - start > 4 * TIMEOUT_S + 2:
                break
        assert closed_after is not None, "the server kept a dribbling connection open"
        assert TIMEOUT_S * 0.9 <= closed_after <= TIMEOUT_S + 1.5, closed_after


def test_a_connection_that_sends_nothing_is_closed_after_the_header_timeout(
    server: ServeProcess,
) -> None:
    with _connect(server) as sock:
        # EOF, no answer: no request began.
        assert TIMEOUT_S * 0.9 <= _wait_closed(sock) <= TIMEOUT_S + 1.5


def test_a_second_request_dribbling_on_a_kept_alive_connection_is_closed(
    server: ServeProcess,
) -> None:
    with _connect(server) as sock:
        sock.sendall(_get("/healthz"))
        assert _response(sock)[0] == 200
        sock.sendall(b"GET /healthz HTTP/1.1\r\n")  # and the rest never comes
        assert TIMEOUT_S * 0.9 <= _wait_closed(sock) <= TIMEOUT_S + 1.5


def test_idle_keep_alive_slow_bodies_and_ordinary_requests_are_untouched(
    server: ServeProcess,
) -> None:
    with _connect(server) as sock:
        sock.sendall(_get("/healthz"))
        assert _response(sock)[0] == 200
        # Idle longer than the header timeout (uvicorn's keep-alive timeout is 5 s).
        time.sleep(TIMEOUT_S * 1.6)
        sock.sendall(_get("/v1/models"))
        status, _, body = _response(sock)
        assert status == 200 and orjson.loads(body)["models"]
        # A body that takes longer than the header timeout: headers are complete at once.
        payload = b'{"model":"key-csc"}'
        sock.sendall(
            b"POST /v1/sessions HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nContent-Length: %d\r\n\r\n" % len(payload)
        )
        for i in range(0, len(payload), 5):
            time.sleep(TIMEOUT_S * 0.4)
            sock.sendall(payload[i : i + 5])
        status, _, body = _response(sock)
        assert status == 201, body
    with httpx.Client(base_url=server.url) as http:
        for _ in range(20):
            assert http.get("/healthz").status_code == 200


# -- defect 1 over a real connection --------------------------------------------------------
@pytest.mark.parametrize("version", ["%C2%B2", "%E2%91%A0", "%D9%A2", "%EF%BC%92"])
def test_a_unicode_digit_version_is_a_422_and_the_connection_stays_open(
    server: ServeProcess, version: str
) -> None:
    with _connect(server) as sock:
        sock.sendall(_get(f"/v1/models/key-csc@{version}"))
        status, headers, body = _response(sock)
        assert status == 422, body
        assert headers["content-type"] == "application/problem+json"
        assert orjson.loads(body)["type"] == "urn:spectator:problem:invalid-model-name"
        assert headers.get("connection") != "close"
        sock.sendall(_get("/healthz"))  # the same connection answers the next request
        assert _response(sock)[0] == 200
    assert "Traceback" not in server.output()
