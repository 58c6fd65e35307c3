"""The `fuelsim` command line: one module per command group over the shared app of `fuelsim.cli.app`."""

from __future__ import annotations

import logging
import sys

import typer
from typer.exceptions import TyperException

from fuelsim.cli import catalogue, data, figures, simulate, tools  # noqa: F401  (each adds its commands)
from fuelsim.cli.app import app, parse_assignments

__all__ = ["app", "main", "parse_assignments"]


def main() -> None:
    """Run the command line; every error, a mistyped option included, is one line on stderr."""
    logging.basicConfig(format="%(message)s", level=logging.WARNING)
    try:
        code = typer.main.get_command(app).main(prog_name="fuelsim", standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt, EOFError):
        typer.echo("error: interrupted; nothing was written", err=True)
        code = 130
    except TyperException as exc:  # click's usage errors: a typo in an option or a command, a bad value
        if not hasattr(exc, "format_message"):
            raise
        ctx = getattr(exc, "ctx", None)
        where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        typer.echo(f"error: {' '.join(exc.format_message().split())}{where}", err=True)
        code = getattr(exc, "exit_code", 2)
    sys.exit(code if isinstance(code, int) else 0)
