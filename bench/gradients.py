"""Cost of the signals' Jacobian: run by hand, prints figures (never part of the test suite).

    .venv/bin/python bench/gradients.py [--repeats R]

For one noisy pump-leakage run: the compiled trapezoid simulation (the baseline, measured in the same
invocation), its forward sensitivities for 1, 3 and 8 parameters (issue 12 bounds 3 by 2.5x and 8
by 4x the simulation), and, for scale, IDAS (interpreted) with and without sensitivities. Medians of
R repeats; the first call of each width also reports whether its library came from the cache.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from fuelsim.faults.catalogue import get_fault
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for
from fuelsim.solver.idas import IdasOptions, IdasSolver

EIGHT = ["pump_eta_vol", "injector_area", "chamber_pressure", "pump_displacement", "prv_leak_area",
         "fmu_area_max", "bypass_area_max", "boost_pressure"]  # fmt: skip


def seeds_for(model, p, names):
    seeds = np.zeros((p.size, len(names)))
    for j, name in enumerate(names):
        i = model.parameter_names.index(name)
        seeds[i, j] = p[i]
    return seeds


def median_time(call, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    plan = plan_run(3, 7, get_fault("pump_leakage"), 0, {}, NoiseMode("independent"))
    solver = get_solver(options_for("trapezoid"))
    model, inputs, p = solver.model, run_inputs(plan), np.array(plan.parameters.model_vector())
    base = median_time(lambda: solver.simulate(p, inputs), args.repeats)
    print(f"trapezoid simulate                 {base * 1e3:8.2f} ms   1.00x (baseline)")
    for names in (EIGHT[:1], EIGHT[:3], EIGHT):
        seeds = seeds_for(model, p, names)
        start = time.perf_counter()
        solver.sensitivities(p, inputs, seeds)
        first = time.perf_counter() - start
        t = median_time(lambda s=seeds: solver.sensitivities(p, inputs, s), args.repeats)
        print(f"trapezoid + {len(names)} sensitivities        {t * 1e3:8.2f} ms   {t / base:5.2f}x   "
              f"(first call {first:.1f} s: compile or cache)")  # fmt: skip
    idas = IdasSolver(model, IdasOptions())
    t_idas = median_time(lambda: idas.simulate(p, inputs), 3)
    print(f"idas simulate (rtol 1e-4)          {t_idas * 1e3:8.1f} ms   {t_idas / base:5.1f}x")
    t_sens = median_time(lambda: idas.sensitivities(p, inputs, seeds_for(model, p, EIGHT[:3])), 1)
    print(f"idas + 3 sensitivities             {t_sens * 1e3:8.1f} ms   {t_sens / base:5.1f}x")


if __name__ == "__main__":
    main()
