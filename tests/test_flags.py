"""Every numeric flag has bounds checked at parse time, endpoints are checked when parsed, and
limits that exist (message size, name and reason length) are checked up front, so `check` and
`demo` agree. Bad flags run through the real command line too."""

from __future__ import annotations

import random
import shlex
import subprocess
import tomllib
from pathlib import Path

import pytest
from process_helpers import PICKPLACE, run_cli

from pickplace.cli import bounds
from pickplace.cli.main import build_parser
from pickplace.comm.codec import MAX_BYTES, decode, encode
from pickplace.comm.endpoint import EndpointRole, check_endpoint
from pickplace.comm.messages import MAX_TEXT, WorldState
from pickplace.comm.zenoh_bus import ZenohOptions
from pickplace.errors import ConfigError
from pickplace.model.brick import Brick
from pickplace.model.loader import load_arm
from pickplace.nodes.robot import MAX_BRICKS
from pickplace.task.pattern import MAX_NAME, PatternError, parse_pattern

# an endpoint nothing listens on: a free port chosen now is enough, it is never connected to
# by the flag tests (they fail at parse time), and stays on loopback anyway
NOWHERE = "tcp/127.0.0.1:9"


def assert_usage_error(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]


# -- bad flags, as subprocesses --------------------------------------------------------------

ABSURD_FLAGS = [
    (("demo", "--speed", "1e-300"), "argument --speed: must be 0.1 to 1000"),
    (("robot", "--speed", "1e-300", "--listen", "tcp/127.0.0.1:0"), "argument --speed"),
    (("cancel", "--wait", "1e300", "--connect", NOWHERE), "argument --wait: must be > 0"),
    (("cancel", "--reason", "r" * 2000, "--connect", NOWHERE), "at most 1024 characters"),
    (("demo", "--connect", "tcp/127.0.0.1:99999"), "port 99999 out of range 1-65535"),
    (("move", "0.3", "0", "0.1", "--connect", "tcp/127.0.0.1:99999"), "port 99999 out of range"),
    (("robot", "--listen", "tcp/127.0.0.1:70000"), "port 70000 out of range 0-65535"),
]


@pytest.mark.parametrize(("args", "needle"), ABSURD_FLAGS, ids=[c[0][0] for c in ABSURD_FLAGS])
def test_absurd_flag_values_are_one_line_usage_errors(args: tuple[str, ...], needle: str) -> None:
    assert_usage_error(run_cli(*args), needle)


# -- every numeric flag, in process (argparse exits 2 with one line) ------------------------

OUT_OF_BOUNDS = [
    ("step", "--duration", ["0", "-1", "601", "nan", "inf", "1e300", "x"]),
    ("step", "--mass-scale", ["0", "0.001", "101", "nan"]),
    ("step", "--unknown-payload", ["-0.1", "101", "inf"]),
    ("step", "--motor-lag", ["-1", "2", "nan"]),
    ("robot", "--speed", ["0", "0.09", "1001", "1e-300", "inf"]),
    ("demo", "--speed", ["0", "1e-300", "1e300", "nan"]),
    ("demo", "--retries", ["-1", "101", "1.5", "9" * 30, "x"]),
    ("move", "--yaw", ["7", "-7", "nan", "1e300"]),
    ("move", "--tolerance", ["0", "1e-300", "2"]),
    ("move", "--timeout", ["0", "601", "1e300"]),
    ("move", "--wait", ["0", "3601", "1e300"]),
    ("cancel", "--wait", ["0", "3601", "1e300", "-inf"]),
    ("status", "--wait", ["0", "3601", "1e9", "inf"]),
    ("demo", "--view-for", ["-1", "86401", "1e300", "nan"]),
]

_BASE = {
    "step": ["step", "--to", "0,1,-1,0,0,0"],
    "robot": ["robot", "--listen", "tcp/127.0.0.1:0"],
    "demo": ["demo"],
    "move": ["move", "0.3", "0", "0.1"],
    "cancel": ["cancel", "--connect", NOWHERE],
    "status": ["status", "--connect", NOWHERE],
    "sweep": ["sweep"],
    "keys": ["keys", "init", "keys"],
}


