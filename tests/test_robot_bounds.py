"""Only sane robots are accepted: physical ranges and closed-loop poles in the description
loader, checked against closed forms and the real closed loop, absurd files through
the command line, and hypothesis over description values (accepted => 2 s of a step stay
finite; refused => exit 2 and one line)."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from description_helpers import dump
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from process_helpers import run_cli

from pickplace.cli.main import main as cli_main
from pickplace.errors import DescriptionError, ExitCode, SimulationDivergedError
from pickplace.model import feasibility, stability
from pickplace.model.arm import Arm
from pickplace.model.description import (
    JOINT_SCALARS,
    PHYSICAL_RANGES,
    PhysicalRange,
    default_description_path,
)
from pickplace.model.loader import description_from, load_description
from pickplace.model.stability import MIN_DAMPING_RATIO, closed_loop_matrix, joint_poles
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.controller import Gains
from pickplace.sim.reference import ReferenceKind

SEED = load_description()
with default_description_path().open("rb") as _f:
    SEED_RAW: dict[str, Any] = tomllib.load(_f)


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


# -- absurd files, through the command line -------------------------------------------------

ABSURD_FILES = [
    ("kd-1e6", {"joint0__kd": 1e6}, "joint[0].kd", "outside [0, 100000]"),
    ("rate-2", {"control__rate_hz": 2.0}, "control.rate_hz", "outside [10, 1000] Hz"),
    ("a3-1e300", {"joint2__a": 1e300}, "joint[2].a", "outside [-5, 5] m"),
    ("rate-1e300", {"control__rate_hz": 1e300}, "control.rate_hz", "outside [10, 1000] Hz"),
    ("kd-unstable", {"joint1__kd": 5e4}, "joint[1].kp/kd/ki", "unstable closed loop: pole radius"),
    ("kd-literal", {"joint2__kd": 0.1}, "joint[2].kp/kd/ki", "badly damped"),
]


@pytest.mark.parametrize(
    ("changes", "field", "problem"), [c[1:] for c in ABSURD_FILES], ids=[c[0] for c in ABSURD_FILES]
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
        description_from(with_changes(joint1__kd=5e4), "robot.toml")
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
        description_from(with_changes(**changes), "robot.toml")
    message = str(info.value)
    assert message.startswith(f"robot.toml: {field}: "), message
    assert problem in message and "\n" not in message


def test_well_behaved_integral_gain_is_accepted() -> None:
    desc = description_from(with_changes(joint0__ki=5.0), "robot.toml")
    assert desc.joints[0].ki == 5.0


# -- hypothesis over description values -------------------------------------------------------

# a joint's single-number fields, which the property tests draw near their bounds
# alpha stays the seed's: the closed-form IK needs the crane's twists
_SCALARS = tuple(k for k in JOINT_SCALARS if k != "alpha")
_FIELDS = [
    ("control", "rate_hz"),
    ("control", "reach_threshold"),
    ("payload", "mass"),
    *[(f"joint{i}", key) for i in range(6) for key in _SCALARS],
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
    desc = description_from(raw, "generated.toml")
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
        Arm(description_from(raw, "generated.toml"))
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
        description_from(with_changes(joint2__mass=150.0), "robot.toml")
    # the shipped arm holds itself with room to spare (see docs/robot-description.md)
    description_from(with_changes(), "robot.toml")


# -- accepted descriptions near the bounds: the dynamics of the loop, not only its poles ------
#
# The ranges and the poles alone let through arms whose 2 s step diverges (with only those,
# 207-231 of the ~2150 that tools/fuzz_descriptions.py draws and the loader accepts out of
# 6000 diverge, seeds 1-3). Four rules refuse them: a radius of gyration of at most 5 m, a
# natural frequency of at most 0.3 rad a tick, motors that take a 1 rad step of every joint
# unclipped, and no first tick of a step whose clipped torques change a joint's speed by more
# than 100 rad/s. The cases below are such fuzz draws, then a property test over values drawn
# near every bound.

DIVERGING_TARGET = np.array([-np.pi, np.pi / 6, -np.pi / 8, -np.pi, -np.pi, -np.pi])  # [rad]


def _diverges(desc: Any, gains: Gains | None = None, target: np.ndarray = DIVERGING_TARGET) -> bool:
    """True if a 2 s step from the rest pose to `target` diverges (as `pickplace step`)."""
    loop = ClosedLoop(desc, desc.rest_q.copy(), gains=gains)
    try:
        log = simulate(loop, [target], hold=math.inf, timeout=2.0)
    except SimulationDivergedError:
        return True
    return not all(np.all(np.isfinite(getattr(log, n))) for n in ("q", "qd", "tau", "ee"))


def _lift_carried_mass_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    """For a test of a motor rule on an arm the carried-mass rule would refuse first."""
    monkeypatch.setitem(
        PHYSICAL_RANGES, "carried_mass_ratio", PhysicalRange(0.0, math.inf, "", "lifted")
    )


def _refusal(changes: dict[str, Any]) -> str:
    with pytest.raises(DescriptionError) as info:
        description_from(with_changes(**changes), "robot.toml")
    message = str(info.value)
    assert "\n" not in message
    return message


def test_gains_near_the_pole_limit_are_refused_as_too_fast() -> None:
    """kp = 1125.5, kd = 44.7 on j1 at 50 Hz: stable, well-damped poles (radius 0.575), but
    sqrt(kp) dt = 0.67 rad a tick. With these gains the real loop diverges within 0.2 s of a
    step of j1 by pi (the wrist is thrown around by the torques that go with j1's 3.5e3 rad/s^2
    command, which its 60 N m motor cannot follow); the loader refuses them, naming the
    natural frequency."""
    poles = joint_poles(1125.5, 44.7, 0.0, SEED.dt)
    assert poles.radius == pytest.approx(0.5754, abs=1e-3)
    assert poles.damping_ratio > MIN_DAMPING_RATIO  # the pole rules alone accept them
    kp = SEED.column("kp").copy()
    kd = SEED.column("kd").copy()
    kp[0], kd[0] = 1125.5, 44.7
    gains = Gains(kp=kp, kd=kd, ki=SEED.column("ki"), torque_limit=SEED.column("torque_limit"))
    assert _diverges(SEED, gains)
    message = _refusal({"joint0__kp": 1125.5, "joint0__kd": 44.7})
    assert message.startswith("robot.toml: joint[0].kp/kd/ki: ")
    assert "too fast for the control rate" in message
    assert f"sqrt(kp) = {math.sqrt(1125.5):.4g} rad/s is 0.671 rad a tick > 0.3" in message


@pytest.mark.parametrize(
    ("rate", "kp", "kd", "ki"),
    [(50.0, 3390.65, 82.09, 0.0), (902.74, 1e6, 1198.3, 577484.6)],
    ids=["wrist-50Hz", "fast-1kHz"],
)
def test_other_gains_the_fuzz_found_are_refused(rate: float, kp: float, kd: float, ki: float):
    """j4 gains at 50 Hz and 1 kHz that passed the pole rules (stable, damped) and whose steps
    diverge within 0.65 s; refused for their natural frequency."""
    poles = joint_poles(kp, kd, ki, 1.0 / rate)
    assert poles.radius < 1 and poles.damping_ratio >= MIN_DAMPING_RATIO
    assert poles.natural_frequency / rate > 0.5
    message = _refusal(
        {"control__rate_hz": rate, "joint3__kp": kp, "joint3__kd": kd, "joint3__ki": ki}
    )
    assert message.startswith("robot.toml: joint[3].kp/kd/ki: ")
    assert "too fast" in message


def test_seed_gains_are_accepted_from_13_hz() -> None:
    """sqrt(15) dt = 0.39 rad a tick at 10 Hz, the slowest rate, beyond the 0.3 bound (whole
    arms near it diverged, the seed's gains with a 2 kg tool at 10 Hz among them); from
    sqrt(15) / 0.3 = 12.9 Hz on the seed's gains are accepted."""
    for rate in (13.0, 50.0, 1000.0):
        assert description_from(with_changes(control__rate_hz=rate), "r.toml").rate_hz == rate
    assert joint_poles(15.0, 7.5, 0.0, 0.1).natural_frequency * 0.1 == pytest.approx(
        0.387, abs=1e-3
    )
    message = _refusal({"control__rate_hz": 10.0})
    assert message.startswith("robot.toml: joint[0].kp/kd/ki: ")
    assert "0.387 rad a tick > 0.3 (fewer than 21 ticks per period)" in message


def test_a_wrist_link_with_an_absurd_radius_of_gyration_is_refused() -> None:
    """0.3 kg with 71.5 kg m^2: a radius of gyration of 15 m, on a link of length zero. Its
    poles are stable, yet its step diverges at 0.34 s."""
    inertia = [1.77, 71.5, 70.0]
    message = _refusal({"joint5__inertia": inertia})
    assert message.startswith("robot.toml: joint[5].inertia: largest principal moment 71.5")
    assert f"radius of gyration of {math.sqrt(71.5 / 0.3):.3g} m, beyond 5 m" in message
    # the same arm built past the loader diverges
    desc = dataclasses.replace(
        SEED,
        joints=(*SEED.joints[:5], dataclasses.replace(SEED.joints[5], inertia=np.diag(inertia))),
    )
    assert _diverges(desc)


def test_motors_that_cannot_follow_a_unit_step_are_refused() -> None:
    """A 0.3 kg tool link with moments 0.7-1.4 kg m^2 (radius of gyration 2.2 m, inside the
    range): the 5 N m wrist motors would need 47 N m for a 1 rad step of every joint. Past the
    loader the step diverges at 0.96 s (the saturated wrist tumbles, a chaotic motion: the
    exact values matter); the message names the joint and the torque."""
    inertia = [0.8946534707673515, 1.393196345193954, 0.7086855727086274]  # as the fuzz drew it
    message = _refusal({"joint5__inertia": inertia})
    assert message.startswith("robot.toml: joint[3].torque_limit: 5 N m cannot follow a 1 rad ")
    asked = float(message.split("kp_j = ")[1].split()[0])
    # j4 moves at least link 6's largest moment when the wrist turns it onto j4's axis
    assert asked >= 1.39 * 10.0
    desc = dataclasses.replace(
        SEED,
        joints=(*SEED.joints[:5], dataclasses.replace(SEED.joints[5], inertia=np.diag(inertia))),
    )
    assert _diverges(desc)


HEAVY_TOOL = {  # as the fuzz drew it (seed 1, draw 2416)
    "joint5__mass": 130.89029052950235,
    "joint5__inertia": [15.054668037355407, 5.166058901745512, 19.201580060384117],
    "joint0__mass": 56.84592863689969,
    "joint0__inertia": [1.7717519557485057e-07, 1.1907792002104389e-07, 2.0082329859120985e-07],
    "joint1__mass": 218.75259036106232,
    "joint1__inertia": [685.5160246646863, 740.0821358335409, 69.93457309434658],
    "joint0__torque_limit": 15708.677457718622,
    "joint1__torque_limit": 79365.04182627736,
    "joint2__torque_limit": 2523.9097355181084,
    "joint3__torque_limit": 1730.8049546433872,
    "joint4__torque_limit": 129.18265226636805,
    "joint5__torque_limit": 510.76539090347796,
}


def test_a_tool_link_far_heavier_than_the_link_before_it_needs_motors_to_match(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A 131 kg tool on a 0.3 kg link 5 (inertia 1e-3): near q5 = 0 joints 4 and 6 share an
    axis and their counter-rotation has only link 5's inertia, while each of them moves
    19 kg m^2. The 129 N m of j5 and 511 N m of j6 cannot take a step of every joint at once
    (j5: 440 N m asked); the clipped torques then go into the light counter-rotation and the
    step diverged in its first tick. With 100 kN m motors the same arm's steps stay finite:
    the saturation was the cause. (The loader refuses that one too, since: a tool of 19000
    times its wrist link's inertia is past the held-tick bound, 2.2e3 > 300; the rule is
    lifted here to show what the motors alone do; so is the carried-mass rule, which refuses
    it first: link 4's 0.3 kg carries 132 kg.)"""
    assert _refusal(HEAVY_TOOL).startswith("robot.toml: joint[3].mass: 0.3 kg carries 132.2 kg")
    _lift_carried_mass_rule(monkeypatch)
    message = _refusal(HEAVY_TOOL)
    assert message.startswith("robot.toml: joint[4].torque_limit: 129.183 N m cannot follow")
    # the torque named: sum_j |M_ij| kp_j at the worst pose, recomputed from the symmetric M(q)
    strong = {**HEAVY_TOOL, **{f"joint{i}__torque_limit": 1e5 for i in range(6)}}
    assert _refusal(strong).startswith("robot.toml: joint[5].inertia: one tick (0.02 s)")
    monkeypatch.setattr(feasibility, "MAX_HELD_TICK_CHANGE", math.inf)
    accepted = description_from(with_changes(**strong), "robot.toml")  # the same inertias
    arm = Arm(accepted)
    arm.set_payload(accepted.payload_mass)
    q = np.array(json.loads(message.split("at q = ")[1].split(" rad")[0]))
    asked = float(message.split("kp_j = ")[1].split()[0])
    assert asked == pytest.approx(np.abs(arm.mass_matrix(q))[4] @ accepted.column("kp"), rel=1e-3)
    assert asked > 3 * HEAVY_TOOL["joint4__torque_limit"]
    # the file as drawn: its motors put back past the loader
    weak = dataclasses.replace(
        accepted,
        joints=tuple(
            dataclasses.replace(j, torque_limit=HEAVY_TOOL[f"joint{i}__torque_limit"])
            for i, j in enumerate(accepted.joints)
        ),
    )
    assert _diverges(weak)
    assert not _diverges(accepted)
    assert not _diverges(
        accepted, target=np.clip(accepted.rest_q + 0.5, accepted.lower, accepted.upper)
    )


LIGHT_LINK_5 = {  # as the fuzz drew it (seed 4, draw 3100): a 3.3 kg tool on link 6
    "joint5__mass": 3.2580617794443456,
    "joint5__inertia": [0.15360552006298853, 0.12983428609031272, 0.23323698707126087],
    "joint0__torque_limit": 190.41103703671894,
    "joint1__torque_limit": 256.373258719339,
    "joint2__torque_limit": 20096.10211682928,
    "joint3__torque_limit": 22275.10559444077,
    "joint4__torque_limit": 94711.71869619997,
    "joint5__torque_limit": 159.67537742413742,
    "joint5__kp": 428.1669779333449,
    "joint5__kd": 29.495211328330416,
    "joint5__ki": 0.0,
}


def test_a_first_tick_whose_clipped_torque_throws_a_light_link_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Each motor takes a 1 rad step of every joint (the rule above), but a pi step of j6
    with kp = 428 asks ~310 N m of its 160 N m: the ~150 N m cut goes, at q5 = 0, into the
    counter-rotation of joints 4 and 6 that only the 0.3 kg link 5 resists. The real first
    tick of that step spins the wrist past 1000 rad/s; the loader's estimate of the kick,
    M^-1 times the cut torque times dt, names the clipped joint. With j6's motor strong enough
    the same arm is accepted and its steps stay finite. (j6's 0.41 rad a tick is refused by
    the natural-frequency bound too, since it became 0.3; it is put back at 0.5 here.)"""
    assert "0.414 rad a tick > 0.3" in _refusal(LIGHT_LINK_5)
    monkeypatch.setattr(stability, "MAX_NATURAL_FREQUENCY_TICK", 0.5)
    message = _refusal(LIGHT_LINK_5)
    assert message.startswith(
        "robot.toml: joint[5].torque_limit: 159.675 N m clips a step within the limits"
    )
    kick = float(message.split("would gain ")[1].split()[0])
    assert kick > 10 * 100.0  # [rad/s] in one tick, the bound being 100
    strong = description_from(
        with_changes(**{**LIGHT_LINK_5, "joint5__torque_limit": 1e4}), "robot.toml"
    )
    assert not _diverges(strong)
    assert not _diverges(strong, target=np.clip(strong.rest_q + 0.5, strong.lower, strong.upper))
    weak = dataclasses.replace(
        strong,
        joints=(
            *strong.joints[:5],
            dataclasses.replace(
                strong.joints[5], torque_limit=LIGHT_LINK_5["joint5__torque_limit"]
            ),
        ),
    )
    loop = ClosedLoop(weak, weak.rest_q.copy())
    loop.set_target(DIVERGING_TARGET)
    with pytest.raises(SimulationDivergedError, match=r"at t = 0\.02 s"):
        loop.tick()  # diverged within its first tick, as the kick said


def test_inertias_down_to_the_range_floor_are_accepted_and_simulate() -> None:
    """1e-7 kg m^2 on every link (the range's floor): M(q) is then ill-conditioned (condition
    number ~1e7) but the joints stay decoupled and nothing saturates more than for the seed,
    so each step stays finite. (Tiny inertias diverged only next to heavy links that the rules
    above refuse.)"""
    tiny = [1e-7, 1e-7, 1e-7]
    for links in ((5,), (3, 4, 5), tuple(range(6))):
        desc = description_from(
            with_changes(**{f"joint{i}__inertia": tiny for i in links}), "robot.toml"
        )
        mass_matrix = Arm(desc).mass_matrix(desc.rest_q)
        assert np.linalg.cond(mass_matrix) > 1e4
        for target in (DIVERGING_TARGET, np.clip(desc.rest_q + 0.5, desc.lower, desc.upper)):
            assert not _diverges(desc, target=target)


def test_the_robust_controller_and_the_seed_stay_accepted() -> None:
    for controller in ("seed", "robust"):
        desc = description_from(with_changes(control__controller=controller), "robot.toml")
        assert desc.controller.value == controller
    # the margins of the shipped arm to the new rules (see docs/robot-description.md)
    arm = Arm(SEED)
    arm.set_payload(SEED.payload_mass)
    assert max(math.sqrt(np.linalg.eigvalsh(j.inertia)[2] / j.mass) for j in SEED.joints) < 0.11
    assert max(math.sqrt(j.kp) * SEED.dt for j in SEED.joints) < 0.08
    # a 1 rad step of every joint at the rest pose asks at most ~3/4 of each limit
    asked = np.abs(arm.mass_matrix(SEED.rest_q)) @ SEED.column("kp")
    assert np.all(asked < 0.75 * SEED.column("torque_limit"))


# Values drawn near the bounds of what the loader accepts: one field, a link's mass and
# inertia, a joint's gains near the pole limits (a = kp dt^2, b = kd dt; the PD loop is stable
# for 0 < a/2 < b < 2), heavy links with strong motors, or many fields at once.


def _near_bounds(draw: st.DrawFn, key: str) -> float:
    """A value of PHYSICAL_RANGES[key], log-uniform, half the draws within 2x of an end."""
    r = PHYSICAL_RANGES[key]
    low = r.low if r.low > 0 else 1e-4  # signed or from zero: a magnitude from 1e-4
    where = draw(st.sampled_from(["low", "high", "inside", "inside"]))
    if where == "low":
        value = low * 2.0 ** draw(st.floats(0.0, 1.0))
    elif where == "high":
        value = r.high / 2.0 ** draw(st.floats(0.0, 1.0))
    else:
        value = low * 10.0 ** draw(st.floats(0.0, math.log10(r.high / low)))
    return -value if r.low < 0 and draw(st.booleans()) else value


def _inertia_near_bounds(draw: st.DrawFn) -> list[float]:
    """Principal moments in range that obey the triangle inequality."""
    r = PHYSICAL_RANGES["inertia"]
    big = 2 * r.low * 10.0 ** draw(st.floats(0.0, math.log10(r.high / (2 * r.low))))
    a = big * draw(st.floats(0.5, 1.0))
    b = min(max(big - a, r.low) * draw(st.floats(1.0, 1.5)), big)
    return draw(st.permutations([a, b, big]))


def _gains_near_limits(draw: st.DrawFn, rate_hz: float) -> dict[str, float]:
    dt = 1.0 / rate_hz
    edge = draw(st.sampled_from(["real-pole", "unit-circle", "fast"]))
    if edge == "real-pole":  # a real pole near -1
        b = draw(st.floats(1.5, 2.05))
        a = 2 * b * draw(st.floats(0.05, 1.0))
    elif edge == "unit-circle":  # det A near 1
        b = draw(st.floats(0.05, 2.0))
        a = 2 * b * draw(st.floats(0.8, 1.02))
    else:  # the natural frequency near the control rate
        a = draw(st.floats(0.3, 0.8)) ** 2
        b = draw(st.floats(a / 2, 2.0))
    ki = draw(st.sampled_from([0.0, 0.0, 1.0])) * 10.0 ** draw(st.floats(-3, 3)) * math.sqrt(a) / dt
    return {"kp": min(a / dt**2, 1e6), "kd": min(b / dt, 1e5), "ki": ki}


@st.composite
def descriptions_near_bounds(draw: st.DrawFn) -> dict[str, Any]:
    changes: dict[str, Any] = {}
    kind = draw(
        st.sampled_from(["field", "inertia", "gains", "rate-gains", "strong", "tool", "many"])
    )
    joint = draw(st.integers(0, 5))
    if kind == "field":
        key = draw(st.sampled_from([*_SCALARS, "rate_hz", "payload"]))
        name = {"rate_hz": "control__rate_hz", "payload": "payload__mass"}.get(
            key, f"joint{joint}__{key}"
        )
        changes[name] = _near_bounds(draw, key)
    elif kind == "inertia":
        changes[f"joint{joint}__inertia"] = _inertia_near_bounds(draw)
        if draw(st.booleans()):
            changes[f"joint{joint}__mass"] = _near_bounds(draw, "mass")
    elif kind in ("gains", "rate-gains"):
        rate = _near_bounds(draw, "rate_hz") if kind == "rate-gains" else SEED.rate_hz
        changes["control__rate_hz"] = rate
        for key, value in _gains_near_limits(draw, rate).items():
            changes[f"joint{joint}__{key}"] = value
    elif kind == "strong":  # heavy links, motors strong enough to move them
        for i in draw(st.lists(st.integers(0, 5), min_size=1, max_size=3, unique=True)):
            changes[f"joint{i}__mass"] = _near_bounds(draw, "mass")
            changes[f"joint{i}__inertia"] = _inertia_near_bounds(draw)
        for i in range(6):
            changes[f"joint{i}__torque_limit"] = 10.0 ** draw(st.floats(2.0, 5.0))
    elif kind == "tool":  # a heavy tool on light wrist links, motors that never clip
        moment = 10.0 ** draw(st.floats(-1.0, 2.0))  # [kg m^2] the tool's
        radius = draw(st.floats(0.3, 4.0))  # [m] of gyration, within the 5 m bound
        changes["joint5__mass"] = moment / radius**2
        changes["joint5__inertia"] = [moment, moment * draw(st.floats(0.5, 1.0)), moment]
        for i in (3, 4):
            changes[f"joint{i}__mass"] = 10.0 ** draw(st.floats(-3.0, -1.0))
            changes[f"joint{i}__inertia"] = [10.0 ** draw(st.floats(-7.0, -4.0))] * 3
        for i in range(6):
            changes[f"joint{i}__torque_limit"] = 10.0 ** draw(st.floats(3.0, 5.0))
        changes["control__rate_hz"] = draw(st.sampled_from([10.0, 25.0, 50.0, 200.0]))
        changes["rest__q"] = [0.0, 1.4, -1.4, 0.0, draw(st.floats(-0.3, 0.3)), 0.0]
    else:
        for _ in range(draw(st.integers(2, 8))):
            i = draw(st.integers(0, 5))
            key = draw(st.sampled_from([*_SCALARS, "inertia"]))
            changes[f"joint{i}__{key}"] = (
                _inertia_near_bounds(draw) if key == "inertia" else _near_bounds(draw, key)
            )
    if draw(st.integers(0, 3)) == 0:
        changes["control__controller"] = "robust"
    return with_changes(**changes)


# a field and its problem; or the DH values the closed-form IK needs (the model is built, with
# its IK, when the loader checks what the motors can do)
_FIELD = re.compile(
    r"^robot\.toml: ((control\.\w+|payload\.mass|rest\.q\[\d\]|joint\[\d\]\.[\w/]+(\[\d\])?): \S"
    r"|closed-form IK needs a crane-like arm with (alpha|a|d)\d)"
)


def _accepted_steps_finite_refused_named(raw: dict[str, Any], data: st.DataObject) -> None:
    try:
        desc = description_from(raw, "robot.toml")
        Arm(desc)  # what every command builds next
    except DescriptionError as error:
        message = str(error)
        assert "\n" not in message and _FIELD.match(message), message
        return
    lower = np.where(desc.limited, desc.lower, -np.pi)
    upper = np.where(desc.limited, desc.upper, np.pi)
    far = np.where(upper - desc.rest_q > desc.rest_q - lower, upper, lower)  # the longest step
    fractions = np.array(data.draw(st.lists(st.floats(0, 1), min_size=6, max_size=6)))
    # through the aligned wrist: q5 to the other side of 0, joints 4 and 6 far round
    wrist = desc.rest_q + np.array([0.0, 0.0, 0.0, 2.5, 0.0, -2.5])
    wrist[4] = -math.copysign(1.0, desc.rest_q[4]) * 0.8
    for target in (
        np.clip(desc.rest_q + 0.5, lower, upper),
        far,
        lower + fractions * (upper - lower),
        np.clip(wrist, lower, upper),
    ):
        loop = ClosedLoop(desc, desc.rest_q.copy())
        log = simulate(loop, [target], hold=math.inf, timeout=2.0)  # raises if it diverges
        assert log.t[-1] >= 2.0 - 2 * desc.dt
        for name in ("q", "qd", "tau", "ee"):
            assert np.all(np.isfinite(getattr(log, name))), name


@settings(max_examples=300, deadline=None, derandomize=True)
@given(raw=descriptions_near_bounds(), data=st.data())
def test_descriptions_near_the_bounds_accepted_step_finite_refused_one_line(raw, data) -> None:
    _accepted_steps_finite_refused_named(raw, data)


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, derandomize=True)
@given(raw=descriptions_near_bounds(), data=st.data())
def test_many_descriptions_near_the_bounds(raw, data) -> None:
    _accepted_steps_finite_refused_named(raw, data)


# a hand-made arm: a 37 kg tool on 2.5 g wrist links 4 and 5, j5 limited to [-1, 2.2] rad
WRIST_ALIGNED = {
    **{f"joint{i}__torque_limit": 3000.0 for i in (0, 1, 2, 4, 5)},
    "joint3__torque_limit": 800.0,
    **{f"joint{i}__mass": 0.0025 for i in (3, 4)},
    **{f"joint{i}__inertia": [2.5e-6] * 3 for i in (3, 4)},
    "joint5__mass": 37.4,
    "joint5__inertia": [14.7] * 3,
    "joint4__lower": -1.0,
    "joint4__upper": 2.2,
    "rest__q": [0.0, 1.4, -1.4, 0.0, 1.0, 0.0],
}


def test_the_pose_that_lines_up_joints_4_and_6_is_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    """With j5 limited to [-1, 2.2] rad the grid's three points (-1, 0.6, 2.2) miss q5 = 0,
    where joints 4 and 6 share an axis and only link 5's 2.5 g resist their counter-rotation,
    and its step from rest diverges at 0.5 s: so the grid has q5 = 0 as well. (The
    carried-mass rule refuses it first: 2.5 g carrying 38 kg.)"""
    assert _refusal(WRIST_ALIGNED).startswith("robot.toml: joint[3].mass: 0.0025 kg carries")
    _lift_carried_mass_rule(monkeypatch)
    message = _refusal(WRIST_ALIGNED)
    assert message.startswith(
        "robot.toml: joint[3].torque_limit: 800 N m clips a step within the limits"
    )
    q = json.loads(message.split("at q = ")[1].split(" rad")[0])
    assert q[4] == 0.0
    # the same arm past the loader: its step from rest diverges
    raw = with_changes(**WRIST_ALIGNED)
    joints = tuple(
        dataclasses.replace(
            j,
            torque_limit=float(raw["joint"][i]["torque_limit"]),
            mass=float(raw["joint"][i]["mass"]),
            inertia=np.diag(raw["joint"][i]["inertia"]),
            lower=float(raw["joint"][i].get("lower", j.lower)),
            upper=float(raw["joint"][i].get("upper", j.upper)),
        )
        for i, j in enumerate(SEED.joints)
    )
    desc = dataclasses.replace(SEED, joints=joints, rest_q=np.array(raw["rest"]["q"]))
    assert _diverges(desc, target=np.array([0.0, 1.4, -1.4, 3.0, -1.0, 0.0]))


def test_a_limited_range_wider_than_one_turn_is_refused() -> None:
    """j2 limited to [-2 pi, 2 pi]: steps of up to 4 pi, beyond what the first-tick and unit-step
    checks bound (a corner-to-corner step of such an arm diverged at 0.36 s)."""
    message = _refusal({"joint1__lower": -2 * math.pi, "joint1__upper": 2 * math.pi})
    assert message.startswith("robot.toml: joint[1].upper: range [-6.28319, 6.28319] rad is wider")
    assert "leave lower and upper out for a joint without limits" in message


@pytest.mark.parametrize(
    ("changes", "start"),
    [
        ({"joint2__name": "j3\u202e"}, "robot.toml: joint[2].name: must be printable text"),
        ({"control__max_goal_timeout": 1e-300}, "robot.toml: control.max_goal_timeout: 1e-300"),
        ({"control__max_goal_timeout": 1e300}, "robot.toml: control.max_goal_timeout: 1e+300"),
    ],
)
def test_names_must_be_printable_and_the_goal_cap_sane(changes: dict, start: str) -> None:
    assert _refusal(changes).startswith(start)


def test_the_robot_name_must_be_printable() -> None:
    raw = with_changes()
    raw["name"] = "x\x1b[31mred\x07"
    with pytest.raises(DescriptionError, match=r"robot.toml: name: must be printable text"):
        description_from(raw, "robot.toml")


# a hand-made arm: a 2.35 kg tool of 25 kg m^2 on wrist links of 0.08 kg (link 5: 3.2e-7
# kg m^2), motors of 4.7-37 kN m so that no torque is ever clipped, j5 unlimited
HEAVY_TOOL_LIGHT_WRIST = {
    "joint3__mass": 0.08002262054794204,
    "joint3__inertia": [8.785021922428018e-05] * 3,
    "joint4__mass": 0.08002262054794204,
    "joint4__inertia": [3.212292544014523e-07] * 3,
    "joint5__mass": 2.3485021373507022,
    "joint5__inertia": [25.043592552014648, 15.130534932908752, 25.043592552014648],
    **{
        f"joint{i}__torque_limit": limit
        for i, limit in enumerate((21910.0, 9202.2, 4668.9, 18675.1, 19440.4, 37167.4))
    },
    "rest__q": [0.0, 1.4, -1.4, 0.0, 2.2691402207349203, 0.0],
}


def test_a_torque_held_over_a_tick_that_throws_a_light_link_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Only the held-tick rule refuses it: no torque is clipped (the first-tick rule sees
    nothing), yet as q5 nears pi the counter-rotation of joints 4 and 6 has only link 5's
    3.2e-7 kg m^2 against a tool that needs ~1 kN m, and the torque held for 20 ms throws it:
    the step diverges at 0.46 s. Refused with the bound, 8.5e4 times the command > 300."""
    message = _refusal(HEAVY_TOOL_LIGHT_WRIST)
    assert re.fullmatch(
        r"robot\.toml: joint\[5\]\.inertia: one tick \(0\.02 s\) of the arm's own motion "
        r"changes joint 6's acceleration under the held torque by 8\.\d+e\+04 times its "
        r"largest step command, beyond 300: at q = \[.*\] rad .*",
        message,
    ), message
    monkeypatch.setattr(feasibility, "MAX_HELD_TICK_CHANGE", math.inf)
    desc = description_from(with_changes(**HEAVY_TOOL_LIGHT_WRIST), "robot.toml")
    with pytest.raises(SimulationDivergedError, match=r"at t = 0\.\d+ s"):
        target = np.array([3.0, 1.4, -1.4, 3.0, 3.14159, -3.0])
        simulate(ClosedLoop(desc, desc.rest_q.copy()), [target], hold=math.inf, timeout=2.0)


def test_a_tool_a_hundred_times_its_wrist_link_stays_accepted() -> None:
    """A 2 kg tool of 0.1 kg m^2 on the seed's 1e-3 kg m^2 wrist links: a held tick changes
    its accelerations by 15 times the command (the seed: 1.75), well inside the bound; its
    step through the aligned wrist runs."""
    tool = {
        "joint5__mass": 2.0,
        "joint5__inertia": [0.1] * 3,
        **{f"joint{i}__torque_limit": 100.0 for i in (3, 4, 5)},
    }
    desc = description_from(with_changes(**tool), "robot.toml")
    target = np.array([1.0, 1.2, -1.2, 2.5, -1.0, -2.5])  # q5 from 0 through the alignment
    log = simulate(ClosedLoop(desc, desc.rest_q.copy()), [target], hold=math.inf, timeout=2.0)
    assert np.max(np.abs(log.qd)) < 20.0  # [rad/s]


# Hand-made arms that each pass every rule but one (each step diverges).
WRIST_AT_PI = {  # the light-wrist tool above, j5 limited to [pi - 1, pi + 0.6]
    **HEAVY_TOOL_LIGHT_WRIST,
    "joint4__lower": math.pi - 1.0,
    "joint4__upper": math.pi + 0.6,
    "rest__q": [0.0, 1.4, -1.4, 0.0, 2.5, 0.0],
}
FAST_SMOOTH_TOOL = {  # a 2 kg tool, 100 N m wrist motors, and a fast smooth reference
    "joint5__mass": 2.0,
    "joint5__inertia": [0.1] * 3,
    **{f"joint{i}__torque_limit": 100.0 for i in (3, 4, 5)},
    **{f"joint{i}__velocity_limit": 20.0 for i in range(6)},
    **{f"joint{i}__acceleration_limit": 200.0 for i in range(6)},
}
LIGHT_WRIST_1KHZ = {  # a 2.8 kg tool on a 51 g link 4 at 1 kHz
    "control__rate_hz": 1000.0,
    "joint3__mass": 0.05136470631125373,
    "joint3__inertia": [1.380215485518842e-06] * 3,
    "joint5__mass": 2.7904461226471495,
    "joint5__com": [0.0, 0.0, 0.09382831937086644],
    "joint5__inertia": [2.7081474407614863, 1.438680372484092, 2.7081474407614863],
    **{
        f"joint{i}__torque_limit": limit
        for i, limit in enumerate((748.519, 1869.42, 8101.33, 137.243, 468.402, 205.140))
    },
}
LIGHT_FOREARM = {  # a 9 g forearm under a 24 kg link 5 and a 3.4 kg tool, at 1 kHz
    "control__rate_hz": 1000.0,
    "joint2__mass": 0.009180863901186045,
    "joint2__inertia": [1.9946434375393777e-06] * 3,
    "joint4__mass": 24.269550988537134,
    "joint4__com": [0.0, 0.0, -0.08637642880881412],
    "joint4__inertia": [15.25427714403846, 15.169595260614487, 15.25427714403846],
    "joint5__mass": 3.3827079018145594,
    "joint5__com": [0.0, 0.0, -0.11339665724788435],
    "joint5__inertia": [3.0279129387687793, 2.649709870090054, 3.0279129387687793],
    **{
        f"joint{i}__torque_limit": limit
        for i, limit in enumerate((764.739, 15503.9, 1184.65, 5791.81, 21145.8, 509.283))
    },
}


@pytest.mark.parametrize(
    ("changes", "start", "reference", "why"),
    [
        (WRIST_AT_PI, "robot.toml: joint[3].inertia: one tick", ReferenceKind.STEP, "q5 = pi"),
        (FAST_SMOOTH_TOOL, "robot.toml: joint[2].torque_limit: 80 N m clips", ReferenceKind.SMOOTH,
         "the smooth reference's 20 rad/s"),
        (LIGHT_WRIST_1KHZ, "robot.toml: joint[3].torque_limit: 137.243 N m clips",
         ReferenceKind.STEP, "6.8e4 rad/s^2 of clipped acceleration, 68 rad/s a tick"),
        (LIGHT_FOREARM, "robot.toml: joint[2].mass: 0.00918086 kg carries 28.95 kg",
         ReferenceKind.STEP, "a forearm carrying 3150 times its mass"),
    ],
    ids=["aligned-wrist-at-pi", "fast-smooth-reference", "light-wrist-1kHz", "light-forearm"],
)  # fmt: skip
def test_arms_one_rule_refuses_would_diverge(
    changes: dict, start: str, reference: ReferenceKind, why: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each is refused by one rule (`why`): the grid's q5 = pi, the kick rule's smooth-
    reference speeds, its bound on the acceleration besides the speed a tick, and the weight
    of a link against what it carries. A 2 s move to the far corner (the smooth reference
    for the fast one) diverges: lifting every motor and mass rule shows it."""
    assert _refusal(changes).startswith(start)
    for name in ("MAX_HELD_TICK_CHANGE", "MAX_KICK", "MAX_KICK_ACCELERATION"):
        monkeypatch.setattr(feasibility, name, math.inf)
    _lift_carried_mass_rule(monkeypatch)
    desc = description_from(with_changes(**changes), "robot.toml")
    lower = np.where(desc.limited, desc.lower, -np.pi)
    upper = np.where(desc.limited, desc.upper, np.pi)
    targets = [upper, lower, np.array([3.0, 1.4, -1.4, 3.0, 3.74, -3.0])]
    diverged = 0
    for target in targets:
        loop = ClosedLoop(desc, desc.rest_q.copy())
        with contextlib.suppress(SimulationDivergedError):
            simulate(loop, [np.clip(target, lower, upper)], reference=reference, timeout=2.0)
            continue
        diverged += 1
    assert diverged >= 1, why


def test_the_kick_rules_coriolis_torques_are_pinocchios() -> None:
    """The Christoffel symbols from the grid's forward-difference slopes of M give C(q, qd) qd
    as Pinocchio's RNEA does (seeded velocities of up to ~3 rad/s; the slopes' step of 1e-6
    rad leaves a relative error of ~1e-6, the tolerance 1e-5)."""
    import pinocchio as pin

    from pickplace.model.feasibility import GridDynamics, _coriolis

    grid = GridDynamics.of(SEED)
    arm = Arm(SEED)
    arm.set_payload(SEED.payload_mass)
    velocities = np.random.default_rng(7).normal(size=(4, 6))  # [rad/s]
    torques = _coriolis(grid, velocities)  # [N m] (N, 4, 6)
    for n in range(0, len(grid.poses), 37):
        q = grid.poses[n]
        gravity = pin.computeGeneralizedGravity(arm.model, arm.data, q).copy()
        for s, qd in enumerate(velocities):
            expected = pin.nonLinearEffects(arm.model, arm.data, q, qd) - gravity
            scale = max(float(np.abs(expected).max()), 1e-9)
            assert np.abs(torques[n, s] - expected).max() <= 1e-5 * scale
