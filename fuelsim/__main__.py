"""`python -m fuelsim`: the command line."""

from fuelsim.cli import main

main()
