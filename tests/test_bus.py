"""The bus: typed publish/subscribe, request/reply, liveliness tokens and waits, on both buses.

Zenoh peers listen on 127.0.0.1 at ports chosen free at run time, multicast scouting off,
and every session is closed by its context manager.
"""

from __future__ import annotations

import contextlib
import resource
import signal
import sys
import threading
import time
from collections.abc import Iterator

import pytest
from nodes_helpers import free_port, loopback_endpoint, zenoh_peer

from pickplace.comm.bus import Bus, BusError, Keys, RequestRefusedError, key_matches
from pickplace.comm.codec import decode
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import ErrorReply, Message, MessageError
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import ConfigError

WAIT = 10.0  # [s] deadline of the waits below (they end far sooner)
PING = "ping"


class Text(Message):
    """A test message: any Message of plain values travels on the bus."""

    data: str


class Number(Message):
    """A second test message type."""

    value: float


@contextlib.contextmanager
def zenoh_pair() -> Iterator[tuple[ZenohBus, ZenohBus]]:
    """Two peers on loopback, the second connected to the first."""
    endpoint = loopback_endpoint()
    with zenoh_peer(endpoint) as a, zenoh_peer(loopback_endpoint(), (endpoint,)) as b:
        yield a, b


@contextlib.contextmanager
def bus_pair(kind: str) -> Iterator[tuple[Bus, Bus]]:
    """(a, b): two ends of one bus (the same LocalBus twice, or two Zenoh peers)."""
    if kind == "local":
        with LocalBus() as bus:
            yield bus, bus
    else:
        with zenoh_pair() as pair:
            yield pair


def wait_until_subscribed(sender: Bus, receiver: Bus, key: str, seen: list[Text]) -> None:
    """Publish pings on `key` until the receiver's subscription (filling `seen`) gets one.

    A Zenoh subscription reaches the remote peer asynchronously; until then its messages
    are not routed. Pings are Text("ping"); the caller filters them out.
    """
    deadline = time.monotonic() + WAIT
    while not seen:
        assert time.monotonic() < deadline, "the subscription never became active"
        sender.publish(key, Text(PING))
        receiver.wait_until(lambda: bool(seen), 0.05)


def wait_until_served(client: Bus, key: str) -> None:
    """Send Text("ping") requests until the server on `key` answers one (its queryable, too,
    reaches a remote peer asynchronously)."""
    deadline = time.monotonic() + WAIT
    while True:
        try:
            client.request(key, Text(PING), Text, 0.2)
            return
        except BusError:
            assert time.monotonic() < deadline, f"no server on {key} became reachable"


# -- key expressions and names ------------------------------------------------------------


@pytest.mark.parametrize(
    ("pattern", "key", "matches"),
    [
        ("a/b/c", "a/b/c", True),
        ("a/b/c", "a/b", False),
        ("a/*/c", "a/b/c", True),
        ("a/*/c", "a/c", False),  # '*' is exactly one chunk
        ("a/*/c", "a/b/x/c", False),
        ("a/*", "a/b", True),
        ("a/*", "a/b/c", False),
        ("a/**", "a", True),  # '**' is any number of chunks, none included
        ("a/**", "a/b/c/d", True),
        ("a/**/d", "a/d", True),
        ("a/**/d", "a/b/c/d", True),
        ("a/**/d", "a/b/c/e", False),
        ("**", "x/y", True),
        ("pickplace/crane/alive/client/*", "pickplace/crane/alive/client/abc", True),
        ("pickplace/crane/alive/client/*", "pickplace/crane/alive/motion_server", False),
    ],
)
def test_key_matches(pattern: str, key: str, matches: bool) -> None:
    assert key_matches(pattern, key) is matches


@pytest.mark.parametrize("name", ["", "a/b", "a*", "two words", "x" * 65, "crane\n", "ü"])
def test_keys_reject_bad_robot_names(name: str) -> None:
    with pytest.raises(ConfigError):
        Keys(name)


def test_keys_of_a_robot() -> None:
    keys = Keys("crane-2_b")
    assert keys.root == "pickplace/crane-2_b"
    assert keys.joint_state == "pickplace/crane-2_b/joint_state"
    assert keys.action("move_to", "send_goal") == "pickplace/crane-2_b/action/move_to/send_goal"
    assert key_matches(keys.clients_alive, keys.client_alive("0123abcd"))
    assert not key_matches(keys.clients_alive, keys.server_alive)
    Keys("x" * 64)  # the longest name allowed


