"""How long ``gspr --help`` takes, and which imports cost the most: the CLI imports heavy libraries (torch,
scipy, matplotlib) only inside the commands that use them, so listing the commands stays quick.

    python bench/cli_startup.py --repeats 10 --json out/cli_startup.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench._machine import command, load_average, machine, write_report

#: the target the CLI is held to (wall seconds of ``gspr --help`` on the development machine)
TARGET_S = 0.5


def help_seconds(argv: list[str], repeats: int) -> list[float]:
    """Wall seconds of each of ``repeats`` fresh interpreter runs of ``argv`` (the first run warms the disk
    cache and is dropped)."""
    env = {**os.environ, "COLUMNS": "120"}
    out = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL)
        out.append(time.perf_counter() - t)
    return out[1:]


def import_costs(module: str, top: int) -> list[dict]:
    """The ``top`` most expensive imports under ``module`` (cumulative microseconds, ``python -X importtime``)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True,
                       text=True, check=True)
    rows = []
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _own, cumulative, name = line[len("import time:"):].split("|")
        rows.append({"module": name.strip(), "cumulative_ms": int(cumulative) / 1e3})
    return sorted(rows, key=lambda row: -row["cumulative_ms"])[:top]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--top", type=int, default=8, help="imports to list")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    load_before = load_average()
    runs = {"gspr --help": help_seconds([sys.executable, "-m", "gspr.cli", "--help"], args.repeats),
            "python -c pass": help_seconds([sys.executable, "-c", "pass"], args.repeats)}
    costs = import_costs("gspr.cli", args.top)
    stats = {name: {"median_s": statistics.median(s), "min_s": min(s), "max_s": max(s)} for name, s in runs.items()}
    for name, s in stats.items():
        print(f"{name}: median {s['median_s']:.3f} s, min {s['min_s']:.3f} s, max {s['max_s']:.3f} s "
              f"({args.repeats} runs)")
    print(f"target: gspr --help under {TARGET_S} s: {'met' if stats['gspr --help']['median_s'] < TARGET_S else 'not met'}")
    print("costliest imports of gspr.cli (cumulative): " + ", ".join(f"{c['module']} {c['cumulative_ms']:.0f} ms"
                                                                     for c in costs))
    write_report(args.json, {"benchmark": "cli_startup", "command": command(), "machine": machine(),
                             "params": {"repeats": args.repeats}, "target_s": TARGET_S, "runs": stats,
                             "imports": costs, "load_average_before": load_before,
                             "load_average_after": load_average()})


if __name__ == "__main__":
    main()
