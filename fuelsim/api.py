"""The library functions behind the CLI: each returns data or raises a typed fuelsim error."""

from __future__ import annotations

import collections
import datetime
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import casadi
import numpy as np

from fuelsim import __version__
from fuelsim.data_schema import v1
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import COMPONENTS, FAULTS, Fault
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import SIGNAL_NAMES, SIGNAL_UNITS
from fuelsim.model.parameters import PARAMETERS
from fuelsim.model.phases import UID1_PHASES, UID2_PHASES, phase_labels
from fuelsim.model.randomisation import REFERENCE_DRAWS
from fuelsim.runs import DEFAULT_HEALTHY_RUNS, check_fixed, parameter_units, recorded_parameter_names
from fuelsim.solver.base import NEWTON_ABSTOL, SolverOptions
from fuelsim.sweep import DEFAULT_BATCH_SIZE, SweepSpec, check_execution, run_sweep

MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class DatasetRequest:
    """What `fuelsim run` asks for, validated on construction."""

    fault: Fault
    runs: int
    seed: int = 0
    fixed: Mapping[str, float] = field(default_factory=dict)
    noise: inp.NoiseMode = inp.NoiseMode.independent
    healthy_runs: int | None = None
    solver: SolverOptions = SolverOptions()

    def __post_init__(self):
        if not (1 <= self.runs <= MAX_RUNS):
            raise ParameterError(f"runs={self.runs} is out of range [1, {MAX_RUNS}]")
        if not (0 <= self.seed < 2**63):
            raise ParameterError(f"seed={self.seed} is out of range [0, 2^63)")
        if self.healthy_runs is not None and not (0 <= self.healthy_runs <= self.runs):
            raise ParameterError(f"healthy-runs={self.healthy_runs} is out of range [0, {self.runs}]")
        object.__setattr__(self, "fixed", check_fixed(self.fixed))

    @property
    def n_healthy(self) -> int:
        """Runs before the fault starts: all for `healthy`, else 50 (the reference) unless set."""
        if self.fault.id == 0:
            return self.runs
        return min(self.runs, DEFAULT_HEALTHY_RUNS) if self.healthy_runs is None else self.healthy_runs


@dataclass(frozen=True)
class Execution:
    """How a sweep is executed; never changes the data (see fuelsim.sweep)."""

    jobs: int = 1
    batch_size: int = DEFAULT_BATCH_SIZE
    executor: str = "processes"
    scheduler: str | None = None

    def __post_init__(self):
        check_execution(self.jobs, self.batch_size, self.executor, self.scheduler)


def solver_attributes(options: SolverOptions) -> dict[str, object]:
    """What a dataset records about the solver that produced it."""
    if options.method == "idas":
        return {"solver": "idas", "rtol": options.rtol, "atol": options.atol, "solver_step_s": float("nan")}
    return {
        "solver": "trapezoid",
        "solver_step_s": inp.SAMPLE_TIME_S,
        "newton_abstol": NEWTON_ABSTOL,
        "newton_abstol_units": "g/s (mass balances), bar (orifice drops)",
    }


def default_output_path(fault: Fault) -> Path:
    return Path("data") / f"{fault.name}.h5"


def generate_dataset(
    request: DatasetRequest,
    out: str | os.PathLike,
    overwrite: bool = False,
    command_line: str = "",
    progress: Callable[[int], None] | None = None,
    execution: Execution = Execution(),
    cancelled: Callable[[], bool] | None = None,
    resume: bool = False,
) -> Path:
    """Simulate every run of `request` and write the dataset to `out` atomically; returns the path.

    `cancelled` is polled between batches; when it returns True the sweep stops with
    KeyboardInterrupt; the checkpointed temporary file stays for `resume=True`, which continues an
    interrupted run of the same request and ends with the same data as an uninterrupted one.
    """
    names = recorded_parameter_names(request.fault, request.fixed)
    layout = v1.Layout(
        time_s=inp.time_grid_s(),
        signal_names=SIGNAL_NAMES,
        signal_units=SIGNAL_UNITS,
        uid1=phase_labels(UID1_PHASES),
        uid2=phase_labels(UID2_PHASES),
        parameter_names=names,
        parameter_units=parameter_units(names),
        health_names=COMPONENTS,
    )
    attrs = {
        "fault": request.fault.name,
        "fault_id": request.fault.id,
        "n_runs": request.runs,
        "healthy_runs": request.n_healthy,
        "seed": request.seed,
        "noise": request.noise.value,
        "sample_rate_hz": 1.0 / inp.SAMPLE_TIME_S,
        "duration_s": inp.DURATION_S,
        **solver_attributes(request.solver),
        "fixed_parameters": ", ".join(f"{k}={v!r}" for k, v in request.fixed.items()),
        "fuelsim_version": __version__,
        "casadi_version": casadi.__version__,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command_line": command_line,
    }
    spec = SweepSpec(
        dataset_seed=request.seed,
        fault=request.fault.name,
        healthy_runs=request.n_healthy,
        fixed=tuple(request.fixed.items()),
        noise=request.noise.value,
        solver=request.solver,
        parameter_names=names,
    )
    with v1.DatasetWriter(out, request.runs, layout, attrs, overwrite=overwrite, resume=resume) as writer:
        if progress is not None and writer.committed:
            progress(writer.committed)
        for batch in run_sweep(spec, request.runs, start=writer.committed, **execution.__dict__):
            for k, chunk in enumerate(batch.chunks):
                writer.write_run(
                    batch.start + k,
                    chunk,
                    batch.fault_ids[k],
                    batch.fault_names[k],
                    batch.health[k],
                    batch.params[k],
                    batch.seeds[k],
                )
            writer.checkpoint(batch.start + len(batch.chunks))
            if progress is not None:
                progress(len(batch.chunks))
            if cancelled is not None and cancelled():
                raise KeyboardInterrupt
        return writer.commit()


def fault_table() -> list[dict[str, object]]:
    """The fault catalogue as rows (id, name, component, change)."""
    return [{"id": f.id, "name": f.name, "component": f.component or "-", "change": f.change} for f in FAULTS]


def parameter_table() -> list[dict[str, object]]:
    """Every registered parameter with unit, default, range and whether it is drawn per run."""
    drawn = {d.parameter for d in REFERENCE_DRAWS}
    return [
        {
            "name": p.name,
            "unit": p.unit,
            "default": p.default,
            "lower": p.lower,
            "upper": p.upper,
            "drawn": p.name in drawn,
            "role": p.role,
            "description": p.description,
            "section": p.section,
        }
        for p in PARAMETERS
    ]


def dataset_info(path: str | os.PathLike) -> dict[str, object]:
    """A summary of a validated dataset: attributes, signals, labels and sizes."""
    with v1.open_dataset(path) as f:
        counts = collections.Counter(v1.decode_strings(f["labels/fault_name"][()]))
        return {
            "path": str(path),
            "attrs": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()},
            "shape": f["signals"].shape,
            "signals": v1.names_and_units(f["signals"]),
            "parameters": v1.names_and_units(f["params"]),
            "runs_per_label": dict(counts),
            "file_size_bytes": Path(path).stat().st_size,
        }
