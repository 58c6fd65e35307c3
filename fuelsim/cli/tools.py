"""`fuelsim codegen`: the model as C sources."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fuelsim.cli.app import app, cli_errors


@app.command()
@cli_errors
def codegen(
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the generated C sources.")] = Path("fuelsim_c"),
    overwrite: Annotated[bool, typer.Option(help="Write into an existing, non-empty folder.")] = False,
) -> None:
    """Write the model as C sources (DAE, outputs, the compiled fixed-grid run) with a README."""
    from fuelsim import api

    for path in api.codegen(out_dir, overwrite=overwrite):
        typer.echo(str(path))
