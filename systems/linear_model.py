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

from .parameters import ArmParameters, mass_matrix_table1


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
    return LinearModel(A, B, C, E)


def analytic_linear_model(params: ArmParameters, q2_star: float = 0.0) -> LinearModel:
    """§3 model of the two-link arm at q2 = q2* from the closed-form M(q) of §1."""
    return linear_model_from_mass_matrix(params, mass_matrix_table1(params, q2_star))
