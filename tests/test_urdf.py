"""The URDF export: read back by Pinocchio it is the same arm as the DH-built model."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from pickplace.cli.main import main
from pickplace.errors import DescriptionError, ExitCode
from pickplace.model.arm import EE_FRAME, Arm, build_model
from pickplace.model.description import RobotDescription
from pickplace.model.loader import load_arm
from pickplace.model.urdf import rotation_to_rpy, to_urdf

N_CONFIGS = 200
TOL = 1e-10


@pytest.fixture(scope="module")
def arm() -> Arm:
    return load_arm()


@pytest.fixture(scope="module")
def text(arm: Arm) -> str:
    return to_urdf(arm.description)


@pytest.fixture(scope="module")
def urdf_model(text: str) -> pin.Model:
    return pin.buildModelFromXML(text)


def random_configurations(arm: Arm, n: int, seed: int) -> np.ndarray:
    """(n, 6) configurations within the limits; unlimited joints drawn from [-2 pi, 2 pi]."""
    rng = np.random.default_rng(seed)
    lower = np.where(arm.description.limited, arm.description.lower, -2 * math.pi)
    upper = np.where(arm.description.limited, arm.description.upper, 2 * math.pi)
    return rng.uniform(lower, upper, size=(n, len(lower)))


def to_urdf_q(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """The URDF model's configuration for joint angles q [rad].

    URDF `continuous` joints load as JointModelRUBZ with nq = 2, stored as (cos q, sin q);
    limited `revolute` joints load as JointModelRZ with nq = 1.
    """
    assert model.nv == len(q)
    out = np.empty(model.nq)
    for joint in model.joints[1:]:
        angle = q[joint.idx_v]
        if joint.nq == 2:
            assert joint.shortname() == "JointModelRUBZ"
            out[joint.idx_q : joint.idx_q + 2] = (math.cos(angle), math.sin(angle))
        else:
            assert joint.shortname() == "JointModelRZ"
            out[joint.idx_q] = angle
    return out


def test_joint_types_and_configuration_size(arm: Arm, urdf_model: pin.Model) -> None:
    limited = arm.description.limited
    assert urdf_model.njoints == 7  # universe + six
    assert urdf_model.nv == 6
    assert urdf_model.nq == 6 + int(np.count_nonzero(~limited))
    names = [j.name for j in arm.description.joints]
    assert list(urdf_model.names)[1:] == names
    for joint, is_limited in zip(urdf_model.joints[1:], limited, strict=True):
        assert joint.nq == (1 if is_limited else 2)


def test_same_kinematics_and_dynamics(arm: Arm, urdf_model: pin.Model) -> None:
    data = urdf_model.createData()
    ee = urdf_model.getFrameId(EE_FRAME)
    assert urdf_model.frames[ee].name == EE_FRAME
    for q in random_configurations(arm, N_CONFIGS, seed=20240611):
        qu = to_urdf_q(urdf_model, q)
        pin.framesForwardKinematics(urdf_model, data, qu)
        np.testing.assert_allclose(data.oMf[ee].homogeneous, arm.fk(q), rtol=0, atol=TOL)
        # link i of the URDF is Pinocchio joint i of the DH model
        pin.forwardKinematics(arm.model, arm.data, q)
        for i in range(1, 7):
            np.testing.assert_allclose(
                data.oMi[i].homogeneous, arm.data.oMi[i].homogeneous, rtol=0, atol=TOL
            )
        M = pin.crba(urdf_model, data, qu)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(M, arm.mass_matrix(q), rtol=0, atol=TOL)
        G = pin.computeGeneralizedGravity(urdf_model, data, qu)
        np.testing.assert_allclose(G, arm.gravity(q), rtol=0, atol=TOL)


def test_same_link_inertias(arm: Arm, urdf_model: pin.Model) -> None:
    for i in range(1, 7):
        np.testing.assert_allclose(
            urdf_model.inertias[i].toDynamicParameters(),
            arm.model.inertias[i].toDynamicParameters(),
            rtol=0,
            atol=TOL,
        )


def test_xml_joints_limits_and_efforts(arm: Arm, text: str) -> None:
    root = ET.fromstring(text)
    assert root.tag == "robot"
    assert root.get("name") == arm.description.name
    actuated = [j for j in root.iter("joint") if j.get("type") != "fixed"]
    assert len(actuated) == 6
    assert {link.get("name") for link in root.iter("link")} == {
        "base_link",
        *(f"link{i}" for i in range(1, 7)),
        EE_FRAME,
    }
    for element, joint in zip(actuated, arm.description.joints, strict=True):
        assert element.get("name") == joint.name
        assert element.find("axis").get("xyz") == "0 0 1"
        limit = element.find("limit")
        assert float(limit.get("effort")) == joint.torque_limit
        assert float(limit.get("velocity")) == joint.velocity_limit
        if joint.limited:
            assert element.get("type") == "revolute"
            assert float(limit.get("lower")) == joint.lower  # repr round-trips exactly
            assert float(limit.get("upper")) == joint.upper
        else:
            assert element.get("type") == "continuous"
            assert limit.get("lower") is None
            assert limit.get("upper") is None


def test_pinocchio_reads_the_limits(arm: Arm, urdf_model: pin.Model) -> None:
    desc = arm.description
    np.testing.assert_array_equal(urdf_model.effortLimit, desc.column("torque_limit"))
    np.testing.assert_array_equal(urdf_model.velocityLimit, desc.column("velocity_limit"))
    for joint, j in zip(urdf_model.joints[1:], desc.joints, strict=True):
        if j.limited:
            assert urdf_model.lowerPositionLimit[joint.idx_q] == j.lower
            assert urdf_model.upperPositionLimit[joint.idx_q] == j.upper


def test_header_comment(arm: Arm, text: str) -> None:
    from pickplace import __version__

    lines = text.splitlines()
    assert lines[0].startswith("<?xml")
    assert lines[1].startswith("<!--") and lines[1].endswith("-->")
    assert arm.description.source in lines[1]
    assert f"pickplace {__version__}" in lines[1]
    assert text.endswith("</robot>\n")


def test_rotation_to_rpy_round_trips() -> None:
    rng = np.random.default_rng(7)
    angles = [rng.uniform(-math.pi, math.pi, 3) for _ in range(200)]
    angles += [np.array([0.3, s * math.pi / 2, -1.1]) for s in (1, -1)]  # gimbal lock
    angles += [np.array([0.0, 0.0, math.pi]), np.zeros(3)]
    for rpy in angles:
        R = pin.rpy.rpyToMatrix(*rpy)
        back = pin.rpy.rpyToMatrix(*rotation_to_rpy(R))
        np.testing.assert_allclose(back, R, rtol=0, atol=1e-12)


def test_cli_prints_the_urdf(arm: Arm, text: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["urdf"]) == ExitCode.OK
    assert capsys.readouterr().out == text


def perturbed_description(arm: Arm, seed: int) -> RobotDescription:
    """The seed arm with generic twists, offsets, coms and full (off-diagonal) inertias."""
    rng = np.random.default_rng(seed)
    joints = []
    for j in arm.description.joints:
        A = rng.normal(size=(3, 3))
        inertia = A @ A.T * 0.01 + np.eye(3) * 1e-3  # [kg m^2] positive definite, full
        joints.append(
            dataclasses.replace(
                j,
                d=float(rng.uniform(-0.3, 0.3)),
                a=float(rng.uniform(-0.3, 0.3)),
                alpha=float(rng.uniform(-math.pi, math.pi)),
                com=rng.uniform(-0.2, 0.2, 3),
                inertia=inertia,
            )
        )
    return dataclasses.replace(arm.description, joints=tuple(joints), source="perturbed--x")


def test_generic_description_round_trips(arm: Arm) -> None:
    # build_model, not Arm: Arm's closed-form IK refuses a non-crane-like DH table
    desc = perturbed_description(arm, seed=3)
    text = to_urdf(desc)
    assert "perturbed- -x" in text.splitlines()[1]  # no "--" inside the XML comment
    dh, model = build_model(desc), pin.buildModelFromXML(text)
    dh_data, data = dh.createData(), model.createData()
    dh_ee, ee = dh.getFrameId(EE_FRAME), model.getFrameId(EE_FRAME)
    for q in random_configurations(arm, 50, seed=11):
        qu = to_urdf_q(model, q)
        pin.framesForwardKinematics(dh, dh_data, q)
        pin.framesForwardKinematics(model, data, qu)
        np.testing.assert_allclose(
            data.oMf[ee].homogeneous, dh_data.oMf[dh_ee].homogeneous, rtol=0, atol=TOL
        )
        M_dh, M = pin.crba(dh, dh_data, q), pin.crba(model, data, qu)
        np.testing.assert_allclose(np.triu(M), np.triu(M_dh), rtol=0, atol=TOL)
        G_dh = pin.computeGeneralizedGravity(dh, dh_data, q)
        G = pin.computeGeneralizedGravity(model, data, qu)
        np.testing.assert_allclose(G, G_dh, rtol=0, atol=TOL)


@pytest.mark.parametrize(("lower", "upper"), [(-1.0, math.inf), (-math.inf, 1.0)])
def test_one_sided_limit_is_refused(arm: Arm, lower: float, upper: float) -> None:
    joints = list(arm.description.joints)
    joints[0] = dataclasses.replace(joints[0], lower=lower, upper=upper)
    desc = dataclasses.replace(arm.description, joints=tuple(joints))
    with pytest.raises(DescriptionError, match="one-sided"):
        to_urdf(desc)
