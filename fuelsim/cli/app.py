"""The shared typer app of the `fuelsim` command and what every command uses.

Each command module (every one `fuelsim/cli/__init__.py` imports) adds thin commands to `app`: parse
options, call one `fuelsim.api` function, print the result. Only here do typed errors become a
one-line `error: ...` message with exit code 2 (Ctrl-C and SIGTERM: 130 and 143, `fuelsim.cli`).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import logging
import signal
import threading
import typing
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from typer.models import OptionInfo

from fuelsim import __version__
from fuelsim.errors import FuelsimError, ParameterError
from fuelsim.text import plural  # noqa: F401  (the commands' wording)

VERBOSE_HELP = "Report compilation, the compile cache used and every solver fallback."
app = typer.Typer(
    name="fuelsim",
    help="Physics-based simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: Rich read "fuelsim[ml]" as markup and dropped "[ml]"
    context_settings={"max_content_width": 200},  # as wide as the terminal (COLUMNS), not 80
)
err = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fuelsim {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    verbose: bool = typer.Option(False, "--verbose", "-v", help=VERBOSE_HELP),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Physics-based simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit."""
    logging.getLogger("fuelsim").setLevel(logging.DEBUG if verbose else logging.WARNING)


_failures: list[str] = []  # the error lines printed (the command line prints at most one)


def deprecated(old: str, new: str, old_value, new_value):
    """The value of option `new`, or of its old spelling `old` (kept for one release, with a warning)."""
    if old_value is None:
        return new_value
    if new_value is not None:
        raise ParameterError(f"{old} is the old spelling of {new}; give {new} only")
    warn(
        f"{old} is deprecated here and goes in the next release; use {new} ({old} is a count of runs in run and suite)"
    )
    return old_value


def fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    _failures.append(message)
    return typer.Exit(code)


def failures_printed() -> int:
    """How many error lines this process printed (through `fail`)."""
    return len(_failures)


class Stopped(KeyboardInterrupt):
    """A long command stopped on request: Ctrl-C (SIGINT, exit 130) or SIGTERM (exit 143)."""

    def __init__(self, signum: int = signal.SIGINT, during_work: bool = False):
        super().__init__(signum)
        self.signum, self.during_work = signum, during_work


class StopRequest:
    """Set by SIGINT or SIGTERM while `stop_requests()` is active; polled between batches."""

    def __init__(self):
        self._event = threading.Event()
        self.signum = signal.SIGINT

    def __call__(self) -> bool:
        return self._event.is_set()

    def set(self, signum: int) -> None:
        self.signum = signum
        self._event.set()


@contextlib.contextmanager
def stop_requests():
    """While active, Ctrl-C and SIGTERM set a flag (polled between batches) instead of raising anywhere.

    An asynchronous KeyboardInterrupt can land in a finaliser, where Python only prints it and the
    run goes on; a flag cannot be lost. The command then stops after the batch in hand, keeps the
    journal and exits 130 (Ctrl-C) or 143 (SIGTERM). A second signal interrupts at once.
    """
    request = StopRequest()
    previous = {}

    def handler(signum, frame):
        request.set(signum)
        for sig, old in previous.items():
            signal.signal(sig, old)

    from fuelsim.processes import stop_check

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    try:
        with stop_check(request):  # a wait on the C compiler ends at once too
            yield request
    except KeyboardInterrupt as exc:
        raise Stopped(getattr(exc, "signum", request.signum), during_work=True) from None
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


# Metavars of the options, one meaning per name across commands (typer would print `<int>`, `<list[str]>`).
METAVARS = {
    "--fault": "NAME|ID",
    "--runs": "N",
    "--run": "K",
    "--run-range": "A:B",
    "--seed": "S",
    "--seeds": "N",
    "--set": "NAME=VALUE",
    "--start": "NAME=VALUE",
    "--noise": "independent|legacy|off",
    "--healthy-runs": "K",
    "--solver": "NAME",
    "--rtol": "R",
    "--atol": "A",
    "--jobs": "J",
    "--batch-size": "B",
    "--executor": "processes|dask",
    "--scheduler": "ADDRESS",
    "--params": "NAME,...",
    "--signals": "NAME,...",
    "--t-from": "SECONDS",
    "--t-to": "SECONDS",
    "--max-iterations": "N",
    "--deep": "N",
    "--manifest": "PATH",
    "--detector": "NAME",
    "--window": "SAMPLES",
    "--stride": "SAMPLES",
    "--alpha": "ALPHA",
    "--data": "FOLDER",
    "--out": "PATH",
}
_TYPE_METAVARS = {int: "INTEGER", float: "NUMBER", str: "TEXT", Path: "PATH"}


