"""kill -9 of the ``gspr serve`` process itself (not only a worker), in the middle of a keyed window query and in
the middle of a dataset ingest: no process it started outlives it by 10 s, the work completes once after a
restart on the same database, and the exact retry of the keyed request gets its result."""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import signal
import sqlite3
import time
from pathlib import Path

import httpx
import pytest

from gspr.data.codec import encode_window
from gspr.data.dataset import Dataset
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, serve_process, wait_until
from tests.service.datasets import write_route_dataset

#: the longest a process started by a killed server may outlive it.
ORPHAN_GRACE_S = 10.0


def descendants(pid: int) -> set[int]:
    """Every live process under ``pid`` (workers, the multiprocessing manager, the resource tracker)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError):
                stat = (d / "stat").read_text()
                parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def kill_server_and_check_no_orphans(pid: int) -> None:
    children = descendants(pid)
    assert children, "the server had started no worker yet"
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + ORPHAN_GRACE_S
    while any(alive(p) for p in children) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [p for p in children if alive(p)]
    for p in left:  # leave nothing behind for the next test, then fail
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)
    assert not left, f"{len(left)} of {len(children)} processes outlived the killed server"


def _jobs(db: Path, kind: str) -> list[tuple[str, str, int]]:
    with contextlib.closing(sqlite3.connect(db)) as conn:
        return conn.execute("SELECT id, status, attempts FROM jobs WHERE kind = ?", (kind,)).fetchall()


@pytest.mark.slow
def test_kill_9_mid_keyed_query(tmp_path, sim_dataset):
    db = tmp_path / "gspr.sqlite"
    env = dict(GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_LEASE_SECONDS="3", GSPR_PIPELINE_PRESET="fast-cpu")
    ds = Dataset(sim_dataset)
    traversal = next(iter(ds.traversals))
    body = encode_window(ds.window(traversal, ds.window_centres(traversal)[0]).as_query())
    keyed = {**CLIENT, "content-type": MSGPACK, "Idempotency-Key": "kill-9-query"}
    url = "/v1/maps/k9/queries?wait=30"

    with serve_process(tmp_path, **env) as server:
        with httpx.Client(base_url=server.url, timeout=60) as http:
            assert http.post("/v1/admin/maps", json={"name": "k9"}, headers=ADMIN).status_code == 201
        with concurrent.futures.ThreadPoolExecutor(1) as pool, httpx.Client(base_url=server.url, timeout=60) as http:
            waiting = pool.submit(http.post, url, content=body, headers=keyed)
            wait_until(lambda: [j for j in _jobs(db, "query") if j[1] == "running"], timeout=60, interval=0.1)
            kill_server_and_check_no_orphans(server.pid)
            with pytest.raises(httpx.HTTPError):
                waiting.result()
    (job_id, status, _), = _jobs(db, "query")
    assert status == "running"  # as the killed server left it

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        retry = http.post(url, content=body, headers=keyed)
        for _ in range(8):  # each exact retry waits up to 30 s on the job; on a busy machine it may need more
            if retry.status_code != 202:
                break
            assert retry.json()["id"] == job_id and retry.headers["idempotent-replayed"] == "true"
            retry = http.post(url, content=body, headers=keyed)
        assert retry.status_code == 200, retry.text
        assert retry.headers["idempotent-replayed"] == "true"
        assert retry.json()["id"] == job_id and retry.json()["status"] == "succeeded"
        assert len(retry.json()["result"]["places"]) == 0  # the map is empty; the job ran, once
        again = http.post(url, content=body, headers=keyed)  # the finished answer is stored: replayed as is
        assert again.status_code == 200 and again.json() == retry.json()
    assert [(j[0], j[1]) for j in _jobs(db, "query")] == [(job_id, "succeeded")]


@pytest.mark.slow
def test_kill_9_mid_ingest(tmp_path):
    dataset = write_route_dataset(tmp_path / "route", n_frames=12, traversals=("day",))
    db = tmp_path / "gspr.sqlite"
    env = dict(GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_PIPELINE_PRESET="lidar-only",
               GSPR_DATASET_ROOTS=str(tmp_path), GSPR_LEASE_SECONDS="3")
    source = {"name": "day", "source": {"path": str(dataset), "traversal": "day"}}
    keyed = {**ADMIN, "Idempotency-Key": "kill-9-ingest"}

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps", json={"name": "route"}, headers=ADMIN).status_code == 201
        first = http.post("/v1/admin/maps/route/traversals", json=source, headers=keyed)
        assert first.status_code == 201, first.text
        wait_until(lambda: any(j[1] == "succeeded" for j in _jobs(db, "ingest")), timeout=180, interval=0.1)
        kill_server_and_check_no_orphans(server.pid)
    done = [j for j in _jobs(db, "ingest") if j[1] == "succeeded"]
    assert 1 <= len(done) < 10, done

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        retry = http.post("/v1/admin/maps/route/traversals", json=source, headers=keyed)
        assert retry.status_code == 201 and retry.headers["idempotent-replayed"] == "true"
        assert retry.json() == first.json()
        wait_until(lambda: all(j[1] == "succeeded" for j in _jobs(db, "ingest")), timeout=240, interval=0.5)
    with contextlib.closing(sqlite3.connect(db)) as conn:
        places = conn.execute("SELECT window_index, count(*) FROM places GROUP BY window_index").fetchall()
    assert sorted(i for i, _ in places) == list(range(10)) and all(n == 1 for _, n in places)


@pytest.mark.slow
def test_a_corrupt_frame_fails_only_its_windows(tmp_path):
    """One frame file of a dataset is damaged: the windows that contain it fail with the frame's validation
    message on their first attempt; every other window succeeds on its first; no worker is lost."""
    dataset = write_route_dataset(tmp_path / "route", n_frames=8, traversals=("day",))
    frame = dataset / "day" / "frames" / "000004.msgpack"
    frame.write_bytes(frame.read_bytes()[:40])
    db = tmp_path / "gspr.sqlite"
    env = dict(GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_PIPELINE_PRESET="lidar-only",
               GSPR_DATASET_ROOTS=str(tmp_path))
    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps", json={"name": "route"}, headers=ADMIN).status_code == 201
        r = http.post("/v1/admin/maps/route/traversals", headers=ADMIN,
                      json={"name": "day", "source": {"path": str(dataset), "traversal": "day"}})
        assert r.status_code == 201, r.text
        t = wait_until(lambda: (t := http.get("/v1/admin/maps/route/traversals/day", headers=ADMIN).json())
                       ["windows"]["queued"] + t["windows"]["running"] == 0 and t, timeout=180, interval=0.5)
        lost = [line for line in http.get("/metrics").text.splitlines() if line.startswith("gspr_workers_lost_total")]
    # windows of 3 frames centred on frames 1..6 (window index = centre - 1): frame 4 is in windows 2, 3 and 4
    assert sorted(f["window_index"] for f in t["failed_windows"]) == [2, 3, 4]
    for f in t["failed_windows"]:
        assert f["error"].startswith("WindowValidationError: day/frames/000004.msgpack"), f["error"]
        assert str(tmp_path) not in f["error"]
    with contextlib.closing(sqlite3.connect(db)) as conn:
        attempts = conn.execute("SELECT window_index, status, attempts FROM jobs ORDER BY window_index").fetchall()
    assert [a[2] for a in attempts] == [1] * 6, attempts
    assert t["places"] == 3 and lost == ["gspr_workers_lost_total 0.0"]
