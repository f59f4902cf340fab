"""The hardening attack (issue 20) replayed against ``gspr serve`` in a child process on 127.0.0.1.

    PYTHONPATH=. OMP_WAIT_POLICY=PASSIVE python bench/attack.py --json out/attack.json

Every case of the attack, each a bounded number of requests (the run stops by itself, in a few minutes): image
bombs, pre-auth bodies, hostile JSON and integers, bad server-side datasets, a corrupt dataset frame, an admin
batch beside client queries, keyed retries, a window past the job caps, a stalled body, and finally kill -9 of
the server mid keyed query. Reported: the count of 5xx answers, the server's largest RSS growth per hostile
request (its peak RSS, reset before each, minus its RSS before), /healthz p99 while unauthenticated bodies
arrive, the slowest refusal of an unauthenticated body (headers sent to status line), and each case's outcome.
Targets: 0 5xx, <= 100 MB, <= 100 ms, <= 50 ms.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import json
import os
import signal
import sqlite3
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx
import msgpack

from bench._machine import command, load_average, machine, write_report
from gspr.data.codec import encode_window
from gspr_service.background import ServerProcess
from tests.factories import make_window
from tests.service.api import attacks
from tests.service.api.bad_input import write_bad_datasets
from tests.service.datasets import write_route_dataset

ADMIN_KEY, CLIENT_KEY = "attack-admin", "attack-client"
ADMIN, CLIENT = {"X-API-Key": ADMIN_KEY}, {"X-API-Key": CLIENT_KEY}
MSGPACK = "application/msgpack"
MAP = "attack"
BODY_READ_TIMEOUT_S = 2.0
#: processes a killed server leaves behind must be gone within this.
ORPHAN_GRACE_S = 10.0


@dataclass
class Row:
    case: str
    requests: int
    statuses: dict[str, int]
    rss_growth_mb: float
    seconds: float
    note: str = ""
    #: False for the legitimate work run beside the attack (the admin batch, keyed retries)
    hostile: bool = True


@dataclass
class Report:
    rows: list[Row] = field(default_factory=list)
    healthz_ms: list[float] = field(default_factory=list)
    refusal_ms: list[float] = field(default_factory=list)


def _status_file(pid: int, key: str) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    raise KeyError(key)


class Attack:
    def __init__(self, server: ServerProcess, report: Report):
        self.server, self.report = server, report
        self.pid = server.proc.pid
        self.http = httpx.Client(base_url=server.url, timeout=120)

    def case(self, name: str, run, note=None, hostile: bool = True) -> list[int]:
        """Run one case (``run`` returns the status codes it got), with the server's RSS growth over it."""
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")  # VmHWM := VmRSS
        before = _status_file(self.pid, "VmRSS")
        start = time.perf_counter()
        codes, extra = run()
        took = time.perf_counter() - start
        grown = _status_file(self.pid, "VmHWM") - before
        row = Row(name, len(codes), dict(sorted(Counter(str(c) for c in codes).items())), round(grown, 1),
                  round(took, 3), extra if note is None else note, hostile)
        self.report.rows.append(row)
        print(f"{name:<58} {row.statuses}  +{row.rss_growth_mb:7.1f} MB  {took:7.2f} s  {row.note}")
        return codes

    def post(self, url: str, body: bytes, headers: dict, content_type: str = MSGPACK) -> httpx.Response:
        return self.http.post(url, content=body, headers={**headers, "content-type": content_type})


def _one(r: httpx.Response, note: str = "") -> tuple[list[int], str]:
    message = ""
    with contextlib.suppress(ValueError, KeyError, TypeError):
        message = r.json()["error"]["message"][:90]
    return [r.status_code], note or message


