"""`python -m pickplace`: the same as the `pickplace` command."""

from pickplace.cli.main import entry

entry()
