"""The job table is the truth: killed workers, dead servers, failing work and dataset ingest."""

from __future__ import annotations

import os
import signal
import time

import pytest
from sqlalchemy import func, select

from gspr.data.codec import encode_window
from gspr_service.store.models import Job, Place, WindowBlob
from tests.factories import make_window
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client, wait_until
from tests.service.datasets import SPACING_M, write_route_dataset
from tests.service.jobs.work_functions import range_histogram

LEASE_S = 2.0


def _setup_traversal(c, role="database", name="db"):
    c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
    assert c.post("/v1/admin/maps/m/traversals", json={"name": name, "role": role}, headers=ADMIN).status_code in (200, 201)


def _put(c, index, window, traversal="db"):
    r = c.put(f"/v1/admin/maps/m/traversals/{traversal}/windows/{index}", content=encode_window(window),
              headers={**ADMIN, "content-type": MSGPACK})
    assert r.status_code in (200, 202), r.text
    return r.json()["job_id"]


def _job(c, job_id, wait=0.0):
    return c.get(f"/v1/jobs/{job_id}", params={"wait": wait}, headers=CLIENT).json()


def _places(c):
    with c.app.state.service.sessions() as s:
        return s.scalar(select(func.count()).select_from(Place))


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_killed_worker_is_replaced_and_its_job_runs_again_once(tmp_path, executor):
    if executor == "ray":
        pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    pids = tmp_path / "pids"
    pids.mkdir()
    window = make_window(seed=7)
    window.meta.update(pid_dir=str(pids), hang_attempts="1")
    settings = make_settings(tmp_path, lease_seconds=LEASE_S, executor=executor)
    with running_client(settings, range_histogram) as c:
        _setup_traversal(c)
        job_id = _put(c, 0, window)
        first = wait_until(lambda: next(pids.glob(f"{job_id}-1.pid"), None), timeout=60)
        pid = int(first.read_text())
        if executor == "local":
            assert pid in c.app.state.service.executor.worker_pids()
        killed_at = time.monotonic()
        os.kill(pid, signal.SIGKILL)

        done = wait_until(lambda: (j := _job(c, job_id, wait=1.0))["status"] == "succeeded" and j, timeout=60)
        assert time.monotonic() - killed_at >= LEASE_S * 0.5  # re-run only once the lease had run out
        assert done["attempts"] == 2 and done["result"]["attempt"] == 2
        second = int((pids / f"{job_id}-2.pid").read_text())
        assert second != pid  # a fresh worker process
        time.sleep(2 * LEASE_S)  # nothing runs it a third time or writes a second place
        assert _job(c, job_id)["attempts"] == 2
        assert _places(c) == 1
        metrics = c.get("/metrics").text
        assert "gspr_workers_lost_total 1.0" in metrics


def test_a_job_left_running_by_a_dead_server_is_finished_by_the_next(tmp_path):
    settings = make_settings(tmp_path, lease_seconds=LEASE_S)
    window = make_window(seed=8)
    window.meta.update(hang_attempts="1")
    with running_client(settings, range_histogram) as c:
        _setup_traversal(c)
        job_id = _put(c, 0, window)
        wait_until(lambda: _job(c, job_id)["stage"] == "hanging")
    # the server is gone (its workers too); the row still says running, under a lease nobody renews
    with running_client(settings, range_histogram) as c:
        done = wait_until(lambda: (j := _job(c, job_id, wait=1.0))["status"] == "succeeded" and j, timeout=60)
        assert done["attempts"] == 2
        assert _places(c) == 1


def test_a_job_longer_than_its_lease_is_renewed_not_rerun(tmp_path):
    window = make_window(seed=10)
    window.meta.update(sleep="3")
    # a free worker slot: an expired lease would be taken again at once
    with running_client(make_settings(tmp_path, lease_seconds=1.0, workers=2), range_histogram) as c:
        _setup_traversal(c)
        job_id = _put(c, 0, window)
        seen = wait_until(lambda: (j := _job(c, job_id))["stage"] == "sleeping" and 0 < j["progress"] < 1 and j)
        assert seen["status"] == "running"
        done = wait_until(lambda: (j := _job(c, job_id, wait=1.0))["status"] == "succeeded" and j)
        assert done["attempts"] == 1 and done["finished_at"] - done["created_at"] > 3.0