def run_cases(a: Attack, root: Path) -> None:
    q = f"/v1/maps/{MAP}/queries"
    a.http.post("/v1/admin/maps", json={"name": MAP}, headers=ADMIN).raise_for_status()
    a.http.post(f"/v1/admin/maps/{MAP}/traversals", json={"name": "db"}, headers=ADMIN).raise_for_status()

    # 1. decompression bombs
    for name, body in [("JPEG bomb 30000^2 (631 B image)", attacks.with_image(attacks.jpeg_declaring(30000, 30000))),
                       ("JPEG bomb 60000^2", attacks.with_image(attacks.jpeg_declaring(60000, 60000))),
                       ("PNG bomb 15000^2 in labels", attacks.with_labels(attacks.png_declaring(15000, 15000, True))),
                       ("40 cameras of 4096x3072 PNG", attacks.many_cameras(40)),
                       ("3 x 12 cameras of 1600x1200 (pixel budget)", attacks.over_pixel_budget())]:
        a.case(name, lambda body=body: _one(a.post(q, body, CLIENT)))
    bomb = attacks.with_image(attacks.jpeg_declaring(15000, 15000))
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        a.case("4 concurrent JPEG bombs 15000^2",
               lambda: (list(pool.map(lambda _: a.post(q, bomb, CLIENT).status_code, range(4))), ""))

    # 2. bodies before authentication
    def unauthenticated(path: str, headers: dict, size: int) -> tuple[list[int], str]:
        status, took = attacks.raw_request(a.server.url, "POST", path, headers, body_len=size)
        a.report.refusal_ms.append(took * 1000)
        return [status], f"refused after {took * 1000:.1f} ms"

    json_type = {"Content-Type": "application/json"}
    a.case("15 MB JSON, no key, POST /v1/admin/maps", lambda: unauthenticated("/v1/admin/maps", json_type, 15 * 2**20))
    a.case("15 MB JSON, no key, queries:descriptor",
           lambda: unauthenticated(f"/v1/maps/{MAP}/queries:descriptor", json_type, 15 * 2**20))

    def keyed_57(_: int) -> int:
        status, took = attacks.raw_request(a.server.url, "POST", q, {"Content-Type": MSGPACK, "Idempotency-Key": "x"},
                                           body_len=57 * 2**20)
        a.report.refusal_ms.append(took * 1000)
        return status

    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        a.case("8 x 57 MiB keyed bodies, no key", lambda: (list(pool.map(keyed_57, range(8))), ""))

    def keyless_rows() -> tuple[list[int], str]:
        codes = [a.http.post("/v1/admin/maps", json={"name": f"k{i}"}, headers={"Idempotency-Key": f"anon-{i}"})
                 .status_code for i in range(200)]
        with contextlib.closing(sqlite3.connect(a.server.data_dir / "gspr.sqlite")) as conn:
            rows = conn.execute("SELECT count(*) FROM idempotency_keys WHERE key LIKE 'anon-%'").fetchone()[0]
        return codes, f"{rows} idempotency rows written"

    a.case("200 keyed POSTs without an API key", keyless_rows)

    def healthz_under_fire() -> tuple[list[int], str]:
        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            futures = [pool.submit(keyed_57, i) for i in range(48)]
            codes = []
            while not all(f.done() for f in futures) or len(a.report.healthz_ms) < 50:
                start = time.perf_counter()
                codes.append(a.http.get("/healthz").status_code)
                a.report.healthz_ms.append((time.perf_counter() - start) * 1000)
            codes += [f.result() for f in futures]
        ms = sorted(a.report.healthz_ms)
        return codes, f"/healthz p99 {ms[int(0.99 * (len(ms) - 1))]:.1f} ms over {len(ms)}"

    a.case("/healthz while 48 x 57 MiB bodies arrive", healthz_under_fire)

    # 3. hostile JSON, integers, paths, datasets
    batch = f"/v1/admin/maps/{MAP}/traversals/db/windows"
    for name, method, url, headers, body, ctype in [
        ("JSON nested 100,000 deep, /queries", "POST", q, CLIENT, attacks.nested_json(), "application/json"),
        ("JSON nested 100,000 deep, PUT window", "PUT", f"{batch}/0", ADMIN, attacks.nested_json_object(),
         "application/json"),
        ("JSON nested 100,000 deep, POST windows", "POST", batch, ADMIN, attacks.nested_json(), "application/json"),
        ("window_index 2^63 (described place)", "POST", f"/v1/admin/maps/{MAP}/traversals/db/places", ADMIN,
         json.dumps({"places": [{"window_index": 2**63, "timestamp": 0, "pose": [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0,
                                                                               1.0, 0, 0, 0, 0, 1.0],
                                 "descriptor": [1.0] * 256}]}).encode(), "application/json"),
        ("?start=2^63 (window batch)", "POST", f"{batch}?start={2**63}", ADMIN, msgpack.packb([]), MSGPACK),
        ("8M empty arrays under an unknown key (8 MB)", "POST", q, CLIENT, attacks.unknown_key_window(8_000_000),
         MSGPACK),
        ("K of 1e308", "POST", q, CLIENT, _k_overflow(), MSGPACK),
    ]:
        a.case(name, lambda m=method, u=url, h=headers, b=body, c=ctype: _one(
            a.http.request(m, u, content=b, headers={**h, "content-type": c})))
    a.case("GET place 2^63", lambda: _one(a.http.get(f"/v1/maps/{MAP}/places/{2**63}", headers=CLIENT)))
    a.case("GET places?start=2^63", lambda: _one(a.http.get(f"/v1/maps/{MAP}/places?start={2**63}", headers=CLIENT)))

    bad = write_bad_datasets(root / "datasets")
    for name, path in [("NUL byte in a dataset path", "/data/ds\u0000x"), ("dataset path /proc/self/cwd", "/proc/self/cwd"),
                       ("dataset.json a JSON list", str(bad["list"])), ("index.csv a directory", str(bad["dir"])),
                       ("index.csv naming /etc/passwd", str(bad["passwd"]))]:
        def traversal(name=name, path=path):
            r = a.http.post(f"/v1/admin/maps/{MAP}/traversals", headers=ADMIN,
                            json={"name": f"t{abs(hash(name)) % 10**6}", "source": {"path": path, "traversal": "t"}})
            codes, message = _one(r)
            leaked = any(p in r.text for p in (os.getcwd(), str(root)))
            return codes, ("LEAKS A SERVER PATH: " if leaked else "") + message
        a.case(name, traversal)

    # 4. a corrupt dataset frame: only the windows holding it fail, on their first attempt, with its message
    route = write_route_dataset(root / "datasets" / "route", n_frames=8, traversals=("day",))
    frame = route / "day" / "frames" / "000004.msgpack"
    frame.write_bytes(frame.read_bytes()[:40])

    def corrupt() -> tuple[list[int], str]:
        r = a.http.post(f"/v1/admin/maps/{MAP}/traversals", headers=ADMIN,
                        json={"name": "route", "source": {"path": str(route), "traversal": "day"}})
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            t = a.http.get(f"/v1/admin/maps/{MAP}/traversals/route", headers=ADMIN).json()
            if t["windows"]["queued"] + t["windows"]["running"] == 0:
                break
            time.sleep(0.5)
        lost = next(line.split()[1] for line in a.http.get("/metrics").text.splitlines()
                    if line.startswith("gspr_workers_lost_total"))
        failed = sorted(f["window_index"] for f in t["failed_windows"])
        error = t["failed_windows"][0]["error"][:70] if failed else ""
        return [r.status_code], f"failed windows {failed} ({error}); {t['places']} places; workers lost {lost}"

    a.case("dataset with one corrupt frame (8 frames, 6 windows)", corrupt)

    # 5. work past the job caps (before the batch below queues its 40 jobs)
    def million_points() -> tuple[list[int], str]:
        body = encode_window(make_window(n_frames=1, n_points=1_000_000, labels=False).as_query())
        r = a.post(q, body, CLIENT)
        start = time.perf_counter()
        job = a.http.get(r.json()["url"], params={"wait": 30}, headers=CLIENT).json()
        while job["status"] not in ("succeeded", "failed"):
            job = a.http.get(r.json()["url"], params={"wait": 30}, headers=CLIENT).json()
        return [r.status_code], (f"job {job['status']} after {time.perf_counter() - start:.1f} s: "
                                 f"{(job['error'] or '')[:80]}")

    a.case("a query window of 1M LiDAR points", million_points)

    # 6. a 40-window admin batch beside client queries
    a.http.post(f"/v1/admin/maps/{MAP}/traversals", json={"name": "batch"}, headers=ADMIN).raise_for_status()
    big = attacks.ingest_batch(40)
    small = attacks.pack(attacks.query_wire())

    def batch_beside_queries() -> tuple[list[int], str]:
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            upload = pool.submit(a.post, f"/v1/admin/maps/{MAP}/traversals/batch/windows", big, ADMIN)
            codes = []
            while not upload.done():
                codes.append(a.post(q, small, CLIENT).status_code)
                time.sleep(0.05)
            batch_status = upload.result().status_code
        return [batch_status, *codes], (f"batch {batch_status} ({len(big) / 2**20:.1f} MB); {len(codes)} client "
                                        f"queries, {sum(c == 503 for c in codes)} 503s")

    a.case("40-window admin batch beside client queries", batch_beside_queries, hostile=False)

    # 7. keyed retries right after the answer
    def retries() -> tuple[list[int], str]:
        codes, replayed = [], 0
        for i in range(20):
            body = encode_window(make_window(seed=500 + i).as_query())
            h = {**CLIENT, "Idempotency-Key": f"retry-q{i}"}
            first, again = a.post(q, body, h), a.post(q, body, h)
            codes += [first.status_code, again.status_code]
            replayed += again.headers.get("idempotent-replayed") == "true" and again.json()["id"] == first.json()["id"]
        for i in range(10):
            h = {**ADMIN, "Idempotency-Key": f"retry-m{i}"}
            first = a.http.post("/v1/admin/maps", json={"name": f"retry-{i}"}, headers=h)
            again = a.http.post("/v1/admin/maps", json={"name": f"retry-{i}"}, headers=h)
            codes += [first.status_code, again.status_code]
            replayed += again.headers.get("idempotent-replayed") == "true"
        return codes, f"{replayed} of 30 retries replayed"

    a.case("20 keyed queries + 10 keyed map creations, retried at once", retries, hostile=False)

    # 8. a body that stops arriving
    def stalled() -> tuple[list[int], str]:
        status, took = attacks.raw_request(a.server.url, "POST", q, {**CLIENT, "Content-Type": MSGPACK},
                                           body_len=1000, sent=10, timeout=30)
        return [status], f"answered after {took:.1f} s (read timeout {BODY_READ_TIMEOUT_S:g} s)"

    a.case("a body that stops short of its Content-Length", stalled)


