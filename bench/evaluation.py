"""The evaluation report on a suite of 200 runs per dataset: run by hand, prints the tables.

    .venv/bin/python bench/evaluation.py [--runs 200] [--seeds 3] [--folder DIR]

Generates the suite (unless DIR holds one already), then `fuelsim evaluate --detector all` (with
the extra fuelsim[ml] installed, the RNN-VAE too: about 2 more minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--folder", type=Path, default=None)
    args = parser.parse_args()
    fuelsim = [sys.executable, "-m", "fuelsim"]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.folder or Path(tmp) / "suite"
        if not (folder / "manifest.json").is_file():
            started = time.perf_counter()
            subprocess.run([*fuelsim, "suite", "--out", str(folder), "--runs", str(args.runs)], check=True)
            print(f"suite of {args.runs} runs per dataset in {time.perf_counter() - started:.1f} s")
        started = time.perf_counter()
        subprocess.run([*fuelsim, "evaluate", "--data", str(folder), "--detector", "all", "--seeds", str(args.seeds)],
                       check=True)  # fmt: skip
        print(f"evaluated in {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()
