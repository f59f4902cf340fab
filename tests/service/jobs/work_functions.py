"""Small real work functions that job-machinery tests run through the real executors in place of the GSPR
pipeline (which these tests are not about): they decode the window and compute a deterministic descriptor."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gspr.data.errors import WindowValidationError
from gspr_service.jobs.work import WorkItem, WorkOutput

#: descriptor size of the test maps (tests.service.conftest.make_settings).
DIM = 8


class Unpicklable(Exception):
    """An exception whose constructor needs two arguments: pickle rebuilds it with one and fails."""

    def __init__(self, message: str, code: int):
        super().__init__(f"{message} (code {code})")


def range_histogram(item: WorkItem, report) -> WorkOutput:
    """A normalised histogram of the current frame's LiDAR ranges: windows recorded at the same place give
    the same descriptor.

    Window ``meta`` can make it misbehave, for the tests of leases: ``pid_dir`` (write this process's pid as
    ``<job>-<attempt>.pid``), ``hang_attempts`` (sleep that many first attempts away, to be killed),
    ``fail`` (raise ValueError), ``fail_validation`` (a WindowValidationError), ``fail_unpicklable`` (an
    exception that pickle cannot rebuild), ``sleep`` (seconds to take, reporting progress on the way).
    """
    window = item.source.load()
    meta = window.meta
    if "pid_dir" in meta:
        Path(meta["pid_dir"], f"{item.job_id}-{item.attempt}.pid").write_text(str(os.getpid()))
    if item.attempt <= int(meta.get("hang_attempts", 0)):
        report(0.5, "hanging")
        time.sleep(120)
    steps = int(10 * float(meta.get("sleep", 0)))
    for step in range(steps):
        report(step / steps, "sleeping")
        time.sleep(0.1)
    if "fail" in meta:
        raise ValueError(meta["fail"])
    if "fail_validation" in meta:  # what a window that fails validation in the worker raises
        raise WindowValidationError("frames[0].lidar", meta["fail_validation"])
    if "fail_unpicklable" in meta:
        raise Unpicklable(meta["fail_unpicklable"], 2)
    report(0.5, "histogram")
    r = np.linalg.norm(window.current_frame.lidar[:, :2], axis=1)
    hist, _ = np.histogram(r, bins=DIM, range=(0.0, 40.0))
    return WorkOutput(hist.astype(np.float32) + 1e-3, {"histogram": 0.0}, 0)
