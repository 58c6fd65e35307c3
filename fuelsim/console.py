"""The `fuelsim` console script: Ctrl-C and SIGTERM handled from the first moment, then the CLI.

Importing the command line (typer, rich, numpy) takes a few tenths of a second. A signal in that
time would otherwise print a KeyboardInterrupt traceback or end the process silently with -15;
nothing has been written yet, so it ends at once with one line and 130 or 143. The same care
applies at the end (`fuelsim.cli.main`).
"""

from __future__ import annotations

import os
import signal


def _stop_while_starting(signum, frame) -> None:
    os.write(2, b"error: interrupted while starting; nothing was written\n")
    os._exit(128 + signum)


def main() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop_while_starting)
    from fuelsim.cli import main as command_line

    command_line()
