"""`fuelsim faults` and `fuelsim params`: what the model offers."""

from __future__ import annotations

import typer

from fuelsim.cli.app import PHYSICS_HELP, app, cli_errors, physics_parts, print_table


@app.command()
@cli_errors
def faults(
    kinds: bool = typer.Option(False, "--kinds", help="List the fault kinds (component, magnitude unit and range)."),
) -> None:
    """The fault catalogue (the paper's presets), or with --kinds every kind of fault.

    Presets: id, name, faulty component and what changes. Kinds: magnitude unit and range, the value
    that changes nothing, what it changes, its health variable and the signals it can influence."""
    from fuelsim import api

    if not kinds:
        keys = ("id", "name", "component", "change")
        print_table(keys, [[str(row[k]) for k in keys] for row in api.fault_table()])
        return
    rows = []
    for row in api.fault_kind_table():
        influences = row["influences"]
        rows.append(
            [
                f"{row['component']}.{row['kind']}",
                str(row["unit"]),
                "-" if row["lower"] == row["upper"] else f"[{row['lower']:g}, {row['upper']:g}]",
                f"{row['neutral']:g}",
                str(row["changes"]),
                str(row["health"]),
                _influence_text(influences),
                ", ".join(row["presets"]) or "-",
            ]
        )
    print_table(("kind", "magnitude unit", "range", "no fault", "changes", "health", "influences", "presets"), rows)


def _influence_text(influences: list[str]) -> str:
    from fuelsim.model.circuit import SIGNAL_NAMES

    if list(influences) == list(SIGNAL_NAMES):
        return "the signal it is on"
    missing = [n for n in SIGNAL_NAMES if n not in influences]
    added = [n for n in influences if n not in SIGNAL_NAMES]  # a physics part's own signals
    text = "all but " + ", ".join(missing) if missing else "all"
    return text + (" and " + ", ".join(added) if added else "")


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
    print_table(("name", "unit", "default", "range", "drawn", "description"), rows)


@app.command()
@cli_errors
def topology(
    fmt: str = typer.Option("json", "--format", help="json (the system description) or dot (Graphviz)."),
    out: str | None = typer.Option(None, "--out", metavar="PATH", help="Write to this file instead of stdout."),
    overwrite: bool = typer.Option(False, help="Replace an existing output file."),
    physics: str = typer.Option("", "--physics", metavar="PARTS", help=PHYSICS_HELP),
) -> None:
    """The circuit as a system description for model-based diagnosis (docs/model.md#topology-command).

    Nodes, components with their health variable, sensors, connections, and every component's law
    as an expression of named variables."""
    from fuelsim import api

    text = api.topology(fmt, out, overwrite, physics_parts(physics))
    if out is None:
        typer.echo(text.rstrip("\n"))
    else:
        typer.echo(f"wrote {out}")
