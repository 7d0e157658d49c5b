"""The `pickplace` command (and `python -m pickplace`), with its stop signals handled from
its first moment.

The handlers go in before anything heavy is imported: numpy, Pinocchio and the command's
modules take a large part of a second to load, and a Ctrl-C or SIGTERM then must end the
command as at any other time (`pickplace: interrupted`, exit 130), not with a traceback or
a silent death by the default handler.
"""

from __future__ import annotations

import sys
from typing import NoReturn

from pickplace.cli.signals import StopSignals, ignore_stop_signals
from pickplace.errors import ExitCode


def entry() -> NoReturn:
    """Run the command line's command for the whole process. Ctrl-C, SIGTERM and SIGHUP
    take one path for every command (`pickplace.cli.signals`): its clean-up runs (no folder
    of its own or temporary file is left; `pickplace: interrupted`, exit 130), and once it
    is done no stop signal cuts its exit short."""
    signals = StopSignals()
    signals.install()  # to the process's end: the default handlers would come back for its exit
    try:
        from pickplace.cli.main import run_command
    except KeyboardInterrupt:  # a stop signal while the modules load: nothing ran yet
        ignore_stop_signals()
        print("pickplace: interrupted", file=sys.stderr)
        sys.exit(ExitCode.INTERRUPTED)
    code = run_command(None, signals)
    ignore_stop_signals()
    sys.exit(code)
