"""What the server keeps per session: :class:`SessionRecord` and its packed byte form.

A record is the streaming state (h, c, prev: 2H + 1 float32, 20 bytes for H = 2), the next
step index ``t``, the running return, timestamps, and enough about the last request to
answer its retry with the very same bytes: the start index, a digest of its observations,
and its answer (rewards and hidden, packed float32, and for an ensemble's session the
members' reward std of each step: ``answer_std``). A retry is recognised by index *and*
observations, so a different observation at an index already taken is a conflict, not
a replay.

:func:`pack` / :func:`unpack` give the compact binary form the Redis store keeps (about
110 bytes for a one-step session on a 2-d hidden state); the in-memory store keeps the
record object itself.

:func:`footprint` is what a session counts against the stores' byte budget
(``SPECTATOR_MAX_SESSION_BYTES``): its packed size (:func:`packed_size`), its recorded
observations and :data:`SESSION_OVERHEAD_BYTES`, the same in both stores.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DIGEST_BYTES",
    "SESSION_OVERHEAD_BYTES",
    "SessionRecord",
    "StepAnswer",
    "digest",
    "footprint",
    "pack",
    "pack_answer",
    "pack_state",
    "packed_size",
    "row_digests",
    "unpack",
    "unpack_answer",
    "unpack_state",
]

F32 = NDArray[np.float32]

# format, flags, H, name length, version, t, last_t, last_n, created, expires, total, digest
_HEADER = struct.Struct("<BBHHIqqIddd8s")
_FORMAT = 1
_RECORD_FLAG = 1
#: The stored answer carries a reward std per step (an ensemble's session); a record
#: packed before the flag existed has it clear, and reads as before.
_STD_FLAG = 2

#: What a session holds beyond its packed record and its recorded observations, as the byte
#: budget counts it: the store's bookkeeping (in memory, the record's Python objects and its
#: dict entries; in Redis, its keys, hash fields and sorted-set entries, the budget's own
#: included). Set so that an idle session counts at least what it measures in either store
#: (about 460–570 bytes in memory, 740 in Redis: ``python -m benchmarks.session_memory``,
#: docs/benchmarks.md).
SESSION_OVERHEAD_BYTES = 650


@dataclass(slots=True)
class SessionRecord:
    """One session. ``state`` and ``last_answer`` are packed float32 (see the pack helpers);
    ``answer_std``: ``last_answer`` holds the members' reward std of each step too."""

    session_id: str
    model: str
    version: int
    hidden_size: int
    t: int
    state: bytes
    total: float
    created_at: float
    expires_at: float
    record: bool = False
    last_t: int = -1
    last_digest: bytes = b""
    last_answer: bytes = b""
    answer_std: bool = False

    @property
    def ref(self) -> str:
        return f"{self.model}@{self.version}"

    def arrays(self) -> tuple[F32, F32, F32]:
        """h (1, H), c (1, H), prev (1,)."""
        return unpack_state(self.state, self.hidden_size)

    def hidden(self) -> F32:
        """The current h, (H,)."""
        return np.frombuffer(self.state, np.float32, self.hidden_size)

    def cell(self) -> F32:
        """The current LSTM cell state c, (H,)."""
        hs = self.hidden_size
        return np.frombuffer(self.state, np.float32, hs, offset=4 * hs)


@dataclass(slots=True)
class StepAnswer:
    """What a steps request answers: rewards (n,), hidden (n, H) after each step, the cell
    state c (H,) after the last step, the next ``t``, and for an ensemble's session the
    members' std of each reward (n,) (None for a single model)."""

    rewards: F32
    hidden: F32
    cell: F32
    t: int
    replayed: bool = False
    reward_std: F32 | None = None


def pack_state(h: F32, c: F32, prev: F32) -> bytes:
    """One session's (h (H,), c (H,), prev ()) → 4 (2H + 1) bytes."""
    return b"".join(
        (
            np.asarray(h, np.float32).tobytes(),
            np.asarray(c, np.float32).tobytes(),
            np.asarray(prev, np.float32).tobytes(),
        )
    )


def unpack_state(state: bytes, hidden_size: int) -> tuple[F32, F32, F32]:
    flat = np.frombuffer(state, np.float32)
    hs = hidden_size
    return flat[None, :hs], flat[None, hs : 2 * hs], flat[2 * hs :]


def pack_answer(rewards: F32, hidden: F32, reward_std: F32 | None = None) -> bytes:
    """rewards (n,), hidden (n, H) and, for an ensemble, reward_std (n,) → bytes."""
    packed = np.asarray(rewards, np.float32).tobytes() + np.asarray(hidden, np.float32).tobytes()
    if reward_std is None:
        return packed
    return packed + np.asarray(reward_std, np.float32).tobytes()


