"""The arm as URDF, derived entirely from the robot description (no DH value lives here).

Frame mapping, the same as `pickplace.model.arm.build_model`: URDF link i (`link1`..`link6`) has the
frame of Pinocchio joint i, that is DH frame i-1 turned by q_i about its z axis. Joint i
(`revolute`, or `continuous` when the description gives it no limits) turns about z and sits in
link i-1 (`base_link` = DH frame 0 for joint 1) at the fixed DH part of joint i-1,
Tz(d) Tx(a) Rx(alpha). Link i's centre of mass and inertia, given in DH frame i, therefore get
the inertial origin Tz(d_i) Tx(a_i) Rx(alpha_i) composed with Tr(com_i), and the description's
inertia tensor unchanged in those axes. The massless `ee` link is DH frame 6, fixed to link6 at
the fixed DH part of joint 6 by the joint `ee_joint`. Each link's visual and collision geometry
is a cylinder along each non-zero leg of its DH segment (d along z, then a along x).
Units: metres, radians, kilograms, kg m^2, N m, rad/s.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable

import numpy as np
import pinocchio as pin

from pickplace.errors import DescriptionError
from pickplace.model.arm import EE_FRAME, dh_placement
from pickplace.model.description import RobotDescription
from pickplace.version import __version__

BASE_LINK = "base_link"
EE_JOINT = "ee_joint"
LINK_RADIUS = 0.03  # [m] radius of the cosmetic link cylinders (ours, not part of the model)
_GIMBAL_EPS = 1e-12  # |cos(pitch)| below which roll and yaw are not separable


def link_name(i: int) -> str:
    """URDF name of link i (1..6), or of the base for i = 0."""
    return BASE_LINK if i == 0 else f"link{i}"


def rotation_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw [rad] of a (3, 3) rotation matrix, with R = Rz(yaw) Ry(pitch) Rx(roll).

    Pitch is taken from atan2(-R[2, 0], hypot(R[0, 0], R[1, 0])), so it stays accurate near
    +-pi/2; roll and yaw come from atan2 of the remaining entries. At gimbal lock (cos(pitch)
    about 0) only roll + yaw or roll - yaw is defined: yaw is set to 0 and roll carries the
    whole turn, which reproduces R just as well.
    """
    R = np.asarray(R, dtype=np.float64)
    cos_pitch = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cos_pitch)
    if cos_pitch > _GIMBAL_EPS:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # R = Ry(+-pi/2) Rx(roll) with yaw = 0: row 1 is (0, cos roll, -sin roll)
        roll = math.atan2(-R[1, 2], R[1, 1])
        yaw = 0.0
    return roll, pitch, yaw


def _num(value: float) -> str:
    # repr: the shortest text that reads back to the same double; + 0.0 turns -0.0 into 0.0
    return repr(float(value) + 0.0)


def _vec(values: Iterable[float]) -> str:
    return " ".join(_num(v) for v in values)


def _origin(parent: ET.Element, placement: pin.SE3) -> ET.Element:
    """An <origin xyz rpy> child of `parent` for a placement [m, rad]."""
    return ET.SubElement(
        parent,
        "origin",
        xyz=_vec(placement.translation),
        rpy=_vec(rotation_to_rpy(placement.rotation)),
    )


def _segment_cylinders(d: float, a: float) -> list[tuple[pin.SE3, float]]:
    """(placement, length [m]) of the cylinders drawing one DH segment in its link's frame."""
    cylinders = []
    if d != 0.0:  # along z from the joint origin to (0, 0, d); a URDF cylinder lies along z
        cylinders.append((pin.SE3(np.eye(3), np.array([0.0, 0.0, d / 2])), abs(d)))
    if a != 0.0:  # then along x from (0, 0, d) to (a, 0, d): the cylinder's z turned onto x
        turn = pin.utils.rotate("y", math.pi / 2)
        cylinders.append((pin.SE3(turn, np.array([a / 2, 0.0, d])), abs(a)))
    return cylinders


def _link(robot: ET.Element, name: str) -> ET.Element:
    return ET.SubElement(robot, "link", name=name)


