"""`fuelsim identify` and `fuelsim diagnose`: fit parameters to a logged run, rank faults by fitting."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from fuelsim.cli.app import app, cli_errors, deprecated, parse_assignments, plural, print_table, progress_bar
from fuelsim.errors import ParameterError

_DATA = typer.Argument(help="A fuelsim HDF5 dataset, or a CSV in the reference layout.")
_SENSORS = typer.Option(
    "--sensor-noise",
    metavar="default|FILE.toml",
    help="Sensor model of the log (default: the dataset's; a CSV, which records none, is read as measured by "
    "the default sensors; off: logged exactly). Exactly logged data are weighted as the default sensors.",
)
_SOLVER = typer.Option(help="A differentiable back-end (trapezoid).")


def _names(text: str | None, what: str) -> list[str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ParameterError(f"{what} must name at least one entry, comma-separated")
    return names


def _number(value: float) -> str:
    return f"{value:.6g}"


@app.command()
@cli_errors
def identify(
    data: Annotated[Path, _DATA],
    run: Annotated[int, typer.Option(help="Run index in the file (0-based).")] = 0,
    params: Annotated[
        str, typer.Option(help="Model parameters to fit, comma-separated (see `fuelsim params`).")
    ] = "pump_eta_vol,injector_area,chamber_pressure",
    signals: Annotated[
        str | None, typer.Option(help="Signals to fit, comma-separated (default: all but the inputs and dropped).")
    ] = None,
    t_from: Annotated[float, typer.Option("--t-from", help="Fit samples from this time on (s).")] = 0.0,
    t_to: Annotated[
        float | None, typer.Option("--t-to", help="Fit samples up to this time (s; default: the run's end).")
    ] = None,
    start: Annotated[
        list[str] | None, typer.Option(help="Start value NAME=VALUE in SI units (default: nominal; repeatable).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Fix a parameter that is not fitted, NAME=VALUE (repeatable).")
    ] = None,
    sensor_noise: Annotated[str | None, _SENSORS] = None,
    solver: Annotated[str, _SOLVER] = "trapezoid",
    max_iterations: Annotated[int, typer.Option(help="Levenberg-Marquardt iterations at most (per stage).")] = 30,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Fit model parameters to one logged run by weighted least squares (docs/model.md#identification-and-diagnosis).

    Bounded Levenberg-Marquardt on exact sensitivities, the inputs rebuilt from the log. Exit 1 when
    the fit does not converge."""
    from fuelsim import api

    result = api.identify_run(
        data,
        run,
        _names(params, "--params"),
        start=parse_assignments(start or []),
        fixed=parse_assignments(set_ or []),
        signals=_names(signals, "--signals"),
        t_from_s=t_from,
        t_to_s=t_to,
        sensor_noise=sensor_noise,
        solver=solver,
        max_iterations=max_iterations,
    )
    if as_json:
        typer.echo(json.dumps(result.to_json(), indent=2))
    else:
        units = {row["name"]: row["unit"] for row in api.parameter_table()}
        how = "converged" if result.converged else "did NOT converge"
        typer.echo(f"run {run} of {data}: {how} in {result.iterations} iterations ({result.evaluations} simulations)")
        rows = [[n, _number(result.estimates[n]), _number(result.std_errors[n]), units[n]] for n in result.names]
        print_table(["parameter", "estimate", "std error", "unit"], rows)
        if len(result.names) > 1:
            typer.echo("correlation")
            print_table(
                ["", *result.names],
                [[n, *(f"{v:+.3f}" for v in row)] for n, row in zip(result.names, result.correlation, strict=True)],
            )
        typer.echo("residual RMS")
        from fuelsim.model.parameters import PHYSICS_PARTS
        from fuelsim.solver.backends import physics_model

        every = physics_model(PHYSICS_PARTS)  # the reference's signals and every part's
        signal_units = dict(zip(every.signal_names, every.signal_units, strict=True))
        print_table(
            ["signal", "rms", "unit"], [[s, _number(v), signal_units[s]] for s, v in result.residual_rms.items()]
        )
        if result.at_bound:
            typer.echo(f"at the bound of its range: {', '.join(result.at_bound)}")
    if not result.converged:
        typer.echo(
            f"error: the fit did not converge ({result.message}); the values above are its last iterate", err=True
        )
        raise typer.Exit(1)


def _ranking_rows(diagnosis) -> list[list[str]]:
    return [
        [
            str(i + 1),
            r.label,
            f"{r.probability:.3f}",
            f"{r.log_evidence:.1f}",
            f"{r.residual_rms:.3f}",
            " ".join(f"{k}={_number(v)}" + ("[at bound]" if k in r.at_bound else "") for k, v in r.fitted.items()),
        ]
        for i, r in enumerate(diagnosis.ranking)
    ]