# -- publish / subscribe ------------------------------------------------------------------


def test_local_callbacks_run_inline_in_registration_order() -> None:
    with LocalBus() as bus:
        log: list[tuple[str, Text]] = []
        first = bus.subscribe("k", Text, lambda m: log.append(("first", m)))
        bus.subscribe("k", Text, lambda m: log.append(("second", m)))
        bus.subscribe("other", Text, lambda m: log.append(("other", m)))
        sent = [Text("1"), Text("2"), Text("3")]
        for message in sent:
            bus.publish("k", message)
        assert log == [(name, m) for m in sent for name in ("first", "second")]
        first.close()
        first.close()  # closing twice is harmless
        bus.publish("k", Text("4"))
        assert log[-1] == ("second", Text("4")) and len(log) == 7
        bus.publish("nobody", Text("5"))  # no subscriber: nothing happens
        assert len(log) == 7


def test_the_local_bus_hands_over_the_object_itself_and_only_to_its_type() -> None:
    with LocalBus() as bus:
        texts: list[Text] = []
        numbers: list[Number] = []
        bus.subscribe("k", Text, texts.append)
        bus.subscribe("k", Number, numbers.append)
        message = Text("no JSON in process")
        bus.publish("k", message)
        bus.publish("k", Number(2.5))
        assert len(texts) == 1 and texts[0] is message  # not a copy: nothing was encoded
        assert numbers == [Number(2.5)]


@pytest.mark.zenoh
def test_zenoh_delivers_in_order_to_another_peer() -> None:
    with zenoh_pair() as (a, b):
        seen: list[Text] = []
        b.subscribe("test/seq", Text, seen.append)
        wait_until_subscribed(a, b, "test/seq", seen)
        for i in range(200):
            a.publish("test/seq", Text(str(i)))
        numbers = lambda: [int(m.data) for m in list(seen) if m.data != PING]  # noqa: E731
        assert b.wait_until(lambda: len(numbers()) == 200, WAIT)
        assert numbers() == list(range(200))


@pytest.mark.zenoh
def test_zenoh_drops_a_packet_that_is_not_the_subscribed_type() -> None:
    with zenoh_pair() as (a, b):
        seen: list[Text] = []
        b.subscribe("test/typed", Text, seen.append)
        wait_until_subscribed(a, b, "test/typed", seen)
        a.publish_bytes("test/typed", b"not a message")
        a.publish("test/typed", Number(1.0))  # a valid message, of another type
        a.publish_bytes("test/typed", b'{"v": 1, "type": "Text", "data": 3}')  # wrong field type
        a.publish("test/typed", Text("after"))
        assert b.wait_until(lambda: Text("after") in seen, WAIT)
        assert all(isinstance(m, Text) and isinstance(m.data, str) for m in seen)
        assert {m.data for m in seen} == {PING, "after"}


@pytest.mark.zenoh
def test_zenoh_subscriber_close_stops_delivery() -> None:
    with zenoh_pair() as (a, b):
        seen: list[Text] = []
        subscription = b.subscribe("test/stop", Text, seen.append)
        wait_until_subscribed(a, b, "test/stop", seen)
        subscription.close()
        # a second subscriber declared after the close, as a witness that messages still flow
        witness: list[Text] = []
        b.subscribe("test/stop", Text, witness.append)
        wait_until_subscribed(a, b, "test/stop", witness)
        count = len(seen)
        a.publish("test/stop", Text("after"))
        assert b.wait_until(lambda: Text("after") in witness, WAIT)
        assert len(seen) == count


@pytest.mark.zenoh
def test_a_failing_zenoh_callback_does_not_stop_delivery() -> None:
    with zenoh_pair() as (a, b):
        seen: list[Text] = []

        def flaky(message: Text) -> None:
            seen.append(message)
            if message.data == "boom":
                raise RuntimeError("callback failure")

        b.subscribe("test/flaky", Text, flaky)
        wait_until_subscribed(a, b, "test/flaky", seen)
        a.publish("test/flaky", Text("boom"))
        a.publish("test/flaky", Text("after"))
        assert b.wait_until(lambda: Text("after") in seen, WAIT)


# -- request / reply ----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["local", pytest.param("zenoh", marks=pytest.mark.zenoh)])
def test_request_gets_the_reply(kind: str) -> None:
    with bus_pair(kind) as (server, client):
        server.serve("test/echo", Text, lambda m: Text("echo:" + m.data))
        wait_until_served(client, "test/echo")
        assert client.request("test/echo", Text("hi"), Text, 2.0) == Text("echo:hi")
        assert client.request("test/echo", Text(""), Text, 2.0) == Text("echo:")


