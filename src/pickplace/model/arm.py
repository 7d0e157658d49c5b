"""The arm's rigid-body model: Pinocchio built from the description's DH table.

Joint i of Pinocchio is the revolute RZ joint of DH joint i: its frame is DH frame i-1 turned
by q_i, and link i hangs on it at the fixed DH placement Tz(d_i) Tx(a_i) Rx(alpha_i). The end
effector is DH frame 6. Conventions: q, qd, qdd, tau are (6,) float arrays [rad, rad/s, rad/s^2,
N m]; poses are (4, 4) homogeneous matrices in the base frame (z up, table top at z = 0).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pickplace.model.description import RobotDescription
from pickplace.model.ik import CraneIK

EE_FRAME = "ee"


def dh_placement(d: float, a: float, alpha: float) -> pin.SE3:
    """The fixed part of a standard DH transform, Tz(d) Tx(a) Rx(alpha)."""
    c, s = np.cos(alpha), np.sin(alpha)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return pin.SE3(rotation, np.array([a, 0.0, d]))


def build_model(description: RobotDescription) -> pin.Model:
    """A Pinocchio model of the arm: six RZ joints from the DH table, links, an `ee` frame."""
    model = pin.Model()
    model.name = description.name
    parent = 0  # the universe joint
    placement = pin.SE3.Identity()  # joint 1 turns about the base z axis
    for joint in description.joints:
        joint_id = model.addJoint(
            parent,
            pin.JointModelRZ(),
            placement,
            joint.name,
            np.array([joint.torque_limit]),  # effort limit
            np.array([joint.velocity_limit]),
            np.array([joint.lower]),
            np.array([joint.upper]),
        )
        link_frame = dh_placement(joint.d, joint.a, joint.alpha)
        # com and inertia are given in DH frame i, which sits at link_frame in joint i's frame
        link_inertia = pin.Inertia(joint.mass, np.array(joint.com), np.array(joint.inertia))
        model.appendBodyToJoint(joint_id, link_inertia, link_frame)
        parent, placement = joint_id, link_frame
    model.addFrame(pin.Frame(EE_FRAME, parent, 0, placement, pin.FrameType.OP_FRAME))
    return model


class Arm:
    """Kinematics, dynamics and inverse kinematics of one arm (with an optional payload).

    Each Arm owns its Pinocchio model and workspace data, so a plant and a controller built
    from different descriptions (or payloads) never share state. Not thread-safe.
    """

    def __init__(self, description: RobotDescription) -> None:
        self.description = description
        self.model = build_model(description)
        self.data = self.model.createData()
        self._ee_id = self.model.getFrameId(EE_FRAME)
        self._last_joint = self.model.njoints - 1
        self._last_inertia = self.model.inertias[self._last_joint].copy()
        self._ee_in_last = self.model.frames[self._ee_id].placement.translation.copy()
        self._payload_mass = 0.0  # [kg]
        self._ik = CraneIK(description)

    # -- payload ---------------------------------------------------------------------------

    @property
    def payload_mass(self) -> float:
        """[kg] point mass currently carried at the end effector."""
        return self._payload_mass

    def set_payload(self, mass: float) -> None:
        """Carry a point mass [kg] at the end effector (0 to drop it); only link 6 changes."""
        if not (np.isfinite(mass) and mass >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass}")
        if mass == 0.0:  # restore bit for bit: adding a zero mass can round the com by an ulp
            self.model.inertias[self._last_joint] = self._last_inertia.copy()
        else:
            point = pin.Inertia(float(mass), self._ee_in_last, np.zeros((3, 3)))
            self.model.inertias[self._last_joint] = self._last_inertia + point
        self._payload_mass = float(mass)

    # -- kinematics ------------------------------------------------------------------------

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) pose of the end effector in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._ee_id].homogeneous

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """[m] (3,) end-effector position in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._ee_id].translation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 6) end-effector Jacobian: rows [v; omega] of the ee origin, in base-frame axes.

        `J @ qd` stacks the linear velocity [m/s] of the end-effector origin and the angular
        velocity [rad/s], both expressed in the base frame (Pinocchio LOCAL_WORLD_ALIGNED).
        """
        return pin.computeFrameJacobian(
            self.model, self.data, q, self._ee_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )

    # -- dynamics --------------------------------------------------------------------------

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """[kg m^2] (6, 6) joint-space inertia matrix M(q), symmetric."""
        upper = pin.crba(self.model, self.data, q)
        return np.triu(upper) + np.triu(upper, 1).T

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """[N m] (6,) gravity torques G(q) (gravity -9.81 m/s^2 along base z)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """[N m] (6,) Coriolis and centrifugal torques, the vector C(q, qd) qd."""
        return pin.nonLinearEffects(self.model, self.data, q, qd) - self.gravity(q)

    def nonlinear_effects(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """[N m] (6,) C(q, qd) qd + G(q) in one pass (what the controller needs)."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """[N m] (6,) torques that produce `qdd` at (q, qd): M qdd + C qd + G (RNEA)."""
        return pin.rnea(self.model, self.data, q, qd, qdd).copy()

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """[rad/s^2] (6,) accelerations under torques `tau` at (q, qd) (ABA)."""
        return pin.aba(self.model, self.data, q, qd, tau).copy()

    def energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """[J] kinetic plus potential energy (potential zero at base height)."""
        kinetic = pin.computeKineticEnergy(self.model, self.data, q, qd)
        return float(kinetic + pin.computePotentialEnergy(self.model, self.data, q))

    # -- inverse kinematics ----------------------------------------------------------------

    def ik(self, T: np.ndarray) -> list[np.ndarray]:
        """Every configuration within the joint limits whose end-effector pose is `T`.

        Unlimited joints come back in [-pi, pi). An empty list means unreachable; raises
        `UnreachableError` only for input that is not a pose (non-finite, not a rotation).
        """
        return self._ik.solve(T)

    def ik_nearest(self, T: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """The solution of `ik(T)` closest to `q_ref`, unlimited joints turned the shorter way.

        Raises `UnreachableError` whose reason says why when there is none.
        """
        return self._ik.nearest(T, q_ref)
