"""`pickplace sweep`: bad --vary input, determinism across --jobs and backends, and a small
sweep's summary.json against numbers recomputed here from its runs.csv.

Runs are kept few and short (row, a handful of runs) so the file stays fast; the pool and
Dask tests start worker processes and are marked slow.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from process_helpers import as_from_a_terminal

from pickplace.cli.main import build_parser, main
from pickplace.errors import ExitCode
from pickplace.model.loader import load_arm
from pickplace.sweep.runs import Variation

VARY = [
    "--vary",
    "mass_scale=0.97:1.03",
    "--vary",
    "unknown_payload=0:0.05",
    "--vary",
    "brick_jitter=0:0.01",
    "--vary",
    "brick_yaw_jitter=0:0.2",
]
RUNS = 6


def _sweep(out: Path, *extra: str, runs: int = RUNS) -> None:
    code = main(["sweep", "--runs", str(runs), "--out", str(out), *VARY, *extra])
    assert code == 0
    for name in ("runs.csv", "summary.json", "sweep.png"):
        assert (out / name).is_file()
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_progress_bar_without_a_terminal(tmp_path: Path, capsys) -> None:
    """pytest's stderr is not a TTY: the sweep must not draw its bar there."""
    _sweep(tmp_path / "quiet", "--jobs", "1", runs=2)
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "2 runs of 'row'" in captured.out


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("gravity=0:1", "unknown parameter 'gravity'"),
        ("mass_scale=1.2:0.8", "LO 1.2 is above HI 0.8"),
        ("mass_scale=nan:1.1", "no NaN or inf"),
        ("unknown_payload=0:nan", "no NaN or inf"),
        ("unknown_payload=0:inf", "no NaN or inf"),
        ("unknown_payload", "expected NAME=LO:HI"),
        ("unknown_payload=0-1", "expected NAME=LO:HI"),
        ("motor_lag=a:b", "must be numbers"),
        ("motor_lag=-0.1:0.1", "motor_lag must lie in [0, 1]"),
        ("mass_scale=0:1", "mass_scale must lie in [0.01, 100]"),
        ("coulomb_friction=1e9:1e9", "coulomb_friction must lie in [0, 1]"),  # would hang
        ("mass_scale=1e300:1e301", "mass_scale must lie in [0.01, 100]"),
        ("brick_yaw_jitter=0:100", "brick_yaw_jitter must lie in [0, 3.14159]"),
    ],
)
def test_bad_vary_is_one_line_and_exit_2(spec: str, needle: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["sweep", "--runs", "3", "--vary", spec, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert needle in lines[0] and spec in lines[0]
    assert "Traceback" not in captured.err
    assert not out.exists()  # nothing half-written: the folder is not even made


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--runs", "0"], "argument --runs: must be 1 to 100000"),
        (["--runs", "1000000000"], "argument --runs: must be 1 to 100000"),  # 4 GB, no end
        (["--seed", "-3"], "argument --seed: must be 0 to"),
        (["--chunk", "0"], "argument --chunk: must be 1 to 1000"),
        (["--jobs", "0"], "argument --jobs: must be 1 to 256"),
        (["--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
        (["--scheduler", "127.0.0.1:8786"], "tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "port 99999 out of range 1-65535"),
        (["--scheduler", "tls://127.0.0.1:0"], "port 0 out of range 1-65535"),
        (["--scheduler", "tcp://127.0.0.1:" + "9" * 40], "port 999999999... out of range"),
        (["--scheduler", "tcp://127.0.0.1:x"], "port 'x' is not a number"),
        (["--scheduler", "udp://127.0.0.1:8786"], "expected tcp://HOST:PORT or tls://HOST:PORT"),
        (["--scheduler", "tcp://:8786"], "expected tcp://HOST:PORT"),
        (["--scheduler", "tcp://::1:8786"], "an IPv6 host goes in brackets"),
    ],
)
def test_bad_sweep_options_are_one_line(
    args: list[str], needle: str, tmp_path: Path, capsys
) -> None:
    try:
        code = main(["sweep", *args, "--out", str(tmp_path / "o")])
    except SystemExit as exc:  # a bound checked while parsing: argparse's own exit
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o").exists()


def test_a_bad_scheduler_is_refused_while_parsing(capsys) -> None:
    """At parse time: not after Dask's 10 s connect timeout, and before any run."""
    with pytest.raises(SystemExit) as parsed:
        build_parser().parse_args(["sweep", "--scheduler", "tcp://127.0.0.1:99999"])
    assert parsed.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "argument --scheduler: scheduler address 'tcp://127.0.0.1:99999': port 99999" in line


@pytest.mark.parametrize(
    "address",
    ["tcp://127.0.0.1:8786", "tls://scheduler.example:1", "tcp://[::1]:65535", "tcp://h:8786"],
)
def test_good_scheduler_addresses_pass(address: str) -> None:
    assert build_parser().parse_args(["sweep", "--scheduler", address]).scheduler == address


def test_same_parameter_twice_is_refused(tmp_path: Path, capsys) -> None:
    code = main(
        [
            "sweep",
            "--vary",
            "motor_lag=0:0.01",
            "--vary",
            "motor_lag=0:0.02",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2
    assert "once" in capsys.readouterr().err


def _read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _wilson(k: int, n: int) -> tuple[float, float]:
    # textbook form: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)
    z = statistics.NormalDist().inv_cdf(0.975)
    p = k / n
    root = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    denominator = 1 + z * z / n
    return (p + z * z / (2 * n) - root) / denominator, (p + z * z / (2 * n) + root) / denominator


def _spearman(x: list[float], y: list[float]) -> float:
    def ranks(values: list[float]) -> list[float]:
        out = [0.0] * len(values)
        order = sorted(range(len(values)), key=lambda i: values[i])
        i = 0
        while i < len(order):
            j = i
            while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
                j += 1
            for k in range(i, j + 1):
                out[order[k]] = (i + j) / 2 + 1
            i = j + 1
        return out

    return statistics.correlation(ranks(x), ranks(y))


def test_summary_matches_its_runs_csv(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    _sweep(out, "--jobs", "1", runs=8)
    rows = _read_rows(out / "runs.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert [int(r["run"]) for r in rows] == list(range(8))
    assert summary["runs"] == 8

    ok = sum(int(r["bricks_ok"]) for r in rows)
    total = sum(int(r["bricks"]) for r in rows)
    assert total == 8 * 4  # row has four bricks
    bricks = summary["brick_success"]
    assert (bricks["successes"], bricks["trials"]) == (ok, total)
    assert bricks["rate"] == pytest.approx(ok / total, abs=1e-15)
    assert bricks["wilson95"] == pytest.approx(_wilson(ok, total), abs=1e-12)
    tasks = sum(r["task_ok"] == "true" for r in rows)
    assert summary["task_success"]["successes"] == tasks
    assert summary["task_success"]["wilson95"] == pytest.approx(_wilson(tasks, 8), abs=1e-12)

    # brick success is a placement within the reach threshold, counted per brick column
    names = [c[: -len("_status")] for c in rows[0] if c.endswith("_status")]
    for r in rows:
        placed = [r[f"{n}_status"] == "placed" and float(r[f"{n}_error_m"]) < 0.01 for n in names]
        assert sum(placed) == int(r["bricks_ok"])

    errors = [float(r[f"{n}_error_m"]) for r in rows for n in names if r[f"{n}_error_m"]]
    cuts = statistics.quantiles(errors, n=100, method="inclusive")
    assert summary["placement_error_m"]["p50"] == pytest.approx(cuts[49], rel=1e-12)
    assert summary["placement_error_m"]["p95"] == pytest.approx(cuts[94], rel=1e-12)
    assert summary["placement_error_m"]["max"] == max(errors)
    times = [float(r["task_time_s"]) for r in rows]
    cuts = statistics.quantiles(times, n=100, method="inclusive")
    assert summary["task_time_s"]["p50"] == pytest.approx(cuts[49], rel=1e-12)

    for name in ("mass_scale", "unknown_payload", "brick_jitter", "brick_yaw_jitter"):
        sens = summary["sensitivity"][name]
        x = [float(r[name]) for r in rows]
        y = [int(r["bricks_ok"]) / int(r["bricks"]) for r in rows]
        if len(set(y)) > 1:
            assert sens["spearman_rho"] == pytest.approx(_spearman(x, y), abs=1e-12)
        else:
            assert sens["spearman_rho"] is None
        times = [float(r["task_time_s"]) for r in rows]
        assert sens["spearman_rho_task_time"] == pytest.approx(_spearman(x, times), abs=1e-12)
        assert sum(b["runs"] for b in sens["bins"]) == 8
        assert sum(b["brick_success"]["successes"] for b in sens["bins"]) == ok
        low, high = sens["low"], sens["high"]
        assert all(low <= v <= high for v in x)
    # parameters that were not varied keep their nominal values
    assert all(float(r["viscous_friction"]) == 0.0 for r in rows)
    assert all(float(r["motor_lag"]) == 0.0 for r in rows)
    assert set(summary["vary"]) == {
        "mass_scale",
        "unknown_payload",
        "brick_jitter",
        "brick_yaw_jitter",
    }


@pytest.mark.slow
def test_parameters_depend_on_seed_and_index_only(tmp_path: Path) -> None:
    """Run i's draws are the same in a 3-run and a 6-run sweep; another seed changes them."""
    _sweep(tmp_path / "a", "--jobs", "1", runs=3)
    _sweep(tmp_path / "b", "--jobs", "1", "--chunk", "2", runs=RUNS)
    _sweep(tmp_path / "c", "--jobs", "1", "--seed", "7", runs=3)
    a, b, c = (_read_rows(tmp_path / d / "runs.csv") for d in "abc")
    assert a == b[:3]
    columns = [v.value for v in Variation]
    assert all(a[i][k] != c[i][k] for i in range(3) for k in ("mass_scale", "unknown_payload"))
    assert columns == list(a[0])[1 : 1 + len(columns)]


@pytest.mark.slow
def test_runs_csv_is_the_same_for_any_jobs(tmp_path: Path) -> None:
    _sweep(tmp_path / "one", "--jobs", "1")
    _sweep(tmp_path / "two", "--jobs", "2", "--chunk", "1")
    _sweep(tmp_path / "three", "--jobs", "2", "--chunk", "4")
    one = (tmp_path / "one" / "runs.csv").read_bytes()
    assert (tmp_path / "two" / "runs.csv").read_bytes() == one
    assert (tmp_path / "three" / "runs.csv").read_bytes() == one


@pytest.mark.slow
def test_dask_cluster_gives_the_local_results(tmp_path: Path) -> None:
    """A LocalCluster on 127.0.0.1 (port chosen free now), two worker processes; stopped."""
    from distributed import LocalCluster
    from nodes_helpers import free_port

    port = free_port()
    cluster = LocalCluster(
        host="127.0.0.1",
        scheduler_port=port,
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        worker_dashboard_address=None,
    )
    try:
        assert cluster.scheduler_address == f"tcp://127.0.0.1:{port}"
        _sweep(tmp_path / "dask", "--scheduler", cluster.scheduler_address, "--chunk", "2")
    finally:
        cluster.close()
    _sweep(tmp_path / "local", "--jobs", "1")
    local = (tmp_path / "local" / "runs.csv").read_bytes()
    assert (tmp_path / "dask" / "runs.csv").read_bytes() == local
    dask_summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
    local_summary = json.loads((tmp_path / "local" / "summary.json").read_text())
    assert dask_summary == local_summary


def test_unreachable_scheduler_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    from nodes_helpers import free_port

    import pickplace.sweep.backends

    monkeypatch.setattr(pickplace.sweep.backends, "DASK_CONNECT_TIMEOUT", 1.0)  # not 10 s

    address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    code = main(["sweep", "--runs", "2", "--scheduler", address, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "Dask scheduler" in err[0]
    assert not (tmp_path / "o" / "runs.csv").exists()


def test_a_sweep_run_is_the_run_demo_run(tmp_path: Path) -> None:
    """A row of the sweep equals the row made from `run_demo`'s report for the same drawn
    parameters (jittered bricks, model error, robust controller), through the real CLI's
    config and the worker's `run_chunk`."""
    import tomllib

    from pickplace.model.controller_kind import ControllerKind
    from pickplace.run.demo import run_demo
    from pickplace.run.options import RobotOptions
    from pickplace.sweep.runs import SweepConfig, draw_parameters, parse_vary, run_chunk, run_row
    from pickplace.sweep.runs import run_spec as make_spec
    from pickplace.task.pattern import resolve_pattern

    arm = load_arm()
    path = resolve_pattern("row")
    config = SweepConfig(
        description=arm.description,
        pattern_raw=tomllib.loads(path.read_text(encoding="utf-8")),
        pattern_source=str(path),
        runs=3,
        ranges=tuple(parse_vary(v) for v in VARY[1::2]),
        controller=ControllerKind.ROBUST,
        seed=5,
    )
    index = 2
    swept = run_chunk(config, (index,))[0]
    params = draw_parameters(config, index, arm)
    spec = make_spec(config, params)
    assert params.pattern.bricks[0].start != tuple(config.pattern_raw["brick"][0]["from"])
    report = run_demo(
        params.pattern,
        robot=RobotOptions(
            arm.description, plant_options=spec.plant_options, controller=spec.controller
        ),
    )
    assert run_row(config, params, report.to_json()) == swept


def test_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    """On a real pseudo-terminal (80x24) the sweep draws tqdm's bar on stderr, to 2/2 runs."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    out = tmp_path / "tty"
    command = [sys.executable, "-m", "pickplace", "sweep", "--runs", "2", "--jobs", "1"]
    process = subprocess.Popen(
        [*command, "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=follower,
    )
    os.close(follower)
    seen = b""
    try:
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            seen += chunk
    finally:
        assert process.wait(timeout=120) == 0
        os.close(leader)
    assert b"2/2" in seen and b"run/s" in seen
    assert (out / "runs.csv").is_file()


STOP_DEADLINE = 60.0  # [s] wall: for the pool to come up, and for everything to be gone


def _session(sid: int) -> dict[int, tuple[str, int]]:
    """The processes of session `sid` still running (zombies left out): pid -> (command
    line, the mask of signals it ignores), from /proc."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            status = Path(f"/proc/{entry}/status").read_text()
            command = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:  # gone meanwhile
            continue
        state, _, _, session = stat.rsplit(")", 1)[1].split()[:4]
        if int(session) == sid and state != "Z":
            ignored = next(line.split()[1] for line in status.splitlines() if "SigIgn" in line)
            found[int(entry)] = (command.decode(errors="replace"), int(ignored, 16))
    return found


@contextlib.contextmanager
def _running_sweep(out: Path) -> Iterator[tuple[subprocess.Popen, list[int]]]:
    """`pickplace sweep --jobs 2` in a session of its own, once its two workers run chunks
    (they ignore SIGINT: their initializer ran); (it, the workers' pids). Its whole process
    group is killed at exit."""
    command = [sys.executable, "-m", "pickplace", "sweep", "--runs", "400", "--chunk", "5"]
    sweep = subprocess.Popen(
        [*command, "--jobs", "2", "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own session and process group, which it leads
        preexec_fn=as_from_a_terminal(),
    )
    sigint = 1 << (signal.SIGINT - 1)
    try:
        deadline = time.monotonic() + STOP_DEADLINE
        while True:
            found = _session(sweep.pid).items()
            workers = [pid for pid, (c, ignored) in found if "spawn_main" in c and ignored & sigint]
            if len(workers) == 2:
                break
            assert sweep.poll() is None, sweep.communicate()
            assert time.monotonic() < deadline, f"no two workers within {STOP_DEADLINE} s"
            with contextlib.suppress(subprocess.TimeoutExpired):  # a bounded wait between looks
                sweep.wait(timeout=0.05)
        yield sweep, workers
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(sweep.pid, signal.SIGKILL)  # whatever of its group is left
        sweep.wait(timeout=STOP_DEADLINE)


def _ended(sweep: subprocess.Popen) -> tuple[int, str, str]:
    """(exit code, stderr, stdout) of the sweep once no process of its session runs and its
    pipes have reached their end (no process holds them any more)."""
    try:
        stdout, stderr = sweep.communicate(timeout=STOP_DEADLINE)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the sweep's pipes still open after {STOP_DEADLINE} s: {_session(sweep.pid)}")
    deadline = time.monotonic() + STOP_DEADLINE
    while _session(sweep.pid):
        assert time.monotonic() < deadline, f"still running: {_session(sweep.pid)}"
        time.sleep(0.05)  # a bounded poll of /proc: no event says a process is gone
    return sweep.returncode, stderr.decode(), stdout.decode()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads processes from /proc")
@pytest.mark.parametrize("to_group", [False, True], ids=["the sweep", "its process group"])
@pytest.mark.parametrize(
    "signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"]
)
def test_a_signal_stops_the_pool_and_leaves_nothing_behind(
    tmp_path: Path, signum: int, to_group: bool
) -> None:
    """Ctrl-C, `kill` (SIGTERM) or a closed terminal (SIGHUP), sent to the sweep or to its
    whole process group (as a terminal or a service manager does) while its two workers run
    chunks: the workers and the resource tracker end with it (the caller's pipes reach their
    end; nothing of its session keeps running), one line on stderr, exit 130 as for Ctrl-C,
    and nothing written, not even the folder."""
    with _running_sweep(tmp_path / "out") as (sweep, _):
        if to_group:
            os.killpg(sweep.pid, signum)
        else:
            sweep.send_signal(signum)
        assert _ended(sweep) == (ExitCode.INTERRUPTED, "pickplace: interrupted\n", "")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads processes from /proc")
def test_a_worker_killed_fails_the_sweep_and_leaves_nothing_behind(tmp_path: Path) -> None:
    """One worker SIGKILLed mid-chunk: the sweep fails (one line, exit 1), the other worker
    and the resource tracker end too, and nothing is written, not even the folder."""
    with _running_sweep(tmp_path / "out") as (sweep, workers):
        os.kill(workers[0], signal.SIGKILL)
        code, stderr, stdout = _ended(sweep)
    assert (code, stdout) == (ExitCode.FAILED, "")
    (line,) = stderr.splitlines()
    assert line.startswith("pickplace: sweep failed, nothing written: a worker process died")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads processes from /proc")
def test_workers_of_a_sweep_killed_outright_end_soon_after_it(tmp_path: Path) -> None:
    """The sweep SIGKILLed (no clean-up of its own can run): its workers, which ignore the
    stop signals, notice that their parent is gone and end; nothing of its session is left
    running within the deadline."""
    with _running_sweep(tmp_path / "out") as (sweep, workers):
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait(timeout=STOP_DEADLINE)
        deadline = time.monotonic() + STOP_DEADLINE
        while any(pid in _session(sweep.pid) for pid in workers):
            assert time.monotonic() < deadline, f"still running: {_session(sweep.pid)}"
            time.sleep(0.05)  # a bounded poll of /proc: no event says a process is gone
