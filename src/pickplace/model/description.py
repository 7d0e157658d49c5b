"""The robot description: the seed's tables as validated, immutable data, loaded from TOML.

Everything that knows a DH value, a mass or a gain reads it from here; the shipped file is
`pickplace/model/data/crane.toml`. Arrays handed out are read-only, so a frozen description never
shares mutable state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from pickplace.errors import DescriptionError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.stability import joint_poles, robust_problem
from pickplace.text import printable

N_JOINTS = 6

# Tuples, not sets: missing keys are reported in this order, the same in every process.
_TOP_KEYS = ("name", "control", "payload", "rest", "joint")
_CONTROL_KEYS = ("rate_hz", "reach_threshold")
_CONTROL_OPTIONAL = ("controller", "max_goal_timeout")
DEFAULT_MAX_GOAL_TIMEOUT = 120.0  # [s] simulated; the longest shipped move takes ~4 s
_PAYLOAD_KEYS = ("mass",)
_REST_KEYS = ("q",)
_JOINT_REQUIRED = (
    "name",
    "d",
    "a",
    "alpha",
    "mass",
    "com",
    "inertia",
    "kp",
    "kd",
    "ki",
    "torque_limit",
    "velocity_limit",
    "acceleration_limit",
    "stop_acceleration",
)
_JOINT_OPTIONAL = ("lower", "upper")
# the joint fields that hold one number each, in file order (the optional limits aside)
JOINT_SCALARS = tuple(k for k in _JOINT_REQUIRED if k not in ("name", "com", "inertia"))
MAX_NAME = 64  # [characters] robot and joint names: they go into key expressions and URDF


@dataclass(frozen=True)
class PhysicalRange:
    """Closed interval [low, high] a description value must lie in, and why."""

    low: float
    high: float
    unit: str
    why: str


# What a desktop-to-industrial serial arm can be. The point is not to judge a design but to
# keep finite-but-absurd values (a = 1e300 m, rate_hz = 1e300) from reaching the simulation,
# where they overflow, hang or exhaust memory. The seed's values sit well inside every range.
PHYSICAL_RANGES: dict[str, PhysicalRange] = {
    # 10 Hz: below, one integration step per tick no longer follows the arm's own dynamics and
    # the controller reacts too late (the seed runs 50 Hz); 1 kHz: ros2_control's usual top
    # rate, and at ~67 us a tick the simulation still runs ~15x faster than real time.
    "rate_hz": PhysicalRange(10.0, 1000.0, "Hz", "a control rate this simulation can run"),
    # 0.1 mm to 10 cm: finer than any arm repeats, or coarser than the bricks it handles.
    "reach_threshold": PhysicalRange(1e-4, 0.1, "m", "a meaningful reach tolerance"),
    "payload": PhysicalRange(0.0, 100.0, "kg", "what an arm of at most 1 t carries"),
    # DH lengths and centres of mass: at most 5 m, a large industrial arm.
    "d": PhysicalRange(-5.0, 5.0, "m", "a link of at most 5 m"),
    "a": PhysicalRange(-5.0, 5.0, "m", "a link of at most 5 m"),
    "com": PhysicalRange(-5.0, 5.0, "m", "within a link of at most 5 m"),
    # angles: at most one turn either way; an unlimited joint leaves out lower and upper.
    "alpha": PhysicalRange(-2 * math.pi, 2 * math.pi, "rad", "at most one turn"),
    "lower": PhysicalRange(-2 * math.pi, 2 * math.pi, "rad", "at most one turn; omit for none"),
    "upper": PhysicalRange(-2 * math.pi, 2 * math.pi, "rad", "at most one turn; omit for none"),
    "rest": PhysicalRange(-2 * math.pi, 2 * math.pi, "rad", "at most one turn"),
    # [s] simulated: a goal longer than an hour is no pick-and-place motion
    "max_goal_timeout": PhysicalRange(0.1, 3600.0, "s", "a goal's longest run"),
    # 1 g to 1 t per link; principal moments from a 1 g bead to a 1 t, 2 m beam.
    "mass": PhysicalRange(1e-3, 1e3, "kg", "a link of 1 g to 1 t"),
    "inertia": PhysicalRange(1e-7, 1e3, "kg m^2", "a link of 1 g to 1 t"),
    # sqrt(I / m) for the largest principal moment: a body whose mass lies within r of its
    # centre has every moment <= m r^2, so a link of at most 5 m has a radius of gyration of
    # at most 5 m (the seed's largest is 0.10 m; a 0.3 kg wrist with 70 kg m^2 has 15 m).
    "radius_of_gyration": PhysicalRange(0.0, 5.0, "m", "a link of at most 5 m"),
    # what a link carries (the links beyond it and the payload) over its own mass: a member
    # that holds a load is at least 1 % of it (the seed's largest: 5.3, link 4 carrying the
    # wrist and the 1 kg payload). A 9 g forearm carrying 27 kg passes every other rule, and
    # the clipped base motor's torque, sustained over the step, throws it.
    "carried_mass_ratio": PhysicalRange(0.0, 100.0, "", "a link carries at most 100x its mass"),
    # Gains: wide on purpose; whether they work at the control rate is judged by the poles.
    "kp": PhysicalRange(1e-3, 1e6, "1/s^2", "a proportional gain"),
    "kd": PhysicalRange(0.0, 1e5, "1/s", "a derivative gain"),
    "ki": PhysicalRange(0.0, 1e6, "1/s^3", "an integral gain"),
    # Actuators: up to 100 kN m (a large industrial joint); 100 rad/s ~ 950 rpm at the joint,
    # past any arm's gearbox output; 1e4 rad/s^2 far past any arm's acceleration.
    "torque_limit": PhysicalRange(1e-3, 1e5, "N m", "a joint motor"),
    "velocity_limit": PhysicalRange(1e-3, 100.0, "rad/s", "a joint's top speed"),
    "acceleration_limit": PhysicalRange(1e-3, 1e4, "rad/s^2", "a joint's acceleration"),
    "stop_acceleration": PhysicalRange(1e-3, 1e4, "rad/s^2", "a joint's braking"),
}


def _readonly(values: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(values, dtype=np.float64).reshape(shape)
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class JointDescription:
    """Joint i in the standard DH convention and the link i it moves (all SI, radians)."""

    name: str
    d: float  # [m] offset along the previous z
    a: float  # [m] length along the new x
    alpha: float  # [rad] twist about the new x
    lower: float  # [rad] lower limit; -inf when unlimited
    upper: float  # [rad] upper limit; +inf when unlimited
    mass: float  # [kg] link mass
    com: np.ndarray  # [m] (3,) centre of mass in DH frame i, read-only
    inertia: np.ndarray  # [kg m^2] (3, 3) about the com, axes of DH frame i, read-only
    kp: float  # [1/s^2] proportional gain
    kd: float  # [1/s] derivative gain
    ki: float  # [1/s^3] integral gain
    torque_limit: float  # [N m] |tau| saturation
    velocity_limit: float  # [rad/s] smooth-reference speed limit
    acceleration_limit: float  # [rad/s^2] smooth-reference acceleration limit
    stop_acceleration: float  # [rad/s^2] braking when a goal is canceled or aborted

    @property
    def limited(self) -> bool:
        """True when the joint has a finite lower or upper limit."""
        return math.isfinite(self.lower) or math.isfinite(self.upper)


@dataclass(frozen=True)
class RobotDescription:
    """A whole arm: six joints, control rate, reach threshold, payload and rest pose."""

    name: str
    joints: tuple[JointDescription, ...]  # (6,)
    rate_hz: float  # [Hz] control rate
    reach_threshold: float  # [m] end-effector distance counted as reached
    payload_mass: float  # [kg] point mass at the end effector while carrying
    rest_q: np.ndarray  # [rad] (6,) rest configuration, read-only
    source: str  # where the description was read from
    controller: ControllerKind = ControllerKind.SEED  # the joint controller it runs with
    # [s] simulated: the motion server rejects goals whose timeout is longer
    max_goal_timeout: float = DEFAULT_MAX_GOAL_TIMEOUT

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate_hz

    def column(self, field: str) -> np.ndarray:
        """One per-joint field as a read-only (6,) array, e.g. `column("kp")`."""
        return _readonly([getattr(j, field) for j in self.joints], (N_JOINTS,))

    @property
    def lower(self) -> np.ndarray:
        """[rad] (6,) lower joint limits, -inf where unlimited."""
        return self.column("lower")

    @property
    def upper(self) -> np.ndarray:
        """[rad] (6,) upper joint limits, +inf where unlimited."""
        return self.column("upper")

    @property
    def limited(self) -> np.ndarray:
        """(6,) bool: which joints have limits."""
        return np.array([j.limited for j in self.joints])

    def scaled(self, mass_scale: float) -> RobotDescription:
        """A copy with every link mass and inertia multiplied by `mass_scale` (model error)."""
        if not (math.isfinite(mass_scale) and mass_scale > 0):
            raise DescriptionError(f"mass scale must be a positive number, got {mass_scale}")
        joints = tuple(
            dataclasses.replace(
                j, mass=j.mass * mass_scale, inertia=_readonly(j.inertia * mass_scale, (3, 3))
            )
            for j in self.joints
        )
        return dataclasses.replace(self, joints=joints)


def default_description_path() -> Path:
    """Path of the shipped description of the seed's arm."""
    return Path(str(resources.files("pickplace.model") / "data" / "crane.toml"))


