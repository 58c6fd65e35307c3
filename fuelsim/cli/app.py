"""The shared typer app of the `fuelsim` command and what every command uses.

Each command module (simulate, catalogue, data, figures, tools) adds thin commands to `app`: parse
options, call one `fuelsim.api` function, print the result. Only here do typed errors become a
one-line `error: ...` message with exit code 2, and Ctrl-C exit code 130.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import signal
import threading

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from fuelsim import __version__
from fuelsim.errors import FuelsimError, ParameterError

app = typer.Typer(
    name="fuelsim",
    help="Physics-based simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fuelsim {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Report compilation, the compile cache used and every solver fallback."
    ),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Physics-based simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit."""
    logging.getLogger("fuelsim").setLevel(logging.DEBUG if verbose else logging.WARNING)


def fail(message: str, code: int = 2) -> typer.Exit:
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
            raise fail(str(exc)) from None
        except KeyboardInterrupt:
            raise fail(
                "interrupted; no dataset was written (the same command with --resume continues it)", 130
            ) from None

    return wrapper


def print_table(headers, rows) -> None:
    """Plain aligned columns: readable in a terminal, greppable in a pipe."""
    widths = [max(len(str(c)) for c in column) for column in zip(headers, *rows, strict=True)]
    for line in [headers, *rows]:
        typer.echo("  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())


def warn(message: str) -> None:
    """A one-line warning on stderr, never wrapped or styled."""
    typer.echo(f"warning: {message}", err=True)


def progress_bar(label: str, transient: bool = True) -> Progress:
    """The progress bar of long commands (on stderr; invisible when stderr is not a terminal)."""
    return Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=transient,
    )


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
