"""Physics checks of a robot description: can its motors hold and move the arm it describes?

A description that parses (`pickplace.model.description`) can still describe an arm that
collapses under gravity, cannot follow a step unclipped, or is thrown by one tick's torque.
These checks build the arm's model, so they sit above both the description and `Arm`; each
returns (field, why) for the first problem, or None.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pickplace.errors import DescriptionError
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription


def feasibility_problem(description: RobotDescription) -> tuple[str, str] | None:
    """(field, why) for the first physics check `description` fails, else None: the motors
    must hold the arm up against gravity, follow a 1 rad step of each joint unclipped, not
    throw a joint in a step's first tick, and the torque held over a tick must not throw a
    light link."""
    found = holding_problem(description)
    if found is None:
        grid = GridDynamics.of(description)  # one model over the grid for the motor checks
        found = (
            authority_problem(description, grid)
            or kick_problem(description, grid)
            or held_tick_problem(description, grid)
        )
    return found


def check_feasible(description: RobotDescription) -> None:
    """Raise `DescriptionError` naming the file and the field if a physics check fails."""
    found = feasibility_problem(description)
    if found is not None:
        field, why = found
        raise DescriptionError(f"{description.source}: {field}: {why}")


def holding_problem(description: RobotDescription) -> tuple[str, str] | None:
    """(field, why) if some joint's torque limit cannot hold the arm against gravity, with
    the payload, at the rest pose or over a grid of the shoulder and elbow (joints 2-3)
    positions; None if every joint can. Such an arm collapses whatever it is commanded, and
    its fall can drive the simulation out of any physical range."""
    arm = Arm(description)
    arm.set_payload(description.payload_mass)
    limit = description.column("torque_limit")  # [N m] (6,)
    spans = [
        np.linspace(j.lower, j.upper, 3)
        if math.isfinite(j.lower)
        else np.linspace(-np.pi, np.pi, 3)
        for j in description.joints[1:3]
    ]
    poses = [description.rest_q.copy()]
    for q2 in spans[0]:
        for q3 in spans[1]:
            q = description.rest_q.copy()
            q[1], q[2] = q2, q3
            poses.append(q)
    for q in poses:
        gravity = arm.gravity(q)  # [N m] (6,)
        over = np.flatnonzero(np.abs(gravity) > limit)
        if over.size:
            i = int(over[0])
            return (
                f"joint[{i}].torque_limit",
                f"{limit[i]:g} N m cannot hold the arm against gravity: at q = "
                f"{np.round(q, 3).tolist()} rad it needs {abs(gravity[i]):.1f} N m "
                f"(with the {description.payload_mass:g} kg payload)",
            )
    return None


# [rad] the step each joint's own loop must be able to take unclipped: the shipped file's torque
# limits are chosen so that "a step of about 1 rad per joint runs unclipped" (crane.toml)
AUTHORITY_STEP = 1.0
_WRIST_ANGLES = (0.0, math.pi / 3, 2 * math.pi / 3)  # [rad] 2q evenly round the circle


def _grid(description: RobotDescription) -> list[np.ndarray]:
    """The rest pose and a grid of joints 2-6 (q1 changes no inertia): 3 positions of the
    shoulder and elbow across their ranges, 3 of each wrist joint (and every multiple of pi
    inside j5's range); (6,) each."""
    spans = []
    for number, joint in enumerate(description.joints[1:], start=2):
        if math.isfinite(joint.lower) and math.isfinite(joint.upper):
            span = tuple(np.linspace(joint.lower, joint.upper, 3))
            if number == 5:
                # q5 = 0 or pi lines up the axes of joints 4 and 6: their counter-rotation has
                # only link 5's inertia, the pose where a torque throws the wrist hardest
                turns = range(
                    math.ceil(joint.lower / math.pi), math.floor(joint.upper / math.pi) + 1
                )
                span = (*span, *(k * math.pi for k in turns if k * math.pi not in span))
            spans.append(span)
        elif len(spans) < 2:
            spans.append(tuple(np.linspace(-np.pi, np.pi, 3)))
        else:
            spans.append(_WRIST_ANGLES)
    poses = [description.rest_q.copy()]
    for tail in itertools.product(*spans):
        q = description.rest_q.copy()
        q[1:] = tail
        poses.append(q)
    return poses


_SLOPE_STEP = 1e-6  # [rad] forward difference for the slopes of M and G


@dataclass(frozen=True)
class GridDynamics:
    """The arm with its payload over `_grid`'s poses, for the motor checks (computed once)."""

    poses: list[np.ndarray]  # (6,) each
    mass: np.ndarray  # [kg m^2] (N, 6, 6) M(q), symmetric
    gravity: np.ndarray  # [N m] (N, 6) G(q)
    # [kg m^2 / rad] (N, 5, 6, 6) and [N m / rad] (N, 5, 6): dM/dq_k and dG/dq_k for joints
    # k = 2..6 (joint 1 turns the whole arm about the vertical: M and G do not change)
    mass_slope: np.ndarray
    gravity_slope: np.ndarray

    @classmethod
    def of(cls, description: RobotDescription) -> GridDynamics:
        """Build the model once and evaluate it at every pose of the grid (and a forward
        difference beside each, for the slopes)."""
        arm = Arm(description)
        arm.set_payload(description.payload_mass)
        model, data = arm.model, arm.data
        poses = _grid(description)
        steps = _SLOPE_STEP * np.eye(6)[1:]  # (5, 6) joints 2-6
        every = [*poses, *(np.asarray(poses)[:, None] + steps).reshape(-1, 6)]
        upper = np.array([pin.crba(model, data, q).copy() for q in every])  # upper triangles
        mass = np.triu(upper) + np.swapaxes(np.triu(upper, 1), 1, 2)
        gravity = np.array([pin.computeGeneralizedGravity(model, data, q).copy() for q in every])
        n = len(poses)
        mass_slope = (mass[n:].reshape(n, 5, 6, 6) - mass[:n, None]) / _SLOPE_STEP
        gravity_slope = (gravity[n:].reshape(n, 5, 6) - gravity[:n, None]) / _SLOPE_STEP
        return cls(poses, mass[:n], gravity[:n], mass_slope, gravity_slope)


def authority_problem(
    description: RobotDescription, grid: GridDynamics | None = None
) -> tuple[str, str] | None:
    """(field, why) if some joint's motor cannot take a 1 rad step of every joint at once
    unclipped: sum_j |M_ij(q)| Kp_j (1 rad) > torque_limit_i at a pose of the grid (with the
    payload; gravity is `holding_problem`'s); None if every joint can.

    Computed torque asks joint i for (M(q) Phi)_i; its pole analysis (`stability`) holds only
    while the motors deliver that. If a moderate step already asks more, the loop runs
    saturated: the torques computed for the other joints to go with a clipped joint's
    acceleration, which does not come, act on them uncompensated, light links (the wrist)
    are thrown around, and the arm tumbles until its speeds exceed what the simulation
    integrates. It happens with heavy wrist links, with a tool link far
    heavier than the link before it (near q5 = 0 joints 4 and 6 then share one axis and
    their counter-rotation has only link 5's inertia), and with kp near the pole limits.
    """
    grid = grid or GridDynamics.of(description)
    kp = description.column("kp")  # [1/s^2] (6,)
    limit = description.column("torque_limit")  # [N m] (6,)
    poses = grid.poses
    asked = np.abs(grid.mass) @ kp * AUTHORITY_STEP  # [N m] (N, 6) sum_j |M_ij| kp_j
    worst = asked.max(axis=0)  # [N m] (6,) largest torque asked over the grid
    over = np.flatnonzero(worst > limit)
    if over.size == 0:
        return None
    i = int(over[np.argmax(worst[over] / limit[over])])
    q = poses[int(asked[:, i].argmax())]
    return (
        f"joint[{i}].torque_limit",
        f"{limit[i]:g} N m cannot follow a {AUTHORITY_STEP:g} rad step of every joint "
        f"unclipped: at q = {np.round(q, 3).tolist()} rad (with the "
        f"{description.payload_mass:g} kg payload) the inertia it moves times the gains "
        f"asks sum_j |M_ij| kp_j = {worst[i]:.4g} N m (lower kp or raise the limit)",
    )


# [rad/s] the most one tick of clipped torque may change a joint's speed: the highest
# velocity_limit a description may state (the seed: 1.4 rad/s; the fuzz's arms that diverged
# in their first tick, 1.7e3 rad/s) ...
MAX_KICK = 100.0
# [rad/s^2] ... and the acceleration it may give a joint: 100 rad/s in the seed's 20 ms tick.
# A bound per tick alone loosens with the rate (at 1 kHz it would allow 1e5 rad/s^2; a
# light-wrist arm at 500 Hz with 4.2e4 diverges), an acceleration alone at low rates (500
# rad/s a tick at 10 Hz): both hold.
MAX_KICK_ACCELERATION = 5000.0
STEP_SPEED = 1.0 / math.e  # a critically damped PD step's peak speed per sqrt(kp) x its span
_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))  # (64, 6) step directions


