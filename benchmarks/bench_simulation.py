"""Closed-loop simulation speed and accuracy: pickplace (Pinocchio) against roboticstoolbox.

Run it with `.venv/bin/python benchmarks/bench_simulation.py` (about 30-60 s; needs the
`bench` extra: `pip install -e '.[bench]'`). It measures:

1. Simulated seconds per wall second of our closed loop, `ClosedLoop(load_description(), QA)`
   ticked for 20 s (1000 ticks at 50 Hz) through step targets alternating QB, QA, QB, QA
   every 5 s: the bare loop (`loop.tick()`) and `simulate(...)`, which also logs every tick.
   Best and median of REPEATS runs, and the microseconds per tick spent in
   `controller.update` and `plant.step` (from a separate run with timing wrappers).
2. The same loop driven by roboticstoolbox-python's dynamics: a `DHRobot` built from the same
   description (checked first: its inertia, gravload, coriolis, rne, accel and fkine against
   our `Arm`), the same computed-torque law tau = RNE(q, qd, Phi) = M Phi + C qd + G with
   Phi = Kp e + Kd (qd* - qd) (+ Ki int e), the same gains and saturation, and the same
   integrator: the plant's Runge-Kutta tableau (pickplace.sim.plant.RK_A, RK_B, RK_C) with
   `plant.steps_per_tick` steps per tick, every stage's acceleration from `robot.accel`.
   It must retrace our trajectory (printed); the ratio of the two speeds is measured in the
   same run.
3. The targets, PASS or FAIL: our bare loop >= 500x real time and >= 20x faster than the
   rtb loop (both judged on the best run).
4. The accuracy of our default loop: max |q - q_fine| over the 20 s against the same loop
   with PlantOptions(substeps=200) (the same method at 0.1 ms); target <= 1e-6 rad.

Options: --repeats N (our runs, default 7), --rtb-ticks N and --rtb-repeats N (the rtb loop,
default 1000 ticks x 3; fewer ticks are scaled to the 20 s run), --strict (exit 1 when a
target fails; otherwise the exit status is 0 whatever the verdicts).

No randomness except the model check's configurations (seeded). Timings depend on the
machine and its load (printed, with the same speeds per CPU second of this process, which a
busy machine disturbs less): compare runs made on the same machine, at rest.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from importlib.metadata import version

import numpy as np

try:
    import roboticstoolbox as rtb
except ModuleNotFoundError as exc:
    if exc.name is None or exc.name.split(".")[0] != "roboticstoolbox":
        raise
    sys.exit(
        "bench_simulation: roboticstoolbox-python is not installed; "
        "install with: pip install -e '.[bench]'"
    )
except Exception as exc:  # e.g. a build made for another numpy
    first_line = (str(exc).strip().splitlines() or [""])[0]
    sys.exit(
        f"bench_simulation: roboticstoolbox-python fails to import "
        f"({type(exc).__name__}: {first_line}); install with: pip install -e '.[bench]'"
    )

from pickplace.model.angles import nearest_equivalent
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.controller import Gains
from pickplace.sim.plant import RK_A, RK_B, RK_C, PlantOptions

QA = np.array([-1.0, 0.8, -1.6, -1.0, -0.8, -1.0])  # [rad] start, and targets 2 and 4
QB = np.array([1.0, 1.3, -0.9, 1.0, 0.8, 1.0])  # [rad] targets 1 and 3
DURATION = 20.0  # [s] simulated
SWITCH = 5.0  # [s] between target changes
FINE_SUBSTEPS = 200  # steps per 20 ms tick of the accuracy reference (0.1 ms)
MODEL_CHECKS = 5  # random (q, qd, qdd) at which rtb's model is compared with ours
MODEL_SEED = 7
QA.flags.writeable = QB.flags.writeable = False

TARGET_REALTIME = 500.0  # simulated s per wall s, at least
TARGET_VS_RTB = 20.0  # times faster than the rtb loop, at least
TARGET_ACCURACY = 1e-6  # [rad] max |q - q_fine|, at most


def target_at(tick: int, ticks_per_switch: int) -> np.ndarray | None:
    """The step target that starts at `tick`, or None when the current one continues."""
    if tick % ticks_per_switch:
        return None
    return QB if (tick // ticks_per_switch) % 2 == 0 else QA


# -- our loop ------------------------------------------------------------------------------


def run_bare(
    description: RobotDescription, ticks: int, per_switch: int
) -> tuple[float, float, ClosedLoop]:
    """Wall and CPU seconds for `ticks` of loop.tick() (targets set between ticks), the loop."""
    loop = ClosedLoop(description, QA)
    tick = loop.tick
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(ticks):
        goal = target_at(k, per_switch)
        if goal is not None:
            loop.set_target(goal)
        tick()
    return time.perf_counter() - start, time.process_time() - cpu, loop


def run_simulate(description: RobotDescription, per_switch: int) -> tuple[float, ClosedLoop, int]:
    """Wall seconds for simulate(...) over DURATION, the loop, and the number of logged ticks."""
    loop = ClosedLoop(description, QA)
    rate = description.rate_hz

    def callback(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray | None:
        return target_at(round(t * rate), per_switch)

    start = time.perf_counter()
    log = simulate(loop, callback=callback, duration=DURATION)
    return time.perf_counter() - start, loop, len(log.t)


def run_instrumented(
    description: RobotDescription, ticks: int, per_switch: int
) -> tuple[float, float, float]:
    """Seconds in controller.update, in plant.step, and in the whole loop, with wrappers."""
    loop = ClosedLoop(description, QA)
    spent = [0.0, 0.0]
    clock = time.perf_counter

    def timed(function: Callable, slot: int) -> Callable:
        def wrapper(*args):
            start = clock()
            result = function(*args)
            spent[slot] += clock() - start
            return result

        return wrapper

    loop.controller.update = timed(loop.controller.update, 0)
    loop.plant.step = timed(loop.plant.step, 1)
    start = clock()
    for k in range(ticks):
        goal = target_at(k, per_switch)
        if goal is not None:
            loop.set_target(goal)
        loop.tick()
    return spent[0], spent[1], clock() - start


def record(
    description: RobotDescription, ticks: int, per_switch: int, options: PlantOptions | None
) -> np.ndarray:
    """(ticks, 6) q after each tick of our loop."""
    loop = ClosedLoop(description, QA, plant_options=options)
    q = np.empty((ticks, 6))
    for k in range(ticks):
        goal = target_at(k, per_switch)
        if goal is not None:
            loop.set_target(goal)
        loop.tick()
        q[k] = loop.plant.q
    return q


# -- the same loop on roboticstoolbox --------------------------------------------------------


def build_rtb_robot(description: RobotDescription) -> rtb.DHRobot:
    """A DHRobot with the description's DH table, masses, centres of mass and inertias."""
    links = []
    for joint in description.joints:
        options = {}
        if joint.limited:
            options["qlim"] = [joint.lower, joint.upper]
        links.append(
            rtb.RevoluteDH(
                d=joint.d,
                a=joint.a,
                alpha=joint.alpha,
                m=joint.mass,
                r=np.array(joint.com),  # [m] in DH frame i, as ours
                I=np.array(joint.inertia),  # [kg m^2] (3, 3) about the com, DH frame i axes
                **options,  # Jm = B = Tc = 0 and G = 1 by default: no motor or friction
            )
        )
    robot = rtb.DHRobot(links, name=description.name)
    robot.gravity = [0.0, 0.0, -9.81]  # rtb's convention: the gravity vector itself
    return robot