def test_a_reader_that_leaves_early_is_no_error() -> None:
    """`pickplace arm | true`: the reader is gone before the printing; no traceback, exit 0."""
    done = subprocess.run(
        f"{shlex.quote(PICKPLACE)} arm | true",
        shell=True,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr


def _refused_at_parse(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Parse `args`: the parser must exit 2; what it said on stderr."""
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(args)
    assert info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("command", "flag", "value"),
    [(c, f, v) for c, f, values in OUT_OF_BOUNDS for v in values],
)
def test_flag_out_of_bounds_is_refused_at_parse_time(
    command: str, flag: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _refused_at_parse([*_BASE[command], f"{flag}={value}"], capsys)
    assert err.count("\n") == 1 and f"argument {flag}: " in err, err


# every integer flag and its bound as the message must state it (the seed's in full)
INTEGER_FLAGS = [
    ("demo", "--retries", "0 to 100"),
    ("sweep", "--retries", "0 to 100"),
    ("sweep", "--runs", "1 to 100000"),
    ("sweep", "--jobs", "1 to 256"),
    ("sweep", "--chunk", "1 to 1000"),
    ("sweep", "--seed", "0 to 9223372036854775807"),
    ("demo", "--view-port", "1 to 65535"),
    ("keys", "--days", "1 to 3650 days"),
]
HUGE = ["99999999999999999999999", "-99999999999999999999999", "9" * 5000, "2" + "0" * 40]


@pytest.mark.parametrize(
    ("command", "flag", "bound", "value"),
    [(c, f, b, v) for c, f, b in INTEGER_FLAGS for v in HUGE],
    ids=[f"{c} {f} {v[:8]}..{len(v)}" for c, f, _ in INTEGER_FLAGS for v in HUGE],
)
def test_an_integer_too_large_is_out_of_range_not_a_non_integer(
    command: str, flag: str, bound: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _refused_at_parse([*_BASE[command], f"{flag}={value}"], capsys)
    assert err.count("\n") == 1 and len(err) < 300, err
    assert f"argument {flag}: must be {bound}, got {value[:20]}" in err, err


@pytest.mark.parametrize("value", ["1.5", "1e3", "0x10", "1_0", "\u0661", "", "+"])
@pytest.mark.parametrize(("command", "flag", "bound"), INTEGER_FLAGS)
def test_what_is_not_a_whole_number_is_not_an_integer(
    command: str, flag: str, bound: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Only ASCII digits: int() would also take "1_0" and the Arabic-Indic digit one."""
    err = _refused_at_parse([*_BASE[command], f"{flag}={value}"], capsys)
    assert f"argument {flag}: not an integer" in err


def test_the_seed_s_bound_is_exact() -> None:
    top = 2**63 - 1
    assert build_parser().parse_args(["sweep", f"--seed={top}"]).seed == top
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sweep", f"--seed={top + 1}"])


@pytest.mark.parametrize("position", ["1e300", "-11", "nan", "inf"])
def test_move_target_out_of_bounds_is_refused(position: str, capsys) -> None:
    err = _refused_at_parse(["move", "0.3", "0", f"{position}"], capsys)
    assert "argument z: must be -10 to 10 m" in err


# targets inside the flags' bounds that the arm cannot reach: the robot's IK refuses them,
# and the line names X Y Z, what is out and the bound (the DH table's reach radius
# a2 + a3 = 0.3 + 0.5 m, height d1 + 0.8 = 1 m, q2 within [pi/6, pi/2])
UNREACHABLE_TARGETS = [
    (("2", "0", "0.3"), "is beyond radial reach: ", "exceeds the reach radius a2 + a3 = 0.8 m"),
    (("0.3", "0", "5"), "is too high: ", "z = 5 m is above the highest reach d1 + a2 + a3 = 1 m"),
    (("0.2", "0", "0.05"), "needs a joint outside its limits: ", "rad outside [0.5236, 1.571]"),
]


@pytest.mark.parametrize(
    ("target", "reason", "bound"), UNREACHABLE_TARGETS, ids=["far", "high", "limits"]
)
def test_an_unreachable_move_target_names_the_bound_on_one_line(
    target: tuple[str, ...], reason: str, bound: str
) -> None:
    done = run_cli("move", *target)
    assert_usage_error(done, bound)
    x, y, z = target
    assert done.stderr.startswith(f"pickplace: X Y Z: position ({x}, {y}, {z}) m {reason}")
    assert done.stdout == ""  # refused before anything moved: no goal, no feedback


IN_BOUNDS = [
    ("step", "--duration", ["600", "1e-3"], 600.0),
    ("step", "--mass-scale", ["0.01", "100"], 0.01),
    ("robot", "--speed", ["0.1", "1000"], 0.1),
    ("demo", "--retries", ["0", "100"], 0),
    ("cancel", "--wait", ["3600"], 3600.0),
]


@pytest.mark.parametrize(("command", "flag", "values", "first"), IN_BOUNDS)
def test_flag_at_its_bounds_is_accepted(command: str, flag: str, values: list, first) -> None:
    parsed = [
        getattr(build_parser().parse_args([*_BASE[command], f"{flag}={v}"]), _dest(flag))
        for v in values
    ]
    assert parsed[0] == first
    assert parsed == [type(first)(v) for v in values]


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def test_reason_of_the_message_limit_is_accepted(capsys) -> None:
    args = build_parser().parse_args(["cancel", "--connect", NOWHERE, "--reason", "r" * MAX_TEXT])
    assert args.reason == "r" * MAX_TEXT
    with pytest.raises(SystemExit):
        build_parser().parse_args(
            ["cancel", "--connect", NOWHERE, "--reason", "r" * (MAX_TEXT + 1)]
        )
    assert f"got {MAX_TEXT + 1}" in capsys.readouterr().err


# -- endpoints --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "tcp/localhost:1",
        "udp/127.0.0.1:65535",
        "tcp/127.0.0.1:7447?iface=lo",
        "tls/host.example:7447#root_ca_certificate=ca.pem",
        "unixsock-stream//tmp/zenoh.sock",
    ],
)
def test_good_endpoints_pass(endpoint: str) -> None:
    assert check_endpoint(endpoint, EndpointRole.CONNECT) == endpoint


