"""Residual-based fault flag and the feedback cut-off it can trigger (issue 8).

``FaultMonitor`` latches ``fault_flag`` = 1 at the first sample where any observer residual
(innovation) exceeds its threshold, and passes the feedback torque through until then; with
``cut_feedback`` it outputs zero feedback from the flag on (the arm continues on the
feedforward alone, which needs no measurement), otherwise it only raises the flag:

    f(k) = 1 if f(k−1) = 1 or |r_i((k−1)T_s)| > r̄_i for some i, else 0,   f(−1) = 0
    u_gated(t) = (1 − f(k)) u_fb(t) with cut_feedback, else u_fb(t),   t ∈ [kT_s, (k+1)T_s)

Ports: inputs ``residual`` (p), ``feedback_torque`` (m); outputs ``fault_flag`` (1),
``gated_torque`` (m). Period T_s; the flag at kT_s uses the residual of the update at
(k−1)T_s (the pre-update context), one sample of detection latency.

A small Diagram, so that Python runs once per sample and only for the check: the latch is a
LeafSystem with one periodic update at T_s (offset 0) and its flag as a state output port
(no Python call); the gate is a C++ ``PassThrough`` when the feedback is never cut, else a
Python output of the latch recomputed only when the feedback torque or the flag changes.

With a sampling schedule (``clock``, a ``scheduling.SampleClock``, DESIGN §9) the latch's update
runs at the base tick and checks only at the schedule's sample instants t_k: the flag at t_k uses
the residual of the observer's update at t_{k−1}.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import PassThrough


class FaultLatch(LeafSystem):
    """f(k) of the module doc as discrete state (update at T_s); with ``num_torques`` also the cut gate."""

    def __init__(self, Ts: float, thresholds, num_torques: int | None = None, clock=None):
        super().__init__()
        self._clock = clock
        if clock is not None:
            Ts = clock.base_tick
        self._threshold = np.asarray(thresholds, dtype=float).ravel()
        self._residual = self.DeclareVectorInputPort("residual", self._threshold.size)
        self._flag = self.DeclareDiscreteState(BasicVector([0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(Ts, 0.0, self._update)
        self.DeclareStateOutputPort("fault_flag", self._flag)
        if num_torques is not None:
            self._torque = self.DeclareVectorInputPort("feedback_torque", num_torques)
            self._zero = np.zeros(num_torques)
            self.DeclareVectorOutputPort("gated_torque", num_torques, self._gate,
                                         prerequisites_of_calc={self._torque.ticket(), self.xd_ticket()})

    def _update(self, context, discrete_state):
        if self._clock is not None and self._clock.index_at(context.get_time()) is None:
            return
        if context.get_discrete_state(self._flag).GetAtIndex(0) > 0.5:
            return
        if np.any(np.abs(self._residual.Eval(context)) > self._threshold):
            discrete_state.get_mutable_vector(self._flag).SetAtIndex(0, 1.0)

    def _gate(self, context, output):
        if context.get_discrete_state(self._flag).GetAtIndex(0) > 0.5:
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