def compare_models(robot: rtb.DHRobot, arm: Arm) -> list[tuple[str, float, float]]:
    """(quantity, max abs difference, max |value|) of rtb against our Arm at seeded states."""
    rng = np.random.default_rng(MODEL_SEED)
    pairs: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for _ in range(MODEL_CHECKS):
        q = rng.uniform(-np.pi, np.pi, 6)
        qd = rng.uniform(-2.0, 2.0, 6)
        qdd = rng.uniform(-5.0, 5.0, 6)
        tau = rng.uniform(-5.0, 5.0, 6)
        checks = {
            "inertia M(q)": (robot.inertia(q), arm.mass_matrix(q)),
            "gravload G(q)": (robot.gravload(q), arm.gravity(q)),
            "coriolis(q, qd) @ qd": (robot.coriolis(q, qd) @ qd, arm.coriolis(q, qd)),
            "rne(q, qd, qdd)": (robot.rne(q, qd, qdd), arm.inverse_dynamics(q, qd, qdd)),
            "accel(q, qd, tau)": (robot.accel(q, qd, tau), arm.forward_dynamics(q, qd, tau)),
            "fkine(q) (4x4)": (robot.fkine(q).A, arm.fk(q)),
        }
        for name, pair in checks.items():
            pairs.setdefault(name, []).append(pair)
    return [
        (
            name,
            max(float(np.abs(a - b).max()) for a, b in values),
            max(float(np.abs(b).max()) for _, b in values),
        )
        for name, values in pairs.items()
    ]


