"""A trajectory's bytes in the label database, and a label's content digest.

Observations are stored as T·D float32, little-endian, row-major (4·T·D bytes):
:func:`encode_observations` and :func:`decode_observations`. :func:`content_digest` is the
sha256 of what makes two submissions the same label (model, source, T, D, return,
observations); the service stores it with each row, so a retry is recognised by it and a
reader can verify every row it reads. :func:`episode_digest` is the same for a stored
episode (task, T, D, observations), :func:`preference_digest` for a pairwise preference
(task, the two episode ids, the answer, source).
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "content_digest",
    "decode_observations",
    "encode_observations",
    "episode_digest",
    "preference_digest",
]

_DIGEST_PREFIX = b"spectator-label-v1\0"
_DIGEST_HEADER = struct.Struct("<IId")  # T, D, return


def content_digest(model: str, source: str, ret: float, observations: NDArray[np.float32]) -> str:
    """sha256 (hex) of what makes two submissions the same label."""
    x = np.ascontiguousarray(observations, dtype="<f4")  # T,D
    h = hashlib.sha256(_DIGEST_PREFIX)
    h.update(model.encode() + b"\0" + source.encode() + b"\0")
    h.update(_DIGEST_HEADER.pack(x.shape[0], x.shape[1], float(ret)))
    h.update(x.tobytes())
    return h.hexdigest()


def episode_digest(task: str, observations: NDArray[np.float32]) -> str:
    """sha256 (hex) of a stored episode: its task and its observations (T, D)."""
    x = np.ascontiguousarray(observations, dtype="<f4")  # T,D
    h = hashlib.sha256(b"spectator-episode-v1\0" + task.encode() + b"\0")
    h.update(struct.pack("<II", x.shape[0], x.shape[1]))
    h.update(x.tobytes())
    return h.hexdigest()


def preference_digest(task: str, a: str, b: str, preferred: str, source: str) -> str:
    """sha256 (hex) of a pairwise preference: its task, episode ids a and b (in that order),
    the answer (``a``, ``b`` or ``tie``) and who gave it."""
    fields = (task, a, b, preferred, source)
    h = hashlib.sha256(b"spectator-preference-v1\0")
    h.update(b"".join(f.encode() + b"\0" for f in fields))
    return h.hexdigest()


def encode_observations(observations: NDArray[np.float32]) -> bytes:
    """(T, D) → 4·T·D bytes, float32 little-endian, row-major."""
    return np.ascontiguousarray(observations, dtype="<f4").tobytes()


def decode_observations(blob: bytes, steps: int, obs_dim: int) -> NDArray[np.float32]:
    """The inverse of :func:`encode_observations`; raises ``ValueError`` on a wrong size."""
    if len(blob) != 4 * steps * obs_dim:
        raise ValueError(f"{len(blob)} bytes cannot hold {steps} × {obs_dim} float32")
    return np.frombuffer(blob, "<f4").astype(np.float32).reshape(steps, obs_dim)
