"""The optional physics parts (docs/model.md#optional-physics): their cost, IDAS agreement and the fuel
temperature mission acceptance. Run by hand, prints figures (never part of the test suite).

    .venv/bin/python bench/physics.py [--runs 1000] [--cost-runs 40]

(a) cost per run of simulate_run, serial, as ratios to the plain reference run, the two alternated
    run by run in one process: every part off (the reference model), each part on, every part on (the temperature
    as a constant and as a random mission, the varying run), sensor dynamics on every signal, and
    every part with sensor dynamics on every signal;
(b) the compiled trapezoid against IDAS (rtol 1e-8) with the parts on: the worst relative
    difference over all signals and samples, as tests/solver/test_trapezoid.py measures it today,
    and against IDAS at rtol 1e-11 (converged on the drive, where 1e-8 is not:
    docs/model.md#electric-drive) that and the worst difference relative to each signal's largest value;
(c) the mission acceptance: --runs runs with a random fuel temperature in -40 ... +50 degC (the
    temperature part on; and every part on), the solver failures and the worst mass-balance
    residual of node P and the chain's end, relative to the pump flow.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "model"))

from test_physics import node_balances  # noqa: E402  (the balance the acceptance test uses)

from fuelsim.errors import SolverError  # noqa: E402
from fuelsim.faults.catalogue import get_fault  # noqa: E402
from fuelsim.model.circuit import REFERENCE, Physics, build_circuit  # noqa: E402
from fuelsim.model.inputs import NoiseMode  # noqa: E402
from fuelsim.model.sensors import from_table  # noqa: E402
from fuelsim.pipeline.runs import Mission, plan_run, simulate_run  # noqa: E402
from fuelsim.solver.backends import get_solver  # noqa: E402
from fuelsim.solver.base import options_for  # noqa: E402

ALL = Physics(temperature=True, cavitation=True, drive=True)
DYNAMICS = {name: {"std": 0.0, "dynamics": {"time_constant_s": 0.01, "delay_samples": 1, "update_period_s": 0.01}}
            for name in REFERENCE.signal_names}  # fmt: skip


def plans(n: int, physics: Physics, mission=None, sensors=None):
    fault = get_fault("pump_leakage")
    return [plan_run(i, 1, fault, 50, {}, NoiseMode.independent, sensors, mission=mission, physics=physics)
            for i in range(n)]  # fmt: skip


def cost_ratio(physics: Physics, n: int, mission=None, sensors=None) -> tuple[float, float]:
    """(median CPU s of the plain run, that of `physics`'s runs / the plain run's), the two alternated
    run by run, so that the machine's changing load falls on both alike."""
    trapezoid = options_for("trapezoid")
    cases = [(get_solver(trapezoid, build_circuit()), plans(n, Physics())),
             (get_solver(trapezoid, build_circuit(physics=physics)), plans(n, physics, mission, sensors))]  # fmt: skip
    times: list[list[float]] = [[], []]
    for solver, todo in cases:
        simulate_run(todo[0], solver)  # compiled (or loaded) and warm
    for i in range(n):
        for (solver, todo), spent in zip(cases, times, strict=True):
            start = time.process_time()  # CPU time of this process: the machine's other load does not count
            simulate_run(todo[i], solver)
            spent.append(time.process_time() - start)
    base = statistics.median(times[0])
    return base, statistics.median(times[1]) / base


def idas_agreement(physics: Physics, mission=None, n: int = 3, rtol: float = 1e-8) -> tuple[float, float]:
    """(sample by sample, against each signal's largest value): the worst relative differences."""
    fast = get_solver(options_for("trapezoid"), build_circuit(physics=physics))
    careful = get_solver(options_for("idas", rtol=rtol, atol=rtol * 1e-2), build_circuit(physics=physics))
    worst, of_range = 0.0, 0.0
    for plan in plans(n, physics, mission)[:n]:
        y, y_ref = simulate_run(plan, fast), simulate_run(plan, careful)
        scale = np.maximum(np.abs(y_ref).max(axis=0), 1e-300)
        worst = max(worst, float((np.abs(y - y_ref) / np.maximum(np.abs(y_ref), 1e-6 * scale)).max()))
        of_range = max(of_range, float((np.abs(y - y_ref).max(axis=0) / scale).max()))
    return worst, of_range


