"""Prometheus metrics of one server process (a registry per app, so tests can build several).

With ``--workers N`` each uvicorn process exposes its own figures on ``/metrics``; scrape each
replica (they are labelled by the scraper's target).
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

_LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.request_seconds = Histogram(
            "tpvp_http_request_duration_seconds", "HTTP request latency by route template.",
            ["method", "route", "status"], buckets=_LATENCY_BUCKETS, registry=self.registry)
        self.stage_seconds = Histogram(
            "tpvp_plan_stage_duration_seconds", "Duration of each planning stage (registration, inflation, "
            "visibility, setcover, path).", ["stage"], buckets=_LATENCY_BUCKETS, registry=self.registry)
        self.solver_status = Counter(
            "tpvp_setcover_solver_status_total", "Set-cover solver outcomes.", ["status"], registry=self.registry)
        self.queue_depth = Gauge(
            "tpvp_compute_queue_depth", "Planning tasks admitted and not finished (running + waiting).",
            registry=self.registry)
        self.rejected = Counter(
            "tpvp_compute_rejected_total", "Planning requests refused with 503 because the queue was full.",
            registry=self.registry)

    def observe_stages(self, stage_seconds: dict[str, float]) -> None:
        for stage, seconds in stage_seconds.items():
            self.stage_seconds.labels(stage=stage).observe(float(seconds))

    def render(self) -> bytes:
        return generate_latest(self.registry)
