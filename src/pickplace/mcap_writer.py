"""The MCAP writer process of `--record`: serialized messages in, one MCAP file out.

Run as a script by path (`python .../pickplace/mcap_writer.py FILE`), so that it imports no
part of pickplace (and so neither numpy's nor Pinocchio's start-up): it starts in a fraction
of the time the run takes and writes beside it on another core. This module must therefore
import nothing from pickplace.

Input on stdin, frames of `<I` length + payload: the first payload is JSON
`{"topics": [[name, ros2 type], ...]}`; each later one is `<HQ` (topic index, log time [ns])
then the message's CDR bytes. The file is written by rosbags' rosbag2 writer (profile ros2,
message definitions and type hashes from its ROS 2 Jazzy type store) into a hidden folder
beside FILE and moved into place when stdin ends, however the run ended. Ctrl-C is ignored
here: the run handles it and then ends the stream. Errors: one line on stderr, exit 2.
"""

from __future__ import annotations

import json
import shutil
import signal
import struct
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

FRAME = struct.Struct("<I")  # payload length [bytes]
RECORD = struct.Struct("<HQ")  # topic index, log time [ns]
EXIT_BAD_INPUT = 2


class WriterError(Exception):
    """The stream or the file could not be handled; the message says which."""


def _read_frame(stream: BinaryIO) -> bytes | None:
    head = stream.read(FRAME.size)
    if not head:
        return None
    if len(head) < FRAME.size:
        raise WriterError("stream cut inside a frame header")
    (size,) = FRAME.unpack(head)
    payload = stream.read(size)
    if len(payload) < size:
        raise WriterError("stream cut inside a frame")
    return payload


def write_stream(path: Path, stream: BinaryIO) -> int:
    """Write the framed messages of `stream` into the MCAP file `path`; how many were written.

    Messages that arrived before the stream ended are kept whatever ended it.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    first = _read_frame(stream)
    if first is None:
        raise WriterError("empty stream: no topics")
    topics = json.loads(first)["topics"]
    store = get_typestore(Stores.ROS2_JAZZY)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    count = 0
    try:
        writer = Writer(tmp / "run", version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        try:
            connections = [
                writer.add_connection(name, kind, typestore=store) for name, kind in topics
            ]
            while True:
                try:
                    payload = _read_frame(stream)
                except WriterError:
                    break  # the run died mid-frame: keep what came whole
                if payload is None:
                    break
                index, ns = RECORD.unpack_from(payload)
                writer.write(connections[index], ns, payload[RECORD.size :])
                count += 1
        finally:
            writer.close()
        (tmp / "run" / "run.mcap").replace(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return count


def main(argv: Sequence[str] | None = None) -> int:
    """`mcap_writer.py FILE`: frames on stdin; exit 0 once FILE is complete."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) != 1:
        print("usage: mcap_writer.py FILE.mcap (frames on stdin)", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        write_stream(Path(args[0]), sys.stdin.buffer)
    except Exception as exc:
        print(f"mcap writer: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
