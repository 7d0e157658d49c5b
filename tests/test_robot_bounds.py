"""Only sane robots are accepted: physical ranges and closed-loop poles in the description
loader, checked against closed forms and the real closed loop, the issue's absurd files through
the command line, and hypothesis over description values (accepted => 2 s of a step stay
finite; refused => exit 2 and one line)."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from process_helpers import run_cli

from pickplace.cli.main import main as cli_main
from pickplace.errors import DescriptionError, ExitCode
from pickplace.model.arm import Arm
from pickplace.model.description import (
    PHYSICAL_RANGES,
    default_description_path,
    load_description,
    parse_description,
)
from pickplace.model.stability import MIN_DAMPING_RATIO, closed_loop_matrix, joint_poles
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.controller import Gains

SEED = load_description()
with default_description_path().open("rb") as _f:
    SEED_RAW: dict[str, Any] = tomllib.load(_f)


def _value(v: Any) -> str:
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return str(v)


def dump(raw: dict[str, Any]) -> str:
    """The description's shape as TOML: name, [tables], [[joint]]."""
    lines = [f"name = {_value(raw['name'])}"]
    for table in ("control", "payload", "rest"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {_value(v)}" for k, v in raw[table].items()]
    for joint in raw["joint"]:
        lines.append("[[joint]]")
        lines += [f"{k} = {_value(v)}" for k, v in joint.items()]
    return "\n".join(lines) + "\n"


def with_changes(**changes: Any) -> dict[str, Any]:
    """The seed's raw description with `joint2__kd=1e6` / `control__rate_hz=2` style edits."""
    raw = copy.deepcopy(SEED_RAW)
    for name, value in changes.items():
        where, key = name.split("__")
        table = raw["joint"][int(where[5:])] if where.startswith("joint") else raw[where]
        table[key] = value
    return raw


# -- the poles: closed forms and the real loop ---------------------------------------------


def test_pole_radius_matches_the_closed_form_determinant() -> None:
    """Without Ki, z1 z2 = det A = 1 - Kd dt + Kp dt^2 / 2 (ZOH double integrator, PD):
    for a complex pair |z|^2 is that determinant."""
    for kp, kd, dt in [(15.0, 7.5, 0.02), (10.0, 5.0, 0.02), (400.0, 10.0, 0.001)]:
        poles = joint_poles(kp, kd, 0.0, dt)
        assert all(abs(z.imag) > 0 for z in poles.poles)  # these gains give a complex pair
        assert poles.radius**2 == pytest.approx(1 - kd * dt + kp * dt * dt / 2, rel=1e-12)


def test_the_seed_gains_are_stable_and_well_damped() -> None:
    for joint in SEED.joints:
        poles = joint_poles(joint.kp, joint.kd, joint.ki, SEED.dt)
        assert poles.problem() is None
        # continuous-time reference: s^2 + Kd s + Kp, radius ~ exp(-Kd dt / 2); the hold
        # shifts the discrete poles a little (measured: radius by 0.0017-0.0042, damping
        # ratio by 0.004-0.018 for the seed's gains at 50 Hz)
        assert poles.radius == pytest.approx(math.exp(-joint.kd * SEED.dt / 2), abs=0.01)
        zeta = joint.kd / (2 * math.sqrt(joint.kp))
        assert poles.damping_ratio == pytest.approx(zeta, abs=0.03)


def test_the_literal_kv_reading_is_refused_by_its_poles() -> None:
    """Kd = 0.15 1/s (the seed's Kv read per second) rings with damping ratio ~0.02 (the
    controller tests measure 96-822 % overshoot): det A = 1 exactly for j1, radius 1."""
    problem = joint_poles(15.0, 0.15, 0.0, 0.02).problem()
    assert problem is not None and "pole radius 1" in problem
    problem = joint_poles(8.0, 0.1, 0.0, 0.02).problem()  # j3: det = 1 - 0.002 + 0.0016
    assert problem is not None and "badly damped" in problem


@pytest.mark.parametrize(
    ("kp", "kd", "ki"), [(15.0, 7.5, 0.0), (10.0, 10.0, 0.0), (10.0, 12.0, 4.0), (400.0, 30.0, 0.0)]
)
def test_discrete_model_predicts_the_real_loop(kp: float, kd: float, ki: float) -> None:
    """A small j6 step in the real closed loop (Pinocchio plant, RK integration, computed
    torque from the controller's own model) follows z[k+1] = A z[k] tick by tick.

    j6 moves alone at the end of the chain with its centre of mass on its axis, so its
    inertia and gravity load do not change as it turns: the ZOH double integrator is exact
    up to the integrator's error, hence the tolerance of 1e-4 of the step."""
    gains = Gains(
        kp=np.full(6, kp),
        kd=np.full(6, kd),
        ki=np.full(6, ki),
        torque_limit=SEED.column("torque_limit"),
    )
    start = SEED.rest_q.copy()
    loop = ClosedLoop(SEED, start, gains=gains)
    step = 0.01  # [rad] small: no saturation
    target = start.copy()
    target[5] += step
    log = simulate(loop, [target], hold=math.inf, timeout=3.0)
    A = closed_loop_matrix(kp, kd, ki, SEED.dt)
    z = np.zeros(A.shape[0])
    z[0] = -step  # x = q - q*
    predicted = []
    for _ in range(len(log.t)):
        predicted.append(z[0])
        z = A @ z
    np.testing.assert_allclose(log.q[:, 5] - target[5], predicted, rtol=0, atol=1e-4 * step)
    eigenvalues = sorted(np.linalg.eigvals(A), key=abs)
    assert max(abs(e) for e in eigenvalues) == joint_poles(kp, kd, ki, SEED.dt).radius


# -- the issue's files, through the command line ---------------------------------------------

ISSUE_FILES = [
    ("kd-1e6", {"joint0__kd": 1e6}, "joint[0].kd", "outside [0, 100000]"),
    ("rate-2", {"control__rate_hz": 2.0}, "control.rate_hz", "outside [10, 1000] Hz"),
    ("a3-1e300", {"joint2__a": 1e300}, "joint[2].a", "outside [-5, 5] m"),
    ("rate-1e300", {"control__rate_hz": 1e300}, "control.rate_hz", "outside [10, 1000] Hz"),
    ("kd-unstable", {"joint1__kd": 5e4}, "joint[1].kp/kd/ki", "unstable closed loop: pole radius"),
    ("kd-literal", {"joint2__kd": 0.1}, "joint[2].kp/kd/ki", "badly damped"),
]


@pytest.mark.parametrize(
    ("changes", "field", "problem"), [c[1:] for c in ISSUE_FILES], ids=[c[0] for c in ISSUE_FILES]
)
@pytest.mark.parametrize(
    "command",
    [
        ("arm",),
        ("step", "--to", "0.5,1.2,-1.2,0,0,0", "--duration", "2"),
        ("check", "row"),
        ("demo", "--no-figures"),
        ("robot", "--listen", "tcp/127.0.0.1:0"),  # refused before any session opens
    ],
    ids=["arm", "step", "check", "demo", "robot"],
)
def test_absurd_robot_file_is_refused_by_every_command(
    tmp_path: Path, command: tuple[str, ...], changes: dict, field: str, problem: str
) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(dump(with_changes(**changes)))
    out = tmp_path / "out"
    extra = ("--out", str(out)) if command[0] in ("step", "demo") else ()
    result = run_cli(*command, "--robot", str(path), *extra)
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert lines[0].startswith(f"pickplace: error: {path}: {field}: "), lines[0]
    assert problem in lines[0]
    assert not out.exists()  # nothing half-written


def test_unstable_pole_radius_is_named_with_its_value() -> None:
    """kd = 5e4 at 50 Hz: one real pole near 1 - Kd dt = -999 (plus Kp dt^2/2 corrections)."""
    with pytest.raises(DescriptionError) as info:
        parse_description(with_changes(joint1__kd=5e4), "robot.toml")
    radius = float(str(info.value).split("pole radius ")[1].split()[0])
    assert radius == pytest.approx(5e4 * 0.02 - 1, rel=1e-3)


RANGE_CASES = [
    ("mass-1e6", {"joint1__mass": 1e6}, "joint[1].mass", "outside [0.001, 1000] kg"),
    ("com-far", {"joint0__com": [0.0, 0.0, 50.0]}, "joint[0].com[2]", "outside [-5, 5] m"),
    ("alpha-10", {"joint3__alpha": 10.0}, "joint[3].alpha", "outside"),
    ("upper-1e9", {"joint1__upper": 1e9}, "joint[1].upper", "outside"),
    ("inertia-huge", {"joint2__inertia": [1e5, 1e5, 1e5]}, "joint[2].inertia", "outside"),
    ("inertia-triangle", {"joint2__inertia": [0.01, 0.01, 0.16]}, "joint[2].inertia", "triangle"),
    ("torque-1e9", {"joint0__torque_limit": 1e9}, "joint[0].torque_limit", "outside"),
    ("speed-1e9", {"joint0__velocity_limit": 1e9}, "joint[0].velocity_limit", "outside"),
    ("accel-1e9", {"joint4__acceleration_limit": 1e9}, "joint[4].acceleration_limit", "outside"),
    ("stop-1e9", {"joint5__stop_acceleration": 1e9}, "joint[5].stop_acceleration", "outside"),
    ("kp-tiny", {"joint5__kp": 1e-6}, "joint[5].kp", "outside"),
    ("kp-slow", {"joint5__kp": 0.01}, "joint[5].kp/kd/ki", "too slow"),
    ("ki-slow", {"joint0__ki": 0.1}, "joint[0].kp/kd/ki", "time constant 149"),
    ("payload-1e4", {"payload__mass": 1e4}, "payload.mass", "outside [0, 100] kg"),
    ("reach-1m", {"control__reach_threshold": 1.0}, "control.reach_threshold", "outside"),
    ("long-name", {"joint0__name": "j" * 65}, "joint[0].name", "more than 64"),
]


@pytest.mark.parametrize(
    ("changes", "field", "problem"), [c[1:] for c in RANGE_CASES], ids=[c[0] for c in RANGE_CASES]
)
def test_out_of_range_value_names_field_and_bound(changes: dict, field: str, problem: str) -> None:
    with pytest.raises(DescriptionError) as info:
        parse_description(with_changes(**changes), "robot.toml")
    message = str(info.value)
    assert message.startswith(f"robot.toml: {field}: "), message
    assert problem in message and "\n" not in message


def test_well_behaved_integral_gain_is_accepted() -> None:
    desc = parse_description(with_changes(joint0__ki=5.0), "robot.toml")
    assert desc.joints[0].ki == 5.0


# -- hypothesis over description values -------------------------------------------------------

_FIELDS = [
    ("control", "rate_hz"),
    ("control", "reach_threshold"),
    ("payload", "mass"),
    *[
        (f"joint{i}", key)
        for i in range(6)
        for key in (
            "d",
            "a",
            "mass",
            "kp",
            "kd",
            "ki",
            "torque_limit",
            "velocity_limit",
            "acceleration_limit",
            "stop_acceleration",
        )
    ],
    *[(f"joint{i}", "inertia") for i in range(6)],
]


def _seed_value(where: str, key: str) -> Any:
    table = SEED_RAW["joint"][int(where[5:])] if where.startswith("joint") else SEED_RAW[where]
    return table[key]


@st.composite
def descriptions(draw: st.DrawFn) -> dict[str, Any]:
    """The seed with 1-4 values scaled by 10^U(-3, 3) (and sometimes negated or zeroed), so
    that both sides of every range and of the pole limits are reached."""
    changes: dict[str, Any] = {}
    for where, key in draw(st.lists(st.sampled_from(_FIELDS), min_size=1, max_size=4)):
        seed = _seed_value(where, key)
        exponent = draw(st.floats(-3.0, 3.0))
        sign = draw(st.sampled_from([1.0, 1.0, 1.0, -1.0]))
        if isinstance(seed, list):  # inertia: scale the moments, keep the shape
            value: Any = [sign * float(v) * 10.0**exponent for v in seed]
        else:
            base = float(seed) if seed != 0 else 1.0
            value = sign * base * 10.0**exponent
        changes[f"{where}__{key}"] = value
    return with_changes(**changes)


def _step_stays_finite(raw: dict[str, Any]) -> None:
    desc = parse_description(raw, "generated.toml")
    lower = np.where(desc.limited, desc.lower, -np.pi)
    upper = np.where(desc.limited, desc.upper, np.pi)
    target = np.clip(desc.rest_q + 0.5, lower, upper)  # [rad] a step of every joint
    loop = ClosedLoop(desc, desc.rest_q.copy())
    log = simulate(loop, [target], hold=math.inf, timeout=2.0)
    assert log.t[-1] >= 2.0 - 2 * desc.dt
    for name in ("q", "qd", "tau", "ee"):
        assert np.all(np.isfinite(getattr(log, name))), name


def _refused_with_one_line(raw: dict[str, Any], path: Path, capsys) -> None:
    path.write_text(dump(raw))
    assert cli_main(["arm", "--robot", str(path)]) == ExitCode.BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"pickplace: error: {path}: "), err


