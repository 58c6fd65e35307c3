"""Acceptance figures of `identify` and `diagnose` (issue 12): run by hand, prints tables.

    .venv/bin/python bench/identification.py [--seeds 5] [--runs 10] [--jobs N] [--all-faults]

identify: pump_eta_vol, injector_area and chamber_pressure of noisy leaky-pump runs (default sensor
model, one run per seed), errors against the stored truth, |error| / std error and the 95 % coverage;
the same runs logged exactly (error and iterations). diagnose: `--runs` noisy runs of healthy and
each parameter fault of the paper (with --all-faults also white noise and the sensor drops), the
confusion table and the wall time per diagnosis on `--jobs` processes, against one simulation of the
same process (the baseline of the ratio).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fuelsim import api
from fuelsim.faults.catalogue import get_fault
from fuelsim.inference.identify import COVERAGE_Z, identify
from fuelsim.inference.measurements import load_measurement
from fuelsim.inference.survey import survey
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

THREE = ["pump_eta_vol", "injector_area", "chamber_pressure"]
PARAMETER_FAULTS = ["healthy", "pump_leakage", "pump_displacement", "prv_leakage", "fmu_orifice", "bypass_orifice",
                    "high_boost_pressure"]  # fmt: skip
OTHER_FAULTS = ["white_noise", "sensor_drop_p_fmu", "sensor_drop_flow_engine1"]


def dataset(folder: Path, fault: str, runs: int, seed: int, sensors: str) -> Path:
    request = api.DatasetRequest(
        fault=get_fault(fault), runs=runs, seed=seed, healthy_runs=0, sensors=api.sensor_model(sensors)
    )
    return api.generate_dataset(request, folder / f"{fault}_{sensors}_{seed}.h5", execution=api.Execution(jobs=1))


def identify_table(folder: Path, seeds: int) -> None:
    solver = get_solver(options_for("trapezoid"))
    noisy, exact = (
        dataset(folder, "pump_leakage", seeds, 12, "default"),
        dataset(folder, "pump_leakage", seeds, 12, "off"),
    )
    print(f"identify: {', '.join(THREE)} of {seeds} leaky-pump runs (seed 12), default sensor noise")
    print("run  eta err     area err   press err   |z| eta  |z| area |z| press  iters  s")
    covered = np.zeros(3, int)
    for run in range(seeds):
        m = load_measurement(noisy, run)
        started = time.perf_counter()
        r = identify(m, solver, THREE)
        seconds = time.perf_counter() - started
        truth = m.true_parameters
        err = [r.estimates[THREE[0]] - truth[THREE[0]]] + [r.estimates[n] / truth[n] - 1 for n in THREE[1:]]
        z = [abs(r.estimates[n] - truth[n]) / r.std_errors[n] for n in THREE]
        covered += np.array(z) <= COVERAGE_Z
        print(f"{run:3d}  {err[0]:+.2e}  {err[1]:+.2e}  {err[2]:+.2e}  {z[0]:7.2f}  {z[1]:7.2f}  {z[2]:7.2f}  "
              f"{r.iterations:5d}  {seconds:.2f}  {'' if r.converged else 'NOT CONVERGED'}")  # fmt: skip
    coverage = ", ".join(f"{n} {c}/{seeds}" for n, c in zip(THREE, covered, strict=True))
    print(f"95 % intervals covering the truth: {coverage}")
    print("the same runs logged exactly:")
    for run in range(seeds):
        m = load_measurement(exact, run)
        r = identify(m, solver, THREE)
        worst = max(abs(r.estimates[n] / m.true_parameters[n] - 1) for n in THREE)
        print(f"{run:3d}  max relative error {worst:.1e}  iterations {r.iterations}  converged {r.converged}")


def diagnose_table(folder: Path, runs: int, jobs: int, faults: list[str]) -> None:
    solver = get_solver(options_for("trapezoid"))
    plan = plan_run(0, 0, get_fault("healthy"), 0, {}, NoiseMode.independent)
    p, inputs = np.array(plan.parameters.model_vector()), run_inputs(plan)
    started = time.perf_counter()
    for _ in range(20):
        solver.simulate(p, inputs)
    simulation = (time.perf_counter() - started) / 20
    truth, best, wall = [], [], 0.0
    for fault in faults:
        path = dataset(folder, fault, runs, 31, "default")
        result = survey(path, list(range(runs)), options_for("trapezoid"), None, jobs)
        wall += result.seconds_per_diagnosis * runs
        firsts = [d.best for d in result.diagnoses]
        truth += list(result.truth)
        best += firsts
        print(
            f"  {fault:26s} {sum(t == b for t, b in zip(result.truth, firsts, strict=True))}/{runs} first", flush=True
        )
    columns = [f for f in faults + sorted(set(best) - set(faults))]
    print("confusion (rows: true fault, columns: ranked first)")
    print(" " * 22 + " ".join(f"{c[:9]:>9s}" for c in columns))
    for t in faults:
        print(
            f"{t[:21]:21s} "
            + " ".join(f"{sum(1 for a, b in zip(truth, best, strict=True) if a == t and b == c):9d}" for c in columns)
        )
    n = len(truth)
    per = wall / n
    print(f"{n} diagnoses, {per:.2f} s each (wall, {jobs} jobs; {per * jobs:.2f} core-s) = "
          f"{per / simulation:.0f}x one simulation ({simulation * 1e3:.1f} ms)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--all-faults", action="store_true")
    parser.add_argument("--skip-identify", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        if not args.skip_identify:
            identify_table(Path(folder), args.seeds)
        faults = PARAMETER_FAULTS + (OTHER_FAULTS if args.all_faults else [])
        print(f"\ndiagnose: {args.runs} noisy runs (default sensors, seed 31) per fault")
        diagnose_table(Path(folder), args.runs, args.jobs, faults)


if __name__ == "__main__":
    main()
