"""The `pickplace` command line, a thin shell over the library."""

from pickplace.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
