"""A torque-limit drop (actuator fault): saturation whose limit ±τ_max switches at ``t_drop``.

``ScheduledSaturation`` clips its input to [−τ_max, τ_max] with τ_max = ``limit`` before
``t_drop`` and ``dropped_limit`` from then on; the limit is a discrete state switched by a
timed event (so the integrator steps exactly onto the switch). Drake's ``Saturation`` is used
when no drop is configured (its Python binding has no variable-limit constructor).

Ports: input ``torque`` (m), output ``saturated_torque`` (m).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError

_NEVER = 1e12


class ScheduledSaturation(LeafSystem):
    def __init__(self, limit, dropped_limit, t_drop: float):
        super().__init__()
        limit, dropped = np.asarray(limit, float), np.asarray(dropped_limit, float)
        if dropped.shape != limit.shape or np.any(~(dropped > 0)):
            raise UserInputError(f"faults.torque_limit = {dropped.tolist()}: needs {limit.size} values > 0")
        self._dropped = dropped
        self._limit = self.DeclareDiscreteState(BasicVector(limit if t_drop > 0 else dropped))
        if t_drop > 0:
            self.DeclarePeriodicDiscreteUpdateEvent(_NEVER, float(t_drop), self._drop)
        self._in = self.DeclareVectorInputPort("torque", limit.size)
        self.DeclareVectorOutputPort("saturated_torque", limit.size, self._calc,
                                     prerequisites_of_calc={self._in.ticket(), self.xd_ticket()})

    def _drop(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._limit).SetFromVector(self._dropped)

    def _calc(self, context, output):
        lim = context.get_discrete_state(self._limit).get_value()
        output.SetFromVector(np.clip(self._in.Eval(context), -lim, lim))
