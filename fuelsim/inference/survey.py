"""Diagnosing many runs of a dataset in parallel, and the confusion table of the results
(docs/model.md#diagnose).

Runs are independent, so they go to forkserver worker processes (`fuelsim.processes`), each loading
the compiled run and sensitivity functions from the compile cache that this process fills first.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import logging
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fuelsim.errors import WorkerError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.inference.diagnose import Diagnosis, diagnose
from fuelsim.inference.measurements import fault_rows, load_measurement
from fuelsim.inference.physics_inputs import dataset_physics
from fuelsim.model.randomisation import REFERENCE_DRAWS
from fuelsim.model.sensors import SensorModel
from fuelsim.solver.base import Options


@dataclass(frozen=True)
class Survey:
    """Diagnoses of `runs`, with each run's true fault where the file records it (None for CSV)."""

    source: str
    diagnoses: tuple[Diagnosis, ...]
    truth: tuple[str | None, ...]
    seconds_per_diagnosis: float  # wall time / runs

    def confusion(self) -> dict[str, dict[str, int]]:
        """{true fault: {diagnosed fault: runs}}, rows and columns in catalogue order where present."""
        best = [canonical(d.best) for d in self.diagnoses]
        counts = Counter(zip(self.truth, best, strict=True))
        # the catalogue's faults in its order, then the kinds (diagnose --kinds) and others by name
        names = [f.name for f in FAULTS]
        order = names + sorted({t for t in self.truth if t and t not in names} | set(best) - set(names))
        rows = sorted({t or "unknown" for t in self.truth}, key=lambda n: order.index(n) if n in order else len(order))
        columns = [n for n in order if n in best]
        return {r: {c: counts[(None if r == "unknown" else r, c)] for c in columns} for r in rows}

    def accuracy(self) -> float | None:
        known = [(t, canonical(d.best)) for t, d in zip(self.truth, self.diagnoses, strict=True) if t is not None]
        return sum(t == b for t, b in known) / len(known) if known else None

    def to_json(self) -> dict:
        return {
            "source": self.source,
            "runs": [{**d.to_json(), "true_fault": t} for d, t in zip(self.diagnoses, self.truth, strict=True)],
            "confusion": self.confusion(),
            "accuracy": self.accuracy(),
            "seconds_per_diagnosis": self.seconds_per_diagnosis,
        }


def true_faults(path: str | os.PathLike, runs: Sequence[int]) -> list[str | None]:
    """Each run's faults as the dataset records them (the /faults table of a v2 file: a preset's
    name, or component.kind with @signal for a sensor kind, several joined by " + " in name order);
    None for a CSV, which carries no labels."""
    if str(path).lower().endswith(".csv"):
        return [None] * len(runs)
    from fuelsim.io.reader import Dataset

    rows = fault_rows(path, runs)
    with Dataset(path) as ds:
        names = [str(ds.fault_names[r]) for r in runs]
    out = []
    for run, name in zip(runs, names, strict=True):
        labels = [_label(row) for row in rows[int(run)]]
        out.append(canonical(" + ".join(labels)) if labels else name)
    return out


def _label(row: dict) -> str:
    if row.get("preset"):
        return str(row["preset"])
    signal = row.get("signal") or ""
    return f"{row['component']}.{row['kind']}" + (f"@{signal}" if signal else "")


def canonical(label: str) -> str:
    """A hypothesis's label with its faults in name order (a pair is the same whichever came first)."""
    return " + ".join(sorted(label.split(" + ")))


def prepare(solver, kinds: bool, parts: tuple[str, ...] = ()) -> None:
    """Compile (or load) the sensitivity widths a diagnosis uses, ahead of the workers."""
    from fuelsim.inference.hypotheses import circuit_kinds

    solver.prepare_sensitivities(len(REFERENCE_DRAWS))
    if kinds:
        # the screen's tangents, nuisances
        solver.prepare_sensitivities(len(circuit_kinds(parts)) + len(REFERENCE_DRAWS))
        for k in range(4, 9):
            solver.prepare_sensitivities(k, varying=True)  # the kinds' fits, one or two faults


@functools.lru_cache(maxsize=2)
def _solver(options: Options, parts: tuple[str, ...] = ()):
    from fuelsim.solver.backends import get_solver, physics_model

    return get_solver(options, physics_model(parts))


def diagnose_one(path: str, run: int, options: Options, sensors: SensorModel | None, kinds: bool = False) -> Diagnosis:
    """One run's diagnosis (in a worker: the solver of the file's model built once per process, from
    the cache); with `kinds`, the fault kinds' hypotheses too."""
    measurement = load_measurement(path, run, sensors)
    return diagnose(measurement, _solver(options, measurement.physics), kinds=kinds)


def survey(
    path: str | os.PathLike,
    runs: Sequence[int],
    options: Options,
    sensors: SensorModel | None = None,
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
    kinds: bool = False,
) -> Survey:
    """Diagnose `runs` of `path` on `jobs` processes (with `kinds`, the fault kinds too); results in
    run order."""
    import time

    from fuelsim.pipeline.sweep import start_worker
    from fuelsim.processes import child_context

    started = time.perf_counter()
    level = logging.getLogger("fuelsim").getEffectiveLevel()
    truth = true_faults(path, runs)
    parts = dataset_physics(path)
    solver = _solver(options, parts)
    prepare(solver, kinds, parts)  # compiled here once; the workers load it from the cache
    results: list[Diagnosis] = []
    if jobs == 1 or len(runs) == 1:
        for run in runs:
            if cancelled is not None and cancelled():
                raise KeyboardInterrupt
            results.append(diagnose_one(str(path), run, options, sensors, kinds))
            if progress is not None:
                progress(1)
    else:
        pool = cf.ProcessPoolExecutor(
            min(jobs, len(runs)), mp_context=child_context(), initializer=start_worker, initargs=(level,)
        )
        try:
            futures = [pool.submit(diagnose_one, str(path), run, options, sensors, kinds) for run in runs]
            for future in futures:
                while True:
                    try:
                        results.append(future.result(timeout=0.2))
                        break
                    except cf.TimeoutError:
                        if cancelled is not None and cancelled():
                            raise KeyboardInterrupt from None
                if progress is not None:
                    progress(1)
        except cf.process.BrokenProcessPool:
            raise WorkerError(
                "a worker process died before returning its diagnosis (killed, or out of memory?)"
            ) from None
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
    elapsed = time.perf_counter() - started
    return Survey(str(path), tuple(results), tuple(truth), elapsed / max(len(runs), 1))
