"""The library functions behind every CLI command: each returns data or raises a typed fuelsim error.

The CLI is a thin layer over this module (one call per command); scripts can use the same calls.
"""

from __future__ import annotations

import collections
import os
from collections.abc import Callable
from pathlib import Path

from fuelsim.checks import MAX_RUNS
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.files import has_hdf5_signature, missing_input
from fuelsim.io.reader import Dataset
from fuelsim.model.inputs import N_SAMPLES
from fuelsim.model.parameters import PARAMETERS
from fuelsim.model.randomisation import REFERENCE_DRAWS
from fuelsim.pipeline.generate import DatasetRequest, Execution, default_output_path, generate_dataset
from fuelsim.pipeline.recipe import OVERRIDES as RECIPE_OPTIONS
from fuelsim.pipeline.recipe import Recipe
from fuelsim.pipeline.suite import Suite, generate_suite
from fuelsim.solver.backends import BACKENDS, DEFAULT_SOLVER, options_for

__all__ = [
    "DEFAULT_SOLVER", "MAX_RUNS", "cache_clear", "cache_info", "DatasetRequest", "Execution", "N_SAMPLES", "Recipe",
    "RECIPE_OPTIONS", "codegen", "compare", "count_runs", "dataset_info", "default_output_path", "describe_solver",
    "diagnose_run", "diagnose_runs", "export_dataset", "fault_kind_table", "fmu", "fault_table", "generate_dataset",
    "generate_suite", "load_scenario", "monitor", "identify_run", "sensor_model", "stream", "Suite", "options_for",
    "parameter_table", "plot_run", "run_selection", "run_sensitivities", "topology", "validate_dataset"
]  # fmt: skip

EXPORT_FORMATS = ("csv", "parquet", "tsb-ad", "timeeval")


def validate_dataset(path: str | os.PathLike, manifest: str | os.PathLike | None = None, deep: int = 0):
    """Every check of `fuelsim validate` on one file, as a `fuelsim.validation.ValidationReport`.

    ParameterError for a path that names no file (a typo is not an invalid dataset) or a bad `deep`.
    """
    from fuelsim.checks import check_int
    from fuelsim.validation import validate_dataset as validate

    check_int("deep", deep, 0, 10_000)
    if problem := missing_input(path):
        raise ParameterError(problem)
    if not has_hdf5_signature(path):  # a CSV, a PNG: the wrong file, as for `info` and `plot` (exit 2)
        raise ParameterError(f"{path}: not an HDF5 file (no HDF5 signature); validate checks fuelsim HDF5 datasets")
    return validate(path, manifest=manifest, deep=deep)


def sensor_model(spec: str | os.PathLike):
    """The sensor model of `--sensor-noise` ("off": None, "default", or a TOML file)."""
    from fuelsim.model.circuit import REFERENCE
    from fuelsim.model.sensors import load_sensor_model

    return load_sensor_model(spec, REFERENCE.signal_names)


def _sensors_override(sensor_noise: str | None):
    """`--sensor-noise` of identify and diagnose: None (the file's; a CSV's the default sensors), or
    the sensor model named ("off": an exactly logged run)."""
    from fuelsim.inference.measurements import EXACT

    return None if sensor_noise is None else sensor_model(sensor_noise) or EXACT


def measurement(path, run: int, sensor_noise: str | None = None):
    """Run `run` of a dataset or a logged CSV as the data of a fit (`fuelsim.inference.measurements`),
    its weights from the sensor model `sensor_noise` names (None: the file's; a CSV's the default
    sensors; "off": an exactly logged run)."""
    from fuelsim.inference.measurements import load_measurement

    return load_measurement(path, run, _sensors_override(sensor_noise))


def _differentiable(solver: str, varying: bool = False, model=None):
    """The options and solver of back-end `solver` (for `model`: a log's, with its physics parts), which must give
    sensitivities (of runs with per-sample parameters too, if `varying`: diagnose --kinds); ParameterError if not."""
    from fuelsim.solver.backends import get_solver

    options = options_for(solver)
    backend = BACKENDS[solver]
    if not backend.capabilities.differentiable:
        raise ParameterError(f"solver {solver} gives no sensitivities; identify and diagnose need a differentiable one")
    if varying and not backend.capabilities.varying_sensitivities:
        have = ", ".join(n for n, b in BACKENDS.items() if b.capabilities.varying_sensitivities)
        raise ParameterError(
            f"--kinds needs the sensitivities of a run whose parameters vary ({have}); solver {solver} has none"
        )
    return options, get_solver(options, model)