def _k_overflow() -> bytes:
    import numpy as np

    wire = attacks.query_wire()
    K = np.array([[1e308, 0, 32], [0, 1e308, 18], [0, 0, 1.0]])
    wire["frames"][1]["cameras"][0]["K"] = {"dtype": "float64", "shape": [3, 3], "data": K.tobytes()}
    return attacks.pack(wire)


def descendants(pid: int) -> set[int]:
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError):
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def kill_mid_keyed_query(a: Attack, root: Path, env: dict[str, str]) -> dict:
    """kill -9 of the server while a keyed query waits on its job; then a restart and the exact retry."""
    body = encode_window(make_window(seed=900).as_query())
    started = time.time()
    url, h = f"/v1/maps/{MAP}/queries?wait=30", {**CLIENT, "content-type": MSGPACK, "Idempotency-Key": "kill-9"}
    db = a.server.data_dir / "gspr.sqlite"
    def keyed() -> None:
        with contextlib.suppress(httpx.HTTPError):  # the server dies under it
            a.http.post(url, content=body, headers=h)

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pool.submit(keyed)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # its job is committed (queued or running): the request waits on it
            with contextlib.closing(sqlite3.connect(db)) as conn:
                if conn.execute("SELECT count(*) FROM idempotency_keys WHERE key = 'kill-9' AND job_id IS NOT NULL"
                                ).fetchone()[0]:
                    break
            time.sleep(0.02)
        children = descendants(a.pid)
        os.kill(a.pid, signal.SIGKILL)
        a.server.proc.wait()
        end = time.monotonic() + ORPHAN_GRACE_S
        while any(_alive(p) for p in children) and time.monotonic() < end:
            time.sleep(0.2)
        orphans = [p for p in children if _alive(p)]
    for p in orphans:
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)
    with ServerProcess(a.server.data_dir, env) as again, httpx.Client(base_url=again.url, timeout=60) as http:
        retry = http.post(url, content=body, headers=h)
        out = retry.json()
        job = out
        deadline = time.monotonic() + 300
        while job.get("status") not in ("succeeded", "failed", None) and time.monotonic() < deadline:
            job = http.get(f"/v1/jobs/{out['id']}", params={"wait": 30}, headers=CLIENT).json()
    with contextlib.closing(sqlite3.connect(db)) as conn:
        jobs = conn.execute("SELECT count(*) FROM jobs WHERE kind = 'query' AND created_at > ?",
                            (started,)).fetchone()[0]
    result = {"children_before_kill": len(children), "orphans_after_10s": len(orphans), "retry_status": retry.status_code,
              "retry_replayed": retry.headers.get("idempotent-replayed") == "true", "retry_job_status": out.get("status"),
              "job_final_status": job.get("status"), "job_attempts": job.get("attempts"),
              "query_jobs_created_by_the_keyed_request": jobs}
    print(f"{'kill -9 of the server mid keyed query':<58} {result}")
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, default=None, help="write the report here")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="gspr-attack-"))
    env = {"GSPR_ADMIN_KEYS": ADMIN_KEY, "GSPR_CLIENT_KEYS": CLIENT_KEY, "GSPR_PIPELINE_PRESET": "lidar-only",
           "GSPR_DATASET_ROOTS": str(root / "datasets"), "GSPR_BODY_READ_TIMEOUT_SECONDS": str(BODY_READ_TIMEOUT_S),
           "GSPR_LEASE_SECONDS": "5", "OMP_NUM_THREADS": "1"}
    (root / "datasets").mkdir()
    report, load_before, started = Report(), load_average(), time.perf_counter()
    with ServerProcess(root / "server", env) as server:
        a = Attack(server, report)
        run_cases(a, root)
        kill = kill_mid_keyed_query(a, root, env)
    statuses = Counter()
    for row in report.rows:
        statuses.update({int(k): v for k, v in row.statuses.items()})
    healthz = sorted(report.healthz_ms)
    summary = {
        "requests": sum(statuses.values()),
        "server_errors_5xx": sum(v for k, v in statuses.items() if k >= 500) + (kill["retry_status"] >= 500),
        "max_rss_growth_mb_per_hostile_request": max(r.rss_growth_mb for r in report.rows if r.hostile),
        "max_rss_growth_mb_beside_them": max(r.rss_growth_mb for r in report.rows if not r.hostile),
        "healthz_p99_ms_while_hostile_bodies_arrive": round(healthz[int(0.99 * (len(healthz) - 1))], 1),
        "max_ms_to_refuse_unauthenticated_body": round(max(report.refusal_ms), 1),
        "kill_9": kill,
        "seconds": round(time.perf_counter() - started, 1),
    }
    print(json.dumps(summary, indent=1))
    write_report(args.json, {"command": command(), "machine": machine(), "load_before": load_before,
                             "load_after": load_average(), "summary": summary,
                             "cases": [asdict(r) for r in report.rows]})


if __name__ == "__main__":
    main()
