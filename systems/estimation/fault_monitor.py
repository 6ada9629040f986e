"""Residual-based fault flag and the feedback cut-off it can trigger (issue 8).

``FaultMonitor`` latches ``fault_flag`` = 1 at the first sample where any observer residual
(innovation) exceeds its threshold, and passes the feedback torque through until then; with
``cut_feedback`` it outputs zero feedback from the flag on (the arm continues on the
feedforward alone, which needs no measurement), otherwise it only raises the flag.

Ports: inputs ``residual`` (p), ``feedback_torque`` (m); outputs ``fault_flag`` (1),
``gated_torque`` (m). Period T_s; the flag at kT_s uses the residual of the update at
(k−1)T_s (the pre-update context), one sample of detection latency.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class FaultMonitor(LeafSystem):
    def __init__(self, Ts: float, thresholds, num_torques: int, cut_feedback: bool):
        super().__init__()
        self._threshold = np.asarray(thresholds, dtype=float)
        self._cut = bool(cut_feedback)
        self._residual = self.DeclareVectorInputPort("residual", self._threshold.size)
        self._torque = self.DeclareVectorInputPort("feedback_torque", num_torques)
        self._flag = self.DeclareDiscreteState(BasicVector([0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(Ts, 0.0, self._update)
        self.DeclareVectorOutputPort("fault_flag", 1, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._flag).get_value()), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("gated_torque", num_torques, self._gate,
                                     prerequisites_of_calc={self._torque.ticket(), self.xd_ticket()})

    def _update(self, context, discrete_state):
        if context.get_discrete_state(self._flag).GetAtIndex(0) > 0.5:
            return
        if np.any(np.abs(self._residual.Eval(context)) > self._threshold):
            discrete_state.get_mutable_vector(self._flag).SetAtIndex(0, 1.0)

    def _gate(self, context, output):
        if self._cut and context.get_discrete_state(self._flag).GetAtIndex(0) > 0.5:
            output.SetFromVector(np.zeros(output.size()))
        else:
            output.SetFromVector(self._torque.Eval(context))
