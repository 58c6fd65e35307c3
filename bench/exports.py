"""Export cost of one dataset: run by hand, prints figures (never part of the test suite).

    .venv/bin/python bench/exports.py [PATH] [--runs N]

Without PATH it first writes a pump-leakage dataset of N runs (default 1000). Prints the wall time
and the peak RSS of each export (CSV in the reference layout, parquet in long format) and the sizes
of the HDF5, CSV and parquet files.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

FUELSIM = str(Path(sys.executable).with_name("fuelsim"))


def timed(command: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS [MB] of a command (sampled every 20 ms)."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    handle, peak = psutil.Process(proc.pid), 0
    while proc.poll() is None:
        with contextlib.suppress(psutil.Error):
            peak = max(peak, handle.memory_info().rss)
        time.sleep(0.02)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr.read().decode())
    return time.perf_counter() - start, peak / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", nargs="?", type=Path)
    parser.add_argument("--runs", type=int, default=1000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = args.path
        if path is None:
            path = folder / "pump_leakage.h5"
            seconds, _ = timed(
                [FUELSIM, "run", "--fault", "pump_leakage", "--runs", str(args.runs), "--out", str(path)]
            )
            print(f"generated {path.name}: {args.runs} runs in {seconds:.1f} s")
        sizes = {"hdf5": path.stat().st_size}
        for fmt in ("csv", "parquet"):
            out = folder / f"export.{fmt}"
            seconds, rss = timed([FUELSIM, "export", str(path), "--format", fmt, "--out", str(out)])
            sizes[fmt] = out.stat().st_size
            print(f"export {fmt:8s} {seconds:6.1f} s wall, peak RSS {rss:5.0f} MB, {sizes[fmt] / 1e6:7.0f} MB")
        print("file sizes: " + ", ".join(f"{k} {v / 1e6:.0f} MB" for k, v in sizes.items()))


if __name__ == "__main__":
    main()