@pytest.mark.parametrize("kind", ["local", pytest.param("zenoh", marks=pytest.mark.zenoh)])
def test_a_request_of_the_wrong_type_is_refused_and_a_wrong_reply_is_an_error(kind: str) -> None:
    with bus_pair(kind) as (server, client):
        server.serve("test/echo", Text, lambda m: Text("echo:" + m.data))
        server.serve("test/odd", Text, lambda m: Number(1.0))
        wait_until_served(client, "test/echo")
        with pytest.raises(RequestRefusedError, match="Text"):
            client.request("test/echo", Number(1.0), Text, 2.0)
        wait_until_served(client, "test/echo")
        with pytest.raises(MessageError):
            client.request("test/odd", Text("x"), Text, 2.0)


@pytest.mark.zenoh
def test_zenoh_answers_a_malformed_request_with_an_error_reply() -> None:
    with zenoh_pair() as (server, client):
        served: list[Text] = []
        server.serve("test/echo", Text, lambda m: served.append(m) or Text("echo"))
        wait_until_served(client, "test/echo")
        count = len(served)
        reply = client.request_bytes("test/echo", b"\xff not JSON", 2.0)
        assert "not JSON" in decode(reply, ErrorReply).message
        assert len(served) == count  # the handler never saw it


def test_local_request_without_a_server_raises_bus_error() -> None:
    with LocalBus() as bus:
        with pytest.raises(BusError):
            bus.request("test/none", Text("x"), Text, 1.0)
        handle = bus.serve("test/one", Text, lambda m: m)
        with pytest.raises(ConfigError):
            bus.serve("test/one", Text, lambda m: m)  # one server per key
        handle.close()
        with pytest.raises(BusError):
            bus.request("test/one", Text("x"), Text, 1.0)


@pytest.mark.zenoh
def test_zenoh_request_without_a_server_raises_bus_error() -> None:
    with zenoh_pair() as (_, b):
        start = time.monotonic()
        with pytest.raises(BusError):
            b.request("test/none", Text("x"), Text, 0.3)
        assert time.monotonic() - start < 2.0


@pytest.mark.zenoh
def test_zenoh_request_to_a_silent_server_times_out() -> None:
    """The server takes the query but answers only after the client's deadline."""
    with zenoh_pair() as (a, b):
        release = threading.Event()
        entered = threading.Event()

        def slow(message: Text) -> Text:
            if message.data == PING:
                return Text("pong")
            entered.set()
            release.wait(WAIT)
            return Text("late")

        a.serve("test/slow", Text, slow)
        wait_until_served(b, "test/slow")
        timeout = 0.3
        start = time.monotonic()
        try:
            with pytest.raises(BusError, match="no reply"):
                b.request("test/slow", Text("x"), Text, timeout)
            elapsed = time.monotonic() - start
        finally:
            release.set()
        assert entered.is_set()
        assert timeout * 0.9 <= elapsed < timeout + 1.5


# -- liveliness tokens --------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["local", pytest.param("zenoh", marks=pytest.mark.zenoh)])
def test_tokens_are_watched_with_history_and_deletion(kind: str) -> None:
    with bus_pair(kind) as (owner, watcher):
        early = owner.declare_token("test/alive/early")
        events: list[tuple[str, bool]] = []
        lock = threading.Lock()

        def record(key: str, alive: bool) -> None:
            with lock:
                events.append((key, alive))

        def has(event: tuple[str, bool]) -> bool:
            with lock:
                return event in events

        watcher.watch_tokens("test/alive/*", record)
        # the token that existed before the watch is reported (history)
        assert watcher.wait_until(lambda: has(("test/alive/early", True)), WAIT)
        late = owner.declare_token("test/alive/late")
        assert watcher.wait_until(lambda: has(("test/alive/late", True)), WAIT)
        owner.declare_token("test/other/x")  # outside the pattern
        early.close()
        assert watcher.wait_until(lambda: has(("test/alive/early", False)), WAIT)
        assert not has(("test/alive/late", False))
        late.close()
        assert watcher.wait_until(lambda: has(("test/alive/late", False)), WAIT)
        assert all(key.startswith("test/alive/") for key, _ in events)


