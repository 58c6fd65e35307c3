"""How detectable is a fault from the logged signals? Effect sizes per window feature and phase.

    .venv/bin/python bench/detectability.py --data SUITE_DIR [--fault bypass_orifice] [--top 8]

For every window feature (mean, std, std of differences, min, max of each signal, windows of 200
samples) and operating phase (UID1/UID2 of the window's last sample), the standardised difference
between the fault's runs and the healthy runs: Cohen's d = (mean_fault - mean_healthy) / pooled std,
computed over the runs' window features (each run's per-phase mean first, so that a run counts
once). |d| well below 1 everywhere means the fault hides inside the runs' own spread (their
per-run draws of efficiency, injector area and chamber pressure); a fit of the model, which
estimates those draws, can still see it (`fuelsim diagnose`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import fuelsim
from fuelsim.evaluation.baselines import FEATURES, window_features


def run_features(path: Path, runs: range) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(n_runs, n_phases, n_features) per-run, per-phase mean window features, phases, feature names."""
    with fuelsim.load(path) as ds:
        x, labels = ds.windows(200, 100, runs=runs)
        names = [f"{f}({s})" for f in FEATURES for s in ds.signal_names]
    phases_all = np.char.add(np.char.add(labels["uid1"].astype(str), "/"), labels["uid2"].astype(str))
    phases = sorted(set(phases_all.tolist()))
    f = window_features(x)
    out = np.zeros((len(runs), len(phases), f.shape[1]))
    for i, run in enumerate(runs):
        for j, phase in enumerate(phases):
            rows = (labels["run"] == run) & (phases_all == phase)
            out[i, j] = f[rows].mean(axis=0)
    return out, np.array(phases), names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--fault", default="bypass_orifice")
    parser.add_argument("--top", type=int, default=8)
    args = parser.parse_args()
    with fuelsim.load(args.data / "healthy.h5") as ds:
        n_healthy = ds.n_runs
    with fuelsim.load(args.data / f"{args.fault}.h5") as ds:
        head, n_runs = int(ds.attrs["healthy_runs"]), ds.n_runs
    healthy, phases, names = run_features(args.data / "healthy.h5", range(n_healthy))
    faulty, _, _ = run_features(args.data / f"{args.fault}.h5", range(head, n_runs))
    pooled = np.sqrt((healthy.var(axis=0, ddof=1) + faulty.var(axis=0, ddof=1)) / 2)
    d = (faulty.mean(axis=0) - healthy.mean(axis=0)) / np.where(pooled > 0, pooled, np.inf)
    print(f"{args.fault}: {faulty.shape[0]} faulty runs against {healthy.shape[0]} healthy runs")
    print(f"largest |Cohen's d| over {d.size} feature x phase pairs: {np.nanmax(np.abs(d)):.2f}")
    order = np.argsort(-np.abs(d), axis=None)[: args.top]
    for flat in order:
        j, k = np.unravel_index(flat, d.shape)
        print(f"  d = {d[j, k]:+.2f}  {names[k]:28s} phase {phases[j]}")
    print(f"pairs with |d| > 1: {int((np.abs(d) > 1).sum())}; > 0.5: {int((np.abs(d) > 0.5).sum())}")


if __name__ == "__main__":
    main()