def run_sensitivities(
    params: list[str],
    fault: str = "healthy",
    seed: int = 0,
    run: int = 0,
    fixed: dict[str, float] | None = None,
    solver: str = DEFAULT_SOLVER,
):
    """One run of `fault` (run `run` of a dataset with seed `seed`, motor noise independent, exact
    signals) and the Jacobian of its signals wrt the model parameters `params`, per unit of their
    logarithm: jacobian[i, j, c] = d signals[i, j] / d ln(params[c]). Returns
    (`fuelsim.solver.base.Sensitivities`, the parameter vector p, the run's inputs)."""
    import numpy as np

    from fuelsim.faults.catalogue import get_fault
    from fuelsim.inference.identify import check_fitted
    from fuelsim.model.inputs import NoiseMode
    from fuelsim.pipeline.runs import check_fixed, plan_run, run_inputs

    names = check_fitted(list(params))
    plan = plan_run(run, seed, get_fault(fault), 0, check_fixed(fixed or {}), NoiseMode.independent)
    _, the_solver = _differentiable(solver)
    p = np.array(plan.parameters.model_vector())
    seeds = np.zeros((p.size, len(names)))
    for c, name in enumerate(names):
        i = the_solver.model.parameter_names.index(name)
        seeds[i, c] = p[i]
    inputs = run_inputs(plan)
    return the_solver.sensitivities(p, inputs, seeds), p, inputs


def identify_run(
    path: str | os.PathLike,
    run: int,
    params: list[str],
    start: dict[str, float] | None = None,
    fixed: dict[str, float] | None = None,
    signals: list[str] | None = None,
    t_from_s: float = 0.0,
    t_to_s: float | None = None,
    sensor_noise: str | None = None,
    solver: str = DEFAULT_SOLVER,
    max_iterations: int = 30,
):
    """`fuelsim identify`: fit `params` to run `run` of a dataset (HDF5 or reference CSV), as a
    `fuelsim.inference.identify.Identification`. `sensor_noise` overrides the weights' sensor model."""
    from fuelsim.checks import check_int
    from fuelsim.inference.identify import identify

    check_int("--max-iterations", max_iterations, 1, 1000)
    logged = measurement(path, run, sensor_noise)
    _, the_solver = _differentiable(solver, model=logged.model)
    window = (t_from_s, t_to_s)
    return identify(logged, the_solver, params, start, fixed, signals, window, max_iterations=max_iterations)


def diagnose_run(
    path: str | os.PathLike,
    run: int,
    sensor_noise: str | None = None,
    solver: str = DEFAULT_SOLVER,
    kinds: bool = False,
):
    """`fuelsim diagnose --run K`: the catalogue's faults ranked by posterior probability for one run;
    with `kinds`, also every fault kind with its magnitude and onset fitted (`--kinds`)."""
    from fuelsim.inference.diagnose import diagnose

    logged = measurement(path, run, sensor_noise)
    _, the_solver = _differentiable(solver, varying=kinds, model=logged.model)
    return diagnose(logged, the_solver, kinds=kinds)


