"""How well `diagnose --kinds` names a fault kind and fits its magnitude and onset: run by hand.

    .venv/bin/python bench/diagnose_kinds.py [--runs 40] [--jobs 2] [--seed 0]

Each run has one random fittable kind (fuelsim.inference.fault_fit) with a random profile (abrupt
or incipient), a magnitude between 15 % and 60 % of the way (in the fit's coordinate) from no fault
to the far end of its range, an onset in [3, 25] s and an incipient duration in [2, 15] s; every
fifth run is healthy. The runs carry the default sensor noise and independent motor noise, on the
reference throttle. Prints each run, then the share of runs whose kind (and profile) is the most
probable hypothesis, the median errors, and the seconds per diagnosis as a ratio to one plain run.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import time

import numpy as np

from fuelsim.faults.catalogue import HEALTHY
from fuelsim.faults.kinds import FaultSpec
from fuelsim.faults.profiles import Profile
from fuelsim.inference.diagnose import diagnose
from fuelsim.inference.fault_fit import FITTED_KINDS, KIND_HYPOTHESES, toward_far_end
from fuelsim.inference.measurements import from_signals
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver

KINDS = FITTED_KINDS


def draw_fault(rng: np.random.Generator) -> FaultSpec | None:
    kind = KINDS[rng.integers(len(KINDS))]
    magnitude = toward_far_end(kind, rng.uniform(0.15, 0.6))
    onset = round(rng.uniform(3.0, 25.0) / 0.005) * 0.005
    if rng.random() < 0.5:
        return FaultSpec(kind, magnitude, Profile("abrupt", onset))
    return FaultSpec(kind, magnitude, Profile("incipient", onset, duration_s=round(rng.uniform(2.0, 15.0), 2)))


def one(index: int, seed: int) -> dict:
    solver = get_solver(DEFAULT_OPTIONS)
    rng = np.random.default_rng([seed, index])
    spec = None if index % 5 == 4 else draw_fault(rng)
    sensors = default_sensor_model(REFERENCE.signal_names)
    plan = plan_run(index, seed, HEALTHY, 0, {}, NoiseMode.independent, sensors, extra=(spec,) if spec else ())
    signals = simulate_run(plan, solver)
    started = time.perf_counter()
    diagnosis = diagnose(from_signals(signals, sensors), solver, kinds=KIND_HYPOTHESES)
    seconds = time.perf_counter() - started
    started = time.perf_counter()
    simulate_run(plan, solver)
    plain = time.perf_counter() - started
    best = diagnosis.ranking[0]
    truth = "healthy" if spec is None else spec.kind.key
    row = {"run": index, "truth": truth, "best": best.fault, "p": best.probability, "ratio": seconds / plain}
    if spec is not None:
        row |= {"profile": spec.profile.kind.value, "best_profile": best.profile, "magnitude": spec.magnitude,
                "onset_s": spec.profile.onset_s, "fitted": best.fitted}  # fmt: skip
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    get_solver(DEFAULT_OPTIONS).prepare_sensitivities(16)  # compiled once, before the workers load it
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(one, range(args.runs), [args.seed] * args.runs))
    kind_ok, profile_ok, magnitude_err, onset_err = [], [], [], []
    for row in rows:
        line = f"run {row['run']:3d} {row['truth']:28s} -> {row['best']:28s} p={row['p']:.3f}"
        if "profile" in row:
            fitted = row["fitted"]
            line += f" {row['profile']:10s} -> {row['best_profile'] or '-':10s}"
            line += f" m {row['magnitude']:.4g} -> {fitted.get('magnitude', float('nan')):.4g}"
            line += f" onset {row['onset_s']:.3f} -> {fitted.get('onset_s', float('nan')):.3f}"
            if row["best"] == row["truth"]:
                profile_ok.append(row["best_profile"] == row["profile"])
                kind = next(k for k in KINDS if k.key == row["truth"])
                magnitude_err.append(abs(fitted["magnitude"] - row["magnitude"]) / (kind.upper - kind.lower))
                onset_err.append(abs(fitted["onset_s"] - row["onset_s"]))
        kind_ok.append(row["best"] == row["truth"])
        print(line)
    print(f"kind right in {np.mean(kind_ok):.3f} of {len(rows)} runs (healthy runs included)")
    if profile_ok:
        print(f"profile right in {np.mean(profile_ok):.3f} of the runs whose kind is right")
        print(f"median |magnitude error| {np.median(magnitude_err):.2e} of the kind's range")
        print(
            f"|onset error| median {np.median(onset_err):.3f} s, 90th percentile {np.percentile(onset_err, 90):.3f} s"
        )
    print(f"seconds per diagnosis: {np.median([r['ratio'] for r in rows]):.0f}x a plain run (median)")


if __name__ == "__main__":
    main()
