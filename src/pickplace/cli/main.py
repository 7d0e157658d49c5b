"""The `pickplace` command line: one subcommand per job, errors as one line and exit code 2.

Each subcommand lives in its own module with an `add_parser(subparsers)` function; this
module builds the parser from them and turns a `PickPlaceError` into one line.
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

import numpy as np

from pickplace.cli import arm, cancel, demo, keys, move, replay, robot, status, step, sweep
from pickplace.cli.signals import StopSignals, ignore_stop_signals
from pickplace.cli.text import one_line
from pickplace.errors import (
    ExitCode,
    OutputError,
    PickPlaceError,
    RobotInUseError,
    SimulationDivergedError,
)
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


# failures of a look-up that what a path says causes, not the machine: a name longer than the
# file system allows, a loop of symbolic links, a file where the path needs a folder
_PATH_ERRNOS = frozenset({errno.ENAMETOOLONG, errno.ELOOP, errno.ENOTDIR})


def _given_paths(args: argparse.Namespace) -> list[str]:
    """Every string value of the parsed command line (paths among them), defaults included."""
    values: list[str] = []
    for value in vars(args).values():
        items = value if isinstance(value, list | tuple) else [value]
        values += [item for item in items if isinstance(item, str) and item]
    return values


def _within(name: str, given: str) -> bool:
    """Whether the path `name` is the path `given` or lies inside it."""
    a, b = os.path.abspath(name), os.path.abspath(given)
    return a == b or a.startswith(b.rstrip(os.sep) + os.sep)


def user_path_error(exc: OSError, args: argparse.Namespace) -> str | None:
    """The one line for an OSError that a path from the command line caused, else None.

    The boundaries check the paths they are given (pickplace.files.path_status); this is the
    net under them. A name too long is always the user's: the program's own file names are
    short and only ever added to a path the user gave. A loop of links or a file in the way
    is the user's when the failing path is one they gave, or lies inside one. Every other
    OSError (a full disk, an I/O error, a path the program made up) is a fault, not bad
    input, and is left alone.
    """
    if exc.errno not in _PATH_ERRNOS:
        return None
    names = [os.fsdecode(n) for n in (exc.filename, exc.filename2) if isinstance(n, str | bytes)]
    if exc.errno == errno.ENAMETOOLONG:
        return f"{names[0] if names else 'a path'}: {exc.strerror}"
    given = _given_paths(args)
    for name in names:
        if any(_within(name, path) for path in given):
            return f"{name}: {exc.strerror}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Parse `argv` (None: the process's arguments), run, and turn a `PickPlaceError` (or an
    OSError a path the user gave caused) into one line and exit code 2; the exit code. The
    stop signals are handled as the command handles them (`pickplace.cli.entry`); the handlers
    there were before are put back on return."""
    with StopSignals().installed() as signals:
        return run_command(argv, signals)


def run_command(argv: Sequence[str] | None, signals: StopSignals) -> int:
    """`main` with the stop signals' handler already installed by the caller (`signals`)."""
    args = build_parser().parse_args(_attach_negative_lists(sys.argv[1:] if argv is None else argv))
    args.signals = signals  # the commands that stop gracefully (demo, robot) read its request
    np.set_printoptions(precision=4, suppress=True)
    try:
        return args.run(args)
    except SimulationDivergedError as exc:  # a fault of the run, not bad input
        print(f"pickplace: error: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.FAILED
    except OutputError as exc:  # a fault after the run started (a full disk), not bad input
        print(f"pickplace: error: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.FAILED
    except RobotInUseError as exc:  # not bad input: the robot is busy with another planner
        print(f"pickplace: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.FAILED
    except PickPlaceError as exc:
        print(f"pickplace: error: {one_line(str(exc))}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        ignore_stop_signals()  # stopped: one more must not kill it on its way out
        print("pickplace: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:  # `pickplace arm | head`: the reader left, nothing to report
        # stdout's buffer cannot be flushed any more; point it at devnull for the exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitCode.OK
    except OSError as exc:
        message = user_path_error(exc, args)
        if message is None:
            raise  # a fault of the machine or of the program: its traceback is the report
        print(f"pickplace: error: {one_line(message)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
