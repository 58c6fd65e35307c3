"""The `fuelsim` command line: one module per command group over the shared app of `fuelsim.cli.app`."""

from __future__ import annotations

import logging

from fuelsim.cli import catalogue, data, figures, simulate, tools  # noqa: F401  (each adds its commands)
from fuelsim.cli.app import app, parse_assignments

__all__ = ["app", "main", "parse_assignments"]


def main() -> None:
    logging.basicConfig(format="%(message)s", level=logging.WARNING)
    app()
