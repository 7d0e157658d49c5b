"""The robot description: the seed's tables as validated, immutable data, loaded from TOML.

Everything that knows a DH value, a mass or a gain reads it from here; the shipped file is
`pickplace/model/data/crane.toml`. Arrays handed out are read-only, so a frozen description never
shares mutable state.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from pickplace.errors import DescriptionError
from pickplace.model.controller_kind import ControllerKind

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


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Read and validate a robot description; None reads the shipped seed arm.

    Every problem raises `DescriptionError` with one message naming the file and the field
    (missing or unknown key, wrong length, NaN or inf, non-positive mass, inertia not positive
    definite, lower limit above upper, ...).
    """
    path = default_description_path() if path is None else Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DescriptionError(f"{path}: cannot read robot description: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise DescriptionError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"{path}: not valid TOML: {exc}") from None
    return parse_description(raw, source=str(path))


def parse_description(raw: Mapping[str, Any], source: str = "<description>") -> RobotDescription:
    """Validate a description already parsed from TOML (see `load_description`)."""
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

    rest_q = reader.vector(rest, "q", "rest.q", N_JOINTS)
    for i, (q, joint) in enumerate(zip(rest_q, joints, strict=True)):
        if not joint.lower <= q <= joint.upper:
            reader.fail(f"rest.q[{i}]", f"{q} is outside the limits [{joint.lower}, {joint.upper}]")
    return RobotDescription(
        name=reader.text(raw, "name", "name"),
        joints=joints,
        rate_hz=reader.number(control, "rate_hz", "control.rate_hz", positive=True),
        reach_threshold=reader.number(
            control, "reach_threshold", "control.reach_threshold", positive=True
        ),
        payload_mass=reader.number(payload, "mass", "payload.mass", non_negative=True),
        rest_q=_readonly(rest_q, (N_JOINTS,)),
        source=source,
        controller=reader.controller(control),
        max_goal_timeout=(
            reader.number(control, "max_goal_timeout", "control.max_goal_timeout", positive=True)
            if "max_goal_timeout" in control
            else DEFAULT_MAX_GOAL_TIMEOUT
        ),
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
            self.fail(field, f"must be a non-empty string, got {value!r}")
        return value

    def number(
        self,
        table: Mapping[str, Any] | Sequence[Any],
        key: Any,  # a table's key, or an index into an array
        field: str,
        positive: bool = False,
        non_negative: bool = False,
    ) -> float:
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(field, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(field, f"must be finite, got {value}")
        if positive and value <= 0:
            self.fail(field, f"must be > 0, got {value}")
        if non_negative and value < 0:
            self.fail(field, f"must be >= 0, got {value}")
        return value

    def vector(self, table: Mapping[str, Any], key: str, field: str, length: int) -> list[float]:
        value = table[key]
        if not isinstance(value, list):
            self.fail(field, f"must be an array of {length} numbers, got {value!r}")
        if len(value) != length:
            self.fail(field, f"wrong length: expected {length} values, got {len(value)}")
        return [self.number(value, i, f"{field}[{i}]") for i in range(length)]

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
        smallest = float(np.linalg.eigvalsh(matrix)[0])
        if smallest <= 0:
            self.fail(field, f"inertia not positive definite (smallest eigenvalue {smallest:g})")
        return _readonly(matrix, (3, 3))

    def joint(self, raw: Mapping[str, Any], index: int) -> JointDescription:
        prefix = f"joint[{index}]."
        self.keys(raw, prefix, required=_JOINT_REQUIRED, optional=_JOINT_OPTIONAL)

        def num(key: str, **kw: bool) -> float:
            return self.number(raw, key, prefix + key, **kw)

        lower = num("lower") if "lower" in raw else -math.inf
        upper = num("upper") if "upper" in raw else math.inf
        if lower >= upper:
            self.fail(prefix + "lower", f"lower limit {lower} is not below upper limit {upper}")
        return JointDescription(
            name=self.text(raw, "name", prefix + "name"),
            d=num("d"),
            a=num("a"),
            alpha=num("alpha"),
            lower=lower,
            upper=upper,
            mass=num("mass", positive=True),
            com=_readonly(self.vector(raw, "com", prefix + "com", 3), (3,)),
            inertia=self.inertia(raw, prefix + "inertia"),
            kp=num("kp", positive=True),
            kd=num("kd", non_negative=True),
            ki=num("ki", non_negative=True),
            torque_limit=num("torque_limit", positive=True),
            velocity_limit=num("velocity_limit", positive=True),
            acceleration_limit=num("acceleration_limit", positive=True),
            stop_acceleration=num("stop_acceleration", positive=True),
        )
