"""`pickplace cancel` tells "nobody there" (exit 1: no planner runs, an outcome) from
"something answers at the endpoint but no link comes up" (exit 2: a wrong endpoint, key set
or protocol) by the bus's typed finding, never by the words of its phrase.

Real endpoints on 127.0.0.1: a port nothing listens on, and a plain TCP listener that is not
Zenoh (it accepts and closes every connection). Ports are chosen free at run time.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Iterator

import pytest
from nodes_helpers import free_port
from process_helpers import run_cli

from pickplace.cli.main import main
from pickplace.comm.link import LinkDiagnosis, LinkFinding
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import ExitCode

ACCEPT_POLL = 0.05  # [s] wall: how often the listener's thread looks at its stop flag


@contextlib.contextmanager
def plain_tcp_listener() -> Iterator[str]:
    """A `tcp/127.0.0.1:PORT` endpoint where a TCP listener that speaks no protocol accepts
    every connection and closes it at once; stopped (socket closed, thread joined) at exit."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    server.settimeout(ACCEPT_POLL)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                connection, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            connection.close()

    thread = threading.Thread(target=serve, name="plain-tcp", daemon=True)
    thread.start()
    try:
        yield f"tcp/127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(timeout=5.0)
        server.close()
    assert not thread.is_alive()


def _one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.zenoh
def test_the_bus_finds_nobody_where_nothing_listens_and_an_answer_at_a_plain_listener() -> None:
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    with ZenohBus(ZenohOptions(connect=(nowhere,))) as bus:
        found = bus.link_diagnosis()
    assert found.finding is LinkFinding.NOBODY and not found.answered
    assert found.why == f"nothing listens at {nowhere}"
    with plain_tcp_listener() as plain, ZenohBus(ZenohOptions(connect=(plain,))) as bus:
        found = bus.link_diagnosis()
    assert found.finding is LinkFinding.NO_SESSION and found.answered
    assert plain in found.why


@pytest.mark.zenoh
def test_cancel_exits_1_where_nothing_listens() -> None:
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    done = run_cli("cancel", "--connect", nowhere, "--wait", "0.5")
    assert done.returncode == ExitCode.FAILED, done.stderr
    line = _one_line(done.stderr)
    assert line.startswith("pickplace: no planner of robot 'crane' answered")
    assert f"nothing listens at {nowhere}" in line


@pytest.mark.zenoh
def test_cancel_exits_2_where_something_that_is_not_zenoh_answers() -> None:
    with plain_tcp_listener() as plain:
        done = run_cli("cancel", "--connect", plain, "--wait", "0.5")
    assert done.returncode == ExitCode.BAD_INPUT, done.stderr
    line = _one_line(done.stderr)
    assert line.startswith("pickplace: error: no planner of robot 'crane' answered")
    assert f"something listens at {plain} but no Zenoh session came up" in line


@pytest.mark.zenoh
@pytest.mark.parametrize(
    ("finding", "phrase", "code"),
    [
        # each phrase worded as the other finding's would be: only the finding counts
        (LinkFinding.NO_SESSION, "nothing listens here, in other words", ExitCode.BAD_INPUT),
        (LinkFinding.NOBODY, "something listens, so to speak", ExitCode.FAILED),
    ],
    ids=["answered", "nobody"],
)
def test_cancels_exit_code_follows_the_finding_not_its_words(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    finding: LinkFinding,
    phrase: str,
    code: ExitCode,
) -> None:
    """The probe of the endpoint is not what this test is about: its finding is given with
    a misleading phrase, and the real command, on a real session, must follow the finding."""
    monkeypatch.setattr(ZenohBus, "link_diagnosis", lambda self: LinkDiagnosis(finding, phrase))
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    assert main(["cancel", "--connect", nowhere, "--wait", "0.3"]) == code
    line = _one_line(capsys.readouterr().err)
    assert "no planner of robot 'crane' answered" in line and phrase in line
