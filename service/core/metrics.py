"""Prometheus metrics of one app instance (own registry, so several apps can live in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

#: request latency buckets (s): descriptor searches take milliseconds, uploads of large windows seconds.
LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
#: job run-time buckets (s): a CPU GSPR describe is 10-60 s (400 fit iterations), a GPU one about a second.
JOB_BUCKETS = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 60.0, 120.0, 300.0)


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("gspr_http_requests", "HTTP requests", ["method", "route", "status"], registry=r)
        self.latency = Histogram(
            "gspr_http_request_seconds", "HTTP request latency", ["method", "route"], buckets=LATENCY_BUCKETS, registry=r
        )
        self.jobs_finished = Counter("gspr_jobs_finished", "Jobs finished", ["kind", "status"], registry=r)
        self.job_seconds = Histogram("gspr_job_seconds", "Executor time per job", ["kind"], buckets=JOB_BUCKETS, registry=r)
        self.workers_lost = Counter("gspr_workers_lost", "Job attempts whose worker died", registry=r)
        self.jobs_in_flight = Gauge("gspr_jobs_in_flight", "Jobs submitted to the executor", registry=r)
        self.jobs_by_status = Gauge("gspr_jobs", "Jobs in the table by status", ["status"], registry=r)
        self.index_vectors = Gauge("gspr_index_vectors", "Searchable places per map", ["map"], registry=r)