def parse_description(raw: Mapping[str, Any], source: str = "<description>") -> RobotDescription:
    """A description from its TOML tables, every field checked on its own: names, lengths,
    finite values within `PHYSICAL_RANGES`, inertias, limits and the gains' stability
    (`pickplace.model.stability`). Whether the motors can hold and move the arm needs its
    model: `pickplace.model.loader` checks that too (`pickplace.model.feasibility`)."""
    reader = _Reader(source)
    reader.keys(raw, "", required=_TOP_KEYS, optional=())
    control = reader.table(raw, "control")
    reader.keys(control, "control.", required=_CONTROL_KEYS, optional=_CONTROL_OPTIONAL)
    payload = reader.table(raw, "payload")
    reader.keys(payload, "payload.", required=_PAYLOAD_KEYS, optional=())
    rest = reader.table(raw, "rest")
    reader.keys(rest, "rest.", required=_REST_KEYS, optional=())

    raw_joints = raw["joint"]
    if not isinstance(raw_joints, list) or not all(isinstance(j, dict) for j in raw_joints):
        reader.fail("joint", "must be an array of tables [[joint]]")
    if len(raw_joints) != N_JOINTS:
        reader.fail("joint", f"wrong length: expected {N_JOINTS} joints, got {len(raw_joints)}")
    joints = tuple(reader.joint(j, i) for i, j in enumerate(raw_joints))

    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        reader.fail("joint.name", f"duplicate joint names {names}")

    rest_q = reader.vector(rest, "q", "rest.q", N_JOINTS, bounds="rest")
    for i, (q, joint) in enumerate(zip(rest_q, joints, strict=True)):
        if not joint.lower <= q <= joint.upper:
            reader.fail(f"rest.q[{i}]", f"{q} is outside the limits [{joint.lower}, {joint.upper}]")
    rate_hz = reader.number(control, "rate_hz", "control.rate_hz", positive=True, bounds="rate_hz")
    for i, joint in enumerate(joints):
        # the gains must make the seed's controller a stable, damped loop at this rate
        problem = joint_poles(joint.kp, joint.kd, joint.ki, 1.0 / rate_hz).problem()
        if problem is not None:
            reader.fail(
                f"joint[{i}].kp/kd/ki",
                f"gains kp = {joint.kp:g}, kd = {joint.kd:g}, ki = {joint.ki:g} at "
                f"{rate_hz:g} Hz: {problem}",
            )
    description = RobotDescription(
        name=reader.text(raw, "name", "name"),
        joints=joints,
        rate_hz=rate_hz,
        reach_threshold=reader.number(
            control,
            "reach_threshold",
            "control.reach_threshold",
            positive=True,
            bounds="reach_threshold",
        ),
        payload_mass=reader.number(
            payload, "mass", "payload.mass", non_negative=True, bounds="payload"
        ),
        rest_q=_readonly(rest_q, (N_JOINTS,)),
        source=source,
        controller=reader.controller(control),
        max_goal_timeout=(
            reader.number(
                control,
                "max_goal_timeout",
                "control.max_goal_timeout",
                bounds="max_goal_timeout",
            )
            if "max_goal_timeout" in control
            else DEFAULT_MAX_GOAL_TIMEOUT
        ),
    )
    _check_carried_masses(reader, description)
    check_controller(description, description.controller)
    return description


