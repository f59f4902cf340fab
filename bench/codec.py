"""Wire-codec benchmark on the real nuScenes frame: encoded size and encode/decode time per format.

    python bench/codec.py --json out/codec.json [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from bench._machine import command, load_average, machine
from gspr.data.codec import decode_window, encode_window
from gspr.data.loaders.nuscenes_frame import load_frame_window

REPO = Path(__file__).resolve().parents[1]


def timed(fn, repeats: int) -> dict[str, float]:
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return {"median_ms": 1e3 * statistics.median(samples), "min_ms": 1e3 * min(samples)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "nuscenes_mini_frame")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    window = load_frame_window(args.data)
    frame = window.current_frame
    raw_bytes = frame.lidar.nbytes + sum(len(c.encoded or b"") for c in frame.cameras)
    report = {"command": command(), "machine": machine(), "load_average_before": load_average(),
              "input": str(args.data), "repeats": args.repeats, "payload_bytes": raw_bytes, "formats": {}}
    for fmt in ("msgpack", "json"):
        data = encode_window(window, fmt)
        report["formats"][fmt] = {
            "bytes": len(data),
            "overhead_vs_payload": len(data) / raw_bytes,
            "encode": timed(lambda fmt=fmt: encode_window(window, fmt), args.repeats),
            "decode": timed(lambda data=data, fmt=fmt: decode_window(data, fmt), args.repeats),
        }
    report["load_average_after"] = load_average()
    for fmt, r in report["formats"].items():
        print(f"{fmt:8s} {r['bytes'] / 1e6:7.3f} MB ({r['overhead_vs_payload']:.3f}x payload)  "
              f"encode {r['encode']['median_ms']:6.1f} ms  decode {r['decode']['median_ms']:6.1f} ms (median of {args.repeats})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
