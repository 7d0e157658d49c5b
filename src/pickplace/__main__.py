"""`python -m pickplace`: the same as the `pickplace` command."""

from pickplace.cli.entry import entry

entry()