def to_urdf(description: RobotDescription) -> str:
    """The arm of `description` as a pretty-printed URDF document (an XML string).

    Links `base_link`, `link1`..`link6` and `ee`; revolute joints named as in the description,
    `continuous` for a joint without limits, each limit carrying the description's torque and
    velocity limits as effort and velocity; inertials with mass, centre of mass and the full
    inertia tensor. Loaded with Pinocchio (`pinocchio.buildModelFromXML`) it gives the same
    kinematics and dynamics as `pickplace.model.arm.build_model`; see the module docstring for the
    frames. Raises `DescriptionError` for a joint limited on one side only, which URDF cannot
    express. The result starts with a comment naming `description.source` and the pickplace
    version, and ends with a newline.
    """
    robot = ET.Element("robot", name=description.name)
    material = ET.SubElement(robot, "material", name="grey")
    ET.SubElement(material, "color", rgba="0.6 0.6 0.6 1.0")
    _link(robot, BASE_LINK)  # DH frame 0, fixed in the world; no inertial (KDL-friendly root)

    placement = pin.SE3.Identity()  # joint 1 turns about the base z axis
    for i, joint in enumerate(description.joints, start=1):
        if math.isfinite(joint.lower) != math.isfinite(joint.upper):
            raise DescriptionError(
                f"{description.source}: joint {joint.name!r}: URDF cannot express a one-sided "
                f"limit [{joint.lower}, {joint.upper}]"
            )
        element = ET.SubElement(
            robot, "joint", name=joint.name, type="revolute" if joint.limited else "continuous"
        )
        ET.SubElement(element, "parent", link=link_name(i - 1))
        ET.SubElement(element, "child", link=link_name(i))
        _origin(element, placement)
        ET.SubElement(element, "axis", xyz="0 0 1")
        limit = {"effort": _num(joint.torque_limit), "velocity": _num(joint.velocity_limit)}
        if joint.limited:
            limit = {"lower": _num(joint.lower), "upper": _num(joint.upper), **limit}
        ET.SubElement(element, "limit", limit)

        link = _link(robot, link_name(i))
        link_frame = dh_placement(joint.d, joint.a, joint.alpha)  # DH frame i in link i
        inertial = ET.SubElement(link, "inertial")
        # com [m] in DH frame i; the inertia [kg m^2] about it keeps the axes of DH frame i
        _origin(inertial, link_frame * pin.SE3(np.eye(3), np.array(joint.com)))
        ET.SubElement(inertial, "mass", value=_num(joint.mass))
        inertia = joint.inertia  # [kg m^2] (3, 3), symmetric
        ET.SubElement(
            inertial,
            "inertia",
            ixx=_num(inertia[0, 0]),
            iyy=_num(inertia[1, 1]),
            izz=_num(inertia[2, 2]),
            ixy=_num(inertia[0, 1]),
            ixz=_num(inertia[0, 2]),
            iyz=_num(inertia[1, 2]),
        )
        for tag in ("visual", "collision"):
            for cylinder_placement, length in _segment_cylinders(joint.d, joint.a):
                shape = ET.SubElement(link, tag)
                _origin(shape, cylinder_placement)
                geometry = ET.SubElement(shape, "geometry")
                ET.SubElement(geometry, "cylinder", radius=_num(LINK_RADIUS), length=_num(length))
                if tag == "visual":
                    ET.SubElement(shape, "material", name="grey")
        placement = link_frame

    # the end effector: DH frame 6, fixed to link6 at the fixed DH part of joint 6
    element = ET.SubElement(robot, "joint", name=EE_JOINT, type="fixed")
    ET.SubElement(element, "parent", link=link_name(len(description.joints)))
    ET.SubElement(element, "child", link=EE_FRAME)
    _origin(element, placement)
    _link(robot, EE_FRAME)

    ET.indent(robot, space="  ")
    source = description.source
    while "--" in source:  # "--" may not appear inside an XML comment
        source = source.replace("--", "- -")
    header = (
        '<?xml version="1.0" encoding="utf-8"?>\n'
        f"<!-- Generated by pickplace {__version__} from the robot description {source}; "
        "do not edit, regenerate with `pickplace urdf`. -->\n"
    )
    return header + ET.tostring(robot, encoding="unicode") + "\n"
