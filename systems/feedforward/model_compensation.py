"""Known model torques along the reference, for the multirate feedforward (DESIGN §7/§8 levers).

The full plant of §1 differs from the linear model of §3 by torques that, along the desired
motion, are known functions of time. Writing the plant as the linear model plus inputs,

    ẋ = A x + B (τ + f_φ) + E (f_q + d),
    f_φ = −F_m(φ')                                        (motor Coulomb friction)
    f_q = −F_r(q') − (M(q) − M(q*)) q'' − C(q, q') q' − G(q)   (link Coulomb friction and the
                                                           rigid-body terms the linearization drops)

and evaluating f_φ, f_q on the reference (q = q_d, φ = φ_r) gives known signals. Level
``"friction"`` keeps only the Coulomb terms; ``"full"`` all of them; ``"none"`` nothing.

Two consequences for perfect tracking (§4):
1. The reference state must carry them: with q = q_d fixed, the link row
   K(φ − q) + D_n(φ' − q') = M(q*) q_d'' + D_r q_d' − f_q fixes φ_r; the linear part is the
   exact reference of §5, the rest is the offset Δφ with  D_n Δφ' + K Δφ = −f_q  (a stable
   filter with the plant zeros −k_i/d_n,i as poles, run once; Δφ' from the same relation).
2. Over a frame they add the forced response
   w(i) = ∫_0^{T_l} e^{A(T_l − s)} (B f_φ + E f_q)(iT_l + s) ds, and the PTC input becomes
   u(i) = B_l⁻¹ (x_r(i+1) − A_l x_r(i) − w(i)).
Integrals use Gauss–Legendre nodes inside every T_s interval with the exact exponential
weights e^{A(T_s − s_j)}, so w and Δφ are exact to quadrature error (~1e-13 here).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from ..errors import UserInputError
from ..models.design_cache import memoize
from ..plant.parameters import ArmParameters

LEVELS = ("none", "friction", "full")
GAUSS_NODES = 8


def rigid_link_torques(params: ArmParameters, q, qdot, qddot, M0: np.ndarray) -> np.ndarray:
    """−[(M(q) − M0) q'' + C(q, q') q' + G(q)] at many instants (rows), two-link closed form."""
    if params.num_joints != 2 or params.rigid_urdf:   # an arm from its URDF: Drake's model of it
        return _rigid_link_torques_drake(params, q, qdot, qddot, M0)
    R, Mr1, Mr2 = params.R, params.Mr1, params.Mr2
    c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
    M11, M12, M22 = Mr1 + Mr2 + 2 * R * c2, Mr2 + R * c2, np.full_like(c2, Mr2)
    Mq = np.stack([M11 * qddot[:, 0] + M12 * qddot[:, 1], M12 * qddot[:, 0] + M22 * qddot[:, 1]], axis=1)
    Mq -= qddot @ M0.T
    h = -R * s2
    Cq = np.stack([h * (2 * qdot[:, 0] * qdot[:, 1] + qdot[:, 1] ** 2), -h * qdot[:, 0] ** 2], axis=1)
    G = np.zeros_like(q)
    if params.gravity:
        g = 9.81
        m1, m2 = params.link_mass
        lc1, lc2 = params.link_com
        l1 = params.link_length[0]
        c12 = np.cos(q[:, 0] + q[:, 1])
        G = g * np.stack([(m1 * lc1 + m2 * l1) * np.cos(q[:, 0]) + m2 * lc2 * c12, m2 * lc2 * c12], axis=1)
    return -(Mq + Cq + G)


def _rigid_link_torques_drake(params, q, qdot, qddot, M0):
    from ..feedback.passivity_controller import RigidArmModel

    model = RigidArmModel(params.replace(Im=tuple(1e-30 for _ in params.Im)))  # links only
    out = np.empty_like(q)
    for k in range(len(q)):
        M = model.mass_matrix(q[k])
        out[k] = -((M - M0) @ qddot[k] + model.bias(q[k], qdot[k]) + model.gravity(q[k]))
    return out


def _interval_kernels(A, M, nodes, weights, Ts) -> np.ndarray:
    """e^{A (T_s − s_j)} M w_j at the Gauss nodes s_j of one T_s interval: (G, n, columns of M)."""
    return np.stack([expm(A * (Ts - sj)) @ M * wj for sj, wj in zip(nodes, weights)])


class ModelCompensation:
    """Known torques along a reference and what they add to the PTC feedforward.

    Attributes after construction (K+1 sub-sample instants t_k = k T_s):
    ``state_offset`` (K+1, n) the Δx = [Δφ, 0, Δφ', 0] to add to the linear exact x_r;
    ``lifted_input`` (frames, n) the w(i) of each frame; ``interval_response`` (K, n) the same
    over each T_s interval, w_s(k) = ∫_0^{T_s} e^{A(T_s − s)} (B f_φ + E f_q)(t_k + s) ds (the
    observer's known input); ``known_torques`` (K+1, 2 nj) the [f_φ; f_q] at t_k.
    """

    def __init__(self, params: ArmParameters, model, M0, trajectory, linear_reference,
                 Ts: float, N: int, num_frames: int, level: str = "full"):
        if level not in LEVELS:
            raise UserInputError(f"feedforward.compensation = {level!r}; allowed: {', '.join(LEVELS)}")
        nj, n = params.num_joints, model.A.shape[0]
        self.level, self.params, self.M0 = level, params, np.asarray(M0, float)
        self.trajectory, self.linear_reference = trajectory, linear_reference
        K = num_frames * N
        self.times = np.arange(K + 1) * Ts
        self.state_offset = np.zeros((K + 1, n))
        self.lifted_input = np.zeros((num_frames, n))
        self.known_torques = np.zeros((K + 1, 2 * nj))
        self.interval_response = np.zeros((K, n))
        if level == "none":
            return
        x, w = np.polynomial.legendre.leggauss(GAUSS_NODES)
        s = (x + 1) * Ts / 2                      # node offsets in (0, T_s)
        wq = w * Ts / 2
        k_gain, dn = params.vector("k"), params.vector("dn")
        # 1. Δφ on the grid: exact exponential quadrature of D_n Δφ' + K Δφ = −f_q.
        fq_nodes = self.link_torques(self.times[:-1, None] + s[None, :])   # (K, G, nj)
        if not np.all(dn > 0):
            raise UserInputError("feedforward.compensation needs gear damping plant.dn > 0 on every joint "
                                 "(with d_n = 0 use feedforward.compensation = \"none\")")
        a = k_gain / dn
        decay = np.exp(-a * Ts)
        kernel = np.exp(-np.outer(Ts - s, a)) * wq[:, None] / dn        # (G, nj)
        forcing = np.einsum("kgj,gj->kj", -fq_nodes, kernel)
        dphi = np.zeros((K + 1, nj))
        # Under gravity start from the static solution K Δφ = −f_q(0): at rest the springs are
        # wound, K(φ0 − q0) = G(q0) (DESIGN §10), so the reference starts at that equilibrium.
        if params.gravity:
            dphi[0] = -self.link_torques(self.times[:1])[0] / k_gain
        for k in range(K):
            dphi[k + 1] = decay * dphi[k] + forcing[k]
        fq_grid = self.link_torques(self.times)
        dphi_rate = (-fq_grid - k_gain * dphi) / dn
        # Δφ at the nodes (for the motor velocity in f_φ): the same quadrature on [t_k, t_k+s_j].
        dphi_nodes = np.empty((K, GAUSS_NODES, nj))
        for j, sj in enumerate(s):
            sub = (x + 1) * sj / 2
            fq_sub = self.link_torques(self.times[:-1, None] + sub[None, :])
            ker = np.exp(-np.outer(sj - sub, a)) * (w * sj / 2)[:, None] / dn
            dphi_nodes[:, j] = np.exp(-a * sj) * dphi[:-1] + np.einsum("kgj,gj->kj", -fq_sub, ker)
        dphi_rate_nodes = (-fq_nodes - k_gain * dphi_nodes) / dn
        self.state_offset[:, :nj] = dphi
        self.state_offset[:, 2 * nj:3 * nj] = dphi_rate
        # 2. motor Coulomb friction at the consistent motor velocity φ_r' = φ_lin' + Δφ'.
        node_times = (self.times[:-1, None] + s[None, :]).ravel()
        phi_rate_lin = linear_reference(node_times)[:, 2 * nj:3 * nj].reshape(K, GAUSS_NODES, nj)
        fphi_nodes = self.motor_torques(phi_rate_lin + dphi_rate_nodes)
        q_rate_nodes = self.trajectory.evaluate(node_times, 1)[1].reshape(K, GAUSS_NODES, nj)
        # kept for scheduled_interval_response (the observer's model along the reference)
        self._nodes = (s, wq, fphi_nodes, fq_nodes, phi_rate_lin + dphi_rate_nodes, q_rate_nodes)
        phi_rate_grid = linear_reference(self.times)[:, 2 * nj:3 * nj] + dphi_rate
        self.known_torques[:, :nj] = self.motor_torques(phi_rate_grid)
        self.known_torques[:, nj:] = fq_grid
        # 3. forced response over each T_s interval and over each frame.
        A = np.asarray(model.A, float)
        BE = np.hstack([model.B, model.E])
        Phi = _interval_kernels(A, BE, s, wq, Ts)                                  # (G, n, 2nj)
        g = np.concatenate([fphi_nodes, fq_nodes], axis=2)                        # (K, G, 2nj)
        w_sub = np.einsum("gab,kgb->ka", Phi, g)                                  # (K, n)
        As = expm(A * Ts)
        powers = [np.linalg.matrix_power(As, N - 1 - j) for j in range(N)]
        self.interval_response = w_sub
        w_sub = w_sub.reshape(num_frames, N, n)
        self.lifted_input = sum(w_sub[:, j] @ powers[j].T for j in range(N))

    @memoize
    def scheduled_interval_response(self, models, index, motor_slopes, link_slopes) -> np.ndarray:
        """w_s(k) for an observer that predicts interval k with the linear model ``models[index[k]]``
        whose dampings include the friction slopes S_m = ``motor_slopes[index[k]]``,
        S_r = ``link_slopes[index[k]]`` (N m s/rad per joint). Linearizing F(v) at the reference
        velocity v_r, F(v) ≈ F(v_r) + S (v − v_r), so the known input of that model is
        f + S v_r: w_s(k) = ∫_0^{T_s} e^{A_k (T_s − s)} [B (f_φ + S_m φ_r') + E (f_q + S_r q_r')] ds.
        Returns (K, n); with every slope zero and ``models`` the free model it is
        ``interval_response``.
        """
        K, n = self.interval_response.shape
        out = np.zeros((K, n))
        if self.level == "none":
            return out
        s, wq, fphi, fq, phi_rate, q_rate = self._nodes
        Ts = self.times[1]
        index = np.asarray(index, int)[:K]
        for lev in np.unique(index):
            A = np.asarray(models[lev].A, float)
            BE = np.hstack([models[lev].B, models[lev].E])
            Phi = _interval_kernels(A, BE, s, wq, Ts)
            rows = np.flatnonzero(index == lev)
            g = np.concatenate([fphi[rows] + np.asarray(motor_slopes[lev]) * phi_rate[rows],
                                fq[rows] + np.asarray(link_slopes[lev]) * q_rate[rows]], axis=2)
            out[rows] = np.einsum("gab,kgb->ka", Phi, g)
        return out

    def rigid_interval_response(self, model) -> np.ndarray:
        """w_s(k) of the rigid-body terms alone, ∫_0^{T_s} e^{A(T_s − s)} E f_rigid(t_k + s) ds with
        f_rigid = f_q + F_r(q_r'), i.e. without the Coulomb terms: the known input of an observer
        that predicts through the friction law itself (DESIGN §7.5). Returns (K, n)."""
        K, n = self.interval_response.shape
        if self.level == "none":
            return np.zeros((K, n))
        s, wq, _, fq, _, q_rate = self._nodes
        p = self.params
        f_rigid = fq + (p.vector("DrC") * np.tanh(q_rate / p.coulomb_velocity) if p.friction else 0.0)
        Ts = self.times[1]
        A, E = np.asarray(model.A, float), np.asarray(model.E, float)
        Phi = _interval_kernels(A, E, s, wq, Ts)
        return np.einsum("gab,kgb->ka", Phi, f_rigid)

    def motor_torques(self, phi_rate) -> np.ndarray:
        p = self.params
        if not p.friction:
            return np.zeros_like(phi_rate)
        return -p.vector("DmC") * np.tanh(phi_rate / p.coulomb_velocity)

    def link_torques(self, times) -> np.ndarray:
        """f_q at an array of times (any shape); result has a trailing joint axis."""
        shape = np.shape(times)
        t = np.ravel(times)
        Y = self.trajectory.evaluate(t, 2)
        q, qd, qdd = Y[0], Y[1], Y[2]
        p = self.params
        f = np.zeros_like(q)
        if p.friction:
            f -= p.vector("DrC") * np.tanh(qd / p.coulomb_velocity)
        if self.level == "full":
            f += rigid_link_torques(p, q, qd, qdd, self.M0)
        return f.reshape(*shape, -1)
