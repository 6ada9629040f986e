"""Observer, encoder sampling and fault flag on a scheduled sampling period (DESIGN §9, §2, §6).

Each system runs one periodic discrete update at the base tick T_b (offset 0) and acts only at
the schedule's sample instants t_k (:class:`sampling_schedule.SampleClock`); between them it
does nothing, so its state (and every output, from the state only) is held on [t_k, t_{k+1}).

``ScheduledDisturbanceObserver`` is the current estimator of §6 with one design per
(T_s, mode) — the mode being the moving, the rest or a partly held design of §7.3 — precomputed. At t_k:

    x̂a⁻ = A_a,p x̂a(k−1) + B_a,p u(k−1) + [w(k−1); 0]     p = design of interval k−1 → k
    r(k) = y(k) − C_a x̂a⁻,   x̂a(k) = x̂a⁻ + L_c r(k)       c = design of sample k

The interval k−1 → k lies in the segment of t_{k−1} (a switch is a sample instant of both
neighbours), so p is that segment's period with sample k−1's mode; x̂ and d̂ are physical
quantities and carry over a switch unchanged. w(k−1) is the known forced response over the
interval (model compensation, §4.2), a table per sample interval.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..errors import UserInputError
from .sampling_schedule import SampleClock


class ScheduledDisturbanceObserver(LeafSystem):
    """Current-estimator disturbance observer following a schedule (module doc).

    Args:
        clock: the schedule's :class:`SampleClock`.
        designs: list of (A_a, B_a, L), one per (period, mode), all of the same shapes.
        predict: per sample k (K,), the design index of the prediction over interval k−1 → k
            (row 0 unused: the first event is a pure correction of the prior, as
            ``DisturbanceObserver(prior_at_start=True)``).
        correct: per sample k (K,), the design index of the gain L at t_k.
        C_a: the measured outputs of x_a; num_states: n (x_a = [x; d]).
        initial_state: x̂a⁻(0) = [x̂; d̂] prior (n_a).
        known_table: (K, n) w(k) over interval k → k+1, or None.
    Beyond the K tabulated samples the last row of each table holds.

    Ports as ``DisturbanceObserver``: in ``torque`` (m), ``measured_angles`` (p); out
    ``estimated_state`` (n), ``estimated_disturbance`` (n_d), ``residual`` (p).
    """

    def __init__(self, clock: SampleClock, designs, predict, correct, C_a, num_states: int, initial_state,
                 known_table=None):
        super().__init__()
        self.clock = clock
        self.designs = [tuple(np.asarray(M, dtype=float) for M in d) for d in designs]
        A0, B0, L0 = self.designs[0]
        for A, B, L in self.designs:
            if A.shape != A0.shape or B.shape != B0.shape or L.shape != L0.shape:
                raise UserInputError("scheduled observer: every design must have the shapes of (A_a, B_a, L)")
        self.C_a = np.asarray(C_a, dtype=float)
        self._predict = np.asarray(predict, dtype=int)
        self._correct = np.asarray(correct, dtype=int)
        if len(self._predict) != len(self._correct) or len(self._predict) == 0:
            raise UserInputError("scheduled observer: predict and correct need one entry per sample")
        self._n = int(num_states)
        n_a, m = B0.shape
        p = self.C_a.shape[0]
        self._known = None if known_table is None else np.asarray(known_table, dtype=float)
        xa0 = np.asarray(initial_state, dtype=float).ravel()
        if xa0.size != n_a:
            raise UserInputError(f"scheduled observer initial_state has {xa0.size} values; x_a has {n_a}")
        self._state_index = self.DeclareDiscreteState(BasicVector(xa0))
        self._residual_index = self.DeclareDiscreteState(BasicVector(np.zeros(p)))
        self._torque = self.DeclareVectorInputPort("torque", m)
        self._measured = self.DeclareVectorInputPort("measured_angles", p)
        self.DeclarePeriodicDiscreteUpdateEvent(clock.base_tick, 0.0, self._update)
        self.DeclareVectorOutputPort("estimated_state", self._n, self._calc_state,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("estimated_disturbance", n_a - self._n, self._calc_disturbance,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("residual", p, self._calc_residual, prerequisites_of_calc={self.xd_ticket()})

    def _row(self, table, k: int):
        return table[min(k, len(table) - 1)]

    def _update(self, context, discrete_state):
        k = self.clock.index_at(context.get_time())
        if k is None:
            return EventStatus.DidNothing()
        xa = context.get_discrete_state(self._state_index).value()
        y = self._measured.Eval(context)
        if k == 0:
            xp = xa.copy()                       # the prior is x̂a⁻(0): no torque before t = 0
        else:
            A_a, B_a, _ = self.designs[self._row(self._predict, k)]
            xp = A_a @ xa + B_a @ self._torque.Eval(context)
            if self._known is not None:
                xp[:self._n] += self._row(self._known, k - 1)
        L = self.designs[self._row(self._correct, k)][2]
        r = y - self.C_a @ xp
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(xp + L @ r)
        discrete_state.get_mutable_vector(self._residual_index).SetFromVector(r)
        return EventStatus.Succeeded()

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).value()[:self._n])

    def _calc_disturbance(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).value()[self._n:])

    def _calc_residual(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._residual_index).value())


class ScheduledSampleHold(LeafSystem):
    """Zero-order hold at the schedule's sample instants (the encoders' sampling, §2, §9):
    in ``u`` (size), out ``y`` = u(t_k) on [t_k, t_{k+1}) (a discrete state)."""

    def __init__(self, clock: SampleClock, size: int):
        super().__init__()
        self.clock = clock
        self._in = self.DeclareVectorInputPort("u", size)
        self._held = self.DeclareDiscreteState(size)
        self.DeclarePeriodicDiscreteUpdateEvent(clock.base_tick, 0.0, self._update)
        self.DeclareStateOutputPort("y", self._held)

    def _update(self, context, discrete_state):
        if self.clock.index_at(context.get_time()) is None:
            return EventStatus.DidNothing()
        discrete_state.get_mutable_vector(self._held).SetFromVector(self._in.Eval(context))
        return EventStatus.Succeeded()
