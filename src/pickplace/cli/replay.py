"""`pickplace replay`: redraw a recording's figures."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pickplace.cli.options import add_robot_option, add_view_options
from pickplace.errors import ConfigError, ExitCode
from pickplace.files import path_status
from pickplace.model.loader import load_arm


def cmd_replay(args: argparse.Namespace) -> int:
    """Redraw joints.png, torques.png and scene.png from an MCAP recording; exit 1 (with a
    line on stderr) if the recording is unfinished and so replayed only as far as it goes."""
    from pickplace.output import prepare_dir
    from pickplace.recording.replay import load_recording
    from pickplace.view.replay_figures import write_replay_figures

    arm = load_arm(args.robot)
    path = Path(args.file)
    # what it is, if it is not a regular file, the reader says; a name too long, here
    info = path_status(path, ConfigError)
    if info is None:
        raise ConfigError(f"{path}: no such file")
    path_status(args.out, ConfigError, "--out")  # refused before the recording is read
    _refuse_own_output(path, info, Path(args.out))
    replay = load_recording(path, arm)
    out = prepare_dir(args.out)
    written = write_replay_figures(replay, arm, out, f"replay of {path.name}")
    log = replay.log
    print(
        f"{path}: {len(log.t)} joint states over {log.t[-1] - log.t[0]:.2f} s, "
        f"{len(replay.transitions)} transitions, {len(replay.bricks)} bricks"
    )
    print(f"wrote {', '.join(str(w) for w in written)}")
    # an unfinished recording is replayed as far as it goes, which is not the whole run:
    # the outcome is not all that was asked (exit 1, as a demo with a failed brick)
    note = replay.unfinished_note(path)
    if note is not None:
        print(note, file=sys.stderr, flush=True)
    if args.view:
        import contextlib
        import threading

        from pickplace.view.live import LiveView, ViewOptions

        view = LiveView(arm.description, ViewOptions(args.view_host, args.view_port))
        try:
            view.show_replay(replay)
            how = f"for {args.view_for:g} s" if args.view_for is not None else "until Ctrl-C"
            print(f"replay view at {view.url} {how} (Play, Pause, the slider)", flush=True)
            with contextlib.suppress(KeyboardInterrupt):
                threading.Event().wait(args.view_for)  # None: until Ctrl-C
        finally:
            view.close()
    return ExitCode.OK if note is None else ExitCode.FAILED


def _refuse_own_output(path: Path, info: os.stat_result, out: Path) -> None:
    """ConfigError if the recording is one of the figures the replay writes in `out`: it
    would be read, then overwritten. Told by the file itself (device and inode), so another
    spelling of the path or a link to the figure does not slip past."""
    from pickplace.view.replay_figures import REPLAY_FIGURES

    for name in REPLAY_FIGURES:
        figure = path_status(out / name, ConfigError, "--out")
        if figure is not None and (figure.st_dev, figure.st_ino) == (info.st_dev, info.st_ino):
            raise ConfigError(f"{path}: is one of the replay's own output files ({out / name})")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    replay = sub.add_parser(
        "replay", help="redraw joints.png, torques.png and scene.png from an MCAP recording"
    )
    add_robot_option(replay)
    replay.add_argument(
        "file",
        metavar="FILE.mcap",
        help="a recording (demo --record); an unfinished one (its recorder was killed) is "
        "replayed up to its last complete chunk, with exit 1",
    )
    replay.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    add_view_options(replay)
    replay.set_defaults(run=cmd_replay)
