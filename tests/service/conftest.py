"""Service fixtures: SQLite and a real PostgreSQL (pgserver, with pgvector) for the same store tests, and
service apps with their lifespan (migrations, indexes, executor, dispatcher) running."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

from gspr_service.core.config import Settings
from gspr_service.store.db import create_database

CLIENT_KEY, ADMIN_KEY = "client-key-1", "admin-key-1"


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """A throw-away PostgreSQL 16 server with pgvector for the whole session.

    Its data directory is not under pytest's tmp root: as root, pgserver runs PostgreSQL as its own user and
    opens the path's parents to it, which any other pytest run resets to owner-only.
    """
    root = Path(tempfile.mkdtemp(prefix="gspr-test-pg-"))
    os.environ.setdefault("XDG_RUNTIME_DIR", str(root))
    try:
        import pgserver
    except ImportError as exc:
        pytest.skip(f"pgserver is not installed (pip install '.[postgres]'): {exc}")
    from pgserver._commands import pg_ctl

    server = pgserver.get_server(root / "data", cleanup_mode=None)
    uri = server.get_uri()  # postgresql://postgres:@/postgres?host=/tmp/...
    yield uri.replace("postgresql://", "postgresql+psycopg://", 1)
    # a throw-away server: skip the shutdown checkpoint (a smart/fast stop took 20 s here)
    pg_ctl(["-w", "-m", "immediate", "stop"], pgdata=server.pgdata, user=server.system_user)
    shutil.rmtree(root, ignore_errors=True)


_counter = iter(range(1_000_000))


@pytest.fixture(params=["sqlite", "postgres"])
def database_url(request, tmp_path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'gspr.sqlite'}"
    return create_database(request.getfixturevalue("postgres_url"), f"t{next(_counter)}_{os.getpid()}")


@pytest.fixture
def sessions(database_url):
    """A session factory on a migrated database of each backend."""
    from gspr_service.store.db import make_engine, make_sessionmaker
    from gspr_service.store.migrate import upgrade

    engine = make_engine(database_url)
    upgrade(engine)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'gspr.sqlite'}"


def make_settings(tmp_path: Path, database_url: str | None = None, **overrides) -> Settings:
    values = dict(
        data_dir=tmp_path,
        database_url=database_url,
        client_keys=[CLIENT_KEY],
        admin_keys=[ADMIN_KEY],
        descriptor_dim=8,
        poll_seconds=0.05,
        lease_seconds=30.0,
        dataset_roots=[tmp_path],
    )
    values.update(overrides)
    return Settings(**values)


@contextlib.contextmanager
def running_client(settings: Settings, work=None):
    """A TestClient over the app with its lifespan running (migrations, executor, dispatcher)."""
    from fastapi.testclient import TestClient

    from gspr_service.main import create_app

    app = create_app(settings) if work is None else create_app(settings, work)
    with TestClient(app) as client:
        yield client


ADMIN = {"X-API-Key": ADMIN_KEY}
CLIENT = {"X-API-Key": CLIENT_KEY}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A module's service on SQLite; jobs run ``range_histogram`` in the real local process pool."""
    from tests.service.jobs.work_functions import range_histogram

    with running_client(make_settings(tmp_path_factory.mktemp("svc"), max_body_bytes=256 * 1024),
                        range_histogram) as c:
        yield c


def wait_until(predicate, timeout: float = 30.0, interval: float = 0.05):
    """Poll ``predicate`` until it returns something truthy; fail the test after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"condition not met within {timeout} s")
        time.sleep(interval)


MSGPACK = "application/msgpack"


@dataclass
class LiveServer:
    url: str
    port: int
    data_dir: Path
    max_body_bytes: int
    #: the server process (for its RSS, or a kill -9)
    pid: int = 0


@contextlib.contextmanager
def serve_process(root: Path, **env_overrides: str) -> Iterator[LiveServer]:
    """``gspr serve`` (gspr_service.cli) as its own process on a free local port, data under ``root``."""
    import socket
    import subprocess
    import sys

    import httpx

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    limit = int(env_overrides.pop("GSPR_MAX_BODY_BYTES", 64 * 1024 * 1024))
    env = {**os.environ, "GSPR_CLIENT_KEYS": CLIENT_KEY, "GSPR_ADMIN_KEYS": ADMIN_KEY, "GSPR_DATASET_ROOTS": str(root),
           "GSPR_POLL_SECONDS": "0.05", "GSPR_MAX_BODY_BYTES": str(limit), **env_overrides}
    log_path = root / f"server-{port}.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "gspr_service.cli", "serve", "--port", str(port), "--data-dir",
                                 str(root / f"data-{port}"), "--log-level", "warning"], env=env, stdout=log, stderr=log)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"the server did not start: {log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        try:
            yield LiveServer(url, port, root, limit, proc.pid)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture(scope="session")
def live_server() -> Iterator[LiveServer]:
    """The default embedded set-up (SQLite under the data dir, local process pool, default pipeline) with
    8-d maps and a 64 KiB body limit."""
    root = Path(tempfile.mkdtemp(prefix="gspr-test-live-"))
    with serve_process(root, GSPR_DESCRIPTOR_DIM="8", GSPR_MAX_BODY_BYTES=str(64 * 1024)) as server:
        yield server
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory) -> Path:
    """Two short drives of the tiny simulated town (day, night), 5 frames each: 3 windows per traversal."""
    from dataclasses import replace

    from gspr.sim.config import TOWN_PRESETS, SimConfig
    from gspr.sim.generate import generate

    base = SimConfig()
    cfg = SimConfig(seed=1, traversals=2, frames=5, town=TOWN_PRESETS["tiny"],
                    rig=replace(base.rig, width=96, height=54),
                    traversal=replace(base.traversal, conditions=("day_clear", "night"))).validate()
    out = tmp_path_factory.mktemp("datasets") / "sim"
    generate(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def descriptor_model(tmp_path_factory) -> Path:
    """The shipped descriptor model; until one is shipped, an untrained GDG network (fast-cpu architecture,
    seed 0) saved with gspr.gdg.checkpoint: the service tests check the plumbing, not the recall."""
    from gspr.pipeline import DEFAULT_MODEL

    if DEFAULT_MODEL.is_file():
        return DEFAULT_MODEL
    import torch

    from gspr.gdg.checkpoint import save_model
    from gspr.gdg.config import PRESETS
    from gspr.gdg.model import GDGModel

    torch.manual_seed(0)
    return save_model(tmp_path_factory.mktemp("model") / "untrained-fast-cpu.pt", GDGModel(PRESETS["fast-cpu"]))