def unpack_answer(
    answer: bytes, hidden_size: int, with_std: bool = False
) -> tuple[F32, F32, F32 | None]:
    """:func:`pack_answer`'s bytes → rewards (n,), hidden (n, H), reward_std (n,) or None."""
    flat = np.frombuffer(answer, np.float32)
    n = flat.size // (1 + hidden_size + int(with_std))
    hidden = flat[n : n * (1 + hidden_size)].reshape(n, hidden_size)
    return flat[:n], hidden, flat[n * (1 + hidden_size) :] if with_std else None


#: Bytes of a digest; observations of exactly this many bytes are their own digest.
DIGEST_BYTES = 8


def digest(x: F32) -> bytes:
    """8-byte digest of a request's observations (n, D) as float32; -0.0 counts as 0.0
    (they are the same number to the model, so a retry may send either). Observations of
    exactly 8 bytes (one row of a 2-d task, the common step) are their own digest: exact,
    and a hash call less on every step; any other size is hashed (BLAKE2b). A session's
    requests of one size all take the same rule, so a retry is recognised as before."""
    # Adding +0.0 turns -0.0 into 0.0 and leaves every other float32 as it is.
    return row_digests((x + np.float32(0.0)).tobytes(), 1)[0]


def row_digests(rows: bytes, n: int) -> list[bytes]:
    """:func:`digest` of each of the ``n`` equal-width rows packed in ``rows`` (float32,
    -0.0 already made 0.0): what ``POST /v1/steps`` keeps for each item's one-row step."""
    width = len(rows) // n if n else 0
    if not width:  # no observations: each the digest of nothing
        return [hashlib.blake2b(b"", digest_size=DIGEST_BYTES).digest()] * n
    if width == DIGEST_BYTES:
        return [rows[k : k + width] for k in range(0, n * width, width)]
    blake2b = hashlib.blake2b
    return [
        blake2b(rows[k : k + width], digest_size=DIGEST_BYTES).digest()
        for k in range(0, n * width, width)
    ]


def packed_size(rec: SessionRecord) -> int:
    """``len(pack(rec))``, without packing: header, model name, state and last answer."""
    return _HEADER.size + len(rec.model.encode()) + len(rec.state) + len(rec.last_answer)


def footprint(rec: SessionRecord, recorded: int = 0) -> int:
    """The bytes a session counts against the byte budget: ``rec`` packed, ``recorded`` bytes
    of recorded observations, and :data:`SESSION_OVERHEAD_BYTES`. The stored answer (the last
    request's rewards and hidden states, kept for retries) is in the record, so a session
    that steps 1,024 observations a request counts 4 · 1,024 · (1 + H) bytes for it
    (4 · 1,024 · (2 + H) for an ensemble's, whose answer holds each reward's std too)."""
    return SESSION_OVERHEAD_BYTES + packed_size(rec) + recorded


def pack(rec: SessionRecord) -> bytes:
    name = rec.model.encode()
    hs = rec.hidden_size
    row = 4 * (1 + hs + int(rec.answer_std))
    last_n = len(rec.last_answer) // row if rec.last_answer else 0
    header = _HEADER.pack(
        _FORMAT,
        (_RECORD_FLAG if rec.record else 0) | (_STD_FLAG if rec.answer_std else 0),
        hs,
        len(name),
        rec.version,
        rec.t,
        rec.last_t,
        last_n,
        rec.created_at,
        rec.expires_at,
        rec.total,
        rec.last_digest.ljust(8, b"\0"),
    )
    return b"".join((header, name, rec.state, rec.last_answer))


def unpack(session_id: str, blob: bytes) -> SessionRecord:
    (fmt, flags, hs, name_len, version, t, last_t, last_n, created, expires, total, dig) = (
        _HEADER.unpack_from(blob)
    )
    if fmt != _FORMAT:
        raise ValueError(f"session {session_id}: unknown record format {fmt}")
    at = _HEADER.size
    model = blob[at : at + name_len].decode()
    at += name_len
    state_len = 4 * (2 * hs + 1)
    state = blob[at : at + state_len]
    at += state_len
    answer_std = bool(flags & _STD_FLAG)
    answer = blob[at : at + 4 * last_n * (1 + hs + int(answer_std))]
    return SessionRecord(
        session_id=session_id,
        model=model,
        version=version,
        hidden_size=hs,
        t=t,
        state=state,
        total=total,
        created_at=created,
        expires_at=expires,
        record=bool(flags & _RECORD_FLAG),
        last_t=last_t,
        last_digest=dig if last_t >= 0 else b"",
        last_answer=answer,
        answer_std=answer_std,
    )