def test_local_tokens_are_counted() -> None:
    with LocalBus() as bus:
        events: list[tuple[str, bool]] = []
        bus.watch_tokens("t/**", lambda k, a: events.append((k, a)))
        one = bus.declare_token("t/x")
        two = bus.declare_token("t/x")
        one.close()
        assert events == [("t/x", True), ("t/x", True)]  # still alive: one holder left
        two.close()
        assert events[-1] == ("t/x", False)


@pytest.mark.zenoh
def test_a_zenoh_token_goes_when_its_session_closes() -> None:
    endpoint = loopback_endpoint()
    with zenoh_peer(endpoint) as watcher:
        events: list[tuple[str, bool]] = []
        watcher.watch_tokens("test/session/*", lambda k, a: events.append((k, a)))
        with zenoh_peer(loopback_endpoint(), (endpoint,)) as owner:
            owner.declare_token("test/session/owner")
            assert watcher.wait_until(lambda: ("test/session/owner", True) in events, WAIT)
        assert watcher.wait_until(lambda: ("test/session/owner", False) in events, WAIT)


# -- waits and options --------------------------------------------------------------------


def test_local_wait_until_drives_the_spinners() -> None:
    with LocalBus() as bus:
        ticks = [0]
        assert not bus.wait_until(lambda: ticks[0] >= 5, 10.0)  # no spinner: returns at once
        spinner = bus.add_spinner(lambda: ticks.__setitem__(0, ticks[0] + 1))
        assert bus.wait_until(lambda: ticks[0] >= 5, 10.0)
        assert ticks[0] == 5
        start = time.monotonic()
        assert not bus.wait_until(lambda: False, 0.1)  # spins until the deadline, then gives up
        assert time.monotonic() - start < 2.0
        spinner.close()
        before = ticks[0]
        assert not bus.wait_until(lambda: ticks[0] > before, 10.0)  # nothing left to spin
        assert ticks[0] == before


@pytest.mark.zenoh
def test_zenoh_wait_until_times_out() -> None:
    with zenoh_peer(loopback_endpoint()) as bus:
        start = time.monotonic()
        assert not bus.wait_until(lambda: False, 0.2)
        assert 0.19 <= time.monotonic() - start < 2.0
        assert bus.wait_until(lambda: True, 0.0)


@pytest.mark.zenoh
def test_zenoh_options_default_to_no_multicast_and_check_the_config_file(tmp_path) -> None:
    assert ZenohOptions().multicast_scouting is False
    with pytest.raises(ConfigError, match="cannot read Zenoh config: No such file or directory"):
        ZenohBus(ZenohOptions(config_file=str(tmp_path / "missing.json5")))


@pytest.mark.zenoh
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits")
def test_a_session_needs_no_shared_memory(tmp_path) -> None:
    """Where no file may grow past 1 kB (as where /dev/shm is tiny), a session still opens:
    `status` gets as far as finding nobody at the address, instead of failing to create
    Zenoh's shared-memory pool (it was exit 2 naming a Rust source file)."""
    from process_helpers import run_cli

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))

    address = loopback_endpoint()  # a free port: nothing listens there
    done = run_cli("status", "--connect", address, "--wait", "0.5", preexec_fn=limit)
    assert "shm" not in done.stderr and "Zenoh session" not in done.stderr, done.stderr
    assert f"nothing listens at {address}" in done.stderr


@pytest.mark.zenoh
def test_a_listen_endpoint_in_use_is_a_config_error() -> None:
    """A second session cannot listen on a loopback port the first holds."""
    port = free_port()
    with zenoh_peer(loopback_endpoint(port)), pytest.raises(ConfigError):
        ZenohBus(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",)))


def test_local_handles_closed_after_their_bus_are_harmless() -> None:
    bus = LocalBus()
    seen: list[Text] = []
    events: list[tuple[str, bool]] = []
    handles = [
        bus.subscribe("a", Text, seen.append),
        bus.serve("b", Text, lambda m: m),
        bus.declare_token("c"),
        bus.watch_tokens("*", lambda key, alive: events.append((key, alive))),
        bus.add_spinner(lambda: None),
    ]
    bus.close()
    for handle in handles:
        handle.close()  # must not raise, nor undo anything on the closed bus
    bus.publish("a", Text("after"))
    assert seen == []  # the subscription went with the bus
    with pytest.raises(BusError):
        bus.request("b", Text("x"), Text, 1.0)  # so did the server
    assert events == [("c", True)]  # closing the token late announced nothing
    assert not bus.wait_until(lambda: False, 1.0)  # no spinner left: returns at once
