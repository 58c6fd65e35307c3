"""`python -m fuelsim`: the command line."""

from fuelsim.console import main

main()