def _readable(parameter: inspect.Parameter) -> inspect.Parameter:
    """`parameter` with a readable metavar (METAVARS by option name, else by type) where it has none."""
    annotation, info = parameter.annotation, parameter.default
    if typing.get_origin(annotation) is typing.Annotated:
        annotation, *extra = typing.get_args(annotation)
        info = next((e for e in extra if isinstance(e, OptionInfo)), info)
    if not isinstance(info, OptionInfo) or info.metavar is not None:
        return parameter
    kind = next((a for a in (*typing.get_args(annotation), annotation) if a in _TYPE_METAVARS or a is bool), None)
    if kind is bool:
        return parameter
    # In Annotated[..., typer.Option("--set")] the first name is the info's `default` (typer moves it later).
    declared = (*(info.param_decls or ()), *([info.default] if isinstance(info.default, str) else []))
    names = [d for d in declared if d.startswith("--")] or ["--" + parameter.name.rstrip("_").replace("_", "-")]
    info.metavar = METAVARS.get(names[0], _TYPE_METAVARS.get(kind, "VALUE"))
    return parameter


def cli_errors(command):
    """Turn fuelsim's typed errors into a message and exit 2, Ctrl-C into exit 130 and SIGTERM into 143.

    Every command also takes `-v/--verbose` after its name (as `fuelsim -v COMMAND` does before it),
    and its options get readable metavars (METAVARS)."""
    signature = inspect.signature(command, eval_str=True)
    verbose = inspect.Parameter(
        "verbose_",
        inspect.Parameter.KEYWORD_ONLY,
        default=typer.Option(False, "--verbose", "-v", help=VERBOSE_HELP),
        annotation=bool,
    )
    parameters = [*(_readable(p) for p in signature.parameters.values()), verbose]

    @functools.wraps(command)
    def wrapper(*args, verbose_: bool = False, **kwargs):
        if verbose_:
            logging.getLogger("fuelsim").setLevel(logging.DEBUG)
        try:
            return command(*args, **kwargs)
        except FuelsimError as exc:
            raise fail(str(exc)) from None
        except Stopped as exc:
            what = "terminated" if exc.signum == signal.SIGTERM else "interrupted"
            if exc.during_work:
                message = f"{what}; the runs finished so far are kept: the same command with --resume continues"
            else:
                message = f"{what}; nothing was written"
            raise fail(message, 128 + exc.signum) from None
        except KeyboardInterrupt:
            raise fail("interrupted; nothing was written", 130) from None

    wrapper.__signature__ = signature.replace(parameters=parameters)
    # typer >= 0.29 reads the annotations (typing.get_type_hints) rather than the signature's: they are
    # the evaluated ones, with the readable metavars, and the -v option (else the help shows <int>).
    wrapper.__annotations__ = {p.name: p.annotation for p in parameters}
    if signature.return_annotation is not inspect.Signature.empty:
        wrapper.__annotations__["return"] = signature.return_annotation
    return wrapper


def print_table(headers, rows) -> None:
    """Plain aligned columns: readable in a terminal, greppable in a pipe."""
    widths = [max(len(str(c)) for c in column) for column in zip(headers, *rows, strict=True)]
    for line in [headers, *rows]:
        typer.echo("  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())


def summary(what: str, detail: str, files, started: float, err: bool = False) -> None:
    """The closing line of a command that wrote files: what, its size and the elapsed time (on
    stderr with `err`, when stdout carries JSON)."""
    import os
    import time

    size = sum(os.path.getsize(f) for f in files)
    typer.echo(f"{what} ({detail}, {size_text(size)}, {time.perf_counter() - started:.1f} s)", err=err)


def size_text(n_bytes: int) -> str:
    """A file size for people: MB from 0.1 MB up, else kB."""
    return f"{n_bytes / 1e6:.1f} MB" if n_bytes >= 1e5 else f"{n_bytes / 1e3:.0f} kB"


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
        disable=not err.is_terminal,  # rich would still print an empty line into a pipe or log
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


PHYSICS_HELP = (
    "Optional physics parts on, comma-separated: temperature, cavitation, drive (docs/model.md#optional-physics)."
)


def physics_parts(text: str) -> tuple[str, ...]:
    """`--physics PARTS` as the part names (checked where the model is built: `Physics.of`)."""
    return tuple(part.strip() for part in text.split(",") if part.strip())
