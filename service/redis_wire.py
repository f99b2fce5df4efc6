""":class:`RedisWire`: the session store's scripts sent over one pipelined connection.

Every step is one Lua script call (:mod:`spectator.service.redis_store`), and through
redis-py's asyncio client one such call cost three to four times the round trip itself on
this machine (about 400 µs against 110 µs, measured under load: the pool's condition
variable, the command packing and the response machinery). :class:`RedisWire` writes the
call in RESP itself (hiredis's ``pack_command``), parses the reply with hiredis (the parser
redis-py uses), and keeps one connection per worker on which every concurrent caller's
commands are pipelined: each waits for its reply in the order the commands were sent, so no
caller waits for a connection and Redis, which runs commands one at a time anyway, sees one
stream.

Failures are the store's to map, as redis-py's were: a connection that cannot be opened
(``connect_timeout_s``), is lost, or answers nothing for ``timeout_s`` raises
:class:`WireUnavailableError` in every caller waiting on it, and the next call connects
again; an error reply raises :class:`WireReplyError` with Redis's message (``NOSCRIPT …``).
TLS (``rediss://``) is left to redis-py: :meth:`RedisWire.from_url` answers None for it.
"""

from __future__ import annotations

import asyncio
import collections
import time
from typing import Any, cast

import hiredis
from redis.asyncio.connection import ConnectionPool, SSLConnection, UnixDomainSocketConnection

__all__ = ["RedisWire", "WireReplyError", "WireUnavailableError"]

_Reply = Any
_pack_command = hiredis.pack_command


class WireUnavailableError(ConnectionError):
    """Redis could not be reached, went away, or did not answer in time."""


class WireReplyError(Exception):
    """Redis answered the command with an error (its message)."""


def _encode(args: tuple[Any, ...]) -> bytes:
    """A command in RESP: an array of bulk strings (str, bytes or int arguments). hiredis
    writes it (``pack_command``, in C: a vector step's command of a few hundred arguments
    took half the time); what it refuses is written here, which accepts a bool as an int or
    raises the TypeError that names the argument."""
    try:
        return cast(bytes, _pack_command(args))
    except TypeError:
        return _encode_in_python(args)


def _encode_in_python(args: tuple[Any, ...]) -> bytes:
    out = [b"*%d\r\n" % len(args)]
    for arg in args:
        if isinstance(arg, bytes):
            data = arg
        elif isinstance(arg, str):
            data = arg.encode()
        elif isinstance(arg, int):
            data = b"%d" % arg
        else:
            raise TypeError(f"cannot send {type(arg).__name__} to Redis: {arg!r}")
        out.append(b"$%d\r\n" % len(data))
        out.append(data)
        out.append(b"\r\n")
    return b"".join(out)


class _Connection(asyncio.Protocol):
    """One connection: commands written in order, replies matched to them in order."""

    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self.reader = hiredis.Reader()
        self.waiting: collections.deque[tuple[asyncio.Future[_Reply], float]] = collections.deque()
        self.lost: Exception | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports are no asyncio.Transport, but write and abort alike.
        self.transport = cast(asyncio.Transport, transport)

    def data_received(self, data: bytes) -> None:
        self.reader.feed(data)
        while self.waiting:
            reply = self.reader.gets()
            if reply is False:
                return
            future, _ = self.waiting.popleft()
            if future.done():  # its caller was cancelled
                continue
            if isinstance(reply, hiredis.ReplyError):
                future.set_exception(WireReplyError(str(reply)))
            else:
                future.set_result(reply)

    def connection_lost(self, exc: Exception | None) -> None:
        self.fail(WireUnavailableError(f"the connection to Redis was lost ({exc or 'closed'})"))

    def fail(self, exc: Exception) -> None:
        self.lost = exc
        while self.waiting:
            future, _ = self.waiting.popleft()
            if not future.done():
                future.set_exception(exc)
        if self.transport is not None:
            self.transport.abort()

    def send(self, command: bytes) -> asyncio.Future[_Reply]:
        assert self.transport is not None
        future: asyncio.Future[_Reply] = asyncio.get_running_loop().create_future()
        self.waiting.append((future, time.monotonic()))
        self.transport.write(command)
        return future


