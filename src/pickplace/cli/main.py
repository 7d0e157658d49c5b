"""The `pickplace` command line: one subcommand per job, errors as one line and exit code 2.

Each subcommand lives in its own module with an `add_parser(subparsers)` function; this
module builds the parser from them and turns a `PickPlaceError` into one line.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

import numpy as np

from pickplace.cli import arm, cancel, demo, keys, move, replay, robot, status, step, sweep
from pickplace.cli.text import one_line
from pickplace.errors import ExitCode, PickPlaceError, RobotInUseError, SimulationDivergedError
from pickplace.version import __version__

# modules, in the order --help lists them
SUBCOMMANDS = (arm, step, robot, move, demo, sweep, replay, cancel, status, keys)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line (no usage dump) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(ExitCode.BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(
        prog="pickplace",
        description="Simulate and command a 6-DOF crane-like arm doing pick-and-place.",
    )
    parser.add_argument("--version", action="version", version=f"pickplace {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_parser(sub)
    return parser


_NEGATIVE_LIST = re.compile(r"-[0-9.].*,")  # e.g. "-1.0,0.8,-1.6,..."


def _attach_negative_lists(argv: Sequence[str]) -> list[str]:
    """`--from -1,0.8,...` as `--from=-1,0.8,...`.

    argparse takes an argument that starts with "-" and is not a plain number for an option,
    so a joint vector whose first angle is negative would otherwise need the `=` form.
    """
    out: list[str] = []
    for arg in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(arg):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse, run, and turn a `PickPlaceError` into one line and exit code 2."""
    args = build_parser().parse_args(_attach_negative_lists(sys.argv[1:] if argv is None else argv))
    np.set_printoptions(precision=4, suppress=True)
    try:
        return args.run(args)
    except SimulationDivergedError as exc:  # a fault of the run, not bad input
        print(f"pickplace: error: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.FAILED
    except RobotInUseError as exc:  # not bad input: the robot is busy with another planner
        print(f"pickplace: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.FAILED
    except PickPlaceError as exc:
        print(f"pickplace: error: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print("pickplace: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:  # `pickplace arm | head`: the reader left, nothing to report
        # stdout's buffer cannot be flushed any more; point it at devnull for the exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