def _largest_motion(
    description: RobotDescription, step_speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """[rad/s^2] (6,) the largest command and [rad/s] (6,) the largest speed a joint may be
    asked for: the larger of a step's (kp times the joint's span, its range or pi the short
    way round; `step_speed` sqrt(kp) times that span) and the smooth reference's (its
    acceleration_limit and velocity_limit)."""
    kp = description.column("kp")  # [1/s^2]
    span = np.where(description.limited, description.upper - description.lower, np.pi)
    command = np.maximum(kp * span, description.column("acceleration_limit"))
    speed = np.maximum(step_speed * np.sqrt(kp) * span, description.column("velocity_limit"))
    return command, speed


def _coriolis(grid: GridDynamics, velocity: np.ndarray) -> np.ndarray:
    """[N m] (N, S, 6) C(q, qd) qd at each pose of the grid for each of the S velocities
    [rad/s] (S, 6), from the Christoffel symbols of the slopes of M:
    c_i = sum_jk 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_j qd_k."""
    n = len(grid.poses)
    slope = np.zeros((n, 6, 6, 6))  # [n, k, i, j] = dM_ij / dq_k
    slope[:, 1:] = grid.mass_slope
    # the sum is symmetric in j and k: c_i = sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k
    symbols = np.transpose(slope, (0, 2, 3, 1)) - 0.5 * slope  # [n, i, j, k]
    pairs = (velocity[:, :, None] * velocity[:, None, :]).reshape(len(velocity), 36)  # qd_j qd_k
    return np.swapaxes(symbols.reshape(n, 6, 36) @ pairs.T, 1, 2)  # (N, S, 6)


def kick_problem(
    description: RobotDescription, grid: GridDynamics | None = None
) -> tuple[str, str] | None:
    """(field, why) if some step within the limits has its torques clipped so that a joint's
    speed changes in one tick by more than MAX_KICK, or by more than MAX_KICK_ACCELERATION
    times the tick; None otherwise.

    The controller asks tau = M(q) Phi + C(q, qd) qd + G(q) with Phi = kp * step; each
    joint's torque is clipped to its limit, and the cut torque d gives the accelerations
    M^-1 d instead of none. Where a clipped joint drives a motion of little inertia (a light
    link 5 between joints 4 and 6 that move a heavy tool, near q5 = 0), one tick of it throws
    the arm past any speed it could control. Checked at every pose of the grid, for the
    largest command of each joint in all 64 sign combinations, with the payload: at the
    start (at rest) and on the way (moving at the largest speed, accelerating or braking),
    where the Coriolis and centrifugal torques add to what the motors must give; the command
    and the speed are a step's (kp x span, STEP_SPEED sqrt(kp) x span) or the smooth
    reference's (acceleration_limit, velocity_limit), whichever is larger.
    """
    grid = grid or GridDynamics.of(description)
    poses, mass, gravity = grid.poses, grid.mass, grid.gravity
    limit = description.column("torque_limit")  # [N m] (6,)
    kp = description.column("kp")  # [1/s^2] (6,)
    dt = description.dt
    command, speed = _largest_motion(description, STEP_SPEED)
    inertial = (_SIGNS * command) @ np.swapaxes(mass, 1, 2)  # [N m] (N, 64, 6): M Phi
    moving = _coriolis(grid, _SIGNS * speed)  # [N m] (N, 64, 6)
    bound = min(MAX_KICK, MAX_KICK_ACCELERATION * dt)  # [rad/s] a tick
    inverse: np.ndarray | None = None
    worst: tuple[float, str, int, int, int, np.ndarray] | None = None
    for where, asked in (
        ("at its start", inertial),
        ("on its way, accelerating", inertial + moving),
        ("on its way, braking", moving - inertial),
    ):
        tau = asked + gravity[:, None, :]  # [N m] (N, 64, 6)
        cut = tau - np.clip(tau, -limit, limit)  # [N m] (N, 64, 6)
        if not np.any(cut):
            continue
        if inverse is None:
            inverse = np.linalg.inv(mass)  # (N, 6, 6)
        kick = np.abs(cut @ np.swapaxes(inverse, 1, 2)) * dt  # [rad/s] M^-1 cut dt
        top = float(kick.max())
        if top > bound and (worst is None or top > worst[0]):
            at = np.unravel_index(int(kick.argmax()), kick.shape)  # (pose, sign, joint)
            worst = (top, where, int(at[0]), int(at[1]), int(at[2]), cut[at[0], at[1]])
    if worst is None:
        return None
    assert inverse is not None
    top, where, p, _, i, cut_here = worst
    k = int(np.argmax(np.abs(inverse[p, i] * cut_here)))  # the clipped joint that does it
    return (
        f"joint[{k}].torque_limit",
        f"{limit[k]:g} N m clips a step within the limits {where} (kp = {kp[k]:g} 1/s^2) so "
        f"that joint {i + 1} would gain {top:.3g} rad/s in one {dt:g} s tick "
        f"({top / dt:.3g} rad/s^2), beyond {bound:.3g} rad/s ({MAX_KICK:g} rad/s, and "
        f"{MAX_KICK_ACCELERATION:g} rad/s^2 over the tick): at q = "
        f"{np.round(poses[p], 3).tolist()} rad the clipped torque drives a motion of little "
        "inertia (raise the limit, lower kp, or make the light link heavier)",
    )


# the most the held tick's own motion may change the accelerations, relative to each joint's
# largest command (`held_tick_problem`). Measured on a hand-made heavy-tool family (~250 arms,
# steps through the aligned wrist): the seed 1.75, plausible tools 3-16, every arm whose step
# diverged 438 or more (a 25 kg m^2 tool on a 3e-7 kg m^2 wrist link: 8.5e4). Some arms above
# 300 still ran (2.2e3): conservative on purpose.
MAX_HELD_TICK_CHANGE = 300.0


def held_tick_problem(
    description: RobotDescription, grid: GridDynamics | None = None
) -> tuple[str, str] | None:
    """(field, why) if one tick of the arm's own motion changes the accelerations of a
    held torque by more than MAX_HELD_TICK_CHANGE times the largest step command; None
    otherwise.

    Computed torque holds tau = M(q_k) Phi + G(q_k) for the whole tick while the arm moves
    on; the acceleration it then gives is off by M^-1 (dM/dq Phi + dG/dq) dq. Where a light
    link sits between heavy ones (a tool on a near-massless wrist, near q5 = 0 or pi) M^-1
    is huge in the light motion and a small change of the needed torque throws it, with no
    torque ever clipped (so `kick_problem` does not see it). Bounded at every pose of the
    grid, for the largest command of each joint (a step's kp times its range, or pi; or the
    smooth reference's acceleration_limit) in all 64 sign combinations, and a tick of motion
    at sqrt(kp) times that range (a PD step's speed scale) or velocity_limit per joint,
    summed with absolute values over the moving joints.
    """
    grid = grid or GridDynamics.of(description)
    command, speed = _largest_motion(description, 1.0)  # [rad/s^2], [rad/s] (6,) each
    phi = _SIGNS * command  # [rad/s^2] (64, 6)
    moved = (speed * description.dt)[1:]  # [rad] (5,) joints 2-6 in one tick
    needed = grid.mass_slope @ phi.T  # [N m / rad] (N, 5, 6, 64) d(M Phi)/dq_k
    needed += grid.gravity_slope[..., None]  # and dG/dq_k
    needed *= moved[:, None, None]  # [N m] over one tick's motion of joint k
    change = np.linalg.inv(grid.mass)[:, None] @ needed  # [rad/s^2] (N, 5, 6, 64)
    bound = np.abs(change).sum(axis=1)  # [rad/s^2] (N, 6, 64)
    ratio = bound / command[:, None]
    worst = float(ratio.max())
    if worst <= MAX_HELD_TICK_CHANGE:
        return None
    p, i, _ = np.unravel_index(int(ratio.argmax()), ratio.shape)
    return (
        f"joint[{i}].inertia",
        f"one tick ({description.dt:g} s) of the arm's own motion changes joint {i + 1}'s "
        f"acceleration under the held torque by {worst:.3g} times its largest step command, "
        f"beyond {MAX_HELD_TICK_CHANGE:g}: at q = {np.round(grid.poses[p], 3).tolist()} rad a "
        "light link sits between heavy ones and the torque held for the tick throws it "
        "(make the light link heavier, the heavy one lighter, or raise the control rate)",
    )
