"""A simulated drive through the service, for the ingest and end-to-end benchmarks: the demo's small town
(``gspr demo``'s simulation), a map ingested through the real HTTP admin API, and the job-time totals the
service exports on /metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from gspr.client import Client

#: how often the benchmarks poll a traversal's progress (s).
POLL_S = 0.5


def simulate(out: Path, frames: int, seed: int) -> Path:
    """The demo's town driven twice (day, then night), ``frames`` key frames each, at the demo's resolution."""
    from gspr_service.cli import simulate_demo_town

    return simulate_demo_town(out, frames, seed)


@dataclass(frozen=True)
class Ingest:
    windows: int
    failed: list[dict]
    wall_s: float


def ingest_dataset(client: Client, map_name: str, traversal: str, dataset: Path, timeout_s: float) -> Ingest:
    """POST a dataset traversal (one job per window) and wait until no window is queued or running; the wall
    time runs from the POST to the last window stored."""
    t0 = time.perf_counter()
    client.create_traversal(map_name, traversal, "database", source={"path": str(dataset.resolve())})
    deadline = time.monotonic() + timeout_s
    while True:
        t = client.get_traversal(map_name, traversal)
        if t.pending == 0:
            return Ingest(windows=t.places, failed=t.failed_windows, wall_s=time.perf_counter() - t0)
        if time.monotonic() > deadline:
            raise TimeoutError(f"ingest of {traversal} not done after {timeout_s} s: {t.windows}")
        time.sleep(POLL_S)


def job_seconds(client: Client, kind: str) -> tuple[float, int]:
    """(total executor seconds, jobs) of finished jobs of ``kind``, from the gspr_job_seconds histogram."""
    total, count = 0.0, 0
    for line in client.request("GET", "/metrics").text.splitlines():
        if line.startswith(f'gspr_job_seconds_sum{{kind="{kind}"}}'):
            total = float(line.split()[-1])
        elif line.startswith(f'gspr_job_seconds_count{{kind="{kind}"}}'):
            count = int(float(line.split()[-1]))
    return total, count