class RedisWire:
    """Commands to one Redis server over one pipelined connection (reopened as needed)."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 6379,
        path: str | None = None,
        db: int = 0,
        username: str | None = None,
        password: str | None = None,
        timeout_s: float = 5.0,
        connect_timeout_s: float = 2.0,
    ) -> None:
        self.host, self.port, self.path = host, port, path
        self.db, self.username, self.password = db, username, password
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self._conn: _Connection | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._opening: asyncio.Future[_Connection] | None = None
        self._watch: asyncio.TimerHandle | None = None

    @classmethod
    def from_url(
        cls, url: str, *, timeout_s: float = 5.0, connect_timeout_s: float = 2.0
    ) -> RedisWire | None:
        """The wire to the server ``url`` names (as redis-py reads it), or None for TLS."""
        pool = ConnectionPool.from_url(url)
        kwargs = pool.connection_kwargs
        if issubclass(pool.connection_class, SSLConnection):
            return None
        unix = issubclass(pool.connection_class, UnixDomainSocketConnection)
        return cls(
            host=str(kwargs.get("host", "127.0.0.1")),
            port=int(kwargs.get("port", 6379)),
            path=str(kwargs["path"]) if unix else None,
            db=int(kwargs.get("db", 0) or 0),
            username=kwargs.get("username"),
            password=kwargs.get("password"),
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
        )

    async def call(self, *args: Any) -> _Reply:
        """Sends one command and waits for its reply."""
        conn = self._conn
        if conn is None or conn.lost is not None or self._loop is not asyncio.get_running_loop():
            conn = await self._connection()
        future = conn.send(_encode(args))
        if self._watch is None:
            self._watch = asyncio.get_running_loop().call_later(self.timeout_s / 4, self._check)
        return await future

    def _check(self) -> None:
        """Every timeout_s / 4 while commands wait: a connection whose oldest command has
        waited timeout_s fails (every waiting caller gets the error, the next reconnects)."""
        self._watch = None
        conn = self._conn
        if conn is None or not conn.waiting:
            return
        if time.monotonic() - conn.waiting[0][1] > self.timeout_s:
            conn.fail(WireUnavailableError(f"Redis did not answer within {self.timeout_s:g} s"))
            return
        loop = asyncio.get_running_loop()
        self._watch = loop.call_later(self.timeout_s / 4, self._check)

    async def _connection(self) -> _Connection:
        loop = asyncio.get_running_loop()
        if self._loop is not loop:  # first use, or a new event loop (tests): start afresh
            self._loop, self._opening, self._watch = loop, None, None
            if self._conn is not None and self._conn.transport is not None:
                self._conn.transport.abort()
            self._conn = None
        if self._opening is None:
            self._opening = loop.create_future()
            opening = self._opening
            try:
                conn = await asyncio.wait_for(self._open(), self.connect_timeout_s)
            except (OSError, TimeoutError, WireReplyError) as exc:
                self._opening = None
                error = WireUnavailableError(f"cannot connect to Redis: {exc}")
                opening.set_exception(error)
                opening.exception()  # retrieved: nobody else may be waiting
                raise error from exc
            self._conn, self._opening = conn, None
            opening.set_result(conn)
            return conn
        return await asyncio.shield(self._opening)

    async def _open(self) -> _Connection:
        loop = asyncio.get_running_loop()
        conn = _Connection()
        if self.path is not None:
            await loop.create_unix_connection(lambda: conn, self.path)
        else:
            await loop.create_connection(lambda: conn, self.host, self.port)
        if self.password is not None:
            user = (self.username,) if self.username else ()
            await conn.send(_encode(("AUTH", *user, self.password)))
        if self.db:
            await conn.send(_encode(("SELECT", self.db)))
        return conn

    def close(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
            self._watch = None
        if self._conn is not None:
            self._conn.fail(WireUnavailableError("the session store was closed"))
            self._conn = None