def diagnose_runs(
    path: str | os.PathLike,
    runs: str,
    jobs: int = 1,
    sensor_noise: str | None = None,
    solver: str = DEFAULT_SOLVER,
    progress: Callable[[int], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
    kinds: bool = False,
):
    """`fuelsim diagnose --runs a:b`: every selected run diagnosed on `jobs` processes, as a
    `fuelsim.inference.survey.Survey` (its `confusion()` is the confusion table); `kinds` as in
    `diagnose_run`."""
    from fuelsim.checks import check_int
    from fuelsim.inference.survey import survey

    check_int("--jobs", jobs, 1, 1024)
    if problem := missing_input(path):
        raise ParameterError(problem)
    selected = run_selection(path, runs)
    options, _ = _differentiable(solver, varying=kinds)
    return survey(path, selected, options, _sensors_override(sensor_noise), jobs, progress, cancelled, kinds)


def run_selection(path: str | os.PathLike, runs: str) -> list[int]:
    """The runs "a:b" or "k" selects from an HDF5 dataset or a reference-layout CSV."""
    from fuelsim.io.export import parse_runs

    if problem := missing_input(path):
        raise ParameterError(problem)
    if str(path).lower().endswith(".csv"):
        from fuelsim.inference.measurements import csv_run_count

        n_runs = csv_run_count(path)
    else:
        with Dataset(path) as ds:
            n_runs = ds.n_runs
    if n_runs == 0:
        raise ParameterError(f"{path} holds no complete run")
    return list(parse_runs(runs, n_runs))


def sensor_noise_name(attrs: dict) -> str:
    """How a dataset's signals were measured: "off" (exact) or the name of its sensor model."""
    import json

    text = attrs.get("sensor_noise")
    if not text:
        return "off"
    try:
        return str(json.loads(text)["name"])
    except (ValueError, KeyError, TypeError):
        return "unreadable"


def fault_table() -> list[dict[str, object]]:
    """The fault catalogue as rows (id, name, component, change)."""
    return [{"id": f.id, "name": f.name, "component": f.component or "-", "change": f.change} for f in FAULTS]


def load_scenario(path: str | os.PathLike):
    """A parsed, checked scenario file (`fuelsim.pipeline.scenario.Scenario`); ScenarioError (a
    ParameterError) naming the key and the reason for anything wrong."""
    from fuelsim.pipeline.scenario import load_scenario as load

    return load(path)


def fault_kind_table() -> list[dict[str, object]]:
    """Every fault kind: component, kind, magnitude unit, range, no-fault value, what it changes,
    the paper's health variable and the signals it can influence; presets name their kind."""
    from fuelsim.faults.kinds import KINDS, PRESET_KINDS

    presets: dict[str, list[str]] = {}
    for name, (key, *_) in PRESET_KINDS.items():
        presets.setdefault(key, []).append(name)
    return [
        {
            "component": k.component,
            "kind": k.kind,
            "unit": k.magnitude_unit(),
            "lower": k.lower,
            "upper": k.upper,
            "neutral": k.neutral,
            "changes": k.parameter or ("motor speed input" if k.target == "speed" else "one logged signal"),
            "health": k.health or "-",
            "influences": list(k.influences()),
            "presets": presets.get(k.key, []),
            "description": k.description,
        }
        for k in KINDS
    ]


def topology(
    fmt: str = "json", out: str | os.PathLike | None = None, overwrite: bool = False, physics: tuple[str, ...] = ()
) -> str:
    """`fuelsim topology`: the system description (json) or the graph (dot) of the circuit, with the
    optional `physics` parts on (docs/model.md#optional-physics); written to `out` (atomically) when given,
    returned as text either way."""
    from fuelsim.checks import check_choice
    from fuelsim.files import atomic_output, check_output_file, output_path
    from fuelsim.model.circuit import Physics, build_circuit
    from fuelsim.model.system import system_dot, system_json

    check_choice("--format", fmt, ("json", "dot"))
    model = build_circuit(physics=Physics.of(physics))
    text = system_json(model) if fmt == "json" else system_dot(model)
    if out is not None:
        target = check_output_file(output_path(out), overwrite)
        with atomic_output(target) as tmp:
            Path(tmp).write_text(text + ("\n" if not text.endswith("\n") else ""), encoding="utf-8")
    return text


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
            "group": p.group,
            "description": p.description,
            "section": p.section,
        }
        for p in PARAMETERS
    ]


