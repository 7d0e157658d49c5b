"""`pickplace cancel`: ask a running demo to cancel its task."""

from __future__ import annotations

import argparse
import sys

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    networked,
    open_zenoh,
)
from pickplace.cli.security import require_operator
from pickplace.errors import ConfigError, ExitCode


def cmd_cancel(args: argparse.Namespace) -> int:
    """Ask a running `pickplace demo` to cancel its task; exit 0 if one was canceled."""
    from pickplace.comm.bus import BusError, Keys, RequestRefusedError
    from pickplace.comm.link import LINKED
    from pickplace.comm.messages import MessageError, TaskCancelRequest, TaskCancelResponse

    if not networked(args):
        raise ConfigError("pickplace cancel needs --connect (or --listen) to reach the planner")
    require_operator(args, "pickplace cancel")
    keys = Keys(args.name)
    with open_zenoh(args) as bus:
        try:
            answer = bus.request(
                keys.task_cancel, TaskCancelRequest(args.reason), TaskCancelResponse, args.wait
            )
        except RequestRefusedError as exc:  # a planner answered: say so, do not call it silence
            print(f"pickplace: the planner refused the request: {exc}", file=sys.stderr)
            return ExitCode.FAILED
        except MessageError as exc:
            print(f"pickplace: bad answer from the planner: {exc}", file=sys.stderr)
            return ExitCode.FAILED
        except BusError as exc:
            found = bus.link_diagnosis() if args.connect else LINKED
            if found.answered:
                # something is there but no link came up: the endpoint or key set is wrong
                raise ConfigError(
                    f"no planner of robot {keys.robot!r} answered: {found.why}"
                ) from None
            # nobody there (yet): no planner is running, an outcome rather than bad input
            print(
                f"pickplace: no planner of robot {keys.robot!r} answered: {exc}"
                + (f" ({found.why})" if found.why else ""),
                file=sys.stderr,
            )
            return ExitCode.FAILED
    if answer.accepted:
        print(f"task of robot {keys.robot!r} canceled (it was in {answer.state.upper()})")
        return ExitCode.OK
    print(f"no task of robot {keys.robot!r} to cancel (it is in {answer.state.upper()})")
    return ExitCode.FAILED


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    cancel = sub.add_parser(
        "cancel", help="cancel a running demo's task over Zenoh (it sets down, then rests)"
    )
    add_bus_options(cancel, "network (Zenoh; required: where the planner can be reached)")
    cancel.add_argument(
        "--reason",
        type=bounds.reason,
        default="",
        help=f"a note for the planner's log, at most {bounds.REASON_CHARS} characters",
    )
    cancel.add_argument(
        "--wait",
        type=bounds.number(bounds.WAIT),
        default=2.0,
        metavar="S",
        help=f"wall seconds to wait for the planner's answer, {bounds.WAIT.text()} (default: 2)",
    )
    cancel.set_defaults(run=cmd_cancel)
