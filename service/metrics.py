"""Prometheus metrics: :class:`Metrics`, one registry per app (so tests can build many apps).

Exposed at ``GET /metrics`` in the text format. With several workers each process answers
for itself, except ``spectator_sessions_active``, which is read from the session store at
scrape time and so is the same on every worker of a shared (Redis) store.

=========================================  =========  =====================================
name                                       type       labels
=========================================  =========  =====================================
spectator_http_request_duration_seconds    histogram  method, route, status
spectator_sessions_active                  gauge
spectator_session_bytes                    gauge      (the byte budget's count, read at scrape time)
spectator_sessions_created_total           counter    model
spectator_sessions_closed_total            counter    reason (deleted, expired)
spectator_steps_total                      counter    model
spectator_step_replays_total               counter    (retries answered from the record)
spectator_batch_size                       histogram  kind (vector, microbatch)
spectator_errors_total                     counter    type (problem slug)
spectator_models_loaded                    gauge
=========================================  =========  =====================================
"""

from __future__ import annotations

from typing import Any

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "Metrics"]

# Loopback requests take 0.3–2 ms; the buckets resolve that range and the slow tail.
_LATENCY_BUCKETS = (
    0.0002,
    0.0005,
    0.001,
    0.002,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
)
_BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)


class Metrics:
    """The service's metrics in their own :class:`CollectorRegistry`."""

    def __init__(self) -> None:
        # The *_created series double the output and no dashboard here reads them.
        disable_created_metrics()  # type: ignore[no-untyped-call]
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.latency = Histogram(
            "spectator_http_request_duration_seconds",
            "Time from request to response, by route template.",
            ("method", "route", "status"),
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.sessions_active = Gauge(
            "spectator_sessions_active", "Live sessions in the session store.", registry=r
        )
        self.session_bytes = Gauge(
            "spectator_session_bytes",
            "Bytes the sessions hold, as SPECTATOR_MAX_SESSION_BYTES counts them (at each sweep).",
            registry=r,
        )
        self.sessions_created = Counter(
            "spectator_sessions_created", "Sessions created.", ("model",), registry=r
        )
        self.sessions_closed = Counter(
            "spectator_sessions_closed", "Sessions ended.", ("reason",), registry=r
        )
        self.steps = Counter(
            "spectator_steps", "Environment steps rewarded (streamed).", ("model",), registry=r
        )
        self.replays = Counter(
            "spectator_step_replays",
            "Retried step requests answered from the stored answer.",
            registry=r,
        )
        self.batch_size = Histogram(
            "spectator_batch_size",
            "Sessions stepped in one model call.",
            ("kind",),
            buckets=_BATCH_BUCKETS,
            registry=r,
        )
        self.errors = Counter(
            "spectator_errors", "Problem responses, by problem type.", ("type",), registry=r
        )
        self.models_loaded = Gauge(
            "spectator_models_loaded", "Model versions listed by the registry.", registry=r
        )

        self._children: dict[tuple[object, ...], Any] = {}

    def child(self, metric: Counter | Histogram, *labels: str) -> Any:
        """``metric.labels(*labels)``, cached: the lookup costs microseconds a request."""
        key = (id(metric), *labels)
        found = self._children.get(key)
        if found is None:
            found = self._children[key] = metric.labels(*labels)
        return found

    def render(self) -> bytes:
        return generate_latest(self.registry)
