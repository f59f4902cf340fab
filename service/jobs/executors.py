"""Executors run ``work.run_item`` somewhere else and hand back a Future; they hold no job state.

- ``LocalPoolExecutor``: a ``ProcessPoolExecutor`` with the spawn start method (no forked threads or
  database connections). A worker killed by the OS breaks the pool; the pool is rebuilt on the next submit.
- ``RayExecutor``: one Ray task per job with Ray's own retries off (``max_retries=0``): the job table, not
  Ray, decides what runs again.

Progress travels over a queue (a multiprocessing manager queue, or a Ray queue actor) that the dispatcher
drains; both survive a killed worker.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.managers import SyncManager
from typing import Any, Protocol

from gspr_service.core.config import Settings
from gspr_service.jobs.work import ProgressSink, WorkFn, WorkItem, WorkOutput, run_item

log = logging.getLogger(__name__)

ProgressEvent = tuple[str, str, float, str]  # job id, lease token, fraction, stage

#: progress events taken from the queue per dispatcher tick at most.
MAX_PROGRESS_DRAIN = 10_000


class Executor(Protocol):
    name: str
    capacity: int

    def submit(self, fn: WorkFn, item: WorkItem) -> Future[WorkOutput]: ...

    def drain_progress(self) -> list[ProgressEvent]: ...

    def healthy(self) -> bool: ...

    def shutdown(self) -> None: ...


def is_worker_lost(exc: BaseException) -> bool:
    """True when the job failed because its worker died, not because the work raised."""
    if isinstance(exc, BrokenProcessPool):
        return True
    name = type(exc).__name__
    return name in {"WorkerCrashedError", "NodeDiedError", "ObjectLostError", "OwnerDiedError", "RayActorError",
                    "LocalRayletDiedError", "TaskUnschedulableError"}


# ------------------------------------------------------------------------------------------- local pool

_worker_sink: ProgressSink | None = None

#: how often a pool process checks that the server that started it is still alive.
PARENT_POLL_SECONDS = 1.0


def die_with_parent(parent_pid: int) -> None:
    """End this process when the server process ``parent_pid`` dies (kill -9 included), so that no worker or
    manager is left running, reparented to init. Linux: the kernel's parent-death signal (prctl
    PR_SET_PDEATHSIG), armed only after checking that the parent still lives; everywhere: a watchdog thread."""
    import os
    import signal
    import sys

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_SECONDS)
        os._exit(1)

    threading.Thread(target=watch, name="gspr-parent-watchdog", daemon=True).start()


def _init_worker(sink: ProgressSink, parent_pid: int) -> None:
    global _worker_sink
    die_with_parent(parent_pid)
    _worker_sink = sink


def _run_in_pool(fn: WorkFn, item: WorkItem) -> WorkOutput:
    return run_item(fn, item, _worker_sink)


class LocalPoolExecutor:
    name = "local"

    def __init__(self, workers: int):
        self.capacity = workers
        self._ctx = multiprocessing.get_context("spawn")
        self._manager = SyncManager(ctx=self._ctx)
        self._manager.start(die_with_parent, (os.getpid(),))
        self._progress = self._manager.Queue()
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.capacity, mp_context=self._ctx, initializer=_init_worker,
            initargs=(self._progress, os.getpid())
        )

    def submit(self, fn: WorkFn, item: WorkItem) -> Future[WorkOutput]:
        with self._lock:
            if self._closed:
                raise RuntimeError("executor is shut down")
            if self._pool is None:
                self._pool = self._new_pool()
            try:
                return self._pool.submit(_run_in_pool, fn, item)
            except BrokenProcessPool:
                log.warning("process pool broken (a worker died); starting a new one")
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                return self._pool.submit(_run_in_pool, fn, item)

    def worker_pids(self) -> list[int]:
        """PIDs of the pool's live worker processes (for operators and tests)."""
        with self._lock:
            procs: dict[int, Any] = getattr(self._pool, "_processes", None) or {}
            return [p.pid for p in procs.values() if p.is_alive()]

    def drain_progress(self) -> list[ProgressEvent]:
        events: list[ProgressEvent] = []
        try:
            while len(events) < MAX_PROGRESS_DRAIN:
                events.append(self._progress.get_nowait())
        except (queue.Empty, EOFError, OSError):
            pass
        return events

    def healthy(self) -> bool:
        return not self._closed

    def shutdown(self) -> None:
        with self._lock:
            self._closed = True
            if self._pool is not None:
                # terminate running work first (shutdown() forgets the processes; Python 3.11 has no
                # terminate_workers), so that interpreter exit does not wait for a long job
                for p in list((getattr(self._pool, "_processes", None) or {}).values()):
                    p.terminate()
                self._pool.shutdown(wait=False, cancel_futures=True)
        self._manager.shutdown()


# ------------------------------------------------------------------------------------------------ Ray


class RayExecutor:
    name = "ray"

    def __init__(self, workers: int, address: str | None):
        import ray
        from ray.util.queue import Queue

        self._ray = ray
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            # address None starts a local Ray; "auto" or ray://host:port joins a cluster.
            ray.init(address=address, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
        self.capacity = workers
        self._progress = Queue()
        self._remote = ray.remote(max_retries=0)(run_item)

    def submit(self, fn: WorkFn, item: WorkItem) -> Future[WorkOutput]:
        return self._remote.remote(fn, item, self._progress).future()

    def drain_progress(self) -> list[ProgressEvent]:
        try:
            n = min(self._progress.qsize(), MAX_PROGRESS_DRAIN)
            return list(self._progress.get_nowait_batch(n)) if n else []
        except Exception:  # noqa: BLE001 - the queue actor may be restarting; progress is advisory
            return []

    def healthy(self) -> bool:
        return self._ray.is_initialized()

    def shutdown(self) -> None:
        self._progress.shutdown()
        if self._owns_ray:
            self._ray.shutdown()


def make_executor(settings: Settings) -> Executor:
    if settings.executor == "ray":
        return RayExecutor(settings.workers, settings.ray_address)
    return LocalPoolExecutor(settings.workers)
