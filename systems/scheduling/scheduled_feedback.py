"""LQR servo and passivity controller on a scheduled sampling period (DESIGN §9, §7).

Both run one periodic discrete update at the base tick T_b and act only at the schedule's sample
instants t_k (:class:`sampling_schedule.SampleClock`), from the pre-update context, as their
fixed-rate versions do at k T_s. The integral states are in period-independent units (∫e dt),
accumulated with the elapsed interval Δ_k = t_k − t_{k−1} (the T_s of t_{k−1}'s segment).

``ScheduledLqrServo``, one LQR design (K_x, K_v) per (T_s, mode) precomputed:

    v(k) = v(k−1) + Δ_k C_i (x̂(k−1) − x_r(k−1))           (k = 0: Δ_0 = T_s of the first segment)
    u_fb(k) = −K_x,d(k) (x̂(k) − x_r(k)) − K_v,d(k) v(k) − G_d d̂(k)

d(k) the design of sample k (its segment's T_s, its mode). A change of T_s alone carries v
unchanged; a change of mode (moving ↔ rest, §7.3) re-sets v bumplessly, as ``LqrServo`` does:
v(k) ← K_v,d(k)⁻¹ ((K_x,d(k−1) − K_x,d(k)) e(k−1) + K_v,d(k−1) v(k)).

``ScheduledPassivityController``: the Slotine–Li law of §7.2 (continuous-time gains, the same at
every T_s) with Σσ accumulated as Σ σ(j) Δ_{j+1} and the reference tabulated at the t_k.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..errors import UserInputError
from ..feedback.lqr_design import disturbance_compensation_matrix
from ..feedback.passivity_controller import PassivityController
from .sampling_schedule import SampleClock


class ScheduledLqrServo(LeafSystem):
    """LQR servo with integral action following a schedule (module doc).

    Args:
        clock: the schedule's :class:`SampleClock`.
        gains: list of (K_x, K_v), one per (period, mode).
        design: per sample k (K,), the index into ``gains`` used at t_k.
        mode: per sample k (K,), the mode (0 moving, 1 rest, 2 + g partly held, §7.3): a change re-sets
            v bumplessly.
        C_i: integrated outputs (p × n); num_states: n.
        disturbance_compensation: None or the observer's disturbance model (G_d, §7.1).
    Beyond the K tabulated samples the last entry holds.

    Ports as ``LqrServo``: in ``reference_state``, ``estimated_state``, optionally
    ``estimated_disturbance``; out ``torque``.
    """

    def __init__(self, clock: SampleClock, gains, design, mode, C_i, num_states: int,
                 disturbance_compensation: str | None = None):
        super().__init__()
        self.clock = clock
        self.gains = [(np.asarray(Kx, float), np.asarray(Kv, float)) for Kx, Kv in gains]
        self.C_i = np.asarray(C_i, dtype=float)
        self._design = np.asarray(design, dtype=int)
        self._mode = np.asarray(mode, dtype=int)
        if len(self._design) != len(self._mode) or len(self._design) == 0:
            raise UserInputError("scheduled servo: design and mode need one entry per sample")
        m = self.gains[0][0].shape[0]
        p = self.C_i.shape[0]
        self._first_period = float(clock.periods([0])[0]) * clock.base_tick
        self._v_index = self.DeclareDiscreteState(BasicVector(np.zeros(p)))
        self._d_index = self.DeclareDiscreteState(BasicVector([float(self._design[0])]))
        self._ref = self.DeclareVectorInputPort("reference_state", num_states)
        self._est = self.DeclareVectorInputPort("estimated_state", num_states)
        tickets = {self._ref.ticket(), self._est.ticket(), self.xd_ticket()}
        self.G_d, self._dist = None, None
        if disturbance_compensation is not None:
            self.G_d = disturbance_compensation_matrix(disturbance_compensation, m)
            self._dist = self.DeclareVectorInputPort("estimated_disturbance", self.G_d.shape[1])
            tickets.add(self._dist.ticket())
        self.DeclarePeriodicDiscreteUpdateEvent(clock.base_tick, 0.0, self._update)
        self.DeclareVectorOutputPort("torque", m, self._calc_torque, prerequisites_of_calc=tickets)

    def _at(self, table, k: int) -> int:
        return int(table[min(max(k, 0), len(table) - 1)])

    def elapsed(self, k: int) -> float:
        """Δ_k [s]: the interval t_{k−1} → t_k (k = 0: the first segment's T_s)."""
        if k == 0:
            return self._first_period
        return float(self.clock.periods([k - 1])[0]) * self.clock.base_tick

    def _update(self, context, discrete_state):
        k = self.clock.index_at(context.get_time())
        if k is None:
            return EventStatus.DidNothing()
        v = context.get_discrete_state(self._v_index).value()
        e = self._est.Eval(context) - self._ref.Eval(context)
        v = v + self.elapsed(k) * (self.C_i @ e)
        new = self._at(self._design, k)
        if k > 0 and self._at(self._mode, k) != self._at(self._mode, k - 1):
            (Kx0, Kv0), (Kx1, Kv1) = self.gains[self._at(self._design, k - 1)], self.gains[new]
            v = np.linalg.solve(Kv1, (Kx0 - Kx1) @ e + Kv0 @ v)
        discrete_state.get_mutable_vector(self._v_index).SetFromVector(v)
        discrete_state.get_mutable_vector(self._d_index).SetFromVector([float(new)])
        return EventStatus.Succeeded()

    def _calc_torque(self, context, output):
        e = self._est.Eval(context) - self._ref.Eval(context)
        K_x, K_v = self.gains[int(context.get_discrete_state(self._d_index).value()[0])]
        u = -(K_x @ e) - K_v @ context.get_discrete_state(self._v_index).value()
        if self._dist is not None:
            u -= self.G_d @ self._dist.Eval(context)
        output.SetFromVector(u)


class ScheduledPassivityController(PassivityController):
    """``PassivityController`` (§7.2) following a schedule (module doc).

    ``reference_table``: q_d, q_d', q_d'' at the sample instants t_k (3, K, n_j);
    ``rest_schedule``: per sample k, the reference at rest (rest gains there), or an integer per
    sample into ``rest_gains`` given as a list (the partly held sets, §7.3). The update runs
    at the base tick and acts only at the t_k; ``Ts`` is the base tick.
    """

    def __init__(self, model_params, clock: SampleClock, reference_table, Lam, KD, KI, feedback_only=False,
                 rest_gains=None, rest_schedule=None, disturbance_compensation=None, rates="link",
                 rest_link_rates=None):
        self.clock = clock
        super().__init__(model_params, clock.base_tick, reference_table, Lam, KD, KI, feedback_only,
                         rest_gains, rest_schedule, disturbance_compensation, rates, rest_link_rates)

    def _update(self, context, discrete_state):
        k = self.clock.index_at(context.get_time())
        if k is None or k == 0:
            return   # between sample instants; at t = 0 the state already describes sample 0
        # the context holds x̂(k−1), the counter k−1 and Σ_{j<k−1}: advance to k
        j = int(context.get_discrete_state(self._k_index).GetAtIndex(0))
        _, sigma = self._torque_and_sigma(context)
        integral = context.get_discrete_state(self._int_index).get_value()
        integral = integral + float(self.clock.periods([k - 1])[0]) * self.clock.base_tick * sigma
        KI_now, KI_next = self.gains_at(j)[2], self.gains_at(j + 1)[2]
        if KI_next is not KI_now:   # bumpless: K_I Σ continuous across a change of gains
            integral = np.linalg.solve(KI_next, KI_now @ integral)
        discrete_state.get_mutable_vector(self._int_index).SetFromVector(integral)
        discrete_state.get_mutable_vector(self._k_index).SetAtIndex(0, j + 1)
