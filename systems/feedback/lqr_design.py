"""Discrete LQR servo design with integral action (DESIGN §7), plain numpy/scipy.

Error e_x = x̂ − x_r, integral state v(k+1) = v(k) + T_s C_i e_x(k) (C_i: the integrated
outputs, default the link angles C), control u_fb = −K_x e_x − K_v v. Design model::

    [e_x; v](k+1) = [[A_s, 0], [T_s C_i, I]] [e_x; v](k) + [B_s; 0] u_fb(k)

K = [K_x, K_v] = (R + Bᵀ P B)⁻¹ Bᵀ P A with P from ``scipy.linalg.solve_discrete_are``.

Table 2 weights. Q = diag(1e4, 1e4, 1e4, 1, 1, 1, 1, 5e8, 5e7) has 9 entries for the 10 states
[φ1 φ2 q1 q2 φ1' φ2' q1' q2' v1 v2]. Mapping used here (the natural reading: the print lost one
1e4): every angle 1e4, every rate 1, integrals 5e8 (joint 1) and 5e7 (joint 2); R = 1e2 I.
For other joint counts: 1e4 per angle, 1 per rate, integrals 5e8 then 5e7 for each further
integrated output, R = 1e2 I. (Reading the print the other way — three angle weights 1e4 and
five rate weights 1 — moves the closed-loop poles by 2.9e-5; see tests/test_lqr_design.py.)

Stiffness rule (any number of joints, §7.1): every error is weighed as the torque of joint i's
gear spring for it, with R = I: an angle error e as k_i e, a rate error e' as k_i τ_r e', the
integral v as k_i v / τ_v (τ_r = 10 ms, τ_v = 1/√2000 s ≈ 22 ms). For the Table 1 arm this is
the settling set's joint-1 weights on both joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import UserInputError
from ..models.design_cache import memoize
from ..models.linear_model import LinearModel
from ..estimation.observer_design import (DISTURBANCE_MODELS, PBH_TOLERANCE, _choice, _fmt, check_period, zoh)


def table2_lqr_weights(num_joints: int = 2, num_integrals: int | None = None):
    """Diagonals (Q, R) of Table 2 with the mapping of the module docstring (§7)."""
    p = num_joints if num_integrals is None else int(num_integrals)
    q = [1e4] * (2 * num_joints) + [1.0] * (2 * num_joints) + ([5e8] + [5e7] * (p - 1))[:p]
    return np.asarray(q), np.full(num_joints, 1e2)


#: the stiffness rule's rate time τ_r [s]: a rate error e' weighs as the torque k τ_r e'
STIFFNESS_RATE_TIME = 0.01
#: the stiffness rule's integral weight per k² [1/s²] (1/τ_v², τ_v ≈ 22 ms): 2e3 k_1² = the
#: settling set's joint-1 integral weight 2e11 for Table 1's k_1 = 1e4 N m/rad
STIFFNESS_INTEGRAL = 2e3


def stiffness_lqr_weights(stiffness, num_integrals: int | None = None):
    """Diagonals (Q, R) of the stiffness rule (module docstring, §7.1) for the gear stiffnesses
    k_i [N m/rad]: Q = [k², k², (τ_r k)², (τ_r k)², 2e3 k²] on [φ, q, φ', q', v], R = I."""
    k = np.asarray(stiffness, float).ravel()
    if k.size == 0 or not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise UserInputError(f"feedback.weights = \"stiffness\" needs a positive stiffness per joint, got {k.tolist()}")
    p = k.size if num_integrals is None else int(num_integrals)
    if p != k.size:
        raise UserInputError(f"feedback.weights = \"stiffness\" integrates one output per joint ({k.size}), not {p}")
    angle, rate = k ** 2, (STIFFNESS_RATE_TIME * k) ** 2
    return np.concatenate([angle, angle, rate, rate, STIFFNESS_INTEGRAL * k ** 2]), np.ones(k.size)


def _weight(W, size: int, what: str, definite: bool) -> np.ndarray:
    try:
        W = np.asarray(W, dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{what} must be a list (diagonal) or a square matrix of numbers") from None
    if W.ndim == 1:
        if W.size != size:
            raise UserInputError(f"{what} has {W.size} values; it must be {size} values (a diagonal) "
                                 f"or a {size}×{size} matrix")
        W = np.diag(W)
    if W.ndim != 2 or W.shape != (size, size):
        raise UserInputError(f"{what} has shape {W.shape}; it must be {size} values (a diagonal) "
                             f"or a {size}×{size} matrix")
    if not np.all(np.isfinite(W)):
        raise UserInputError(f"{what}: every entry must be finite")
    scale = max(1.0, np.abs(W).max())
    if np.abs(W - W.T).max() > 1e-12 * scale:
        raise UserInputError(f"{what} must be symmetric")
    W = 0.5 * (W + W.T)
    lo = np.linalg.eigvalsh(W).min()
    if definite and not lo > 0:
        raise UserInputError(f"{what} must be positive definite (smallest eigenvalue {lo:.3g})")
    if not definite and lo < -1e-12 * scale:
        raise UserInputError(f"{what} must be positive semidefinite (smallest eigenvalue {lo:.3g})")
    return W


def servo_augmented_model(A_s, B_s, C_i, period: float):
    """([[A_s, 0], [T_s C_i, I]], [B_s; 0]) of §7."""
    A_s, B_s, C_i = (np.asarray(a, float) for a in (A_s, B_s, C_i))
    n, m, p = A_s.shape[0], B_s.shape[1], C_i.shape[0]
    A = np.block([[A_s, np.zeros((n, p))], [period * C_i, np.eye(p)]])
    B = np.vstack([B_s, np.zeros((p, m))])
    return A, B


def unstabilizable_modes(A, B, tol: float = PBH_TOLERANCE) -> np.ndarray:
    """Eigenvalues |λ| ≥ 1 of A with σ_min([λI − A, B]) ≤ tol·‖[A, B]‖ (discrete PBH)."""
    n = A.shape[0]
    scale = np.linalg.norm(np.hstack([A, B]), 2)
    bad = [lam for lam in np.linalg.eigvals(A) if abs(lam) >= 1 - 1e-9 and
           np.linalg.svd(np.hstack([lam * np.eye(n) - A, B]), compute_uv=False)[-1] <= tol * scale]
    return np.asarray(bad)


def lqr_servo_gain(A_s, B_s, C_i, period: float, Q=None, R=None):
    """Servo LQR on the §7 augmented model → (K (m × (n+p)), closed-loop poles).

    Q: (n+p) diagonal list or matrix, symmetric PSD; R: m list or matrix, symmetric PD;
    defaults from :func:`table2_lqr_weights`. K = [K_x, K_v].
    """
    period = check_period(period, "timing.Ts")
    A, B = servo_augmented_model(A_s, B_s, C_i, period)
    n_aug, m = B.shape
    p = n_aug - np.asarray(A_s).shape[0]
    Qd, Rd = table2_lqr_weights(m, p)  # Table 2 mapping with n_j = m joints
    Q = Qd if Q is None else Q
    R = Rd if R is None else R
    Q = _weight(Q, n_aug, "feedback.Q", definite=False)
    R = _weight(R, m, "feedback.R", definite=True)
    bad = unstabilizable_modes(A, B)
    if bad.size:
        raise UserInputError(f"lqr: the servo model ([A_s,0;T_s C,I], [B_s;0]) is not stabilizable "
                             f"(mode(s) at z = {_fmt(bad)}); integrate fewer or other outputs")
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UserInputError(f"lqr: the Riccati equation has no stabilizing solution ({exc}); "
                             "Q must make every unstable mode detectable") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    poles = np.linalg.eigvals(A - B @ K)
    if not np.all(np.abs(poles) < 1):
        raise UserInputError(f"lqr: the design is not stabilizing (max |pole| = {np.abs(poles).max():.6g}); "
                             "Q must make every marginal/unstable mode detectable")
    return K, poles


def per_joint_mix(held_weight, moving_weight, held, per_joint: int = 1) -> np.ndarray:
    """P_h W_held P_h + P_m W_moving P_m: a partly held design's weight or gain (§7.3), the held
    joints' entries from ``held_weight``, the others' from ``moving_weight``, no coupling between
    the two sets. Each W a diagonal (vector) or a matrix over ``per_joint`` blocks of the joints
    (the LQR state [φ, q, φ', q', ∫q]: 5; a gain per joint: 1); P_h selects the ``held`` joints' rows
    in every block, P_m = I − P_h. Symmetric positive (semi)definite when both are."""
    P_h = np.diag(np.tile(np.asarray(held, dtype=bool), per_joint).astype(float))
    P_m = np.eye(len(P_h)) - P_h
    W_h, W_m = (np.diag(w) if w.ndim == 1 else w for w in (np.asarray(held_weight, float),
                                                           np.asarray(moving_weight, float)))
    return P_h @ W_h @ P_h + P_m @ W_m @ P_m


def disturbance_compensation_matrix(disturbance: str, num_joints: int) -> np.ndarray:
    """G_d with the static compensation τ = −G_d d̂ (§7).

    ``"link"``: τ = −d̂ (a link-side torque is passed on by the spring at steady state, so this
    cancels it statically, not during transients); ``"motor"``: τ = −d̂ (same channel as τ,
    exact cancellation); ``"both"`` (d = [d_link; d_motor]): τ = −(d̂_link + d̂_motor).
    """
    _choice(disturbance, DISTURBANCE_MODELS, "lqr.disturbance_compensation")
    I = np.eye(num_joints)
    return np.hstack([I, I]) if disturbance == "both" else I


@dataclass(frozen=True)
class LqrServoDesign:
    """Precomputed servo gains (§7)."""

    K_x: np.ndarray        # (m × n)
    K_v: np.ndarray        # (m × p)
    C_i: np.ndarray        # (p × n) integrated outputs
    closed_loop_poles: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    period: float

    @property
    def K(self) -> np.ndarray:
        return np.hstack([self.K_x, self.K_v])


@memoize
def design_lqr_servo(model: LinearModel, period: float = 2e-3, Q=None, R=None,
                     integral_output=None) -> LqrServoDesign:
    """ZOH-discretize ``model`` at T_s and design the servo (§7).

    integral_output: C_i (p × n) or None for the link angles ``model.C``.
    """
    period = check_period(period, "timing.Ts")
    C_i = model.C if integral_output is None else np.atleast_2d(np.asarray(integral_output, float))
    if C_i.shape[1] != model.num_states:
        raise UserInputError(f"lqr.integral_output has {C_i.shape[1]} columns; the plant has "
                             f"{model.num_states} states")
    A_s, B_s = zoh(model.A, model.B, period)
    p = C_i.shape[0]
    Qd, Rd = table2_lqr_weights(model.num_inputs, p)
    Q = Qd if Q is None else Q
    R = Rd if R is None else R
    K, poles = lqr_servo_gain(A_s, B_s, C_i, period, Q, R)
    n = model.num_states
    return LqrServoDesign(K_x=K[:, :n], K_v=K[:, n:], C_i=C_i, closed_loop_poles=poles,
                          Q=_weight(Q, n + p, "feedback.Q", False), R=_weight(R, model.num_inputs, "feedback.R", True),
                          period=period)