def _check_carried_masses(reader: _Reader, description: RobotDescription) -> None:
    """Each link's carried mass (the links beyond it and the payload) within its
    `carried_mass_ratio` of the link's own."""
    masses = description.column("mass")  # [kg] (6,)
    r = PHYSICAL_RANGES["carried_mass_ratio"]
    for i in range(N_JOINTS):
        carried = float(masses[i + 1 :].sum()) + description.payload_mass  # [kg]
        if carried > r.high * masses[i]:
            reader.fail(
                f"joint[{i}].mass",
                f"{masses[i]:g} kg carries {carried:.4g} kg (the links beyond it and the "
                f"payload), {carried / masses[i]:.3g} times its own mass, beyond {r.high:g} "
                f"({r.why})",
            )


def check_controller(description: RobotDescription, kind: ControllerKind) -> None:
    """Raise `DescriptionError` naming the joint if `description`'s gains do not suit the
    controller `kind` at its rate. The seed's are checked when the file is read; the robust
    controller's observer loop must also stay stable when the masses are off
    (`pickplace.model.stability.robust_problem`), whether the file or a flag picks it."""
    if kind is not ControllerKind.ROBUST:
        return
    for i, joint in enumerate(description.joints):
        problem = robust_problem(joint.kp, joint.kd, description.dt)
        if problem is not None:
            raise DescriptionError(
                f"{description.source}: joint[{i}].kp/kd: gains kp = {joint.kp:g}, kd = "
                f"{joint.kd:g} at {description.rate_hz:g} Hz with the robust controller: "
                f"{problem}"
            )


