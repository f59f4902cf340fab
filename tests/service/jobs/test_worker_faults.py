"""A job that fails for its own reasons fails alone: exceptions cross the process boundary intact, limits fail
the job with a clear message, and the pool (and every other job's attempts) is untouched."""

from __future__ import annotations

import pickle

import pytest

from gspr.data.codec import encode_window
from gspr.data.errors import WindowValidationError
from gspr_service.core.errors import Conflict, InvalidInput
from gspr_service.jobs.work import JobFailed, JobLimits, JobTimeLimit, PipelineSpec, WindowSource, WorkItem, run_item
from tests.factories import make_window
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client
from tests.service.jobs.work_functions import range_histogram


@pytest.mark.parametrize("exc", [WindowValidationError("frames[0].lidar", "has no points"),
                                 InvalidInput("source.path", "is outside"), Conflict("body", "other content"),
                                 JobFailed("a reason"), JobTimeLimit(1.5)])
def test_exceptions_survive_pickling(exc):
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is type(exc) and str(back) == str(exc)
    assert getattr(back, "field", None) == getattr(exc, "field", None)


def _query(c, meta: dict[str, str], seed: int) -> str:
    window = make_window(seed=seed).as_query()
    window.meta.update(meta)
    r = c.post("/v1/maps/m/queries", content=encode_window(window), headers={**CLIENT, "content-type": MSGPACK})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _finished(c, job_id: str) -> dict:
    job = c.get(f"/v1/jobs/{job_id}", params={"wait": 30}, headers=CLIENT).json()
    assert job["status"] in ("succeeded", "failed"), job
    return job


def test_a_job_failing_in_its_worker_fails_alone_with_its_message(tmp_path):
    settings = make_settings(tmp_path, workers=2, job_time_limit_seconds=2.0)
    with running_client(settings, range_histogram) as c:
        assert c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN).status_code == 201
        metrics = c.app.state.service.metrics
        innocent = [_query(c, {"sleep": "1"}, seed=i) for i in range(2)]
        bad = {
            "validation": _query(c, {"fail_validation": "the sweep is corrupt"}, seed=10),
            "unpicklable": _query(c, {"fail_unpicklable": "odd"}, seed=11),
            "time limit": _query(c, {"sleep": "20"}, seed=12),
        }
        after = [_query(c, {}, seed=20 + i) for i in range(2)]
        jobs = {name: _finished(c, job_id) for name, job_id in bad.items()}
        assert jobs["validation"]["error"] == "WindowValidationError: frames[0].lidar: the sweep is corrupt"
        assert jobs["unpicklable"]["error"] == "Unpicklable: odd (code 2)"
        assert jobs["time limit"]["error"] == "the job ran past its time limit of 2 s"
        assert all(j["status"] == "failed" and j["attempts"] == 1 for j in jobs.values())
        for job_id in innocent + after:
            job = _finished(c, job_id)
            assert (job["status"], job["attempts"]) == ("succeeded", 1), job
        assert metrics.workers_lost._value.get() == 0


def test_limits_on_points_and_gaussians_fail_the_job_naming_them():
    window = make_window(n_points=2000)
    item = WorkItem("j", "t", 1, WindowSource(data=encode_window(window)), PipelineSpec("lidar-only"),
                    JobLimits(max_points=5000))
    from gspr_service.jobs.work import describe_window

    with pytest.raises(WindowValidationError, match="6000 LiDAR points, more than the job limit 5000"):
        run_item(describe_window, item, None)
    item = WorkItem("j", "t", 1, item.source, item.pipeline, JobLimits(max_gaussians=10))
    with pytest.raises(WindowValidationError, match="Gaussians, more than the job limit 10") as err:
        run_item(describe_window, item, None)
    assert err.value.field == "frames"


def test_numeric_overflow_is_a_job_error_saying_so():
    def overflowing(item, report):
        return 10.0 ** 400  # OverflowError, as scipy raised on a K of 1e308

    item = WorkItem("j", "t", 1, WindowSource(data=b""), PipelineSpec("lidar-only"))
    with pytest.raises(JobFailed, match="numeric overflow in the pipeline"):
        run_item(overflowing, item, None)


def test_a_recording_window_gets_the_checks_an_upload_gets(tmp_path):
    """A server-side recording's window is validated as an uploaded one is: a scan with a NaN point fails the
    windows that hold it, naming the frame and field, and a window without it still loads (real scene 0001)."""
    import numpy as np

    from gspr.data.loaders.calibration import read_extrinsic
    from tests.conftest import NUSCENES_FRAME, SHARED_DATA

    scene = SHARED_DATA / "real_nuscenes_lidar" / "scene-0001"
    root = tmp_path / "seq"
    (root / "velodyne").mkdir(parents=True)
    scans = sorted((scene / "velodyne").iterdir())[:5]
    for f in scans:
        (root / "velodyne" / f.name).write_bytes(f.read_bytes())
    points = np.fromfile(root / "velodyne" / scans[4].name, dtype=np.float32)
    points[5] = np.nan
    points.tofile(root / "velodyne" / scans[4].name)
    (root / "poses.txt").write_text("\n".join((scene / "poses.txt").read_text().splitlines()[:5]) + "\n")
    (root / "lidar_to_ego.txt").write_text(" ".join(map(str, read_extrinsic(NUSCENES_FRAME / "frame.json").ravel())))
    good = WindowSource(dataset_path=str(root), traversal="seq", centre=2).load()
    assert len(good.frames) == 3
    with pytest.raises(WindowValidationError, match=r"frames\[2\].lidar: contains NaN or inf"):
        WindowSource(dataset_path=str(root), traversal="seq", centre=3).load()