def _accepted_simulate_refused_exit_2(raw: dict[str, Any], tmp_path: Path, capsys) -> None:
    """Accepted = what every command accepts: the loader, then the arm's model and IK."""
    try:
        Arm(parse_description(raw, "generated.toml"))
    except DescriptionError:
        _refused_with_one_line(raw, tmp_path / "robot.toml", capsys)
        return
    _step_stays_finite(raw)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(raw=descriptions())
def test_accepted_descriptions_simulate_finite_refused_exit_2(raw, tmp_path, capsys) -> None:
    _accepted_simulate_refused_exit_2(raw, tmp_path, capsys)


@pytest.mark.slow
@settings(
    max_examples=400,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(raw=descriptions())
def test_many_descriptions_accepted_simulate_finite(raw, tmp_path, capsys) -> None:
    _accepted_simulate_refused_exit_2(raw, tmp_path, capsys)


def test_ranges_hold_the_seed() -> None:
    """Every shipped value lies inside its range, with margin (a factor 2 at least)."""
    for joint in SEED_RAW["joint"]:
        for key, r in PHYSICAL_RANGES.items():
            if key in joint and not isinstance(joint[key], list):
                v = float(joint[key])
                assert r.low <= v <= r.high, key
    rate = PHYSICAL_RANGES["rate_hz"]
    assert rate.low * 2 <= SEED.rate_hz <= rate.high / 2
    for joint in SEED.joints:
        assert joint_poles(joint.kp, joint.kd, joint.ki, SEED.dt).damping_ratio > (
            2 * MIN_DAMPING_RATIO
        )


def test_an_arm_its_motors_cannot_hold_up_is_refused() -> None:
    # a 150 kg forearm: gravity at the rest pose needs 455 N m on joint 2 (limit 150 N m)
    with pytest.raises(DescriptionError, match=r"joint\[1\]\.torque_limit: 150 N m cannot hold"):
        parse_description(with_changes(joint2__mass=150.0), "robot.toml")
    # the shipped arm holds itself with room to spare (see docs/robot-description.md)
    parse_description(with_changes(), "robot.toml")
