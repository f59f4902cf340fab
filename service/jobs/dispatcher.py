"""The dispatcher: one thread per API process that moves jobs from the table to the executor and back.

Each tick it (1) writes progress reported by workers, (2) stores finished results, (3) renews the leases of
jobs still running, (4) leases new work up to the executor's capacity. A worker that dies stops being
renewed, so its lease expires and any dispatcher leases the job again; a result is stored once
(``jobs.complete_job`` is a compare-and-swap and places are unique per window).
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from gspr_service.core.config import Settings
from gspr_service.core.metrics import ServiceMetrics
from gspr_service.jobs.executors import Executor, is_worker_lost
from gspr_service.jobs.work import (
    JobFailed,
    JobLimits,
    PipelineSpec,
    WindowSource,
    WorkFn,
    WorkItem,
    WorkOutput,
    describe_window,
)
from gspr_service.store import jobs as jobq
from gspr_service.store.db import reclaim_space
from gspr_service.store.indexes import DATABASE_ROLE, MapIndexes
from gspr_service.store.models import Job, Map, Traversal, WindowBlob
from gspr_service.jobs.verification import verify_hits
from gspr_service.store.places import NewPlace, insert_place_once
from gspr_service.store.search import top_k
from gspr_service.store.vectors import descriptor_from_bytes, l2_normalised, pose_from_list

log = logging.getLogger(__name__)

@dataclass
class InFlight:
    lease: jobq.Lease
    kind: str
    started: float
    expires_at: float


@dataclass
class Dispatcher:
    sessions: sessionmaker[Session]
    executor: Executor
    indexes: MapIndexes
    settings: Settings
    work: WorkFn = describe_window
    metrics: ServiceMetrics | None = None
    _inflight: dict[Future, InFlight] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    last_tick: float = 0.0
    last_vacuum: float = 0.0

    # ------------------------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self.last_tick = time.time()
        self._thread = threading.Thread(target=self._loop, name="gspr-dispatcher", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - a database hiccup must not end the dispatcher; retry next tick
                log.exception("dispatcher tick failed")
            self._stop.wait(self.settings.poll_seconds)

    def tick(self) -> None:
        self._write_progress()
        self._collect()
        self._renew()
        self._lease()
        self._vacuum()
        self.last_tick = time.time()
        if self.metrics:
            self.metrics.jobs_in_flight.set(len(self._inflight))

    # ------------------------------------------------------------------------------------ steps

    def _write_progress(self) -> None:
        latest: dict[tuple[str, str], tuple[float, str]] = {}
        for job_id, token, fraction, stage in self.executor.drain_progress():
            latest[(job_id, token)] = (fraction, stage)
        if not latest:
            return
        with self.sessions() as s:
            for (job_id, token), (fraction, stage) in latest.items():
                jobq.record_progress(s, job_id, token, fraction, stage)
            s.commit()

    def _collect(self) -> None:
        for fut in [f for f in self._inflight if f.done()]:
            run = self._inflight.pop(fut)
            exc = fut.exception()
            if self.metrics:
                self.metrics.job_seconds.labels(run.kind).observe(time.time() - run.started)
            if exc is None:
                self._store_result(run.lease, fut.result())
            elif is_worker_lost(exc):
                # Not renewed from now on: the lease expires and the job is leased again.
                log.warning("job %s attempt %d lost its worker: %s", run.lease.job_id, run.lease.attempt, exc)
                if self.metrics:
                    self.metrics.workers_lost.inc()
            else:  # the job's own fault (its window, a limit): it fails with the reason, the pool carries on
                message = exc.message if isinstance(exc, JobFailed) else f"{type(exc).__name__}: {exc}"
                log.info("job %s failed: %s", run.lease.job_id, message[:500])
                with self.sessions() as s:
                    if jobq.fail_job(s, run.lease, message):
                        if run.kind == jobq.QUERY:  # a failed query's window is not needed either
                            jobq.delete_query_blob(s, run.lease.job_id)
                        if self.metrics:
                            self.metrics.jobs_finished.labels(run.kind, jobq.FAILED).inc()
                    s.commit()

    def _vacuum(self) -> None:
        """Now and then, give the pages of deleted rows (answered queries' windows) back to the file system."""
        now = time.time()
        if now - self.last_vacuum < self.settings.vacuum_interval_seconds:
            return
        self.last_vacuum = now
        with self.sessions() as s:
            engine = s.get_bind()
        reclaim_space(engine)

    def _renew(self) -> None:
        now = time.time()
        due = [r for r in self._inflight.values() if r.expires_at - now < self.settings.lease_seconds / 2]
        if not due:
            return
        with self.sessions() as s:
            for run in due:
                jobq.renew_lease(s, run.lease, self.settings.lease_seconds, now)
                run.expires_at = now + self.settings.lease_seconds
            s.commit()

    def _lease(self) -> None:
        free = self.executor.capacity - len(self._inflight)
        if free <= 0:
            return
        with self.sessions() as s:
            leases = jobq.lease_jobs(s, free, self.settings.lease_seconds)
            items = []
            for lease in leases:
                job = s.get(Job, lease.job_id)
                if job is not None:
                    items.append((lease, job.kind, WorkItem(job.id, lease.token, lease.attempt, self._source(s, job),
                                                            self._pipeline(), self._limits())))
            s.commit()  # release the database before handing windows to the executor
        for lease, kind, item in items:
            fut = self.executor.submit(self.work, item)
            self._inflight[fut] = InFlight(lease, kind, time.time(), lease.expires_at)

    def _limits(self) -> JobLimits:
        st = self.settings
        return JobLimits(st.job_time_limit_seconds or None, st.max_job_points, st.max_job_gaussians)

    def _pipeline(self) -> PipelineSpec:
        model = self.settings.model_path
        return PipelineSpec(self.settings.pipeline_preset, None if model is None else str(model))

    @staticmethod
    def _source(s: Session, job: Job) -> WindowSource:
        if job.blob_id is not None:
            blob = s.get(WindowBlob, job.blob_id)
            if blob is not None:
                return WindowSource(data=blob.data, format=blob.format)  # type: ignore[arg-type]
        src = job.params.get("source") or {}
        return WindowSource(
            dataset_path=src.get("path"), traversal=src.get("traversal"), centre=src.get("centre"),
            size=int(src.get("size", 3)),
        )

    # ------------------------------------------------------------------------------------ results

    def _store_result(self, lease: jobq.Lease, out: WorkOutput) -> None:
        added: tuple[int, int, int, np.ndarray] | None = None
        with self.sessions() as s:
            job = s.get(Job, lease.job_id)
            if job is None:
                return  # deleted (with its map or traversal) while it ran
            m = s.get(Map, job.map_id)
            descriptor = l2_normalised(out.descriptor)
            if m is None:
                return
            if descriptor is None or descriptor.shape != (m.descriptor_dim,):
                jobq.fail_job(s, lease, f"pipeline returned a descriptor of shape {np.shape(out.descriptor)}, "
                                        f"map {m.name!r} stores ({m.descriptor_dim},) unit vectors")
                s.commit()
                return
            info = {"timings": out.timings, "n_gaussians": out.n_gaussians, "attempt": lease.attempt}
            if job.kind == jobq.QUERY:
                k = int(job.params.get("k", self.settings.default_k))
                hits = top_k(s, self.indexes, m, descriptor[None], k)[0]
                places, verdict = [h.as_dict() for h in hits], {}
                if self.settings.verify_k > 0 and places:
                    started = time.perf_counter()
                    places, match, reason = verify_hits(s, m.id, places, out.geometry, out.geometry_error,
                                                        self.settings.verify_k, descriptor,
                                                        self.settings.verify_neighbours)
                    verdict = {"match": match, "match_reason": reason}
                    info["timings"] = {**info["timings"], "verify": time.perf_counter() - started}
                won = jobq.complete_job(s, job.id, {**info, "descriptor": descriptor.tolist(),
                                                    "places": places, **verdict})
                if won:
                    # a query's window is not needed once answered (traversal windows are kept: a new
                    # model can describe the map again from them)
                    jobq.delete_query_blob(s, job.id)
            else:
                won = jobq.complete_job(s, job.id, info)
                if won:
                    t = s.get(Traversal, job.traversal_id)
                    p = job.params
                    place, created = insert_place_once(
                        s, m, t,
                        NewPlace(job.window_index, p.get("window_id"), p["timestamp"], pose_from_list(p["pose"]), descriptor,
                                 out.geometry),
                    )
                    job.result = {**info, "place_id": place.id}
                    if created and t.role == DATABASE_ROLE:
                        added = (m.id, m.descriptor_dim, place.id, descriptor_from_bytes(place.descriptor))
            s.commit()
        if won and self.metrics:
            self.metrics.jobs_finished.labels(job.kind, jobq.SUCCEEDED).inc()
        if added is not None:
            map_id, dim, place_id, vec = added
            self.indexes.add(map_id, dim, np.array([place_id]), vec[None])
