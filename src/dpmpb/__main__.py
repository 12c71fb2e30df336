"""`python -m dpmpb` runs the command line."""

from dpmpb.cli import main

main()