def dataset_info(path: str | os.PathLike) -> dict[str, object]:
    """A summary of a validated dataset: attributes, signals, labels and sizes.

    Every dataset of the file is opened and its first element read (the signals' first run), so a
    file damaged anywhere in its structure is reported (SchemaError), not summarised.
    """
    with Dataset(path) as ds:
        ds.check_readable()
        return {
            "path": str(path),
            "attrs": ds.attrs,
            "shape": (ds.n_runs, ds.n_samples, ds.n_signals),
            "signals": list(ds.signal_units.items()),
            "parameters": list(ds.params.attrs["units"].items()),
            "runs_per_label": dict(collections.Counter(ds.fault_names.tolist())),
            "file_size_bytes": Path(path).stat().st_size,
            **(_fault_table_summary(ds) if ds.schema_version == 2 else {}),
        }


def _fault_table_summary(ds: Dataset) -> dict:
    """A v2 file's scenario tables: in how many runs each is present, and the share of faulty samples."""
    faults = ds.faults
    present = {label: int((faults["table"] == k).sum()) for k, label in enumerate(ds.fault_tables)}
    faulty = sum(int(ds.faulty_samples(r).sum()) for r in range(ds.n_runs))
    return {"fault_tables": present, "faulty_sample_fraction": faulty / (ds.n_runs * ds.n_samples)}


def describe_solver(attrs: dict) -> str:
    """One line about the back-end that wrote a dataset, from its attributes."""
    name = attrs.get("solver")
    if name in BACKENDS:
        return BACKENDS[name].describe(attrs)
    return f"{name} (not a back-end of this fuelsim)"


def count_runs(path: str | os.PathLike, runs: str | None) -> int:
    """How many runs a selection ("a:b", "k", or None for all) picks from a dataset."""
    from fuelsim.io.export import parse_runs

    with Dataset(path) as ds:
        return len(parse_runs(runs, ds.n_runs)) if runs else ds.n_runs


def export_dataset(
    path: str | os.PathLike,
    out: str | os.PathLike,
    fmt: str = "csv",
    runs: str | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    stitch: bool = False,
) -> Path:
    """Export runs of a dataset as `fmt`: csv (the reference layout), parquet (long format), or a
    folder for a detector benchmark, tsb-ad or timeeval (a series per run, or one with `stitch`, the
    per-sample fault labels as the label column; docs/data_schema.md#detector-exports)."""
    from fuelsim.io import detectors, export

    if fmt not in EXPORT_FORMATS:
        raise ParameterError(f"format {fmt!r} is not one of: {', '.join(EXPORT_FORMATS)}")
    if fmt in detectors.FORMATS:
        selected = None if runs is None else run_selection(path, runs)
        return detectors.export_detector_format(path, out, fmt, selected, stitch, overwrite, progress)
    if stitch:
        raise ParameterError(f"--stitch is for tsb-ad and timeeval; {fmt} stacks the runs already")
    writer = export.export_csv if fmt == "csv" else export.export_parquet
    return writer(path, out, runs=runs, overwrite=overwrite, progress=progress)


def plot_run(path: str | os.PathLike, run: int, out: str | os.PathLike | None = None) -> Path:
    """The reference figure set of one run as a PNG."""
    from fuelsim import plots

    return plots.plot_run(path, run, out=out)


def compare(path_a, path_b, runs: list[int] | None = None, out: str | os.PathLike | None = None) -> Path:
    """B's runs overlaid on A's with a difference panel, as a PNG."""
    from fuelsim import plots

    return plots.compare(path_a, path_b, runs=runs, out=out)


def codegen(folder: str | os.PathLike, overwrite: bool = False, with_derivatives: bool = False) -> list[Path]:
    """The model as C sources with a README; `with_derivatives`: also the run's forward and adjoint
    sweeps (fuelsim.casadi's compiled derivatives) and a C program that calls the adjoint."""
    from fuelsim.faults.catalogue import HEALTHY
    from fuelsim.model.inputs import NoiseMode
    from fuelsim.pipeline.runs import plan_run, run_inputs
    from fuelsim.solver.c_sources import ExampleRun, export_c_sources

    plan = plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.off)  # the reference run: healthy, seed 0, run 0, no motor noise
    example = ExampleRun(plan.parameters.model_vector(), run_inputs(plan).at_samples())
    return export_c_sources(Path(folder), overwrite=overwrite, with_derivatives=with_derivatives, example=example)