class _Reader:
    """Field readers that raise one DescriptionError naming the source and field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> NoReturn:
        raise DescriptionError(f"{self.source}: {field}: {problem}")

    def keys(self, table: Mapping[str, Any], prefix: str, required: Any, optional: Any) -> None:
        for key in required:
            if key not in table:
                self.fail(f"{prefix}{key}", "missing key")
        allowed = set(required) | set(optional)
        for key in table:
            if key not in allowed:
                self.fail(f"{prefix}{key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def controller(self, control: Mapping[str, Any]) -> ControllerKind:
        value = control.get("controller", ControllerKind.SEED.value)
        kinds = [k.value for k in ControllerKind]
        if value not in kinds:
            self.fail("control.controller", f"must be one of {', '.join(kinds)}, got {value!r}")
        return ControllerKind(value)

    def table(self, raw: Mapping[str, Any], key: str) -> Mapping[str, Any]:
        value = raw[key]
        if not isinstance(value, dict):
            self.fail(key, "must be a table")
        return value

    def text(self, table: Mapping[str, Any], key: str, field: str) -> str:
        value = table[key]
        if not isinstance(value, str) or not value.strip():
            self.fail(field, f"must be a non-empty string, got {value!r:.80}")
        if not printable(value):
            # it is printed, written into URDF and recordings: no escapes, no bidi controls
            self.fail(field, f"must be printable text, got {value!r:.80}")
        if len(value) > MAX_NAME:
            self.fail(field, f"{len(value)} characters, more than {MAX_NAME}")
        return value

    def number(
        self,
        table: Mapping[str, Any] | Sequence[Any],
        key: Any,  # a table's key, or an index into an array
        field: str,
        positive: bool = False,
        non_negative: bool = False,
        bounds: str | None = None,
    ) -> float:
        """The number at table[key]; `bounds` names its entry of PHYSICAL_RANGES."""
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(field, f"must be a number, got {value!r:.80}")
        try:
            value = float(value)
        except OverflowError:  # an integer with hundreds of digits
            self.fail(field, f"must be finite, got an integer of {len(str(value))} digits")
        if not math.isfinite(value):
            self.fail(field, f"must be finite, got {value}")
        if positive and value <= 0:
            self.fail(field, f"must be > 0, got {value}")
        if non_negative and value < 0:
            self.fail(field, f"must be >= 0, got {value}")
        if bounds is not None:
            r = PHYSICAL_RANGES[bounds]
            if not r.low <= value <= r.high:
                self.fail(
                    field,
                    f"{value:g} {r.unit} is outside [{r.low:g}, {r.high:g}] {r.unit} ({r.why})",
                )
        return value

    def vector(
        self, table: Mapping[str, Any], key: str, field: str, length: int, bounds: str | None = None
    ) -> list[float]:
        value = table[key]
        if not isinstance(value, list):
            self.fail(field, f"must be an array of {length} numbers, got {value!r:.80}")
        if len(value) != length:
            self.fail(field, f"wrong length: expected {length} values, got {len(value)}")
        return [self.number(value, i, f"{field}[{i}]", bounds=bounds) for i in range(length)]

    def inertia(self, table: Mapping[str, Any], field: str) -> np.ndarray:
        value = table["inertia"]
        if not isinstance(value, list) or len(value) not in (3, 6):
            got = len(value) if isinstance(value, list) else repr(value)
            self.fail(
                field,
                "wrong length: expected 3 principal moments [Ixx, Iyy, Izz] or 6 values "
                f"[Ixx, Iyy, Izz, Ixy, Ixz, Iyz], got {got}",
            )
        v = [self.number(value, i, f"{field}[{i}]") for i in range(len(value))]
        ixy, ixz, iyz = v[3:] if len(v) == 6 else (0.0, 0.0, 0.0)
        matrix = np.array([[v[0], ixy, ixz], [ixy, v[1], iyz], [ixz, iyz, v[2]]])
        moments = np.linalg.eigvalsh(matrix)  # principal moments, ascending
        smallest = float(moments[0])
        if smallest <= 0:
            self.fail(field, f"inertia not positive definite (smallest eigenvalue {smallest:g})")
        r = PHYSICAL_RANGES["inertia"]
        if not (r.low <= smallest and float(moments[2]) <= r.high):
            self.fail(
                field,
                f"principal moments {moments[0]:g}-{moments[2]:g} {r.unit} are outside "
                f"[{r.low:g}, {r.high:g}] {r.unit} ({r.why})",
            )
        # A rigid body's principal moments obey the triangle inequality (I1 + I2 >= I3): each
        # is a sum of two of the three second moments of mass.
        if moments[0] + moments[1] < moments[2] * (1 - 1e-9):
            self.fail(
                field,
                f"principal moments {moments[0]:g}, {moments[1]:g}, {moments[2]:g} violate the "
                "triangle inequality I1 + I2 >= I3 of a rigid body",
            )
        return _readonly(matrix, (3, 3))

    def joint(self, raw: Mapping[str, Any], index: int) -> JointDescription:
        prefix = f"joint[{index}]."
        self.keys(raw, prefix, required=_JOINT_REQUIRED, optional=_JOINT_OPTIONAL)

        def num(key: str, positive: bool = False, non_negative: bool = False) -> float:
            return self.number(
                raw, key, prefix + key, positive=positive, non_negative=non_negative, bounds=key
            )

        lower = num("lower") if "lower" in raw else -math.inf
        upper = num("upper") if "upper" in raw else math.inf
        if lower >= upper:
            self.fail(prefix + "lower", f"lower limit {lower} is not below upper limit {upper}")
        if math.isfinite(upper - lower) and upper - lower > 2 * math.pi + 1e-9:
            # a joint that turns further has no limits: say so by leaving them out (its
            # steps then go the short way, at most half a turn)
            self.fail(
                prefix + "upper",
                f"range [{lower:g}, {upper:g}] rad is wider than one turn (2 pi); leave "
                "lower and upper out for a joint without limits",
            )
        mass = num("mass", positive=True)
        inertia = self.inertia(raw, prefix + "inertia")
        largest = float(np.linalg.eigvalsh(inertia)[2])  # [kg m^2]
        gyration = math.sqrt(largest / mass)  # [m]
        r = PHYSICAL_RANGES["radius_of_gyration"]
        if gyration > r.high:
            self.fail(
                prefix + "inertia",
                f"largest principal moment {largest:g} kg m^2 on {mass:g} kg is a radius of "
                f"gyration of {gyration:.3g} {r.unit}, beyond {r.high:g} {r.unit} ({r.why})",
            )
        return JointDescription(
            name=self.text(raw, "name", prefix + "name"),
            d=num("d"),
            a=num("a"),
            alpha=num("alpha"),
            lower=lower,
            upper=upper,
            mass=mass,
            com=_readonly(self.vector(raw, "com", prefix + "com", 3, bounds="com"), (3,)),
            inertia=inertia,
            kp=num("kp", positive=True),
            kd=num("kd", non_negative=True),
            ki=num("ki", non_negative=True),
            torque_limit=num("torque_limit", positive=True),
            velocity_limit=num("velocity_limit", positive=True),
            acceleration_limit=num("acceleration_limit", positive=True),
            stop_acceleration=num("stop_acceleration", positive=True),
        )
