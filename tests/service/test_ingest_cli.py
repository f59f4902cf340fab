"""``gspr ingest`` against a real ``gspr serve``: a real drive's windows uploaded with their job ids, a resumed
run skips what the server already has, and a traversal fed from a server-side source is refused."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gspr.cli import app
from gspr.client import Client
from gspr.recording import open_recording
from tests.service.conftest import ADMIN_KEY, serve_process
from tests.service.recordings import lidar_sequence


@pytest.fixture(scope="module")
def server():
    """A server with the default body limit (a window of real LiDAR is ~1.3 MB); 8-d maps, so nothing is
    described: these tests check the upload side."""
    root = Path(tempfile.mkdtemp(prefix="gspr-test-ingest-"))
    with serve_process(root, GSPR_DESCRIPTOR_DIM="8") as s:
        yield s
    shutil.rmtree(root, ignore_errors=True)


def _ingest(server, *args: str):
    return CliRunner().invoke(app, ["ingest", "--server", server.url, "--api-key", ADMIN_KEY, "--no-wait", *args],
                              env={"COLUMNS": "200"})


def test_ingest_uploads_resumes_and_logs_job_ids(server, tmp_path):
    drive = lidar_sequence(tmp_path / "scene-0001", frames=5)  # 3 windows of 3 frames
    track = open_recording(drive).track()
    with Client(server.url, ADMIN_KEY) as c:
        c.create_map("ingest-cli")
        c.create_traversal("ingest-cli", "drive")
        first = c.put_window("ingest-cli", "drive", 0, track.window(0))  # an earlier run that stopped after one
    jobs = tmp_path / "jobs.jsonl"
    r = _ingest(server, "--map", "ingest-cli", "--traversal", "drive", "--jobs", str(jobs), str(drive))
    assert r.exit_code == 0, r.output
    assert "3 windows, 1 received before, 2 uploaded" in r.output and "window 2: job " in r.output
    logged = [json.loads(line) for line in jobs.read_text().splitlines()]
    assert [x["window_index"] for x in logged] == [1, 2] and first.job_id not in {x["job_id"] for x in logged}
    again = _ingest(server, "--map", "ingest-cli", "--traversal", "drive", str(drive))
    assert again.exit_code == 0 and "3 received before, 0 uploaded" in again.output, again.output
    with Client(server.url, ADMIN_KEY) as c:
        t = c.get_traversal("ingest-cli", "drive")
        assert t.next_index == 3 and sum(t.windows.values()) == 3


def test_ingest_refuses_a_server_side_traversal_and_names_bad_input(server, tmp_path):
    drive = lidar_sequence(server.data_dir / "drives" / "scene-0001", frames=4)
    with Client(server.url, ADMIN_KEY) as c:
        c.create_map("ingest-src")
        c.create_traversal("ingest-src", "from-disk", source={"path": str(drive)})
    r = _ingest(server, "--map", "ingest-src", "--traversal", "from-disk", str(drive))
    assert r.exit_code == 2 and "ingested from a server-side source" in r.output, r.output
    empty = tmp_path / "empty"
    empty.mkdir()
    r = _ingest(server, "--map", "ingest-src", "--traversal", "x", str(empty))
    assert r.exit_code == 2 and "not a recognised dataset" in r.output, r.output
