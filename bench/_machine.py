"""What the service benchmarks record beside their figures: the machine, the exact command, and how busy the
cores were (the development machine's two cores are often shared, so wall times need the load beside them)."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name and widest vector unit (machines of one kind differ: AVX2 vs AVX-512 halves some
    figures), from /proc/cpuinfo; the platform's processor name elsewhere."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    name = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    vector = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    return f"{name or platform.machine()}, {vector}"


def machine() -> dict:
    return {"node": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "processor": platform.processor() or platform.machine(),
            "cpu": cpu_model()}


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