def test_work_that_raises_fails_its_job_and_a_resume_retries_it(tmp_path):
    window = make_window(seed=9)
    window.meta.update(fail="bad window")
    with running_client(make_settings(tmp_path), range_histogram) as c:
        _setup_traversal(c)
        job_id = _put(c, 0, window)
        job = wait_until(lambda: (j := _job(c, job_id, wait=1.0))["status"] == "failed" and j)
        assert job["attempts"] == 1 and job["error"] == "ValueError: bad window"  # no retry of a work error
        t = c.get("/v1/admin/maps/m/traversals/db", headers=ADMIN).json()
        assert t["windows"]["failed"] == 1 and t["failed_windows"] == [{"window_index": 0, "error": job["error"]}]
        # re-posting the traversal resumes it: failed windows get new attempts
        assert c.post("/v1/admin/maps/m/traversals", json={"name": "db"}, headers=ADMIN).status_code == 200
        wait_until(lambda: _job(c, job_id)["status"] == "failed" and _job(c, job_id)["finished_at"] > job["finished_at"])


def test_dataset_ingest_is_idempotent_and_evaluates_recall(tmp_path):
    ds = write_route_dataset(tmp_path / "datasets" / "route")
    with running_client(make_settings(tmp_path), range_histogram) as c:
        c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
        for name, role in (("day", "database"), ("night", "query")):
            r = c.post("/v1/admin/maps/m/traversals", headers=ADMIN,
                       json={"name": name, "role": role, "source": {"path": str(ds)}})
            assert r.status_code == 201 and r.json()["expected_windows"] == 6  # 8 frames, 3-frame windows
        for name in ("day", "night"):
            wait_until(lambda: c.get(f"/v1/admin/maps/m/traversals/{name}", headers=ADMIN).json()["progress"] == 1.0)
        again = c.post("/v1/admin/maps/m/traversals", headers=ADMIN,
                       json={"name": "day", "role": "database", "source": {"path": str(ds)}})
        assert again.status_code == 200 and again.json()["windows"]["succeeded"] == 6
        with c.app.state.service.sessions() as s:
            assert s.scalar(select(func.count()).select_from(Job)) == 12
        place = c.get("/v1/maps/m/places/1", params={"descriptor": True}, headers=CLIENT).json()
        assert place["traversal"] == "day" and place["window_index"] == 0
        assert place["pose"][3] == pytest.approx(SPACING_M * 1)  # window 0 is centred on frame 1
        assert len(place["descriptor"]) == 8

        rec = c.get("/v1/maps/m/metrics/recall", params={"traversal": "night"}, headers=CLIENT).json()
        assert rec["queries"] == rec["evaluated"] == 6
        assert rec["recall"] == {"1": 100.0, "5": 100.0, "10": 100.0}
        assert rec["curve"][0] == 100.0 and len(rec["curve"]) == 25
        r = c.get("/v1/maps/m/metrics/recall", params={"traversal": "day"}, headers=CLIENT)
        assert r.status_code == 422 and r.json()["error"]["field"] == "traversal"


def test_ray_executor_runs_the_same_jobs(tmp_path):
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    with running_client(make_settings(tmp_path, executor="ray", workers=1), range_histogram) as c:
        ready = wait_until(lambda: (r := c.get("/readyz")).status_code == 200 and r.json(), timeout=60)
        assert ready["checks"]["executor"]["detail"] == "ray x1"
        _setup_traversal(c)
        job_id = _put(c, 0, make_window(seed=3))
        done = wait_until(lambda: (j := _job(c, job_id, wait=1.0))["status"] == "succeeded" and j, timeout=120)
        assert done["attempts"] == 1 and _places(c) == 1
        q = c.post("/v1/maps/m/queries?wait=60", content=encode_window(make_window(seed=3).as_query()),
                   headers={**CLIENT, "content-type": MSGPACK})
        assert q.status_code == 200 and q.json()["result"]["places"][0]["window_index"] == 0
        assert q.json()["result"]["places"][0]["distance"] == pytest.approx(0.0, abs=1e-6)
        with c.app.state.service.sessions() as s:  # the answered query's window is gone, the map's stays
            assert s.scalar(select(func.count()).select_from(WindowBlob)) == 1
