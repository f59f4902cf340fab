"""Service settings, read from the environment (prefix ``GSPR_``) by pydantic-settings.

Everything tunable lives here with its default and the reason for it; nothing else in ``service/`` reads the
environment (except ``RAY_ADDRESS``, Ray's own variable, which is read here too).
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

ExecutorKind = Literal["local", "ray"]
IndexKind = Literal["auto", "exact", "hnsw", "pgvector"]


def _split_keys(value: object) -> object:
    """Keys come from the environment as a comma-separated list."""
    if isinstance(value, str):
        return [k.strip() for k in value.split(",") if k.strip()]
    return value


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="GSPR_", env_file=None, extra="ignore")

    #: where the embedded SQLite database lives when no database URL is given.
    data_dir: Path = Path("data")
    #: SQLAlchemy URL; default ``sqlite:///<data_dir>/gspr.sqlite``. PostgreSQL: ``postgresql+psycopg://...``.
    database_url: str | None = None

    #: where jobs run: a local spawn process pool, or Ray (``RAY_ADDRESS`` or a local Ray started on demand).
    executor: ExecutorKind = "local"
    #: worker processes of the local pool / concurrent Ray tasks; the descriptor pipeline is CPU-bound.
    workers: int = Field(1, ge=1, le=256)
    ray_address: str | None = Field(None, validation_alias=AliasChoices("GSPR_RAY_ADDRESS", "RAY_ADDRESS"))

    #: descriptor pipeline preset (gspr.pipeline.PRESETS: paper, fast-cpu, lidar-only) and model weights
    #: (default: the model shipped in gspr/models).
    pipeline_preset: str = "fast-cpu"
    model_path: Path | None = None
    #: dimension of stored descriptors (the GSPR NetVLAD head outputs 256).
    descriptor_dim: int = Field(256, ge=1, le=16384)

    #: search backend per map: ``auto`` is pgvector on PostgreSQL with the extension, else ``exact``.
    index_kind: IndexKind = "auto"

    #: server-side datasets may be ingested only from under these directories (comma-separated; default
    #: ``<data_dir>/datasets``), so that an admin key cannot make the server read arbitrary paths.
    dataset_roots: Annotated[list[Path], NoDecode] = Field(default_factory=list)

    #: API keys, comma-separated. Client keys may query; admin keys may also ingest and delete.
    client_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)
    admin_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)

    #: largest accepted request body; a 3-frame window with six 1600x900 JPEGs and 35k points is ~4 MB.
    max_body_bytes: int = Field(64 * 1024 * 1024, ge=1)
    #: largest JSON body of the routes that take JSON documents (maps, traversals, places, descriptor queries):
    #: FastAPI parses and validates those on the event loop, so a large one stalls every other request. 300
    #: described places of 256 floats are ~1.5 MB; windows (msgpack, or JSON) have only ``max_body_bytes``.
    max_json_body_bytes: int = Field(2 * 1024 * 1024, ge=1)
    #: a request body that sends no bytes for this long is answered 408 and its connection closed.
    body_read_timeout_seconds: float = Field(30.0, gt=0)

    #: how long a SQLite write waits for another writer's lock before the request gets a 503.
    sqlite_busy_timeout_seconds: float = Field(30.0, gt=0)
    #: PostgreSQL's lock_timeout: how long a statement waits for a lock another session holds before the request
    #: gets the same 503 (the SQLite busy timeout's counterpart).
    postgres_lock_timeout_seconds: float = Field(30.0, gt=0)
    #: PostgreSQL's statement_timeout: a statement running longer is cancelled (503); 0 turns it off. The
    #: service's statements take milliseconds; deleting a map of a million places takes seconds.
    postgres_statement_timeout_seconds: float = Field(300.0, ge=0)
    #: a job not heartbeated for this long is considered abandoned and is leased again.
    lease_seconds: float = Field(60.0, gt=0)
    #: a job whose worker died this many times is failed instead of leased again.
    max_attempts: int = Field(3, ge=1)
    #: a job running longer than this fails (a fast-cpu window takes 4-8 s here, a paper-preset one on a CPU
    #: a few minutes); 0 turns the limit off.
    job_time_limit_seconds: float = Field(600.0, ge=0)
    #: LiDAR points of one job's window at most (a 3-frame KITTI window has ~360k, nuScenes ~105k): the prior's
    #: cost grows with them.
    max_job_points: int = Field(1_500_000, ge=1)
    #: Gaussians of one job's scene at most, checked on the prior before the fit (the fit's cost grows with
    #: them: 963,684 Gaussians held a worker for 85 s); a simulated window has ~50k.
    max_job_gaussians: int = Field(400_000, ge=1)
    #: how often the dispatcher looks for work, drains progress and renews leases.
    poll_seconds: float = Field(0.2, gt=0)
    #: the longest a request may block on ``wait``.
    max_wait_seconds: float = Field(30.0, ge=0)

    #: top-k returned by default / at most.
    default_k: int = Field(10, ge=1)
    max_k: int = Field(100, ge=1)
    #: window queries register the query's geometry to this many of their top places (gspr.verify: about 0.1 s
    #: each on a 2-core machine) and re-rank them; 0 answers by descriptor only.
    verify_k: int = Field(10, ge=0, le=100)
    #: and then register up to this many map places nearer a verified pose than any place verified so far
    #: (gspr.verify's neighbour search; none when retrieval already verified the nearest place); 0: off
    verify_neighbours: int = Field(4, ge=0, le=32)

    #: place-recognition success radius: the paper's protocol is 9 m (GSPR's code uses 18 m).
    recall_radius_m: float = Field(9.0, gt=0)
    #: N of AR@N reported by the recall endpoint (the paper reports 1, 5, 10).
    recall_at: tuple[int, ...] = (1, 5, 10)
    #: the dashboard's recall curve runs N = 1..this.
    recall_curve_max_n: int = Field(25, ge=1)

    #: when set, ``/metrics`` answers only requests whose ``X-API-Key`` is this key or an admin key (its labels
    #: name maps and their sizes); unset, it is open to scrapers as before.
    metrics_key: str | None = None
    #: how often SQLite gives the pages of deleted rows (query windows, deleted maps) back to the file system
    #: (incremental vacuum); PostgreSQL's autovacuum does this by itself.
    vacuum_interval_seconds: float = Field(30.0, gt=0)

    #: idempotency keys are remembered this long (Stripe keeps them 24 h).
    idempotency_ttl_seconds: float = Field(24 * 3600.0, gt=0)
    #: a keyed request still unanswered after this long, without a job, died with its server: a retry runs it
    #: again (with a job, a retry gets the job at once). Longer than any request takes (``max_wait_seconds``).
    idempotency_stale_seconds: float = Field(120.0, gt=0)

    _split = field_validator("client_keys", "admin_keys", "dataset_roots", mode="before")(_split_keys)

    @cached_property
    def resolved_dataset_roots(self) -> list[Path]:
        return [p.resolve() for p in (self.dataset_roots or [self.data_dir / "datasets"])]

    @cached_property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'gspr.sqlite').resolve()}"
