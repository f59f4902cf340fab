"""What the service benchmarks record beside their figures: the machine, the exact command, and how busy the
cores were (the development machine's two cores are often shared, so wall times need the load beside them)."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path


def machine() -> dict:
    return {"node": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "processor": platform.processor() or platform.machine()}


def command() -> str:
    return "python " + " ".join([sys.argv[0], *sys.argv[1:]])


def load_average() -> dict:
    """The 1, 5 and 15 minute load averages (as ``uptime`` prints them)."""
    one, five, fifteen = os.getloadavg()
    return {"1m": one, "5m": five, "15m": fifteen}


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds a process (and its reaped children) used so far (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return sum(int(f) for f in fields[11:15]) / ticks  # utime, stime, cutime, cstime


def write_report(path: Path | None, report: dict) -> None:
    """Write a benchmark's JSON report where ``--json`` asked for it (nothing when it did not)."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
    print(f"wrote {path}")
