"""`fuelsim fmu`: the circuit as an FMI 2.0 FMU (Co-Simulation and Model Exchange)."""

from __future__ import annotations

import time
from typing import Annotated

import typer

from fuelsim.cli.app import PHYSICS_HELP, app, cli_errors, physics_parts, summary


@app.command()
@cli_errors
def fmu(
    out: Annotated[str, typer.Option("--out", metavar="PATH.fmu", help="The FMU file to write.")],
    fault: Annotated[
        str, typer.Option(help="Start the parameters at this fault's values (name or id, see `fuelsim faults`).")
    ] = "healthy",
    with_sources: Annotated[
        bool, typer.Option("--with-sources", help="Ship the C sources too, for importers that compile the FMU.")
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing file.")] = False,
    physics: Annotated[str, typer.Option("--physics", metavar="PARTS", help=PHYSICS_HELP)] = "",
) -> None:
    """Export the circuit as an FMI 2.0 FMU (Co-Simulation, Model Exchange), faults as tunable parameters (linux64)."""
    from fuelsim import api

    started = time.perf_counter()
    built = api.fmu(out, fault=fault, with_sources=with_sources, overwrite=overwrite, physics=physics_parts(physics))
    how = "compiled" if not built.cache_hit else "library from the compile cache"
    sources = ", with sources" if built.with_sources else ""
    sources += f", physics {', '.join(built.physics)}" if built.physics else ""
    detail = f"FMI 2.0 Co-Simulation and Model Exchange, fault {built.fault.name}{sources}, {how}, GUID {built.guid}"
    summary(f"wrote {built.path}", detail, [built.path], started)
