"""The `pickplace` command line, a thin shell over the library.

`pickplace.cli.entry` is the command; `pickplace.cli.main` builds the parser and runs one
command (`main(argv)` runs it in process, as the tests do).
"""
