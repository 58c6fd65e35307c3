"""Throughput of the sweep engine: run by hand, prints figures (never part of the test suite).

    .venv/bin/python bench/throughput.py [--quick] [--jobs J]

(a) IDAS, interpreted, serial -- the baseline every "x vs (a)" ratio refers to, measured in the same
    invocation
(b) the compiled trapezoid back-end, serial: solver.simulate alone, and simulate_run (the whole work
    of one run that the workers share: its plan, inputs, simulation and sensor faults)
(c) the default (`fuelsim run`: trapezoid, all cores), through the real dataset writer, in-process
(d) end to end: `fuelsim run --fault pump_leakage --runs N` as a subprocess, HDF5 written and closed,
    with the peak RSS and the CPU time of its whole process tree; the parallel efficiency is its wall
    time over (serial simulate_run time of N runs) / J, which issue 7 bounds by 1.25
(e) the first-use compile time of the model (empty cache) and a cache hit
(f) the optional physics parts (docs/model.md#optional-physics): simulate_run with every part on
    (the fuel temperature as a random mission, cavitation, the drive, a first-order lag, a delay
    and a 10 ms update on all 13 reference signals), as a ratio to (b)'s plain simulate_run,
    alternated in one process; issue 22 bounds it by 2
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
from fuelsim.pipeline.runs import plan_run, run_inputs, simulate_run
from fuelsim.pipeline.sweep import default_jobs
from fuelsim.solver.backends import get_solver
from fuelsim.solver.idas import IdasOptions, IdasSolver
from fuelsim.solver.trapezoid import TrapezoidOptions

FUELSIM = str(Path(sys.executable).with_name("fuelsim"))


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def plans(n: int, seed: int = 1):
    return [plan_run(i, seed, get_fault("pump_leakage"), 50, {}, NoiseMode.independent) for i in range(n)]


def serial_simulate(method: str, n: int) -> dict:
    """solver.simulate per run; (a) is IDAS as CasADi interprets it (get_solver would JIT-compile it)."""
    solver = IdasSolver(build_circuit(), IdasOptions(), jit=False) if method == "idas" else get_solver()
    cases = [(np.array(p.parameters.model_vector()), run_inputs(p)) for p in plans(n)]
    solver.simulate(*cases[0])  # warm
    times, cpu0 = [], cpu_seconds()
    for p, inputs in cases:
        start = time.perf_counter()
        solver.simulate(p, inputs)
        times.append(time.perf_counter() - start)
    return {"per_run_s": statistics.median(times), "core_s_per_run": (cpu_seconds() - cpu0) / n}


def serial_runs(n: int) -> dict:
    """simulate_run of n runs in this process: the work a sweep distributes over its workers."""
    solver = get_solver(TrapezoidOptions())
    todo = plans(n, seed=0)
    simulate_run(todo[0], solver)
    start, cpu0 = time.perf_counter(), cpu_seconds()
    for plan in todo:
        simulate_run(plan, solver)
    wall = time.perf_counter() - start
    return {"wall_s": wall, "per_run_s": wall / n, "core_s_per_run": (cpu_seconds() - cpu0) / n}


class TreeMonitor:
    """Samples the summed RSS of a process and all its descendants every 50 ms, and their CPU times."""

    def __init__(self, pid: int):
        self.process, self.peak, self._stop = psutil.Process(pid), 0, threading.Event()
        self.cpu: dict[int, float] = {}
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            try:
                members = [self.process, *self.process.children(recursive=True)]
                self.peak = max(self.peak, sum(p.memory_info().rss for p in members))
                for member in members:
                    times = member.cpu_times()
                    self.cpu[member.pid] = times.user + times.system
            except psutil.Error:
                pass
            time.sleep(0.05)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def default_sweep(n: int, folder: Path, jobs: int) -> dict:
    request = api.DatasetRequest(fault=get_fault("pump_leakage"), runs=n, seed=0)
    start, own = time.perf_counter(), cpu_seconds()
    with TreeMonitor(os.getpid()) as tree:
        api.generate_dataset(request, folder / "sweep.h5", execution=api.Execution(jobs=jobs))
    wall = time.perf_counter() - start
    workers = sum(cpu for pid, cpu in tree.cpu.items() if pid != os.getpid())
    core_s = cpu_seconds() - own + workers
    return {"per_run_s": wall / n, "core_s_per_run": core_s / n, "peak_rss_mb": tree.peak / 1e6}


def end_to_end(n: int, folder: Path, jobs: int, solver: str = "trapezoid") -> dict:
    out = folder / f"pump_leakage_{solver}_{n}.h5"
    command = [FUELSIM, "run", "--fault", "pump_leakage", "--runs", str(n), "--solver", solver, "--out", str(out),
               "--jobs", str(jobs), "--overwrite"]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    with TreeMonitor(proc.pid) as tree:
        _, stderr = proc.communicate()
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(stderr.decode())
    return {"wall_s": wall, "cpu_s": sum(tree.cpu.values()), "writer_cpu_s": tree.cpu.get(proc.pid, 0.0),
            "peak_rss_mb": tree.peak / 1e6, "file_mb": out.stat().st_size / 1e6}  # fmt: skip


def first_compile(cache: Path) -> tuple[float, float]:
    code = "import time; t = time.perf_counter(); from fuelsim.solver.backends import get_solver; get_solver(); "
    code += "print(time.perf_counter() - t)"
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(cache)}
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(first.stdout.split()[-1]), float(second.stdout.split()[-1])


def every_part_ratio(n: int) -> tuple[float, float]:
    """(plain, every part) median CPU seconds of simulate_run, measured in alternation."""
    from fuelsim.model.circuit import REFERENCE, Physics
    from fuelsim.model.sensors import from_table
    from fuelsim.pipeline.runs import Mission

    every = Physics(temperature=True, cavitation=True, drive=True)
    lag = {"std": 0.0, "dynamics": {"time_constant_s": 0.01, "delay_samples": 1, "update_period_s": 0.01}}
    sensors = from_table("bench", {name: lag for name in REFERENCE.signal_names}, REFERENCE.signal_names, "bench")
    fault = get_fault("pump_leakage")
    cases = {
        "plain": (get_solver(TrapezoidOptions()), [plan_run(i, 1, fault, 50, {}, NoiseMode.independent)
                                                   for i in range(n)]),
        "every": (get_solver(TrapezoidOptions(), build_circuit(physics=every)),
                  [plan_run(i, 1, fault, 50, {}, NoiseMode.independent, sensors, physics=every,
                            mission=Mission(temperature="random")) for i in range(n)]),
    }  # fmt: skip
    times: dict[str, list[float]] = {key: [] for key in cases}
    for solver, todo in cases.values():
        simulate_run(todo[0], solver)  # compiled and warm
    for i in range(n):
        for key, (solver, todo) in cases.items():
            start = time.process_time()
            simulate_run(todo[i], solver)
            times[key].append(time.process_time() - start)
    return statistics.median(times["plain"]), statistics.median(times["every"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs (about a minute)")
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="workers for (c) and (d)")
    args = parser.parse_args()
    jobs = args.jobs
    n_idas, n_fast, n_sweep, e2e = (5, 40, 200, (300,)) if args.quick else (20, 200, 400, (200, 1000))
    print(f"fuelsim throughput, {default_jobs()} cores, {jobs} workers, {'quick' if args.quick else 'full'} mode")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        compile_s, hit_s = first_compile(folder / "cache")
        idas = serial_simulate("idas", n_idas)
        fast = serial_simulate("trapezoid", n_fast)
        serial = {n: serial_runs(n) for n in e2e}
        sweep = default_sweep(n_sweep, folder, jobs)
        runs = {(n, "trapezoid"): end_to_end(n, folder, jobs) for n in e2e}
        serial_e2e = end_to_end(e2e[-1], folder, 1)
        if not args.quick:
            runs[(e2e[-1], "idas")] = end_to_end(e2e[-1], folder, jobs, "idas")
    base = idas["per_run_s"]
    print(f"{'back-end':44s} {'runs/s':>9s} {'core-s/run':>11s} {'x vs (a)':>9s}")
    rows = [("(a) idas, interpreted, serial", idas), ("(b) trapezoid, compiled, serial (simulate)", fast),
            ("(b) trapezoid, serial simulate_run", serial[e2e[-1]]),
            (f"(c) default, {jobs} workers, with HDF5 write", sweep)]  # fmt: skip
    for label, r in rows:
        print(f"{label:44s} {1 / r['per_run_s']:9.2f} {r['core_s_per_run']:11.4f} {base / r['per_run_s']:9.1f}")
    print(f"(c) peak RSS of the sweep process tree: {sweep['peak_rss_mb']:.0f} MB")
    for (n, solver), r in [*runs.items(), ((e2e[-1], "trapezoid, --jobs 1"), serial_e2e)]:
        print(f"(d) fuelsim run --runs {n} --solver {solver}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} core-s "
              f"({r['writer_cpu_s']:.1f} in the writing process), peak RSS {r['peak_rss_mb']:.0f} MB, "
              f"file {r['file_mb']:.0f} MB")  # fmt: skip
    n = e2e[-1]
    parallel = runs[(n, "trapezoid")]["wall_s"]
    print(f"(d) parallel efficiency, {n} runs on {jobs} workers: wall / (serial / {jobs}) = "
          f"{parallel / (serial_e2e['wall_s'] / jobs):.2f} against `--jobs 1` end to end, "
          f"{parallel / (serial[n]['wall_s'] / jobs):.2f} against serial simulate_run alone")  # fmt: skip
    print(f"(e) first use (compile) {compile_s:.2f} s; a second process has the solver from the cache in {hit_s:.3f} s")
    plain, every = every_part_ratio(n_fast)
    print(f"(f) every physics part on (random temperature mission, drive, cavitation, sensor dynamics on 13 signals): "
          f"{every * 1e3:.1f} ms CPU per run against {plain * 1e3:.1f} ms plain, {every / plain:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
