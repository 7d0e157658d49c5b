"""`pickplace replay`: redraw a recording's figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from pickplace.cli.options import add_robot_option, load_arm
from pickplace.errors import ConfigError, ExitCode


def cmd_replay(args: argparse.Namespace) -> int:
    """Redraw joints.png, torques.png and scene.png from an MCAP recording."""
    from pickplace.app.output import prepare_dir
    from pickplace.app.replay import load_recording, write_figures

    arm = load_arm(args.robot)
    path = Path(args.file)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    replay = load_recording(path, arm)
    out = prepare_dir(args.out)
    written = write_figures(replay, arm, out, f"replay of {path.name}")
    log = replay.log
    print(
        f"{path}: {len(log.t)} joint states over {log.t[-1] - log.t[0]:.2f} s, "
        f"{len(replay.transitions)} transitions, {len(replay.bricks)} bricks"
    )
    print(f"wrote {', '.join(str(w) for w in written)}")
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    replay = sub.add_parser(
        "replay", help="redraw joints.png, torques.png and scene.png from an MCAP recording"
    )
    add_robot_option(replay)
    replay.add_argument("file", metavar="FILE.mcap", help="a recording (demo --record)")
    replay.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    replay.set_defaults(run=cmd_replay)