class RtbLoop:
    """Our closed loop, tick for tick, with every dynamics call made by roboticstoolbox."""

    def __init__(
        self, robot: rtb.DHRobot, description: RobotDescription, gains: Gains, steps: int
    ) -> None:
        self.robot = robot
        self.description = description
        self.unlimited = ~description.limited
        self.kp, self.kd, self.ki = gains.kp, gains.kd, gains.ki
        self.limit = gains.torque_limit
        self.dt = description.dt
        self.steps = steps  # Runge-Kutta steps per tick, as plant.steps_per_tick
        self.q = QA.copy()
        self.qd = np.zeros(6)
        self.target = self.q.copy()
        self.integral = np.zeros(6)
        self.controller_seconds = 0.0
        self.plant_seconds = 0.0

    def set_target(self, goal: np.ndarray) -> None:
        """A step to `goal`, unlimited joints the shorter way (as make_reference does)."""
        self.target = nearest_equivalent(goal, self.q, self.unlimited)
        self.integral[:] = 0.0

    def tick(self) -> None:
        clock = time.perf_counter
        start = clock()
        q, qd = self.q, self.qd
        e = self.target - q
        phi = self.kp * e - self.kd * qd + self.ki * self.integral  # qd* = qdd* = 0
        tau = self.robot.rne(q, qd, phi)  # M(q) phi + C(q, qd) qd + G(q)
        saturated = np.abs(tau) > self.limit
        tau = np.clip(tau, -self.limit, self.limit)
        self.integral += np.where(saturated, 0.0, e) * self.dt
        middle = clock()
        accel = self.robot.accel
        h = self.dt / self.steps
        for _ in range(self.steps):  # the plant's tableau, tau held over the tick
            vs, accs = [], []  # stage velocities and accelerations
            for row in RK_A:
                qj = q + h * sum((a * v for a, v in zip(row, vs, strict=True)), np.zeros(6))
                vj = qd + h * sum((a * w for a, w in zip(row, accs, strict=True)), np.zeros(6))
                vs.append(vj)
                accs.append(accel(qj, vj, tau))
            q = q + h * sum(b * v for b, v in zip(RK_B, vs, strict=True))
            qd = qd + h * sum(b * w for b, w in zip(RK_B, accs, strict=True))
        self.q, self.qd = q, qd
        end = clock()
        self.controller_seconds += middle - start
        self.plant_seconds += end - middle


def run_rtb(
    robot: rtb.DHRobot,
    description: RobotDescription,
    gains: Gains,
    steps: int,
    ticks: int,
    per_switch: int,
) -> tuple[float, float, RtbLoop, np.ndarray]:
    """Wall and CPU seconds for `ticks` ticks of the rtb loop, the loop, q after each tick."""
    loop = RtbLoop(robot, description, gains, steps)
    q = np.empty((ticks, 6))
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(ticks):
        goal = target_at(k, per_switch)
        if goal is not None:
            loop.set_target(goal)
        loop.tick()
        q[k] = loop.q
    return time.perf_counter() - start, time.process_time() - cpu, loop, q


