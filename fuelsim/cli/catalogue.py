"""`fuelsim faults` and `fuelsim params`: what the model offers."""

from __future__ import annotations

from fuelsim.cli.app import app, cli_errors, print_table


@app.command()
@cli_errors
def faults() -> None:
    """The fault catalogue: id, name, faulty component and what changes."""
    from fuelsim import api

    keys = ("id", "name", "component", "change")
    print_table(keys, [[str(row[k]) for k in keys] for row in api.fault_table()])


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