def mission(physics: Physics, n: int) -> tuple[int, float, float, float]:
    model = build_circuit(physics=physics)
    solver = get_solver(options_for("trapezoid"), model)
    failures, worst, t_min, t_max = 0, 0.0, np.inf, -np.inf
    j = model.index("output", "T_Fuel")
    for i in range(n):
        plan = plan_run(i, 7, get_fault("healthy"), 0, {}, NoiseMode.independent, physics=physics,
                        mission=Mission(throttle="random", speed="random", temperature="random"))  # fmt: skip
        try:
            y = simulate_run(plan, solver)
            worst = max(worst, float(np.abs(node_balances(model, solver, plan)).max()))
        except SolverError as exc:
            failures += 1
            print(f"  run {i}: {exc}")
            continue
        t_min, t_max = min(t_min, y[:, j].min()), max(t_max, y[:, j].max())
    return failures, worst, t_min - 273.15, t_max - 273.15


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs of the mission acceptance")
    parser.add_argument("--cost-runs", type=int, default=40)
    args = parser.parse_args()
    n = args.cost_runs
    cost_ratio(Physics(), n)  # the first measurement of a process runs slow: not the baseline
    print(f"(a) cost per run, ratio to the plain run (in ms), {n} runs each alternated with plain ones")
    sensors = from_table("bench", DYNAMICS, REFERENCE.signal_names, "bench")
    for label, physics, mission_, sensors_ in (
        ("every part off", Physics(), None, None),
        ("temperature (constant)", Physics(temperature=True), None, None),
        ("temperature (random mission, varying run)", Physics(temperature=True), Mission(temperature="random"), None),
        ("cavitation", Physics(cavitation=True), None, None),
        ("drive", Physics(drive=True), None, None),
        ("every part on, constant temperature", ALL, None, None),
        ("every part on, random temperature mission", ALL, Mission(temperature="random"), None),
        ("sensor dynamics on all 13 signals", Physics(), None, sensors),
        ("every part + sensor dynamics, constant T", ALL, None, sensors),
        ("every part + sensor dynamics, random T mission", ALL, Mission(temperature="random"), sensors),
    ):
        base, ratio = cost_ratio(physics, n, mission_, sensors_)
        print(f"  {label:45s} {ratio:5.2f}x  ({base * 1e3:.1f})")
    print("(b) trapezoid vs IDAS, worst relative difference over signals and samples, 3 runs: at rtol 1e-8, and at")
    print("    rtol 1e-11 sample by sample and against each signal's largest value")
    for label, physics, mission_ in (
        ("every part off", Physics(), None),
        ("temperature and cavitation", Physics(temperature=True, cavitation=True), None),
        (
            "temperature mission and cavitation",
            Physics(temperature=True, cavitation=True),
            Mission(temperature="random"),
        ),
        ("drive", Physics(drive=True), None),
        ("every part on", ALL, None),
    ):
        try:
            loose = idas_agreement(physics, mission_)[0]
            tight, of_range = idas_agreement(physics, mission_, rtol=1e-11)
            print(f"  {label:45s} {loose:.2e}   {tight:.2e} {of_range:.2e}")
        except SolverError as exc:
            print(f"  {label:45s} IDAS failed: {str(exc)[-160:]}")
    for label, physics in (("temperature", Physics(temperature=True)), ("every part on", ALL)):
        start = time.perf_counter()
        failures, worst, low, high = mission(physics, args.runs)
        print(f"(c) {args.runs} random missions, -40 ... +50 degC fuel, {label}: {failures} solver failures, "
              f"worst mass balance {worst:.2e} of the pump flow, T_Fuel {low:.1f} ... {high:.1f} degC "
              f"({time.perf_counter() - start:.0f} s)")  # fmt: skip


if __name__ == "__main__":
    main()
