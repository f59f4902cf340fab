"""What a worker process runs: load the window, describe it with the pipeline, report progress.

This module is imported in the worker (spawned pool process or Ray task), so it holds only picklable
dataclasses and functions that need nothing from the API process. Executors call ``run_item``.
"""

from __future__ import annotations

import pickle
import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Iterator, Literal, Protocol

import numpy as np

from gspr.data.errors import WindowValidationError
from gspr.data.window import SensorWindow

ProgressFn = Callable[[float, str], None]
#: progress is forwarded when it moved by at least this much or the stage changed (400 fit iterations
#: would otherwise be 400 messages per job).
PROGRESS_STEP = 0.01


@dataclass(frozen=True)
class WindowSource:
    """Where the window is: the uploaded body, or one window of a recording on the server's disk (any layout
    gspr.recording reads: gspr dataset, nuScenes, KITTI, LiDAR sequence)."""

    data: bytes | None = None
    format: Literal["msgpack", "json"] = "msgpack"
    dataset_path: str | None = None
    traversal: str | None = None
    centre: int | None = None
    size: int = 3

    def load(self) -> SensorWindow:
        if self.data is not None:
            from gspr.data.codec import decode_window

            return decode_window(self.data, self.format)
        if self.dataset_path is None or self.traversal is None or self.centre is None:
            raise ValueError("WindowSource needs either data or dataset_path, traversal and centre")
        # a recording's windows get the checks an uploaded one gets at the API (finite points, limits, the road at
        # z = 0), so that a corrupt file fails its windows by name instead of storing a wrong place
        return _recording(self.dataset_path).track(self.traversal).window_at(self.centre, self.size).validate()


@lru_cache(maxsize=8)
def _recording(path: str):
    """A worker reads many windows of one recording: parse its manifest, tables or poses once per process."""
    from gspr.recording import open_recording

    return open_recording(path)


@dataclass(frozen=True)
class PipelineSpec:
    preset: str
    model_path: str | None = None


@dataclass(frozen=True)
class JobLimits:
    """Bounds on one job's work (settings ``job_time_limit_seconds``, ``max_job_points``,
    ``max_job_gaussians``); a job past one fails with a message that says which. None: unbounded."""

    time_limit_seconds: float | None = None
    max_points: int | None = None
    max_gaussians: int | None = None


@dataclass(frozen=True)
class WorkItem:
    job_id: str
    token: str
    attempt: int
    source: WindowSource
    pipeline: PipelineSpec
    limits: JobLimits = JobLimits()


class JobFailed(Exception):
    """A job that failed for a reason of its own (its window, a limit), as plain text that always crosses the
    process boundary: a worker exception that would not unpickle in the API process would break the whole
    pool instead of failing its one job."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __reduce__(self):
        return (type(self), (self.message,))


class JobTimeLimit(JobFailed):
    def __init__(self, seconds: float):
        super().__init__(f"the job ran past its time limit of {seconds:g} s")
        self.seconds = seconds

    def __reduce__(self):
        return (JobTimeLimit, (self.seconds,))


@dataclass
class WorkOutput:
    descriptor: np.ndarray  # (dim,) float32
    timings: dict[str, float] = field(default_factory=dict)
    n_gaussians: int = 0
    #: the window's local map for verification (gspr.verify encoding); None when it could not be built
    geometry: bytes | None = None
    geometry_error: str | None = None


class WorkFn(Protocol):
    def __call__(self, item: WorkItem, report: ProgressFn) -> WorkOutput: ...


class ProgressSink(Protocol):
    def put(self, item: Any) -> None: ...


_PIPELINES: dict[PipelineSpec, Any] = {}


def describe_window(item: WorkItem, report: ProgressFn) -> WorkOutput:
    """The service's work: the window's GSPR descriptor. The pipeline is loaded once per worker process."""
    from gspr.pipeline import Pipeline

    pipeline = _PIPELINES.get(item.pipeline)
    if pipeline is None:
        report(0.0, "loading model")
        pipeline = _PIPELINES[item.pipeline] = Pipeline.load(item.pipeline.preset, item.pipeline.model_path)
    report(0.0, "reading window")
    window = item.source.load()
    points = sum(len(f.lidar) for f in window.frames)
    if item.limits.max_points is not None and points > item.limits.max_points:
        raise WindowValidationError("frames", f"the window has {points} LiDAR points, more than the job limit "
                                              f"{item.limits.max_points}")
    result = pipeline.describe(window, progress=report, max_gaussians=item.limits.max_gaussians)
    geometry, error, seconds = window_geometry(window)
    return WorkOutput(np.asarray(result.descriptor, dtype=np.float32), {**result.timings, "geometry": seconds},
                      int(result.n_gaussians), geometry, error)


def window_geometry(window: SensorWindow) -> tuple[bytes | None, str | None, float]:
    """(encoded local map, error, seconds): a window whose geometry fails still gets its descriptor."""
    import time

    from gspr.verify import encode_geometry, extract_geometry

    t = time.perf_counter()
    try:
        return encode_geometry(extract_geometry(window)), None, time.perf_counter() - t
    except (ValueError, np.linalg.LinAlgError) as e:
        return None, f"geometry: {e}", time.perf_counter() - t


class _Throttled:
    def __init__(self, item: WorkItem, sink: ProgressSink | None):
        self.item, self.sink = item, sink
        self.last: tuple[float, str] | None = None

    def __call__(self, fraction: float, stage: str) -> None:
        if self.sink is None:
            return
        if self.last is not None and stage == self.last[1] and abs(fraction - self.last[0]) < PROGRESS_STEP:
            return
        self.last = (fraction, stage)
        try:
            self.sink.put((self.item.job_id, self.item.token, float(fraction), str(stage)))
        except Exception:  # noqa: BLE001 - progress is advisory; losing the channel must not fail the job
            self.sink = None


def run_item(fn: WorkFn, item: WorkItem, sink: ProgressSink | None) -> WorkOutput:
    """The one entry point every executor calls in its worker: the job's time limit, and exceptions that
    always reach the API process (numeric overflow in the pipeline named as such)."""
    try:
        with time_limit(item.limits.time_limit_seconds):
            return fn(item, _Throttled(item, sink))
    except (OverflowError, FloatingPointError) as exc:
        raise JobFailed(f"numeric overflow in the pipeline: the window holds values too large to compute with "
                        f"({type(exc).__name__}: {str(exc)[:200]})") from None
    except Exception as exc:
        raise portable(exc) from None


def portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling (what the pool does to it), else a JobFailed with its text."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any failure to round-trip means it cannot cross the boundary
        return JobFailed(f"{type(exc).__name__}: {exc}")


@contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """Raise JobTimeLimit in the running job after ``seconds`` (SIGALRM; only in a process's main thread, where
    pool workers and Ray tasks run their work)."""
    if not seconds or threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def expire(_signum, _frame):
        raise JobTimeLimit(seconds)

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
