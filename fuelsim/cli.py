"""The `fuelsim` command line: thin typer wrappers around `fuelsim.api`.

Each command parses its options, calls one API function and prints the result. Only here do typed
errors become a one-line message and exit code 2.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from fuelsim.errors import FuelsimError, ParameterError

app = typer.Typer(
    name="fuelsim",
    help="Physics-based simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True)


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


@contextlib.contextmanager
def ctrl_c_requests_stop():
    """While active, Ctrl-C sets a flag (polled between batches) instead of raising anywhere.

    An asynchronous KeyboardInterrupt can land in a finaliser, where Python only prints it and the
    run goes on; a flag cannot be lost. A second Ctrl-C interrupts at once.
    """
    requested = threading.Event()

    def handler(signum, frame):
        requested.set()
        signal.signal(signal.SIGINT, previous)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield requested.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def cli_errors(command):
    """Turn fuelsim's typed errors into a message and exit 2, and Ctrl-C into exit 130."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FuelsimError as exc:
            raise _fail(str(exc)) from None
        except KeyboardInterrupt:
            raise _fail(
                "interrupted; no dataset was written (the same command with --resume continues it)", 130
            ) from None

    return wrapper


def _print_table(headers, rows) -> None:
    """Plain aligned columns: readable in a terminal, greppable in a pipe."""
    widths = [max(len(str(c)) for c in column) for column in zip(headers, *rows, strict=True)]
    for line in [headers, *rows]:
        typer.echo("  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())


def parse_assignments(items: list[str]) -> dict[str, float]:
    """`NAME=VALUE` strings to a dict of floats; ParameterError for anything else (never eval)."""
    values: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise ParameterError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            values[name] = float(text)
        except ValueError:
            raise ParameterError(f"--set {name}: {text!r} is not a number") from None
    return values


@app.command()
@cli_errors
def run(
    fault: Annotated[str, typer.Option(help="Fault name or id (see `fuelsim faults`).")] = "healthy",
    runs: Annotated[int, typer.Option(help="Number of runs.")] = 1000,
    seed: Annotated[int, typer.Option(help="Dataset seed: the same seed gives the same data.")] = 0,
    out_path: Annotated[Path | None, typer.Option("--out", help="Output HDF5 file [default: data/FAULT.h5].")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Fix a parameter for every run, NAME=VALUE in SI units (repeatable)."),
    ] = None,
    noise: Annotated[str, typer.Option(help="Motor noise: independent, legacy or off.")] = "independent",
    no_noise: Annotated[bool, typer.Option("--no-noise", help="Alias of --noise off.")] = False,
    healthy_runs: Annotated[
        int | None, typer.Option(help="Healthy runs before the fault starts [default: 50; all for healthy].")
    ] = None,
    solver: Annotated[
        str, typer.Option(help="trapezoid (compiled fixed-grid, verified against IDAS) or idas (of record).")
    ] = "trapezoid",
    rtol: Annotated[float | None, typer.Option(help="IDAS relative tolerance [default: 1e-4].")] = None,
    atol: Annotated[
        float | None, typer.Option(help="IDAS absolute tolerance in m^3, bar and g/s [default: 1e-6].")
    ] = None,
    jobs: Annotated[int | None, typer.Option(help="Worker processes [default: all cores].")] = None,
    batch_size: Annotated[int, typer.Option(help="Runs per batch sent to a worker.")] = 8,
    executor: Annotated[str, typer.Option(help="processes (this machine) or dask.")] = "processes",
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address [default: a LocalCluster of --jobs workers].")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output file.")] = False,
    resume: Annotated[bool, typer.Option(help="Continue an interrupted run of the same request.")] = False,
) -> None:
    """Simulate a dataset of runs and write it as one HDF5 file."""
    from fuelsim import api
    from fuelsim.faults.catalogue import get_fault
    from fuelsim.model.inputs import NoiseMode
    from fuelsim.solver.base import SolverOptions
    from fuelsim.sweep import default_jobs

    modes = [m.value for m in NoiseMode]
    if noise not in modes:
        raise ParameterError(f"--noise {noise!r} is not one of: {', '.join(modes)}")
    if no_noise and noise not in ("independent", "off"):
        raise ParameterError(f"--no-noise conflicts with --noise {noise}")
    if solver != "idas" and (rtol is not None or atol is not None):
        raise ParameterError(f"--rtol/--atol set IDAS's tolerances; add --solver idas (not {solver})")
    tolerances = {k: v for k, v in (("rtol", rtol), ("atol", atol)) if v is not None}
    request = api.DatasetRequest(
        fault=get_fault(fault),
        runs=runs,
        seed=seed,
        fixed=parse_assignments(set_ or []),
        noise=NoiseMode.off if no_noise else NoiseMode(noise),
        healthy_runs=healthy_runs,
        solver=SolverOptions(solver, **tolerances),
    )
    execution = api.Execution(
        jobs=default_jobs() if jobs is None else jobs, batch_size=batch_size, executor=executor, scheduler=scheduler
    )
    path = out_path or api.default_output_path(request.fault)
    if request.fault.id != 0 and request.n_healthy == request.runs:
        err.print(
            f"warning: all {runs} runs are healthy (the fault starts after run {request.n_healthy}); "
            "see --healthy-runs",
            markup=False,
        )
    command_line = shlex.join([os.path.basename(sys.argv[0])] + sys.argv[1:])
    with (
        ctrl_c_requests_stop() as cancelled,
        Progress(
            TextColumn(f"{request.fault.name}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=True,
        ) as bar,
    ):
        task = bar.add_task("runs", total=request.runs)
        written = api.generate_dataset(
            request,
            path,
            overwrite=overwrite,
            command_line=command_line,
            progress=lambda n: bar.advance(task, n),
            execution=execution,
            cancelled=cancelled,
            resume=resume,
        )
    typer.echo(f"wrote {written} ({request.runs} runs, fault {request.fault.name})")


@app.command()
@cli_errors
def faults() -> None:
    """The fault catalogue: id, name, faulty component and what changes."""
    from fuelsim import api

    keys = ("id", "name", "component", "change")
    _print_table(keys, [[str(row[k]) for k in keys] for row in api.fault_table()])


@app.command()
@cli_errors
def params() -> None:
    """Every parameter with unit, default, range and whether it is drawn per run."""
    from fuelsim import api

    rows = [
        [
            str(row["name"]),
            str(row["unit"]),
            f"{row['default']:g}",
            f"[{row['lower']:g}, {row['upper']:g}]",
            "yes" if row["drawn"] else "",
            f"{row['description']} (docs/model.md {row['section']})",
        ]
        for row in api.parameter_table()
    ]
    _print_table(("name", "unit", "default", "range", "drawn", "description"), rows)


@app.command()
@cli_errors
def info(path: Annotated[Path, typer.Argument(help="A fuelsim HDF5 dataset.")]) -> None:
    """A summary of a dataset: fault, runs, seed, signals, labels and sizes."""
    from fuelsim import api

    summary = api.dataset_info(path)
    attrs = summary["attrs"]
    n_runs, n_samples, n_signals = summary["shape"]
    lines = [
        f"file        {summary['path']} ({summary['file_size_bytes'] / 1e6:.1f} MB)",
        f"schema      {attrs['schema']} v{attrs['schema_version']}, fuelsim {attrs['fuelsim_version']}, "
        f"casadi {attrs['casadi_version']}",
        f"fault       {attrs['fault']} (id {attrs['fault_id']}), healthy runs first: {attrs['healthy_runs']}",
        f"runs        {n_runs} x {n_samples} samples at {attrs['sample_rate_hz']:g} Hz, seed {attrs['seed']}, "
        f"noise {attrs['noise']}",
        "solver      " + _solver_summary(attrs),
        "labels      " + ", ".join(f"{k}: {v}" for k, v in summary["runs_per_label"].items()),
        "signals     " + ", ".join(f"{n} [{u}]" for n, u in summary["signals"]),
        "parameters  " + ", ".join(f"{n} [{u}]" for n, u in summary["parameters"]),
        f"created     {attrs['created_utc']} by: {attrs['command_line']}",
    ]
    typer.echo("\n".join(lines))


@app.command()
@cli_errors
def suite(
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the ten datasets and manifest.json.")],
    runs: Annotated[int, typer.Option(help="Runs per dataset.")] = 1000,
    seed: Annotated[int, typer.Option(help="Suite seed (each dataset derives its own).")] = 0,
    resume: Annotated[bool, typer.Option(help="Skip finished files (checksums), continue interrupted ones.")] = False,
    overwrite: Annotated[bool, typer.Option(help="Regenerate into a folder that already holds a suite.")] = False,
    jobs: Annotated[int | None, typer.Option(help="Worker processes [default: all cores].")] = None,
) -> None:
    """The reference benchmark: healthy + nine fault datasets with the reference composition."""
    from fuelsim import api
    from fuelsim.faults.catalogue import FAULTS
    from fuelsim.suite import MANIFEST_NAME, generate_suite
    from fuelsim.sweep import default_jobs

    execution = api.Execution(jobs=default_jobs() if jobs is None else jobs)
    api.DatasetRequest(fault=FAULTS[0], runs=runs, seed=seed)  # validate the numbers before anything starts
    with (
        ctrl_c_requests_stop() as cancelled,
        Progress(
            TextColumn("{task.description:26s}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=err
        ) as bar,
    ):
        tasks = {f.name: bar.add_task(f.name, total=runs) for f in FAULTS}
        manifest = generate_suite(
            out_dir,
            runs=runs,
            seed=seed,
            resume=resume,
            overwrite=overwrite,
            execution=execution,
            progress=lambda fault, n, total: bar.advance(tasks[fault.name], n),
            cancelled=cancelled,
        )
    typer.echo(f"wrote {len(manifest['datasets'])} datasets and {Path(out_dir) / MANIFEST_NAME}")


@app.command()
@cli_errors
def validate(
    path: Annotated[Path, typer.Argument(help="A fuelsim HDF5 dataset.")],
    manifest: Annotated[
        Path | None, typer.Option(help="Suite manifest.json [default: the one beside PATH, if any].")
    ] = None,
) -> None:
    """Check a dataset: schema, dtypes, finite values, time grid, labels, mass conservation, manifest.

    Exit code 0 when every check passes, 1 otherwise; the report names each check.
    """
    from fuelsim.validate import validate_dataset

    report = validate_dataset(path, manifest=manifest)
    typer.echo(report.format())
    if not report.ok:
        raise typer.Exit(1)


@app.command()
@cli_errors
def export(
    path: Annotated[Path, typer.Argument(help="A fuelsim HDF5 dataset.")],
    out_file: Annotated[Path, typer.Option("--out", help="Output file.")],
    fmt: Annotated[str, typer.Option("--format", help="csv (the reference layout) or parquet (long format).")] = "csv",
    runs: Annotated[str | None, typer.Option(help="Runs to export, a:b (b exclusive) or k [default: all].")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output file.")] = False,
) -> None:
    """Export runs to CSV exactly as the reference files, or to parquet for dataframe users."""
    from fuelsim import export as exporters
    from fuelsim.data_schema import v1

    writers = {"csv": exporters.export_csv, "parquet": exporters.export_parquet}
    if fmt not in writers:
        raise ParameterError(f"--format {fmt!r} is not one of: {', '.join(writers)}")
    with v1.open_dataset(path) as f:
        total = len(exporters.parse_runs(runs, f["signals"].shape[0])) if runs else f["signals"].shape[0]
    with Progress(
        TextColumn(fmt), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=err, transient=True
    ) as bar:
        task = bar.add_task(fmt, total=total)
        written = writers[fmt](path, out_file, runs=runs, overwrite=overwrite, progress=lambda n: bar.advance(task, n))
    typer.echo(f"wrote {written} ({total} runs, {fmt})")


@app.command()
@cli_errors
def plot(
    path: Annotated[Path, typer.Argument(help="A fuelsim HDF5 dataset.")],
    run: Annotated[int, typer.Option(help="Run index.")] = 0,
    out_file: Annotated[Path | None, typer.Option("--out", help="PNG file [default: <stem>_run<K>.png].")] = None,
) -> None:
    """The reference figure set of one run: flows, pressures, PRV flow, motor speed, throttle."""
    from fuelsim import plots

    typer.echo(f"wrote {plots.plot_run(path, run, out=out_file)}")


@app.command()
@cli_errors
def compare(
    path_a: Annotated[Path, typer.Argument(help="Reference dataset (e.g. healthy).")],
    path_b: Annotated[Path, typer.Argument(help="Dataset to compare (e.g. a fault).")],
    runs: Annotated[list[int] | None, typer.Option("--runs", help="Run index used in both files (repeatable).")] = None,
    out_file: Annotated[Path | None, typer.Option("--out", help="PNG file [default: <A>_vs_<B>.png].")] = None,
) -> None:
    """Overlay B's runs on A's with a difference panel (default: A's first healthy, B's first faulty run)."""
    from fuelsim import plots

    typer.echo(f"wrote {plots.compare(path_a, path_b, runs=runs or None, out=out_file)}")


def _solver_summary(attrs: dict) -> str:
    if attrs.get("solver") == "idas":
        return f"idas, rtol {attrs['rtol']:g}, atol {attrs['atol']:g}"
    return (
        f"{attrs.get('solver')}, fixed step {attrs.get('solver_step_s')} s, Newton abstol {attrs.get('newton_abstol')}"
    )


@app.command()
@cli_errors
def codegen(
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the generated C sources.")] = Path("fuelsim_c"),
    overwrite: Annotated[bool, typer.Option(help="Write into an existing, non-empty folder.")] = False,
) -> None:
    """Write the model as C sources (DAE, outputs, the compiled fixed-grid run) with a README."""
    from fuelsim.codegen.export import export_c_sources

    for path in export_c_sources(out_dir, overwrite=overwrite):
        typer.echo(str(path))


def main() -> None:
    logging.basicConfig(format="%(message)s", level=logging.WARNING)
    logging.getLogger("fuelsim").setLevel(logging.INFO)  # e.g. the one-time model compilation
    app()


if __name__ == "__main__":
    main()
