"""A lean HTTP/1.1 transport for httpx: :class:`KeepAliveTransport` (stdlib ``http.client``).

:class:`spectator.client.RewardClient` uses it for ``http://`` servers. A reward request is a
few hundred bytes, and on this kind of machine its cost is mostly system calls: httpx's
default transport (httpcore) writes the headers and the body in two ``send`` calls, which
wakes the server twice, and parses with h11. This transport writes each request in one
``send`` on a kept-alive ``TCP_NODELAY`` connection, which took the client's CPU per step
from about 550 µs to about 400 µs, and the round trip with it (on the two-core machine of
docs/benchmarks.md, whose client throughput benchmark uses it). Everything above the socket
stays httpx: the client's headers, timeouts, ``MockTransport`` in tests, proxies mounted
from the environment.

Errors are raised as httpx's own (``ConnectError``, ``ConnectTimeout``, ``ReadTimeout``,
``WriteError``, ``RemoteProtocolError``…), so :class:`~spectator.client.retry_policy.RetryPolicy`
treats them like any transport failure. An idle connection the server has closed (its
keep-alive timeout, a restart) is noticed before reuse and replaced.
"""

from __future__ import annotations

import http.client
import select
import socket
import ssl
import threading
from collections import defaultdict
from typing import Any

import httpx

__all__ = ["Exchange", "KeepAliveTransport"]

_Key = tuple[str, str, int]


def _seconds(timeout: dict[str, float | None], what: str) -> float | None:
    value = timeout.get(what)
    return None if value is None else float(value)


class KeepAliveTransport(httpx.BaseTransport):
    """HTTP/1.1 over kept-alive sockets, one ``send`` per request, stdlib response parsing.

    Thread-safe: each request takes an idle connection (or opens one) and gives it back.

    Args:
        max_idle: idle connections kept per host.
        ssl_context: for ``https://`` (default: httpx's, which verifies certificates).

    Example:
        >>> client = httpx.Client(transport=KeepAliveTransport())    # doctest: +SKIP
    """

    def __init__(self, *, max_idle: int = 32, ssl_context: ssl.SSLContext | None = None) -> None:
        self.max_idle = max_idle
        self._ssl_context = ssl_context
        self._idle: defaultdict[_Key, list[socket.socket]] = defaultdict(list)
        self._lock = threading.Lock()
        self._closed = False

    # -- connections ---------------------------------------------------------------------------
    def _open(self, key: _Key, timeout: dict[str, float | None]) -> socket.socket:
        scheme, host, port = key
        try:
            sock = socket.create_connection((host, port), timeout=_seconds(timeout, "connect"))
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if scheme == "https":
                if self._ssl_context is None:
                    self._ssl_context = httpx.create_ssl_context()
                sock = self._ssl_context.wrap_socket(sock, server_hostname=host)
        except TimeoutError as exc:
            raise httpx.ConnectTimeout(f"connecting to {host}:{port}: {exc}") from exc
        except OSError as exc:
            raise httpx.ConnectError(f"connecting to {host}:{port}: {exc}") from exc
        return sock

    def _take(self, key: _Key) -> socket.socket | None:
        with self._lock:
            idle = self._idle[key]
            while idle:
                sock = idle.pop()
                # Readable while idle means the server closed it (or sent garbage).
                if not select.select([sock], [], [], 0)[0]:
                    return sock
                sock.close()
        return None

    def _give_back(self, key: _Key, sock: socket.socket) -> None:
        with self._lock:
            idle = self._idle[key]
            if self._closed or len(idle) >= self.max_idle:
                sock.close()
            else:
                idle.append(sock)

    # -- requests ----------------------------------------------------------------------------
    def handle_request(self, request: httpx.Request) -> httpx.Response:
        return self.start(request).finish()

    def start(self, request: httpx.Request) -> Exchange:
        """Sends ``request`` now; :meth:`Exchange.finish` reads the answer later.

        Each started exchange holds its own connection until it is finished, so several can
        be outstanding at once (a step, a session being opened, one being closed).
        """
        url = request.url
        port = url.port or (443 if url.scheme == "https" else 80)
        key: _Key = (url.scheme, url.host, port)
        timeout: dict[str, float | None] = request.extensions.get("timeout", {})
        sock = self._take(key) or self._open(key, timeout)
        body = request.read()
        head = b"".join(k + b": " + v + b"\r\n" for k, v in request.headers.raw)
        message = b"%s %s HTTP/1.1\r\n%s\r\n%s" % (
            request.method.encode("ascii"),
            url.raw_path,
            head,
            body,
        )
        try:
            sock.settimeout(_seconds(timeout, "write"))
            sock.sendall(message)
        except TimeoutError as exc:
            sock.close()
            raise httpx.WriteTimeout(str(exc), request=request) from exc
        except OSError as exc:
            sock.close()
            raise httpx.WriteError(str(exc), request=request) from exc
        return Exchange(self, key, sock, request, _seconds(timeout, "read"))

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for idle in self._idle.values():
                for sock in idle:
                    sock.close()
            self._idle.clear()


class Exchange:
    """A request on the wire whose answer has not been read yet (from
    :meth:`KeepAliveTransport.start`)."""

    def __init__(
        self,
        transport: KeepAliveTransport,
        key: _Key,
        sock: socket.socket,
        request: httpx.Request,
        read_timeout: float | None,
    ) -> None:
        self._transport = transport
        self._key = key
        self._sock: socket.socket | None = sock
        self.request = request
        self._read_timeout = read_timeout

    def ready(self) -> bool:
        """Whether (the start of) the answer has arrived, so :meth:`finish` will not wait."""
        return self._sock is None or bool(select.select([self._sock], [], [], 0)[0])

    def finish(self) -> httpx.Response:
        """Reads the answer (waiting for it if need be) and frees the connection."""
        sock, request = self._sock, self.request
        if sock is None:
            raise RuntimeError("this exchange is already finished")
        self._sock = None
        try:
            sock.settimeout(self._read_timeout)
            response = http.client.HTTPResponse(sock, method=request.method)
            response.begin()
            content = response.read()
        except TimeoutError as exc:
            sock.close()
            raise httpx.ReadTimeout(str(exc), request=request) from exc
        except (http.client.HTTPException, ConnectionError) as exc:
            sock.close()
            raise httpx.RemoteProtocolError(
                f"{type(exc).__name__}: {exc}", request=request
            ) from exc
        except OSError as exc:
            sock.close()
            raise httpx.ReadError(str(exc), request=request) from exc
        if response.will_close:
            sock.close()
        else:
            self._transport._give_back(self._key, sock)
        extensions: dict[str, Any] = {
            "http_version": b"HTTP/1.1",
            "reason_phrase": response.reason.encode("latin-1", "replace"),
        }
        return httpx.Response(
            response.status,
            headers=response.getheaders(),
            stream=httpx.ByteStream(content),
            extensions=extensions,
            request=request,
        )
