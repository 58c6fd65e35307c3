"""Throughput of the sweep engine: run by hand, prints figures (never part of the test suite).

    .venv/bin/python bench/throughput.py [--quick]

(a) IDAS, interpreted, serial -- the baseline every ratio refers to, measured in the same invocation
(b) the compiled trapezoid back-end, serial
(c) the default (`fuelsim run`: trapezoid, all cores), through the real dataset writer
(d) end to end: `fuelsim run --fault pump_leakage --runs N` as a subprocess, HDF5 written and closed,
    with the peak RSS of its whole process tree for two sweep sizes
(e) the first-use compile time of the model (empty cache) and a cache hit
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from fuelsim import api
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.circuit import build_circuit
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.pipeline.sweep import default_jobs
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for
from fuelsim.solver.idas import IdasOptions, IdasSolver

FUELSIM = str(Path(sys.executable).with_name("fuelsim"))


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def serial(method: str, n: int) -> dict:
    # (a) is IDAS as CasADi interprets it (get_solver would JIT-compile its model functions).
    solver = (
        IdasSolver(build_circuit(), IdasOptions(), jit=False) if method == "idas" else get_solver(options_for(method))
    )
    plans = [plan_run(i, 1, get_fault("pump_leakage"), 50, {}, NoiseMode.independent) for i in range(n)]
    solver.simulate(np.array(plans[0].parameters.model_vector()), run_inputs(plans[0]))  # warm
    times = []
    cpu0 = cpu_seconds()
    for plan in plans:
        start = time.perf_counter()
        solver.simulate(np.array(plan.parameters.model_vector()), run_inputs(plan))
        times.append(time.perf_counter() - start)
    return {"per_run_s": statistics.median(times), "core_s_per_run": (cpu_seconds() - cpu0) / n}


class PeakRss:
    """Samples the summed RSS of a process and its children every 50 ms, and the children's CPU time."""

    def __init__(self, pid: int):
        self.process, self.peak, self._stop = psutil.Process(pid), 0, threading.Event()
        self.children_cpu: dict[int, float] = {}
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            try:
                children = self.process.children(recursive=True)
                self.peak = max(self.peak, sum(p.memory_info().rss for p in [self.process, *children]))
                for child in children:
                    times = child.cpu_times()
                    self.children_cpu[child.pid] = times.user + times.system
            except psutil.Error:
                pass
            time.sleep(0.05)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def default_sweep(n: int, folder: Path) -> dict:
    request = api.DatasetRequest(fault=get_fault("pump_leakage"), runs=n, seed=0)
    own = resource.getrusage(resource.RUSAGE_SELF)
    cpu0, start = own.ru_utime + own.ru_stime, time.perf_counter()
    with PeakRss(os.getpid()) as rss:
        api.generate_dataset(request, folder / "sweep.h5", execution=api.Execution(jobs=default_jobs()))
    wall = time.perf_counter() - start
    own = resource.getrusage(resource.RUSAGE_SELF)
    core_s = own.ru_utime + own.ru_stime - cpu0 + sum(rss.children_cpu.values())
    return {"per_run_s": wall / n, "core_s_per_run": core_s / n, "peak_rss_mb": rss.peak / 1e6}


def end_to_end(n: int, folder: Path, env: dict, solver: str = "trapezoid") -> dict:
    out = folder / f"pump_leakage_{solver}_{n}.h5"
    start = time.perf_counter()
    command = [FUELSIM, "run", "--fault", "pump_leakage", "--runs", str(n), "--solver", solver, "--out", str(out)]
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    with PeakRss(proc.pid) as rss:
        _, stderr = proc.communicate()
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(stderr.decode())
    return {"wall_s": wall, "peak_rss_mb": rss.peak / 1e6, "file_mb": out.stat().st_size / 1e6}


def first_compile(env_cache: Path) -> tuple[float, float]:
    code = "from fuelsim.solver.compiler import compile_function as c; from fuelsim.solver.trapezoid import "
    code += "trapezoid_run_function as t; from fuelsim.model.circuit import build_circuit as b; "
    code += "r = c(t(b(), 'plain')); print(r.compile_seconds, r.cache_hit)"
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(env_cache)}
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    start = time.perf_counter()
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert second.stdout.split()[1] == "True", "second use must hit the cache"
    return float(first.stdout.split()[0]), time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs (about a minute)")
    args = parser.parse_args()
    n_idas, n_fast, n_sweep, e2e = (5, 20, 100, (100, 300)) if args.quick else (20, 50, 400, (200, 1000))
    print(f"fuelsim throughput, {default_jobs()} cores, {'quick' if args.quick else 'full'} mode")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        compile_s, hit_s = first_compile(folder / "cache")
        idas = serial("idas", n_idas)
        fast = serial("trapezoid", n_fast)
        sweep = default_sweep(n_sweep, folder)
        env = {**os.environ}
        runs = {(n, "trapezoid"): end_to_end(n, folder, env) for n in e2e}
        runs[(e2e[-1], "idas")] = end_to_end(e2e[-1], folder, env, "idas")
    base = idas["per_run_s"]
    print(f"{'back-end':38s} {'runs/s':>9s} {'core-s/run':>11s} {'x vs (a)':>9s}")
    rows = [("(a) idas, interpreted, serial", idas), ("(b) trapezoid, compiled, serial", fast),
            (f"(c) default, {default_jobs()} workers, with HDF5 write", sweep)]  # fmt: skip
    for label, r in rows:
        print(f"{label:38s} {1 / r['per_run_s']:9.2f} {r['core_s_per_run']:11.4f} {base / r['per_run_s']:9.1f}")
    print(f"(c) peak RSS of the sweep process tree: {sweep['peak_rss_mb']:.0f} MB")
    for (n, solver), r in runs.items():
        print(f"(d) fuelsim run --fault pump_leakage --runs {n} --solver {solver}: {r['wall_s']:.1f} s wall, "
              f"peak RSS {r['peak_rss_mb']:.0f} MB, file {r['file_mb']:.0f} MB")  # fmt: skip
    print(f"(e) first-use compile {compile_s:.2f} s; a second process loads from the cache in {hit_s:.2f} s in all")


if __name__ == "__main__":
    main()
