"""When and how long the client waits before resending a request: :class:`RetryPolicy`.

Resending is safe for every call the client makes on a session: a step request carries its
step index ``t``, and the server answers a repeat of the last request with the same answer
without advancing (docs/guide/service.md, ``POST /v1/sessions/{id}/steps``), so a retry after a
lost answer never advances the hidden state twice. Labels carry an ``episode_id`` (the
client makes one up when none is given), which makes them idempotent too. Only
``POST /v1/sessions`` is not: a retry after a lost answer may leave an unused session
behind, which the server expires after its TTL.

What is retried: :class:`~spectator.client.errors.TransportError` (refused, reset, timed out),
:class:`~spectator.client.errors.ServiceUnavailable` (503) and 502/504 from a proxy, and
:class:`~spectator.client.errors.RateLimited` (429) when its ``Retry-After`` is at most
``max_retry_after_s``. Nothing else: a 4xx will not succeed by being resent, and a 500 is a
bug to report.

Example:
    >>> policy = RetryPolicy(retries=5, backoff_s=0.1, max_backoff_s=1.0, jitter=False)
    >>> [policy.delay(attempt, None) for attempt in range(5)]
    [0.1, 0.2, 0.4, 0.8, 1.0]
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from spectator.client.errors import (
    RateLimited,
    ServerError,
    ServiceUnavailable,
    SpectatorError,
    TransportError,
)

__all__ = ["RetryPolicy"]


@dataclass(frozen=True)
class RetryPolicy:
    """How many times to resend a failed request, and how long to wait in between.

    Args:
        retries: resends after the first attempt (0 turns retrying off).
        backoff_s: the first wait; each further wait doubles, up to ``max_backoff_s``.
        max_backoff_s: the longest wait between two attempts.
        max_retry_after_s: a 429/503 whose ``Retry-After`` is longer than this is raised at
            once instead of waited for.
        jitter: wait a random 50–100 % of each delay, so many clients do not retry in step.
    """

    retries: int = 3
    backoff_s: float = 0.05
    max_backoff_s: float = 2.0
    max_retry_after_s: float = 10.0
    jitter: bool = True

    def __post_init__(self) -> None:
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        if self.backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError("backoff_s and max_backoff_s must be >= 0")

    def should_retry(self, error: SpectatorError, attempt: int) -> bool:
        """Whether to resend after ``error`` on attempt ``attempt`` (0 = the first try)."""
        if attempt >= self.retries:
            return False
        if isinstance(error, TransportError):
            return True
        if isinstance(error, RateLimited | ServiceUnavailable):
            wait = error.retry_after
            return wait is None or wait <= self.max_retry_after_s
        return isinstance(error, ServerError) and error.status in (502, 504)

    def delay(self, attempt: int, error: SpectatorError | None) -> float:
        """Seconds to wait before the resend that follows attempt ``attempt``."""
        wait = min(self.max_backoff_s, self.backoff_s * 2.0**attempt)
        if self.jitter:
            wait *= random.uniform(0.5, 1.0)
        if isinstance(error, RateLimited | ServiceUnavailable) and error.retry_after is not None:
            wait = max(wait, min(error.retry_after, self.max_retry_after_s))
        return wait

    @classmethod
    def coerce(cls, retries: int | RetryPolicy) -> RetryPolicy:
        """An int is a count of retries with the default backoff."""
        return retries if isinstance(retries, RetryPolicy) else cls(retries=retries)