# -- report ----------------------------------------------------------------------------------


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs of our loop (default 7)")
    parser.add_argument(
        "--rtb-ticks", type=int, default=1000, help="ticks per rtb run (default 1000 = 20 s)"
    )
    parser.add_argument("--rtb-repeats", type=int, default=3, help="rtb runs (default 3)")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target fails")
    args = parser.parse_args()
    if args.repeats < 1 or args.rtb_repeats < 1 or args.rtb_ticks < 1:
        parser.error("--repeats, --rtb-ticks and --rtb-repeats must be >= 1")

    description = load_description()
    ticks = round(DURATION * description.rate_hz)
    per_switch = round(SWITCH * description.rate_hz)
    probe = ClosedLoop(description, QA)
    steps = probe.plant.steps_per_tick
    gains = probe.controller.gains
    rtb_ticks = min(args.rtb_ticks, ticks)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"closed loop, {DURATION:g} s simulated = {ticks} ticks at {description.rate_hz:g} Hz, "
        f"step targets QB, QA, QB, QA every {SWITCH:g} s from QA"
    )
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, pin {version('pin')}, "
        f"roboticstoolbox-python {version('roboticstoolbox-python')}; {os.cpu_count()} CPUs, "
        f"load average {load:.2f} at start"
    )
    if load > 0.5 * (os.cpu_count() or 1):
        print("   (the machine is busy: timings below are pessimistic and noisy)")
    print(
        f"plant: {len(RK_C)}-stage 5th-order Runge-Kutta (Cash-Karp), plant.steps_per_tick = "
        f"{steps} ({1e3 * description.dt / steps:g} ms steps, {len(RK_C) * steps} "
        "forward-dynamics calls per tick)"
    )

    # 1. ours
    bare, bare_cpu = [], []
    bare_loop = None
    for _ in range(args.repeats):
        seconds, cpu, bare_loop = run_bare(description, ticks, per_switch)
        bare.append(seconds)
        bare_cpu.append(cpu)
    logged = []
    sim_loop, sim_ticks = None, 0
    for _ in range(args.repeats):
        seconds, sim_loop, sim_ticks = run_simulate(description, per_switch)
        logged.append(seconds)
    parts = [run_instrumented(description, ticks, per_switch) for _ in range(args.repeats)]
    same = float(np.abs(bare_loop.plant.q - sim_loop.plant.q).max())

    def speed(seconds: float, n: int = ticks) -> float:
        return n * description.dt / seconds

    print("\n1. pickplace (Pinocchio), simulated s per wall s    best    median   us/tick (best)")
    for name, runs, n in (
        ("bare loop, loop.tick()", bare, ticks),
        ("simulate(...), logging", logged, sim_ticks),
    ):
        best, median = min(runs), statistics.median(runs)
        print(
            f"   {name:44s} {speed(best, n):6.0f}x  {speed(median, n):6.0f}x  {1e6 * best / n:8.1f}"
        )
    print(
        f"   ({args.repeats} runs each; simulate logged {sim_ticks} ticks; its final q differs "
        f"from the bare loop's by {same:.1e} rad)"
    )
    best_part = min(parts, key=lambda p: p[2])
    medians = [statistics.median(p[i] for p in parts) for i in range(3)]
    print("   per tick, with timing wrappers      best run   median")
    for i, name in enumerate(("controller.update", "plant.step")):
        print(
            f"     {name:32s} {1e6 * best_part[i] / ticks:6.1f} us  "
            f"{1e6 * medians[i] / ticks:6.1f} us"
        )
    rest_best = best_part[2] - best_part[0] - best_part[1]
    rest_median = statistics.median(p[2] - p[0] - p[1] for p in parts)
    print(
        f"     {'rest (tick, reference, wrappers)':32s} {1e6 * rest_best / ticks:6.1f} us  "
        f"{1e6 * rest_median / ticks:6.1f} us"
    )

    # 2. roboticstoolbox
    robot = build_rtb_robot(description)
    print(f"\n2. roboticstoolbox-python {rtb.__version__}: DHRobot from the same description")
    print(f"   model check at {MODEL_CHECKS} seeded random states: max |rtb - ours| (max |ours|)")
    worst = 0.0
    for name, diff, scale in compare_models(robot, Arm(description)):
        worst = max(worst, diff / max(scale, 1.0))
        print(f"     {name:24s} {diff:9.2e}   ({scale:.3g})")
    print(
        f"     {verdict(worst <= 1e-10)}: worst {worst:.1e} relative to max(1, |value|) (<= 1e-10)"
    )

    rtb_runs = []
    rtb_cpu = []
    rtb_q = None
    for _ in range(args.rtb_repeats):
        seconds, cpu, rtb_loop, rtb_q = run_rtb(
            robot, description, gains, steps, rtb_ticks, per_switch
        )
        rtb_runs.append((seconds, rtb_loop))
        rtb_cpu.append(cpu)
    ours_q = record(description, ticks, per_switch, None)
    retrace = float(np.abs(rtb_q - ours_q[:rtb_ticks]).max())
    rtb_best = min(s for s, _ in rtb_runs)
    rtb_median = statistics.median(s for s, _ in rtb_runs)
    best_loop = min(rtb_runs, key=lambda r: r[0])[1]
    scaled = "" if rtb_ticks == ticks else f" (speed from {rtb_ticks} ticks, per-tick cost scaled)"
    print(
        f"   same loop on rtb dynamics (rne controller, same tableau with robot.accel), "
        f"{rtb_ticks} ticks x {args.rtb_repeats} run{'s' * (args.rtb_repeats != 1)}{scaled}"
    )
    print(
        f"     simulated s per wall s  best {speed(rtb_best, rtb_ticks):.1f}x  median "
        f"{speed(rtb_median, rtb_ticks):.1f}x  ({1e6 * rtb_best / rtb_ticks:.0f} us/tick)"
    )
    print(
        f"     per tick (best run): controller "
        f"{1e6 * best_loop.controller_seconds / rtb_ticks:.0f} us, "
        f"plant {1e6 * best_loop.plant_seconds / rtb_ticks:.0f} us"
    )
    print(
        f"     retraces our trajectory: max |q_rtb - q_ours| = {retrace:.1e} rad "
        f"over {rtb_ticks} ticks"
    )

    # 3. targets
    ours_speed = speed(min(bare))
    ratio = ours_speed / speed(rtb_best, rtb_ticks)
    realtime_ok = ours_speed >= TARGET_REALTIME
    ratio_ok = ratio >= TARGET_VS_RTB
    print("\n3. targets (best runs)")
    print(
        f"   {verdict(realtime_ok)}  real-time factor of the bare loop {ours_speed:.0f}x "
        f"(target >= {TARGET_REALTIME:g}x)"
    )
    print(
        f"   {verdict(ratio_ok)}  faster than the rtb loop by {ratio:.1f}x "
        f"(target >= {TARGET_VS_RTB:g}x): {ours_speed:.0f}x / {speed(rtb_best, rtb_ticks):.1f}x"
    )
    ours_cpu, rtb_cpu_speed = speed(min(bare_cpu)), speed(min(rtb_cpu), rtb_ticks)
    print(
        f"   (for reference, per CPU second of this process rather than per wall second: "
        f"ours {ours_cpu:.0f}x, rtb {rtb_cpu_speed:.1f}x, ratio {ours_cpu / rtb_cpu_speed:.1f}x)"
    )

    # 4. accuracy
    start = time.perf_counter()
    fine_q = record(description, ticks, per_switch, PlantOptions(substeps=FINE_SUBSTEPS))
    fine_seconds = time.perf_counter() - start
    error = float(np.abs(ours_q - fine_q).max())
    joint = int(np.unravel_index(np.argmax(np.abs(ours_q - fine_q)), ours_q.shape)[1])
    accuracy_ok = error <= TARGET_ACCURACY
    print("\n4. accuracy of the default loop")
    print(
        f"   {verdict(accuracy_ok)}  max |q - q_fine| = {error:.2e} rad (joint {joint + 1}) over "
        f"{DURATION:g} s, target <= {TARGET_ACCURACY:g} rad; q_fine: PlantOptions(substeps="
        f"{FINE_SUBSTEPS}), the same method at {1e3 * description.dt / FINE_SUBSTEPS:g} ms "
        f"({fine_seconds:.1f} s)"
    )
    failed = not (realtime_ok and ratio_ok and accuracy_ok)
    return 1 if (failed and args.strict) else 0


if __name__ == "__main__":
    sys.exit(main())
