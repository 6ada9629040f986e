"""Stability certificates of the sampled closed loop at rest (DESIGN §6–§7), plain numpy.

The discrete loop exactly as the Drake systems implement it (one event at k T_s, torque held
over [k T_s, (k+1) T_s)), linearized at rest on the reference (x_r = 0, known inputs dropped):

    u(k−1)  = F x̂a(k−1) + F_v v(k−1)                       (the torque applied last interval)
    x̂a⁻    = A_o x̂a(k−1) + B_o u(k−1)                       (observer prediction)
    x̂a(k)  = x̂a⁻ + L (C_m x(k) − C_a x̂a⁻)                  (correction on the encoder sample)
    v(k)    = v(k−1) + H x̂a(k−1) + H_v v(k−1)               (integral of the previous sample)
    u(k)    = F x̂a(k) + F_v v(k)
    x(k+1)  = A_p x(k) + B_p u(k)                             (ZOH plant at T_s)

State s(k) = [x(k); x̂a(k−1); v(k−1)], for the events k ≥ 1 (the observer's event at t = 0 is a
pure correction of its prior). A compensator is (F, F_v, H, H_v) with the observer
(A_o, B_o, C_a, L): the LQR servo has F = [−K_x, −G_d], F_v = −K_v, H = T_s C_i [I 0], H_v = 0.

Three figures:
  * ``closed_loop_spectral_radius_free``  — plant with the viscous dampings D (the moving arm);
  * ``closed_loop_spectral_radius_stuck`` — plant with D + DC/ε on motor and link side, the
    slope of the tanh-smoothed Coulomb friction at zero velocity (the arm at rest);
  * ``controller_spectral_radius`` — the compensator alone with its measurement held
    (C_m x = const): ρ of the map [x̂a; v](k−1) → [x̂a; v](k). An integral mode at exactly 1
    is expected; a figure > 1 means a stuck encoder makes the controller run away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .discretization import discretize


@dataclass(frozen=True)
class Compensator:
    """Observer + control law of the module docstring (all matrices numpy arrays)."""

    A_o: np.ndarray
    B_o: np.ndarray
    C_a: np.ndarray
    L: np.ndarray
    F: np.ndarray
    F_v: np.ndarray
    H: np.ndarray
    H_v: np.ndarray

    @property
    def num_augmented_states(self) -> int:
        return self.A_o.shape[0]

    @property
    def num_integrals(self) -> int:
        return self.F_v.shape[1]


def lqr_compensator(A_o, B_o, C_a, L, K_x, K_v, C_i, period: float, G_d=None) -> Compensator:
    """The LQR servo of §7 on the observer of §6 as a :class:`Compensator`."""
    K_x, K_v, C_i = (np.atleast_2d(np.asarray(a, float)) for a in (K_x, K_v, C_i))
    m, n = K_x.shape
    na = np.asarray(A_o).shape[0]
    nd = na - n
    F = np.hstack([-K_x, np.zeros((m, nd)) if G_d is None else -np.asarray(G_d, float)])
    p = C_i.shape[0]
    H = np.hstack([period * C_i, np.zeros((p, nd))])
    return Compensator(np.asarray(A_o, float), np.asarray(B_o, float), np.asarray(C_a, float),
                       np.asarray(L, float), F, -K_v, H, np.zeros((p, p)))


def compensator_matrices(c: Compensator, n: int):
    """(A_c, B_c, C_c, D_c) of the compensator as one discrete system from the measurement y(k)
    to u(k), on its state [x̂a(k−1); v(k−1)] (module docstring; n: the plant's state count)."""
    na, p = c.num_augmented_states, c.num_integrals
    IL = np.eye(na) - c.L @ c.C_a
    # x̂a(k) = (I − L C_a)(A_o x̂a⁻¹ + B_o u(k−1)) + L y(k), u(k−1) = F x̂a(k−1) + F_v v(k−1)
    Xa = np.hstack([IL @ (c.A_o + c.B_o @ c.F), IL @ c.B_o @ c.F_v])
    V = np.hstack([c.H, np.eye(p) + c.H_v])
    A_c = np.vstack([Xa, V])
    B_c = np.vstack([c.L, np.zeros((p, c.L.shape[1]))])
    F = np.hstack([c.F, c.F_v])                       # u(k) = F [x̂a(k); v(k)]
    return A_c, B_c, F @ A_c, F @ B_c


def closed_loop_matrix(A_p, B_p, c: Compensator) -> np.ndarray:
    """Transition of s(k) = [x(k); x̂a(k−1); v(k−1)] (module docstring)."""
    A_p, B_p = np.asarray(A_p, float), np.asarray(B_p, float)
    n = A_p.shape[0]
    A_c, B_c, C_c, D_c = compensator_matrices(c, n)
    C_m = c.C_a[:, :n]  # the measured plant states (the disturbance columns of C_a are zero)
    return np.block([[A_p + B_p @ D_c @ C_m, B_p @ C_c], [B_c @ C_m, A_c]])


def controller_matrix(c: Compensator, n: int) -> np.ndarray:
    """Transition of [x̂a(k−1); v(k−1)] with the measurement held (the x columns dropped)."""
    return compensator_matrices(c, n)[0]


def spectral_radius(M) -> float:
    """max |eig(M)|; inf for a matrix with non-finite entries (an absurd design)."""
    M = np.asarray(M, float)
    if not np.all(np.isfinite(M)):
        return float("inf")
    try:
        return float(np.max(np.abs(np.linalg.eigvals(M))))
    except np.linalg.LinAlgError:
        return float("inf")


def stuck_parameters(params):
    """The parameters with the Coulomb friction's slope DC/ε added to the viscous dampings."""
    if not params.friction:
        return params
    eps = params.coulomb_velocity
    return params.replace(Dm=tuple(params.vector("Dm") + params.vector("DmC") / eps),
                          Dr=tuple(params.vector("Dr") + params.vector("DrC") / eps))


def plant_pair(linear_model, period: float):
    """ZOH (A_p, B_p) of a §3 linear model at T_s."""
    return discretize(linear_model.A, linear_model.B, period)


def certificates(plants: dict, compensators, n: int) -> dict:
    """Spectral radii of every (plant, compensator) pair and of every compensator alone.

    ``plants``: {"free": (A_p, B_p), "stuck": (A_p, B_p)}; ``compensators``: the variants the
    controller switches between (e.g. moving / at rest); each figure is the worst over them.
    """
    out = {}
    for name, (A_p, B_p) in plants.items():
        out[f"closed_loop_spectral_radius_{name}"] = max(
            spectral_radius(closed_loop_matrix(A_p, B_p, c)) for c in compensators)
    out["controller_spectral_radius"] = max(spectral_radius(controller_matrix(c, n)) for c in compensators)
    return out
