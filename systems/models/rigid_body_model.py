"""The controllers' rigid-body models of an arm, from a MultibodyPlant of its rigid URDF (DESIGN §10).

``RigidBodyModel(arm)`` parses ``arm.rigid_urdf`` (the converted arm's rigid form: base welded,
other joints locked, see ``urdf_arm``) into a continuous MultibodyPlant whose n generalized
coordinates are the controlled joints' link angles q (in ``arm.joints`` order), and computes,
in the project's sign convention M(q) q'' + C(q, q') q' + G(q) = τ_link (§1):

- ``mass_matrix(q)`` M(q) (Drake ``CalcMassMatrix``),
- ``bias(q, qd)`` C(q, q') q' (Drake ``CalcBiasTerm``),
- ``gravity(q)`` G(q) = −τ_g(q), Drake's ``CalcGravityGeneralizedForces`` with its sign flipped
  (Drake's τ_g is on the right-hand side: M v̇ + C v = τ_g + τ),
- ``gravity_stiffness(q)`` ∂G/∂q (central differences),
- ``linear_model(params, q_star)`` the §3 model with M(q*) (``linear_model_from_mass_matrix``),
  optionally with the gravity stiffness −M⁻¹ ∂G/∂q on the link rows,
- ``equilibrium(q0, k)`` the wound-spring rest state K(φ0 − q0) = G(q0) and its holding torque.

Gravity: along world −z at 9.81 m/s² (Drake's default), ``gravity_vector`` overrides it,
``gravity=False`` removes it. ``mass_scale`` / ``inertia_scale`` (a scalar or one per
controlled joint) scale the mass and the rotational inertia about the centre of mass of each
controlled joint's child link (its centre of mass is kept) in the plant's parameters: the
model-mismatch draws. Links welded to a child link are not scaled.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia

from ..errors import UserInputError
from .linear_model import LinearModel, linear_model_from_mass_matrix, with_gravity_stiffness
from ..plant.parameters import ArmParameters

GRAVITY = 9.81
#: step of the central differences of ∂G/∂q [rad]: truncation ~h²·G''' and rounding ~1e-16·G/h
#: are then both ~1e-11 relative.
GRAVITY_DIFFERENCE_STEP = 1e-5


def central_gravity_stiffness(gravity, q) -> np.ndarray:
    """∂G/∂q at q [N m/rad] of the function ``gravity`` (q ↦ G(q)), by central differences with
    step ``GRAVITY_DIFFERENCE_STEP``."""
    q = np.asarray(q, dtype=float).ravel()
    h = GRAVITY_DIFFERENCE_STEP
    cols = []
    for j in range(q.size):
        e = np.zeros_like(q)
        e[j] = h
        cols.append((np.asarray(gravity(q + e)) - np.asarray(gravity(q - e))) / (2 * h))
    return np.column_stack(cols)


def _scale_vector(value, nj: int, key: str) -> np.ndarray:
    v = np.atleast_1d(np.asarray(1.0 if value is None else value, dtype=float)).ravel()
    v = np.full(nj, v[0]) if v.size == 1 else v
    if v.size != nj:
        raise UserInputError(f"{key} has {v.size} values; the arm has {nj} controlled joints: give {nj} or a scalar")
    if not np.all(v > 0) or not np.all(np.isfinite(v)):
        raise UserInputError(f"{key} = {v.tolist()}: every value must be finite and > 0")
    return v


class RigidBodyModel:
    """M(q), C(q, q')q', G(q), the §3 model and the gravity equilibrium of a converted arm."""

    def __init__(self, arm, *, gravity: bool | None = None, gravity_vector: Sequence[float] | None = None,
                 mass_scale=None, inertia_scale=None):
        """``arm``: a ``urdf_arm.FlexibleArm``. ``gravity``: None follows ``arm.params.gravity``."""
        self.arm = arm
        self.joints = tuple(arm.joints)
        nj = len(self.joints)
        plant = MultibodyPlant(time_step=0.0)
        Parser(plant).AddModelsFromString(arm.rigid_urdf, "urdf")
        on = arm.params.gravity if gravity is None else bool(gravity)
        g = np.array([0.0, 0.0, -GRAVITY]) if gravity_vector is None else np.asarray(gravity_vector, float).ravel()
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise UserInputError(f"plant.gravity_vector = {g.tolist()}: must be 3 finite numbers [m/s²] (world frame)")
        plant.mutable_gravity_field().set_gravity_vector(g if on else np.zeros(3))
        plant.Finalize()
        if plant.num_positions() != nj or plant.num_velocities() != nj:
            raise UserInputError(f"the rigid arm has {plant.num_positions()} positions for {nj} controlled joints; "
                                 f"every other joint must be welded")
        self.plant = plant
        self.gravity_vector = g if on else np.zeros(3)
        joint_objects = [plant.GetJointByName(name) for name in self.joints]
        # P maps Drake's position vector to q in arm order: q = P q_drake.
        self._order = np.array([j.position_start() for j in joint_objects])
        self._context = plant.CreateDefaultContext()
        self.mass_scale = _scale_vector(mass_scale, nj, "model.mass_scale")
        self.inertia_scale = _scale_vector(inertia_scale, nj, "model.inertia_scale")
        for link, sm, si in zip(arm.links, self.mass_scale, self.inertia_scale):
            if sm == 1.0 and si == 1.0:
                continue
            body = plant.GetBodyByName(link)
            M_BBo = body.CalcSpatialInertiaInBodyFrame(self._context)
            m, p = M_BBo.get_mass(), M_BBo.get_com()
            I_Bcm = M_BBo.Shift(p).CalcRotationalInertia()
            scaled = SpatialInertia.MakeFromCentralInertia(m * sm, p, I_Bcm * si)
            body.SetSpatialInertiaInBodyFrame(self._context, scaled)

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def _set(self, q, qd=None):
        nj = self.num_joints
        q = np.asarray(q, dtype=float).reshape(nj)
        positions = np.empty(nj)
        positions[self._order] = q
        self.plant.SetPositions(self._context, positions)
        velocities = np.zeros(nj)
        if qd is not None:
            velocities[self._order] = np.asarray(qd, dtype=float).reshape(nj)
        self.plant.SetVelocities(self._context, velocities)

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) [kg m²], rows and columns in ``arm.joints`` order."""
        self._set(q)
        M = self.plant.CalcMassMatrix(self._context)
        return M[np.ix_(self._order, self._order)]

    def bias(self, q, qd) -> np.ndarray:
        """C(q, q') q' [N m] (Coriolis and centrifugal terms, left-hand side of §1)."""
        self._set(q, qd)
        return self.plant.CalcBiasTerm(self._context)[self._order]

    def gravity(self, q) -> np.ndarray:
        """G(q) [N m], left-hand side of §1: the torque the joints must supply to hold the arm at q."""
        self._set(q)
        return -self.plant.CalcGravityGeneralizedForces(self._context)[self._order]

    def gravity_stiffness(self, q) -> np.ndarray:
        """∂G/∂q at q [N m/rad], by central differences (``central_gravity_stiffness``)."""
        return central_gravity_stiffness(self.gravity, np.asarray(q, dtype=float).reshape(self.num_joints))

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """M(q) q'' + C(q, q') q' + G(q) [N m]: the rigid-body torque along a motion."""
        return self.mass_matrix(q) @ np.asarray(qdd, dtype=float) + self.bias(q, qd) + self.gravity(q)

    def linear_model(self, params: ArmParameters | None = None, q_star=None,
                     gravity_stiffness: bool = False) -> LinearModel:
        """The §3 model at rest at q* (default 0) with M(q*) from the URDF.

        ``params``: the per-joint values (default ``arm.params``). With ``gravity_stiffness``
        the link rows also carry −M⁻¹ ∂G/∂q (q − q*), the linearisation about the wound-spring
        equilibrium at q*; without it gravity is dropped as in §3.
        """
        params = self.arm.params if params is None else params
        nj = self.num_joints
        if params.num_joints != nj:
            raise UserInputError(f"the parameters describe {params.num_joints} joints; the arm has {nj}")
        q_star = np.zeros(nj) if q_star is None else np.broadcast_to(np.asarray(q_star, float), (nj,)).copy()
        M0 = self.mass_matrix(q_star)
        model = linear_model_from_mass_matrix(params, M0)
        if not gravity_stiffness:
            return model
        return with_gravity_stiffness(model, M0, self.gravity_stiffness(q_star))

    def equilibrium(self, q0, k=None) -> tuple[np.ndarray, np.ndarray]:
        """(φ0, τ_hold) at rest at link angles q0: K(φ0 − q0) = G(q0), τ_hold = G(q0) (§10).

        ``k``: spring stiffnesses [N m/rad] (default ``arm.params.k``). The motor equation at
        rest gives τ = K(φ0 − q0) = G(q0): the holding torque is the first command.
        """
        nj = self.num_joints
        k = np.asarray(self.arm.params.k if k is None else k, dtype=float).ravel()
        k = np.full(nj, k[0]) if k.size == 1 else k
        if k.size != nj or not np.all(k > 0):
            raise UserInputError(f"plant.k = {k.tolist()}: needs {nj} values, every one > 0 [N m/rad]")
        q0 = np.broadcast_to(np.asarray(q0, dtype=float), (nj,)).copy()
        G = self.gravity(q0)
        return q0 + G / k, G


def rest_state(phi0, q0) -> np.ndarray:
    """The link-side state x = [φ, q, φ', q'] at rest (see ``linear_model``)."""
    phi0, q0 = np.asarray(phi0, float).ravel(), np.asarray(q0, float).ravel()
    return np.concatenate([phi0, q0, np.zeros(phi0.size), np.zeros(q0.size)])

