"""``gspr ingest``: upload a recording's windows into a map's traversal over HTTP, resumably.

The server keeps one job per (traversal, window index) and a re-sent window with the same bytes is a no-op, so
a resumed run starts from the traversal's ``next_index`` (the first index not yet received) and skips nothing
it has not seen. Each window's job id is reported as it is accepted; with ``wait`` the run then follows the
server describing them until none is queued or running.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from gspr.client import Client, TraversalInfo, WindowAccepted
from gspr.recording import open_recording


@dataclass(frozen=True)
class IngestPlan:
    path: Path
    map: str
    traversal: str
    source_traversal: str | None = None  # which track of a recording with several (a gspr dataset's traversal)
    window_size: int = 3
    role: str = "database"


@dataclass
class IngestReport:
    windows: int  # windows the recording has
    skipped: int  # received in an earlier run
    uploaded: list[WindowAccepted] = field(default_factory=list)
    traversal: TraversalInfo | None = None  # the server's view at the end


#: called with (windows done, windows in all, the window just accepted or None while waiting)
OnProgress = Callable[[int, int, WindowAccepted | None], None]


def upload(client: Client, plan: IngestPlan, on_upload: OnProgress | None = None) -> IngestReport:
    """Create (or resume) the traversal and upload every window it has not received yet, in index order."""
    track = open_recording(plan.path).track(plan.source_traversal)
    total = len(track.centres(plan.window_size))
    if total == 0:
        raise ValueError(f"{plan.path}: {track.name} has {track.n_frames} frames, too few for a window of "
                         f"{plan.window_size}")
    existing = client.traversal_or_none(plan.map, plan.traversal)
    if existing is not None and existing.source is not None:
        raise ValueError(f"traversal {plan.traversal!r} of map {plan.map!r} is ingested from a server-side "
                         "source; upload into another traversal")
    t = client.create_traversal(plan.map, plan.traversal, plan.role)  # also re-queues failed windows
    report = IngestReport(total, min(t.next_index, total))
    if on_upload is not None:
        on_upload(report.skipped, total, None)
    for i, window in enumerate(track.windows(plan.window_size, start=report.skipped), start=report.skipped):
        accepted = client.put_window(plan.map, plan.traversal, i, window)
        report.uploaded.append(accepted)
        if on_upload is not None:
            on_upload(i + 1, total, accepted)
    report.traversal = client.get_traversal(plan.map, plan.traversal)
    return report


def wait_described(client: Client, plan: IngestPlan, on_progress: OnProgress | None = None,
                   timeout: float = 24 * 3600.0, poll: float = 1.0) -> TraversalInfo:
    """Follow the traversal until no window is queued or running; its final state (failed windows listed)."""
    deadline = time.monotonic() + timeout
    while True:
        t = client.get_traversal(plan.map, plan.traversal)
        known = max(t.expected_windows or 0, sum(t.windows.values()))
        if on_progress is not None:
            on_progress(t.places + t.windows.get("failed", 0), known, None)
        if t.pending == 0:
            return t
        if time.monotonic() > deadline:
            raise TimeoutError(f"{t.pending} windows still pending after {timeout:g} s")
        time.sleep(poll)
