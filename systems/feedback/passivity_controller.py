"""Passivity-based (Slotine–Li) feedback with integral disturbance estimate (DESIGN §7, Eq. 8–23).

With estimated link angles q̂, rates q̂' and the desired trajectory q_d::

    q̃ = q̂ − q_d,   ξ' = q_d' − Λ q̃,   ξ'' = q_d'' − Λ (q̂' − q_d'),   σ = q̂' − ξ' = q̃' + Λ q̃
    u = M̂(q̂) ξ'' + Ĉ(q̂, q̂') ξ' + D̂ ξ' + Ĝ(q̂) − K_D σ − K_I Σ σ T_s

M̂ includes the reflected motor inertias (rigid approximation of the flexible arm: φ = q, so
M̂ is the φ-φ block M(q) + J_m of the model plant's mass matrix), Ĉ is the Christoffel
factorization (so that M̂' − 2Ĉ is skew), D̂ = D̂_m + D̂_r the model's viscous friction
(added to Eq. 23: it is part of the rigid model's dynamics), Ĝ gravity. The integral term is
the disturbance estimate of Eq. 14 (d̂' = −K_I σ).

M̂, Ĉ ξ', Ĝ come from a *model* ``MultibodyPlant`` (``model.*`` parameters, possibly
different from the simulated arm), as Drake's ``InverseDynamicsController`` does. Ĉ(q, q')ξ' is
obtained from Drake's bias term c(q, v) = C(q, v) v, which is a symmetric bilinear form in v:
Ĉ(q, q')ξ' = [c(q, q' + ξ') − c(q, q' − ξ')] / 4.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from .lqr_design import disturbance_compensation_matrix, per_joint_mix
from ..plant.arm_plant import add_arm_plant
from ..errors import UserInputError
from ..plant.parameters import ArmParameters


def positive_definite_gain(value, size: int, name: str) -> np.ndarray:
    """A gain given as a scalar, a diagonal (list) or a full matrix; must be symmetric PD."""
    K = np.asarray(value, dtype=float)
    if K.ndim == 0:
        K = K * np.eye(size)
    elif K.ndim == 1:
        if K.size != size:
            raise UserInputError(f"{name} has {K.size} values; it needs {size} (a diagonal) or a {size}x{size} matrix")
        K = np.diag(K)
    if K.shape != (size, size):
        raise UserInputError(f"{name} must be {size} values or a {size}x{size} matrix, not shape {K.shape}")
    if not np.all(np.isfinite(K)) or not np.allclose(K, K.T, rtol=1e-12, atol=0):
        raise UserInputError(f"{name} must be a finite symmetric matrix")
    if np.min(np.linalg.eigvalsh(K)) <= 0:
        raise UserInputError(f"{name} must be positive definite (its smallest eigenvalue is "
                             f"{np.min(np.linalg.eigvalsh(K)):g})")
    return K


def partly_held_gains(moving, rest, held) -> tuple:
    """(Λ, K_D, K_I) of a partly held design (§7.3): on the ``held`` joints (mask) the ``rest``
    gains, on the others the ``moving`` ones, no coupling between the two sets (each gain
    P_h G_rest P_h + P_m G_moving P_m with P_h, P_m the selections: symmetric positive definite
    when both are, ``lqr_design.per_joint_mix``)."""
    return tuple(per_joint_mix(r, m, held) for m, r in zip(moving, rest))


class RigidArmModel:
    """M̂(q), Ĉ(q, q')ξ', Ĝ(q) of the rigid approximation, from a model MultibodyPlant."""

    def __init__(self, params: ArmParameters):
        self.params = params
        self.plant, idx = add_arm_plant(None, params)
        self._context = self.plant.CreateDefaultContext()
        self._motor_q = idx.motor_positions
        self._motor_v = idx.motor_velocities
        self._positions = np.zeros(self.plant.num_positions())
        self._velocities = np.zeros(self.plant.num_velocities())
        self.damping = params.vector("Dm") + params.vector("Dr")

    def _set(self, q, v=None):
        self._positions[self._motor_q] = q  # φ = q, δ = 0: the rigid arm
        self.plant.SetPositions(self._context, self._positions)
        if v is not None:
            self._velocities[self._motor_v] = v
            self.plant.SetVelocities(self._context, self._velocities)

    def mass_matrix(self, q) -> np.ndarray:
        self._set(q)
        return self.plant.CalcMassMatrix(self._context)[np.ix_(self._motor_v, self._motor_v)]

    def bias(self, q, v) -> np.ndarray:
        """C(q, v) v of the rigid arm."""
        self._set(q, v)
        return self.plant.CalcBiasTerm(self._context)[self._motor_v]

    def coriolis_times(self, q, qdot, xidot) -> np.ndarray:
        """Ĉ(q, q') ξ' with the Christoffel factorization (polarization of the bias term)."""
        return (self.bias(q, qdot + xidot) - self.bias(q, qdot - xidot)) / 4.0

    def gravity(self, q) -> np.ndarray:
        self._set(q)
        return -self.plant.CalcGravityGeneralizedForces(self._context)[self._motor_v]


def slotine_li_torque(model: RigidArmModel, q, qdot, qd, qd_dot, qd_ddot, integral, Lam, KD, KI):
    """u of Eq. 23 (with D̂ ξ', see module docstring) and σ, for one sampling instant."""
    q_err = q - qd
    xi_dot = qd_dot - Lam @ q_err
    xi_ddot = qd_ddot - Lam @ (qdot - qd_dot)
    sigma = qdot - xi_dot
    u = (model.mass_matrix(q) @ xi_ddot + model.coriolis_times(q, qdot, xi_dot)
         + model.damping * xi_dot + model.gravity(q) - KD @ sigma - KI @ integral)
    return u, sigma


#: The rates in the passivity law (§7.2): the estimated link rates, or the motor's (collocated).
PASSIVITY_RATES = ("motor", "link")


class PassivityController(LeafSystem):
    """Slotine–Li feedback at T_s on estimated link states (§7).

    Ports: input ``estimated_state`` (x̂ = [φ, q, φ', q'], n), with ``rates = "motor"`` also
    ``reference_state`` (x_r, n), with ``disturbance_compensation`` also ``estimated_disturbance``
    (d̂); output ``torque`` (m). Period T_s.
    Discrete state: the step counter k and Σσ T_s. The desired trajectory is given as tables
    of q_d, q_d', q_d'' at the instants k T_s (precomputed; the last row holds afterwards).
    The torque during [kT_s, (k+1)T_s) uses x̂(k) (the observer's post-update estimate) and
    the integral Σ_{j<k} σ(j) T_s, so it is a feedthrough of the input plus discrete state.

    ``feedback_only=True`` subtracts the rigid model's torque along the reference,
    M̂(q_d) q_d'' + Ĉ(q_d, q_d') q_d' + D̂ q_d' + Ĝ(q_d) (precomputed), so that the output is
    zero on the reference: the form used beside the multirate feedforward, which already
    supplies the model torque.

    ``rest_gains`` = (Λ_r, K_D,r, K_I,r) with ``rest_schedule`` (one bool per sample k): the
    gains used at the samples where the reference is at rest (the stiffer loop the held arm
    tolerates). The switch is bumpless in the integral torque: where the gain set changes from
    sample k to k+1 the state is rescaled, Σ ← K_I,(k+1)⁻¹ K_I,(k) Σ, so K_I Σ is continuous.

    ``disturbance_compensation`` (the observer's disturbance model, ``"link"``, ``"motor"`` or
    ``"both"``; None: off) subtracts the observer's estimate, u −= G_d d̂ with G_d of
    ``lqr_design.disturbance_compensation_matrix``, as the LQR servo does (§7.2): the integral
    term then carries only what the observer does not see.

    ``rates``: ``"link"`` (the paper's law) puts the estimated link rates q̂' wherever the law
    has q'; ``"motor"`` puts q_d' + (φ̂' − φ_r') there, the link reference's rate plus the
    motor's rate error against the reference state x_r (input ``reference_state``, from the
    feedforward): the same law on the rigid model (φ = q), but its damping acts on the motor,
    where the torque acts (collocated, §7.2). The rest gains always use the link rates.

    ``rest_gains`` may also be a list of gain sets with ``rest_schedule`` an integer per sample (0
    the moving gains, m ≥ 1 the list's m-th) and ``rest_link_rates`` a per-joint mask per set (True:
    that joint's link rate; default all): the partly held designs, each joint's gains and rates
    those of its own design (§7.3).
    """

    def __init__(self, model_params: ArmParameters, Ts: float, reference_table: np.ndarray,
                 Lam, KD, KI, feedback_only: bool = False, rest_gains=None, rest_schedule=None,
                 disturbance_compensation: str | None = None, rates: str = "link", rest_link_rates=None):
        super().__init__()
        nj = model_params.num_joints
        if not Ts > 0:
            raise UserInputError(f"timing.Ts = {Ts}: must be > 0")
        table = np.asarray(reference_table, dtype=float)
        if table.ndim != 3 or table.shape[0] < 3 or table.shape[2] != nj:
            raise UserInputError("the passivity controller needs q_d, q_d', q_d'' tables, one column per joint")
        self.Ts, self.nj = float(Ts), nj
        self.model = RigidArmModel(model_params)
        self.Lam = positive_definite_gain(Lam, nj, "feedback.Lambda")
        self.KD = positive_definite_gain(KD, nj, "feedback.KD")
        self.KI = positive_definite_gain(KI, nj, "feedback.KI")
        self._gains = [(self.Lam, self.KD, self.KI)]
        self._link_rates = [None]   # per gain set: the joints whose law takes the link rate (None: ``rates``)
        self._schedule = None
        if rest_gains is not None:
            names = ("feedback.Lambda (rest)", "feedback.KD (rest)", "feedback.KI (rest)")
            sets = rest_gains if isinstance(rest_gains, list) else [rest_gains]
            masks = rest_link_rates or [np.ones(nj, bool)] * len(sets)
            for gains, mask in zip(sets, masks, strict=True):
                self._gains.append(tuple(positive_definite_gain(g, nj, n) for g, n in zip(gains, names)))
                self._link_rates.append(np.asarray(mask, dtype=bool))
            self._schedule = np.asarray(rest_schedule).astype(int)
            if self._schedule.size and not 0 <= self._schedule.min() <= self._schedule.max() < len(self._gains):
                raise UserInputError(f"passivity rest_schedule names gain sets 0 … {self._schedule.max()}; "
                                     f"there are {len(self._gains)}")
        self._qd, self._qd_dot, self._qd_ddot = table[0], table[1], table[2]
        self._last = table.shape[1] - 1
        self._nominal = np.zeros((table.shape[1], nj))
        if feedback_only:
            zero = np.zeros(nj)
            for k in range(table.shape[1]):
                self._nominal[k] = slotine_li_torque(self.model, table[0, k], table[1, k], table[0, k],
                                                     table[1, k], table[2, k], zero, self.Lam, self.KD, self.KI)[0]
        self._x_port = self.DeclareVectorInputPort("estimated_state", 4 * nj)
        self.G_d = self._dist = None
        prerequisites = {self._x_port.ticket(), self.xd_ticket()}
        if rates not in PASSIVITY_RATES:
            raise UserInputError(f"feedback.passivity_rates = {rates!r}: must be one of {', '.join(PASSIVITY_RATES)}")
        self.rates = rates
        self._ref_port = None
        if rates == "motor":
            self._ref_port = self.DeclareVectorInputPort("reference_state", 4 * nj)
            prerequisites.add(self._ref_port.ticket())
        if disturbance_compensation is not None:
            self.G_d = disturbance_compensation_matrix(disturbance_compensation, nj)
            self._dist = self.DeclareVectorInputPort("estimated_disturbance", self.G_d.shape[1])
            prerequisites.add(self._dist.ticket())
        self._k_index = self.DeclareDiscreteState(BasicVector([0.0]))
        self._int_index = self.DeclareDiscreteState(BasicVector(np.zeros(nj)))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self._update)
        self.DeclareVectorOutputPort("torque", nj, self._calc_torque,
                                     prerequisites_of_calc=prerequisites)
        self._initialized = False

    def rates_of(self, gains):
        """The rates the law uses with this gain set: ``rates`` for the moving gains, the link's for
        the rest gains (§7.2), per joint (a mask, True: link) for a partly held set."""
        for index, known in enumerate(self._gains[1:], 1):
            if gains is known:
                mask = self._link_rates[index]
                return "link" if mask.all() else ("motor" if not mask.any() else mask)
        return self.rates

    def law(self, x, qd, qd_dot, qd_ddot, integral, Lam, KD, KI, x_ref=None, rates: str = "link"):
        """(u, σ) of Eq. 23 at the estimate x̂ = [φ, q, φ', q'] with the rates ``rates``:
        ``"link"`` q̂', ``"motor"`` q_d' + (φ̂' − φ_r') (φ_r' from ``x_ref``; φ̂' without it), or a
        per-joint mask (True: the link rate, False: the motor's)."""
        nj = self.nj
        if isinstance(rates, str) and rates == "link":
            rate = x[3 * nj:]
        else:
            rate = x[2 * nj:3 * nj] if x_ref is None else qd_dot + x[2 * nj:3 * nj] - x_ref[2 * nj:3 * nj]
            if not isinstance(rates, str):
                rate = np.where(rates, x[3 * nj:], rate)
        return slotine_li_torque(self.model, x[nj:2 * nj], rate, qd, qd_dot, qd_ddot, integral, Lam, KD, KI)

    def _reference(self, k: int):
        k = min(k, self._last)
        return self._qd[k], self._qd_dot[k], self._qd_ddot[k]

    def gains_at(self, k: int):
        """(Λ, K_D, K_I) used at sample k."""
        if self._schedule is None:
            return self._gains[0]
        return self._gains[int(self._schedule[min(k, len(self._schedule) - 1)])]

    def _torque_and_sigma(self, context):
        x = self._x_port.Eval(context)
        k = int(context.get_discrete_state(self._k_index).GetAtIndex(0))
        integral = context.get_discrete_state(self._int_index).get_value()
        x_ref = None if self._ref_port is None else self._ref_port.Eval(context)
        gains = self.gains_at(k)
        u, sigma = self.law(x, *self._reference(k), integral, *gains, x_ref=x_ref, rates=self.rates_of(gains))
        u = u - self._nominal[min(k, self._last)]
        if self._dist is not None:
            u = u - self.G_d @ self._dist.Eval(context)
        return u, sigma

    def _update(self, context, discrete_state):
        # At t = k T_s the context holds x̂(k−1), k−1 and Σ_{j<k−1}: advance to k.
        k = int(context.get_discrete_state(self._k_index).GetAtIndex(0))
        if context.get_time() < 0.5 * self.Ts:
            return  # the first event at t = 0: state already describes step 0
        _, sigma = self._torque_and_sigma(context)
        integral = context.get_discrete_state(self._int_index).get_value()
        integral = integral + self.Ts * sigma
        KI_now, KI_next = self.gains_at(k)[2], self.gains_at(k + 1)[2]
        if KI_next is not KI_now:   # bumpless: K_I Σ continuous across the switch
            integral = np.linalg.solve(KI_next, KI_now @ integral)
        discrete_state.get_mutable_vector(self._int_index).SetFromVector(integral)
        discrete_state.get_mutable_vector(self._k_index).SetAtIndex(0, k + 1)

    def _calc_torque(self, context, output):
        output.SetFromVector(self._torque_and_sigma(context)[0])
