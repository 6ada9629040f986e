"""Residual-based fault flag and the feedback cut-off it can trigger (DESIGN §6.1).

``FaultMonitor`` raises ``fault_flag`` = 1 at the first sample where any observer residual
(innovation) exceeds its threshold and keeps it there (latched); it passes the feedback torque
through until then. With ``cut_feedback`` it outputs zero feedback from the flag on (the arm
continues on the feedforward alone, which needs no measurement), otherwise it only raises the
flag:

    f(k) = 1 if f(k−1) = 1 or |r_i(k)| > r̄_i for some i, else 0,   f(−1) = 0
    u_gated(t) = (1 − f(k)) u_fb(t) with cut_feedback, else u_fb(t),   t ∈ [kT_s, (k+1)T_s)

r(k) is the residual of the observer's update at kT_s, the same update whose estimate the
feedback torque of [kT_s, (k+1)T_s) uses: with ``cut_feedback`` a reading that trips the
threshold never reaches the torque (no detection latency).

Ports: inputs ``residual`` (p), ``feedback_torque`` (m); outputs ``fault_flag`` (1),
``gated_torque`` (m). Period T_s.

A small Diagram: the latch is a LeafSystem whose state f(k−1) is updated at T_s (offset 0) from
the residual held over the previous interval; its outputs add the check of the residual now
held (f(k) = f(k−1) or the check), recomputed only when the residual or the state changes. The
gate is a C++ ``PassThrough`` when the feedback is never cut.

With a sampling schedule (``clock``, a ``scheduling.SampleClock``, DESIGN §9) the latch's update
runs at the base tick and latches only at the schedule's sample instants t_k; its outputs check
the residual of the observer's update at t_k from t_k on.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import PassThrough


class FaultLatch(LeafSystem):
    """f(k) of the module doc: the latched state f(k−1) (update at T_s) and the outputs
    ``fault_flag`` = f(k−1) or the check of r(k); with ``num_torques`` also the cut gate."""

    def __init__(self, Ts: float, thresholds, num_torques: int | None = None, clock=None):
        super().__init__()
        self._clock = clock
        if clock is not None:
            Ts = clock.base_tick
        self._threshold = np.asarray(thresholds, dtype=float).ravel()
        self._residual = self.DeclareVectorInputPort("residual", self._threshold.size)
        self._flag = self.DeclareDiscreteState(BasicVector([0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(Ts, 0.0, self._update)
        depends = {self._residual.ticket(), self.xd_ticket()}
        self.DeclareVectorOutputPort("fault_flag", 1, self._calc_flag, prerequisites_of_calc=depends)
        if num_torques is not None:
            self._torque = self.DeclareVectorInputPort("feedback_torque", num_torques)
            self._zero = np.zeros(num_torques)
            self.DeclareVectorOutputPort("gated_torque", num_torques, self._gate,
                                         prerequisites_of_calc=depends | {self._torque.ticket()})

    def _raised(self, context) -> bool:
        """f(k): the latched state or the residual held now over its threshold."""
        return (context.get_discrete_state(self._flag).GetAtIndex(0) > 0.5
                or bool(np.any(np.abs(self._residual.Eval(context)) > self._threshold)))

    def _update(self, context, discrete_state):
        if self._clock is not None and self._clock.index_at(context.get_time()) is None:
            return
        if self._raised(context):   # the residual of the previous interval, latched
            discrete_state.get_mutable_vector(self._flag).SetAtIndex(0, 1.0)

    def _calc_flag(self, context, output):
        output.SetAtIndex(0, 1.0 if self._raised(context) else 0.0)

    def _gate(self, context, output):
        if self._raised(context):
            output.SetFromVector(self._zero)
        else:
            output.SetFromVector(self._torque.Eval(context))


class FaultMonitor(Diagram):
    """The fault flag and the gated feedback torque of the module doc (ports as documented there)."""

    def __init__(self, Ts: float, thresholds, num_torques: int, cut_feedback: bool, clock=None):
        super().__init__()
        self._cut = bool(cut_feedback)
        builder = DiagramBuilder()
        self.latch = builder.AddNamedSystem("latch", FaultLatch(Ts, thresholds, num_torques if self._cut else None,
                                                                   clock))
        if self._cut:
            torque_input, gated = self.latch.GetInputPort("feedback_torque"), self.latch.GetOutputPort("gated_torque")
        else:
            gate = builder.AddNamedSystem("gate", PassThrough(num_torques))
            torque_input, gated = gate.get_input_port(), gate.get_output_port()
        builder.ExportInput(self.latch.GetInputPort("residual"), "residual")
        builder.ExportInput(torque_input, "feedback_torque")
        builder.ExportOutput(self.latch.GetOutputPort("fault_flag"), "fault_flag")
        builder.ExportOutput(gated, "gated_torque")
        builder.BuildInto(self)
