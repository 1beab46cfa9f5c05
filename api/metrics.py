"""Prometheus metrics of one app, on a registry of its own (so several apps in one process stay apart).

With ``bci-brake serve --workers N`` every worker process keeps its own counters; a scrape of ``/metrics``
reaches one worker. Scrape workers separately (or run one worker per port) when exact totals matter.
"""

from __future__ import annotations

import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

#: Latency buckets in seconds: sub-millisecond scoring up to slow batch requests.
LATENCY_BUCKETS = (0.0005, 0.001, 0.0015, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5)


class Metrics:
    """The counters, histogram and gauges the service exposes at ``/metrics``."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self):
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "bci_brake_requests", "HTTP requests by route template, method and status code.",
            ["route", "method", "status"], registry=self.registry,
        )
        self.latency = Histogram(
            "bci_brake_request_seconds", "HTTP request latency in seconds by route template.",
            ["route"], buckets=LATENCY_BUCKETS, registry=self.registry,
        )
        self.windows_scored = Counter(
            "bci_brake_windows_scored", "Windows scored (REST and streaming) by model name@version.",
            ["model"], registry=self.registry,
        )
        self.models_loaded = Gauge(
            "bci_brake_models_loaded", "Model bundles loaded and served.", registry=self.registry,
        )
        self.stream_connections = Gauge(
            "bci_brake_stream_connections", "Open streaming (WebSocket) connections.", registry=self.registry,
        )

    def render(self) -> bytes:
        """The Prometheus text exposition of every metric."""
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Pure ASGI middleware counting HTTP requests and timing them by route template.

    The route label is the matched route's path template (``/v1/models/{name}/score``), never the raw path, so a
    client cannot grow the label set; unmatched paths share the label ``unmatched``.
    """

    def __init__(self, app, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500  # an exception escaping the app becomes a 500 from the outer error middleware
        start = time.perf_counter()

        async def send_status(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = scope.get("route")
            label = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(label, scope["method"], str(status)).inc()
            self.metrics.latency.labels(label).observe(time.perf_counter() - start)
