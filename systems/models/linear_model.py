"""Linear model of the flexible-joint arm at rest (DESIGN §3).

State order used everywhere in this package (link side, n_j joints)::

    x = [φ_1..φ_nj, q_1..q_nj, φ'_1..φ'_nj, q'_1..q'_nj]      (n = 4 n_j)

input u = τ (link-side motor torques, m = n_j), output y = q (link angles).
Linearized at rest at a configuration q* with viscous terms only (Coulomb friction,
Coriolis terms and gravity dropped: the arm is horizontal by default)::

    J_m φ'' = τ − D_m φ' − K (φ − q) − D_n (φ' − q')
    M(q*) q'' = −D_r q' + K (φ − q) + D_n (φ' − q') (+ d)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..plant.parameters import ArmParameters, mass_matrix_table1


@dataclass(frozen=True)
class LinearModel:
    """Continuous linear model ẋ = A x + B u, y = C x, plus the disturbance input map E."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    E: np.ndarray  # link-side disturbance torque d enters as ẋ += E d

    @property
    def num_states(self) -> int:
        return self.A.shape[0]

    @property
    def num_inputs(self) -> int:
        return self.B.shape[1]


def state_names(num_joints: int) -> list[str]:
    r = range(1, num_joints + 1)
    return ([f"phi{i}" for i in r] + [f"q{i}" for i in r]
            + [f"dphi{i}" for i in r] + [f"dq{i}" for i in r])


def linear_model_from_mass_matrix(params: ArmParameters, M0: np.ndarray) -> LinearModel:
    """The §3 matrices (A_c, B_c, C_c) for a given link mass matrix M(q*)."""
    nj = params.num_joints
    M0 = np.asarray(M0, dtype=float).reshape(nj, nj)
    Jinv = np.diag(1.0 / params.Jm)
    if not np.all(np.isfinite(M0)) or np.linalg.cond(M0) > 1e12:
        raise UserInputError(f"the link mass matrix M(q*) = {np.array2string(M0, precision=4, max_line_width=10**6).replace(chr(10), '')} is singular or "
                             "ill-conditioned (cond > 1e12): check the inertia parameters")
    Minv = np.linalg.inv(M0)
    K, Dm, Dr, Dn = (np.diag(params.vector(f)) for f in ("k", "Dm", "Dr", "dn"))
    Z, I = np.zeros((nj, nj)), np.eye(nj)
    A = np.block([
        [Z, Z, I, Z],
        [Z, Z, Z, I],
        [-Jinv @ K, Jinv @ K, -Jinv @ (Dm + Dn), Jinv @ Dn],
        [Minv @ K, -Minv @ K, Minv @ Dn, -Minv @ (Dr + Dn)],
    ])
    B = np.vstack([Z, Z, Jinv, Z])
    C = np.hstack([Z, I, Z, Z])
    E = np.vstack([Z, Z, Z, Minv])
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        values = ", ".join(f"{f} = {list(map(float, params.vector(f)))}" for f in ("k", "Dm", "Dr", "dn"))
        raise UserInputError(f"the §3 model overflows double precision (k / J_m or a damping / J_m is not finite: "
                             f"{values}, J_m = {list(map(float, params.Jm))}); give values of physical size")
    return LinearModel(A, B, C, E)


def with_gravity_stiffness(model: LinearModel, M0: np.ndarray, dG: np.ndarray) -> LinearModel:
    """``model`` (the §3 model at q*, M(q*) = ``M0``) with the gravity stiffness ∂G/∂q(q*) = ``dG``
    on its link rows, M q'' = … − ∂G/∂q (q − q*): the linearisation about the wound-spring
    equilibrium at q* (DESIGN §10; gravity compensated at the reference, the error's gravity not)."""
    nj = model.B.shape[1]
    A = model.A.copy()
    A[3 * nj:, nj:2 * nj] -= np.linalg.solve(np.asarray(M0, float), np.asarray(dG, float))
    return LinearModel(A, model.B, model.C, model.E)


def analytic_linear_model(params: ArmParameters, q2_star: float = 0.0) -> LinearModel:
    """§3 model of the two-link arm at q2 = q2* from the closed-form M(q) of §1."""
    return linear_model_from_mass_matrix(params, mass_matrix_table1(params, q2_star))


def link_mass_matrix(params: ArmParameters, q_star=None) -> np.ndarray:
    """M(q*) of the links: §1's closed form for the generated two-link arm, Drake's plant for any
    other count or an arm from its URDF (``params.rigid_urdf``)."""
    nj = params.num_joints
    q_star = np.zeros(nj) if q_star is None else np.broadcast_to(np.asarray(q_star, float), (nj,))
    if nj == 2 and not params.rigid_urdf:
        return mass_matrix_table1(params, float(q_star[1]))
    from ..plant.arm_plant import add_arm_plant

    plant, idx = add_arm_plant(None, params)
    context = plant.CreateDefaultContext()
    positions = np.zeros(plant.num_positions())
    positions[idx.motor_positions] = q_star
    plant.SetPositions(context, positions)
    return plant.CalcMassMatrix(context)[np.ix_(idx.spring_positions, idx.spring_positions)]


def linear_model(params: ArmParameters, q_star=None) -> LinearModel:
    """The §3 model at rest at link angles q* (only the relative angles matter without gravity)."""
    return linear_model_from_mass_matrix(params, link_mass_matrix(params, q_star))


def drake_linear_model(params: ArmParameters, q_star=None) -> LinearModel:
    """The §3 model computed by Drake: ``Linearize`` of the MultibodyPlant at rest at q*.

    The plant carries the springs and the joint dampings (D_m, d_n); link viscous friction D_r
    and the disturbance act through the applied-generalized-force port (see
    ``friction_disturbance``), so the model is Linearize's (A, B_τ) plus B_Q G (−D_r) for the
    link-velocity feedback and B_Q G for d, where B_Q is Linearize's input matrix of that port.
    The result is expressed in the link-side coordinates x = T [q_drake; v_drake].
    """
    from pydrake.systems.primitives import Linearize

    from ..plant.arm_plant import add_arm_plant

    plant, idx = add_arm_plant(None, params.replace(gravity=False))
    nj = params.num_joints
    q_star = np.zeros(nj) if q_star is None else np.broadcast_to(np.asarray(q_star, float), (nj,))
    x_star = np.concatenate([q_star, q_star, np.zeros(2 * nj)])
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, idx.drake_state(x_star))
    tau_port = plant.get_actuation_input_port()
    force_port = plant.get_applied_generalized_force_input_port()
    tau_port.FixValue(context, np.zeros(nj))
    force_port.FixValue(context, np.zeros(plant.num_velocities()))
    lin_tau = Linearize(plant, context, input_port_index=tau_port.get_index(),
                        output_port_index=plant.get_state_output_port().get_index())
    lin_force = Linearize(plant, context, input_port_index=force_port.get_index(),
                          output_port_index=plant.get_state_output_port().get_index())
    T = idx.link_side_map()
    Tinv = np.linalg.inv(T)
    G = idx.link_force_map()[:, nj:]          # link-side force f_q → generalized force
    B_link = T @ lin_force.B() @ G            # ẋ from a link-side force
    A = T @ lin_tau.A() @ Tinv
    A = A + B_link @ np.hstack([np.zeros((nj, 3 * nj)), -np.diag(params.vector("Dr"))])
    B = T @ lin_tau.B()
    C = np.hstack([np.zeros((nj, nj)), np.eye(nj), np.zeros((nj, 2 * nj))])
    return LinearModel(A, B, C, B_link)