@pytest.mark.parametrize(
    ("endpoint", "role", "problem"),
    [
        ("tcp/127.0.0.1:99999", EndpointRole.CONNECT, "port 99999 out of range 1-65535"),
        ("tcp/127.0.0.1:0", EndpointRole.CONNECT, "port 0 out of range 1-65535"),
        ("tcp/127.0.0.1:65536", EndpointRole.LISTEN, "port 65536 out of range 0-65535"),
        ("tcp/127.0.0.1:" + "9" * 400, EndpointRole.LISTEN, "port 999999999... out of range"),
        ("tcp/127.0.0.1", EndpointRole.CONNECT, "expected tcp/HOST:PORT"),
        ("tcp/:7447", EndpointRole.CONNECT, "expected tcp/HOST:PORT"),
        ("tcp/127.0.0.1:74x7", EndpointRole.CONNECT, "'74x7' is not a number"),
        ("tcp/127.0.0.1:-1", EndpointRole.CONNECT, "is not a number"),
        ("tcp/::1:7447", EndpointRole.CONNECT, "IPv6 host goes in brackets"),
        ("127.0.0.1:7447", EndpointRole.CONNECT, "expected PROTOCOL/ADDRESS"),
        ("tcp/127.0.0.1:7447 ", EndpointRole.CONNECT, "without spaces"),
        ("tcp/" + "h" * 600 + ":1", EndpointRole.CONNECT, "at most 512"),
    ],
)
def test_bad_endpoints_name_the_problem(endpoint: str, role: EndpointRole, problem: str) -> None:
    with pytest.raises(ConfigError) as info:
        check_endpoint(endpoint, role)
    assert problem in str(info.value)
    assert len(str(info.value)) < 200