def _caveats(diagnosis, top: int = 3) -> list[str]:
    """What the best hypotheses' fits cannot tell, and their values on a bound of their range; first,
    where the best fit is far above the data's noise, that no hypothesis explains them."""
    out = []
    if diagnosis.ranking and not diagnosis.explained:
        rms = diagnosis.ranking[0].residual_rms
        out.append(
            f"no hypothesis explains the data: the best fit leaves them at {rms:.3g} times their noise (a fault "
            "outside the hypotheses, or one the screen let no fit of through); the probabilities rank poor fits"
        )
    for r in diagnosis.ranking[:top]:
        if r.at_bound:
            out.append(f"{r.label}: at the bound of its range: {', '.join(r.at_bound)}")
        out += [f"{r.label}: {note}" for note in r.unidentified]
    return out


@app.command()
@cli_errors
def diagnose(
    data: Annotated[Path, _DATA],
    run: Annotated[int | None, typer.Option(help="Diagnose this run (0-based).")] = None,
    run_range: Annotated[
        str | None,
        typer.Option("--run-range", help="Diagnose runs A to B-1 in parallel and print the confusion table."),
    ] = None,
    jobs: Annotated[int | None, typer.Option(help="Worker processes for --run-range (default: all cores).")] = None,
    sensor_noise: Annotated[str | None, _SENSORS] = None,
    solver: Annotated[str, _SOLVER] = "trapezoid",
    kinds: Annotated[
        bool,
        typer.Option(
            "--kinds",
            help="Also rank every circuit fault kind and the sensor kinds on every signal, abrupt, incipient or "
            "intermittent, with magnitude and timing fitted, and two faults at once where one leaves the data "
            "unexplained (slower: seconds a run).",
        ),
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    runs: Annotated[str | None, typer.Option("--runs", hidden=True, help="Deprecated: --run-range.")] = None,
) -> None:
    """Rank the catalogue's faults by posterior probability for logged runs
    (docs/model.md#identification-and-diagnosis).

    Each hypothesis is fitted with its per-run draws as priors; a complexity penalty (the Laplace
    evidence) weighs them. With --kinds, the fault kinds too (circuit and sensor; abrupt, incipient,
    intermittent; pairs), each with its magnitude and timing fitted (docs/model.md#diagnose-kinds)."""
    from fuelsim import api
    from fuelsim.inference.survey import canonical
    from fuelsim.pipeline.sweep import default_jobs

    runs = deprecated("--runs", "--run-range", runs, run_range)
    if (run is None) == (runs is None):
        raise ParameterError("give either --run K or --run-range A:B")
    if run is not None:
        with progress_bar(f"diagnose run {run}") as bar:  # one run takes seconds: a pulsing bar says it is busy
            bar.add_task("fits", total=None)
            diagnosis = api.diagnose_run(data, run, sensor_noise=sensor_noise, solver=solver, kinds=kinds)
        if as_json:
            typer.echo(json.dumps(diagnosis.to_json(), indent=2))
            return
        best = diagnosis.ranking[0]
        typer.echo(f"run {run} of {data}: most probable fault {best.label} (p = {best.probability:.3f})")
        if diagnosis.dropped_signals:
            typer.echo(f"logged as exactly 0 throughout: {', '.join(diagnosis.dropped_signals)}")
        if diagnosis.readings:
            typer.echo(f"exact readings (a dropout or stuck sensor): {', '.join(diagnosis.readings)}")
        if diagnosis.screened_out:
            typer.echo(
                f"{plural(len(diagnosis.screened_out), 'kind hypothesis', 'kind hypotheses')} not fitted "
                "(far worse in the linearised screen; --json lists them)"
            )
        print_table(
            ["rank", "fault", "probability", "log evidence", "residual rms", "fitted"], _ranking_rows(diagnosis)
        )
        for line in _caveats(diagnosis):
            typer.echo(f"note: {line}")
        return
    jobs = default_jobs() if jobs is None else jobs
    # Ctrl-C interrupts at once (KeyboardInterrupt): a diagnosis writes nothing, so nothing is kept.
    with progress_bar("diagnose") as bar:
        task = bar.add_task("runs", total=len(api.run_selection(data, runs)))
        result = api.diagnose_runs(
            data, runs, jobs=jobs, sensor_noise=sensor_noise, solver=solver, progress=lambda n: bar.advance(task, n),
            kinds=kinds,
        )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(result.to_json(), indent=2))
        return
    for diagnosis, truth in zip(result.diagnoses, result.truth, strict=True):
        best = diagnosis.ranking[0]
        mark = "" if truth is None else ("  ok" if truth == canonical(best.fault) else f"  (true: {truth})")
        typer.echo(f"run {diagnosis.run}: {best.label} (p = {best.probability:.3f}){mark}")
    confusion = result.confusion()
    columns = list(next(iter(confusion.values())).keys()) if confusion else []
    typer.echo("confusion (rows: true fault, columns: diagnosed)")
    print_table(["", *columns], [[t, *(str(v) for v in row.values())] for t, row in confusion.items()])
    accuracy = result.accuracy()
    if accuracy is not None:
        typer.echo(f"accuracy {accuracy:.3f} over {plural(len(result.diagnoses), 'run')}")
    typer.echo(f"{result.seconds_per_diagnosis:.2f} s per diagnosis (wall, {jobs} jobs)")