def fmu(out: str | os.PathLike, fault: str = "healthy", **options):
    """`fuelsim fmu`: the circuit as an FMI 2.0 FMU, Co-Simulation and Model Exchange (a `BuiltFmu`), its parameters
    at `fault`'s values; `options` of `build_fmu`: with_sources, overwrite, physics (docs/model.md#fmu)."""
    from fuelsim.fmu.build import build_fmu

    return build_fmu(out, fault=fault, **options)


def cache_info() -> dict[str, object]:
    """The compile cache: its folder, the compiler, every library and whether this fuelsim uses it.

    "Used" is every library the current fuelsim would load: each back-end's (runs, faults with an
    onset, the tangent sweeps of identify and diagnose, fuelsim.casadi's runs of any length), the
    FMU binaries of `fuelsim fmu` and the monitor's point, at the cache keys this model, CasADi and
    compiler give, for the reference model and, while some library is unaccounted for, each
    combination of physics parts (docs/model.md#optional-physics)."""
    from itertools import combinations

    from fuelsim.fmu import build
    from fuelsim.model.parameters import PHYSICS_PARTS
    from fuelsim.monitor import model as online
    from fuelsim.solver import compiler
    from fuelsim.solver.backends import physics_model

    entries = compiler.cache_entries()
    names = {entry.path.stem.rpartition("-")[0] for entry in entries}  # NAME-KEY.so
    current: set = set(online.cached_libraries()) if online.LIBRARY_NAME in names else set()
    for parts in (c for n in range(len(PHYSICS_PARTS) + 1) for c in combinations(PHYSICS_PARTS, n)):
        if all(entry.path in current for entry in entries):
            break
        model = physics_model(parts)
        current.update(p for cls in BACKENDS.values() for p in cls.cached_libraries(model, cls.options_class(), names))
        current.update(build.cached_libraries(model) if build.LIBRARY_NAME in names else ())
    cc = compiler.find_compiler()
    return {
        "folder": compiler.cache_dir(),
        "compiler": compiler.compiler_identity(cc) if cc else None,
        "flags": " ".join(compiler.FLAGS),
        "entries": [(entry, entry.path in current) for entry in entries],
    }


def cache_clear(stale_only: bool = False) -> list:
    """Remove the compiled libraries (only those this fuelsim no longer uses, with `stale_only`)."""
    from fuelsim.solver import compiler

    keep = [entry.path for entry, used in cache_info()["entries"] if used] if stale_only else []
    return compiler.clear_cache(keep)


def stream(request: DatasetRequest, out: str = "-", format: str = "jsonl", rate: str | float | None = None,
           overwrite: bool = False, cancelled: Callable[[], bool] | None = None, counts=None, sink=None):  # fmt: skip
    """`fuelsim stream`: the runs of `request` as labelled samples (`fuelsim.stream.send`) into
    `out`: "-" (standard output, or the binary file object `sink`), a FILE (complete or absent) or
    tcp://HOST:PORT (ZeroMQ PUB: the extra `fuelsim[zmq]`); `rate` "max" or X times real time.
    Returns the `StreamCounts`."""
    from fuelsim import stream as live

    return live.send(request, out, format, rate, overwrite, cancelled, counts, sink)


def monitor(source: str = "-", sensor_noise: str = "default", threshold: float = 60.0, window_s: float = 2.0,
            on_event: Callable[[dict], None] | None = None, cancelled: Callable[[], bool] | None = None,
            stdin=None):  # fmt: skip
    """`fuelsim monitor`: the online estimator (`fuelsim.monitor.watch`) over `source` ("-" standard
    input, a stream file, a dataset, a reference CSV or tcp://HOST:PORT), the signals weighed by
    the sensor model `sensor_noise` ("default" or a TOML file); `on_event` gets every event and each
    run's summary as they happen. Returns (the summaries, the monitor)."""
    from fuelsim.monitor import watch

    sensors = sensor_model(sensor_noise)
    if sensors is None:
        raise ParameterError("--sensor-noise off: the monitor weighs the signals by a sensor model; give default "
                             "or a TOML file")  # fmt: skip
    return watch(source, sensors, threshold, window_s, on_event, cancelled, stdin)
