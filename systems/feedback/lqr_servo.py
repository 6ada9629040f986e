"""Discrete LQR servo with integral action as a Drake LeafSystem (DESIGN §7).

Ports
  in  ``reference_state``        (n)   x_r(k)  (a discrete state upstream, held over the interval)
  in  ``estimated_state``        (n)   x̂(k)    (the observer's discrete state)
  in  ``estimated_disturbance``  (n_d) d̂(k)    — only with disturbance compensation
  out ``torque``                 (m)   u_fb(k)

Discrete state v (p), one periodic update at T_s (offset 0) from the pre-update context:
v(k) = v(k−1) + T_s C_i (x̂(k−1) − x_r(k−1)). Output (direct feedthrough of the inputs plus
v, declared as its prerequisites so Drake caches it between events)::

    u_fb(k) = −K_x (x̂(k) − x_r(k)) − K_v v(k) − G_d d̂(k)

with G_d from :func:`lqr_design.disturbance_compensation_matrix` (τ = −d̂ for a link- or
motor-side d). Saturation and the feedforward sum are the diagram's job (§7).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError
from ..models.linear_model import LinearModel
from .lqr_design import LqrServoDesign, design_lqr_servo, disturbance_compensation_matrix


class LqrServo(LeafSystem):
    """u_fb = −K_x (x̂ − x_r) − K_v v − G_d d̂ (§7).

    Args:
        model: nominal continuous linear model (A, B, C, E).
        period: T_s [s].
        Q, R: weights (diagonal lists or matrices; default Table 2, see :mod:`lqr_design`).
        integral_output: C_i (p × n), default the link angles ``model.C``.
        disturbance_compensation: None (no ``estimated_disturbance`` port) or the observer's
            disturbance model ``"link"`` | ``"motor"`` | ``"both"``.
        design: a ready :class:`LqrServoDesign` (then period/Q/R/integral_output are ignored).
        initial_integral: v prior (p), default zeros.

    Attributes ``design``, ``K_x``, ``K_v``, ``C_i``, ``G_d`` (None without compensation).
    """

    def __init__(self, model: LinearModel, period: float = 2e-3, Q=None, R=None, integral_output=None,
                 disturbance_compensation: str | None = None, design: LqrServoDesign | None = None,
                 initial_integral=None, rest_design: LqrServoDesign | None = None, rest_schedule=None,
                 rest_gains=None):
        super().__init__()
        if design is None:
            design = design_lqr_servo(model, period, Q, R, integral_output)
        self.design = design
        self.K_x, self.K_v, self.C_i = design.K_x, design.K_v, design.C_i
        self.period = design.period
        n, m, p = model.num_states, model.num_inputs, self.C_i.shape[0]
        self._TC = self.period * self.C_i
        v0 = np.zeros(p) if initial_integral is None else np.asarray(initial_integral, float).ravel()
        if v0.size != p:
            raise UserInputError(f"lqr initial_integral has {v0.size} values; the servo integrates {p} outputs")
        self._v_index = self.DeclareDiscreteState(BasicVector(v0))
        self._ref = self.DeclareVectorInputPort("reference_state", n)
        self._est = self.DeclareVectorInputPort("estimated_state", n)
        tickets = {self.input_port_ticket(self._ref.get_index()),
                   self.input_port_ticket(self._est.get_index()), self.xd_ticket()}
        self.G_d = None
        self._dist = None
        if disturbance_compensation is not None:
            self.G_d = disturbance_compensation_matrix(disturbance_compensation, m)
            self._dist = self.DeclareVectorInputPort("estimated_disturbance", self.G_d.shape[1])
            tickets.add(self.input_port_ticket(self._dist.get_index()))
        # Optional second design for the samples where the reference is at rest (rest_schedule[k]),
        # with a bumpless transfer: at a switch the integral is reset so that the torque of the new
        # gains on the last error equals that of the old ones.
        # A list of designs with an integer schedule (0 the moving design, m ≥ 1 the list's m-th)
        # runs one per sample: the rest design and the partly held ones (§7.3).
        self._rest = None
        if rest_design is not None:
            designs = rest_design if isinstance(rest_design, list) else [rest_design]
            if any(d.K_x.shape != self.K_x.shape or d.K_v.shape != self.K_v.shape for d in designs):
                raise UserInputError("lqr rest_design must have the shapes of (K_x, K_v)")
            self._rest = np.asarray(rest_schedule).astype(int)
            if self._rest.size and not 0 <= self._rest.min() <= self._rest.max() <= len(designs):
                raise UserInputError(f"lqr rest_schedule names designs 0 … {self._rest.max()}; "
                                     f"there are {len(designs) + 1}")
            self._gains = ((self.K_x, self.K_v), *((d.K_x, d.K_v) for d in designs))
            # the design in use over the current interval, set by the update at k T_s (a discrete
            # state, so the output is cached between events instead of following the time)
            self._mode_index = self.DeclareDiscreteState(BasicVector([float(self._mode(0))]))
        # rest_gains(x̂) → (K_x, K_v): rest gains scheduled on the estimate (the friction-law rest
        # design, DESIGN §7.5) instead of rest_design's fixed ones
        self._rest_gains = rest_gains
        if rest_gains is not None and self._rest is None:
            raise UserInputError("lqr rest_gains needs a rest_design and its rest_schedule")
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareVectorOutputPort("torque", m, self._calc_torque, prerequisites_of_calc=tickets)

    def _mode(self, k: int) -> int:
        return int(self._rest[min(max(k, 0), len(self._rest) - 1)])

    def _gains_in_use(self, context, x_est):
        """(K_x, K_v) over the current interval (the design set by the last update)."""
        if self._rest is None:
            return self.K_x, self.K_v
        return self._gains_of(int(context.get_discrete_state(self._mode_index).value()[0]), x_est)

    def _gains_of(self, mode: int, x_est):
        if mode and self._rest_gains is not None:
            return self._rest_gains(x_est)
        return self._gains[mode]

    def _update(self, context, discrete_state):
        v = context.get_discrete_state(self._v_index).value()
        x_est = self._est.Eval(context)
        e = x_est - self._ref.Eval(context)
        v = v + self._TC @ e
        if self._rest is not None:
            k = int(round(context.get_time() / self.period))
            old, new = self._mode(k - 1), self._mode(k)
            if k > 0 and old != new:
                (Kx0, Kv0), (Kx1, Kv1) = self._gains_of(old, x_est), self._gains_of(new, x_est)
                v = np.linalg.solve(Kv1, (Kx0 - Kx1) @ e + Kv0 @ v)
            discrete_state.get_mutable_vector(self._mode_index).SetFromVector([float(new)])
        discrete_state.get_mutable_vector(self._v_index).SetFromVector(v)

    def _calc_torque(self, context, output):
        x_est = self._est.Eval(context)
        e = x_est - self._ref.Eval(context)
        K_x, K_v = self._gains_in_use(context, x_est)
        u = -(K_x @ e) - K_v @ context.get_discrete_state(self._v_index).value()
        if self._dist is not None:
            u -= self.G_d @ self._dist.Eval(context)
        output.SetFromVector(u)