def test_zenoh_options_check_their_endpoints_too() -> None:
    with pytest.raises(ConfigError, match="port 99999 out of range"):
        ZenohOptions(connect=("tcp/127.0.0.1:99999",))
    with pytest.raises(ConfigError, match="port 0 out of range"):
        ZenohOptions(connect=("tcp/127.0.0.1:0",))
    assert ZenohOptions(listen=("tcp/127.0.0.1:0",)).listen == ("tcp/127.0.0.1:0",)


def test_bound_texts_in_help(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["demo", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"{bounds.SPEED.text()}" in help_text
    assert f"{bounds.RETRIES.text()}" in help_text


# -- limits that exist: check and demo agree ------------------------------------------------


def _pattern_text(count: int, name_length: int = 3) -> str:
    """`count` bricks in a line at table height, each moved 7 cm outwards (valid poses)."""
    lines = ['name = "many"', "brick_size = 0.0005"]  # [m] small: 400 fit in a 0.3 m line
    for i in range(count):
        y = -0.15 + 0.3 * i / max(count - 1, 1)
        name = f"b{i}".rjust(name_length, "x")
        lines += [
            "[[brick]]",
            f'name = "{name}"',
            f"from = [0.33, {y!r}, 0.00025, 0.0]",
            f"to = [0.40, {y!r}, 0.00025, 0.0]",
        ]
    return "\n".join(lines) + "\n"


def test_1000_brick_pattern_is_refused_alike_by_check_and_demo(tmp_path: Path) -> None:
    path = tmp_path / "many.toml"
    path.write_text(_pattern_text(1000))
    out = tmp_path / "out"
    refused = [
        run_cli("check", str(path)),
        run_cli("demo", "--pattern", str(path), "--out", str(out)),
    ]
    for result in refused:
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
        assert len(result.stderr.splitlines()) == 1
        assert f"1000 bricks, the robot takes at most {MAX_BRICKS}" in result.stderr
    assert refused[0].stderr == refused[1].stderr  # the same words from both commands
    assert not (out / "report.json").exists()  # refused before any motion


@pytest.mark.slow  # builds and checks patterns of a hundred bricks
def test_the_robot_s_brick_limit_keeps_every_world_within_one_message() -> None:
    """At the robot's limit (MAX_BRICKS bricks, the longest names), the biggest world state
    it can send (full-precision positions, a held brick) fits one message and decodes; one
    brick more is refused by the pattern check, as the robot would refuse it."""
    arm = load_arm()
    parse_pattern(_toml(MAX_BRICKS, MAX_NAME), arm, "many")
    with pytest.raises(PatternError, match=f"the robot takes at most {MAX_BRICKS}"):
        parse_pattern(_toml(MAX_BRICKS + 1, MAX_NAME), arm, "many")
    rng = random.Random(7)
    names = [f"b{i}".rjust(MAX_NAME, "x") for i in range(MAX_BRICKS)]
    bricks = tuple(
        Brick(
            n, rng.uniform(0.01, 0.1), rng.uniform(-3, 3), tuple(rng.uniform(-1, 1) for _ in "xyz")
        )
        for n in names
    )
    data = encode(WorldState(bricks, held=names[-1]))
    assert len(data) <= MAX_BYTES
    assert decode(data, WorldState).bricks == bricks


def _toml(count: int, name_length: int) -> dict:
    return tomllib.loads(_pattern_text(count, name_length))


def test_names_longer_than_the_limit_are_refused() -> None:
    arm = load_arm()
    raw = _toml(1, MAX_NAME + 1)
    with pytest.raises(PatternError, match=f"more than {MAX_NAME}"):
        parse_pattern(raw, arm, "long")
    raw = _toml(1, MAX_NAME)
    assert parse_pattern(raw, arm, "ok").bricks[0].name == "b0".rjust(MAX_NAME, "x")
