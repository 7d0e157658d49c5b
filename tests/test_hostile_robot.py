"""A demo against a stand-in robot that misbehaves: a raw Zenoh peer on 127.0.0.1 that ticks
(publishes joint states and the motion server's token) but answers the lease and world
requests badly, or serves no goal. Each is a fault of the robot, never bad input: the demo
ends within its `--reconnect` window with every brick `robot lost`, report.json written and
exit 1, never a traceback and never a hang.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh
from nodes_helpers import loopback_endpoint
from process_helpers import run_cli

from pickplace.comm.codec import decode, encode
from pickplace.comm.messages import JointState, LeaseRequest, WorldRequest, WorldState

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

ROOT = "pickplace/crane"
RECONNECT = 2.0  # [s] the demo's window
REST = (0.0, 1.4, -1.4, 0.0, 0.0, 0.0)


def _lease_granted(query: zenoh.Query, term: float = 3.0) -> None:
    request = decode(query.payload.to_bytes(), LeaseRequest)
    reply = {"v": 1, "type": "LeaseResponse", "granted": True, "holder": request.client_id,
             "term": term, "grant": 1, "instance": "stand-in"}  # fmt: skip
    query.reply(query.key_expr, json.dumps(reply).encode())


def _world_echoed(query: zenoh.Query) -> None:
    request = decode(query.payload.to_bytes(), WorldRequest)
    query.reply(query.key_expr, encode(WorldState(bricks=request.bricks or ())))


@contextmanager
def stand_in_robot(
    on_lease: Callable[[zenoh.Query], None], on_world: Callable[[zenoh.Query], None]
) -> Iterator[str]:
    """A peer listening on a free loopback port that ticks at 50 Hz and answers the lease
    and world requests with the handlers given (and nothing else); its endpoint."""
    endpoint = loopback_endpoint()
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)
    stop = threading.Event()

    def tick() -> None:
        t = 0.0
        while not stop.wait(0.02):
            t += 0.02
            state = JointState(t, REST, (0.0,) * 6, REST, (0.0,) * 6, (False,) * 6,
                               instance="stand-in")  # fmt: skip
            session.put(f"{ROOT}/joint_state", encode(state))

    ticker = threading.Thread(target=tick, daemon=True)
    token = session.liveliness().declare_token(f"{ROOT}/alive/motion_server")
    lease = session.declare_queryable(f"{ROOT}/lease", on_lease)
    world = session.declare_queryable(f"{ROOT}/world", on_world)
    ticker.start()
    try:
        yield endpoint
    finally:
        stop.set()
        ticker.join(timeout=5.0)
        for handle in (world, lease, token):
            handle.undeclare()
        session.close()


def _garbage(query: zenoh.Query) -> None:
    query.reply(query.key_expr, b"\xff not a message")


def _silent(query: zenoh.Query) -> None:
    pass


def _lease_not_utf8(query: zenoh.Query) -> None:
    """A lease reply that is JSON but for one byte of its holder, which is not UTF-8."""
    query.reply(query.key_expr, b'{"v":1,"type":"LeaseResponse","granted":true,"holder":"\xff"}')


@pytest.mark.parametrize(
    ("case", "on_lease", "on_world"),
    [
        ("serves no goal", _lease_granted, _world_echoed),
        ("garbage world reply", _lease_granted, _garbage),
        ("lease reply not UTF-8", _lease_not_utf8, _world_echoed),
        ("silent world", _lease_granted, _silent),
        ("lease term 1e308", lambda q: _lease_granted(q, term=1e308), _world_echoed),
    ],
)
def test_a_robot_that_ticks_but_misbehaves_is_lost_within_the_window(
    tmp_path: Path, case: str, on_lease, on_world
) -> None:
    out = tmp_path / "out"
    with stand_in_robot(on_lease, on_world) as endpoint:
        start = time.monotonic()
        done = run_cli("demo", "--connect", endpoint, "--no-figures", "--out", str(out),
                       "--reconnect", f"{RECONNECT:g}", timeout=60.0)  # fmt: skip
        took = time.monotonic() - start
    assert done.returncode == 1, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr and done.stderr == "", done.stderr
    report = json.loads((out / "report.json").read_text())
    # skipped, but for the brick in hand when its first goal went unanswered
    handled = {"b1"} if case == "serves no goal" else set()
    assert [b["status"] for b in report["bricks"]] == [
        "failed" if b["name"] in handled else "skipped" for b in report["bricks"]
    ]
    assert all(b["reason"].startswith("robot lost") for b in report["bricks"])
    # it waited out the window by the clock, even against a robot that ticks all along,
    # and no longer than the window plus a request's deadline or two
    if case != "serves no goal":
        assert took >= RECONNECT
    assert took < RECONNECT + 15.0
