"""Discrete disturbance observer as a Drake LeafSystem (DESIGN §6).

Ports
  in  ``torque``           (m)   u(k−1): the torque applied over the previous interval
  in  ``measured_angles``  (p)   y(k) = C_meas x(k T_s), the (quantized) encoder sample
  out ``estimated_state``  (n)   x̂(k)   — from the discrete state only
  out ``estimated_disturbance`` (n_d)  d̂(k) — from the discrete state only
  out ``residual``         (p)   r(k) = y(k) − C_a x̂a⁻, the innovation (for fault detection)
  in  ``known_response``   (n)   optional: w(k−1), the known state increment over the last
                                 interval (``known_response=True`` and no ``known_table``)
``known_table`` (K × n), optional: the same increments as a table w(0 … K−1) held by the
observer itself (for a design model other than the feedforward's, see ``model_compensation``).
``friction_rest`` (a :class:`~multirate_arm.systems.feedback.friction_rest_design.SlopeScheduledRest`),
optional: every prediction after the first runs through the Coulomb friction law and, where the
reference is at rest (``rest_schedule``), the gain is the one designed at the estimate's slope
(DESIGN §7.5); ``known_table`` then carries only the rigid-body terms along the reference.

One periodic discrete update at T_s (offset 0): x̂a ← x̂a⁻ + L (y − C_a x̂a⁻) with
x̂a⁻ = A_a x̂a + B_a u (+ [w; 0]) (see :mod:`observer_design`). The initial discrete state is the prior
x̂a(−1) used by the first event at t = 0; with ``prior_at_start=True`` (the scenarios) it is
x̂a⁻(0) itself and the first event a pure correction: no torque was applied before t = 0 (under
gravity the torque seen at t = 0 is the holding torque, which a prediction would count twice).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError
from ..models.linear_model import LinearModel
from .observer_design import ObserverDesign, design_disturbance_observer


class DisturbanceObserver(LeafSystem):
    """Current-estimator Luenberger observer of x_a = [x; d] (§6).

    Args:
        model: the nominal continuous linear model (A, B, C, E) it is designed on.
        period: T_s [s].
        poles: n_a discrete error-dynamics poles (default Table 2 extended, §6).
        disturbance: ``"link"`` | ``"motor"`` | ``"both"``.
        measurement: ``"motor"`` | ``"link"`` | ``"both"``.
        initial_state: x̂ prior (n), default zeros (the rest state at the origin).
        initial_disturbance: d̂ prior (n_d), default zeros.
        design: a ready :class:`ObserverDesign` (then period/poles/disturbance/measurement are
            ignored).

    Attributes ``design``, ``L``, ``A_a``, ``B_a``, ``C_a`` expose the design.
    """

    def __init__(self, model: LinearModel, period: float = 2e-3, poles=None, disturbance: str = "link",
                 measurement: str = "motor", initial_state=None, initial_disturbance=None,
                 design: ObserverDesign | None = None, known_response: bool = False,
                 rest_model=None, rest_schedule=None, known_table=None, prior_at_start: bool = False,
                 friction_rest=None):
        super().__init__()
        if design is None:
            design = design_disturbance_observer(model, period, poles, disturbance, measurement)
        self.design = design
        self.A_a, self.B_a, self.C_a, self.L = design.A_a, design.B_a, design.C_a, design.L
        self.period = design.period
        self._n, self._nd = design.num_states, design.num_disturbances
        m, p = self.B_a.shape[1], self.C_a.shape[0]

        self._xa0 = self._initial_vector(initial_state, initial_disturbance)
        self._state_index = self.DeclareDiscreteState(BasicVector(self._xa0))
        self._torque = self.DeclareVectorInputPort("torque", m)
        self._measured = self.DeclareVectorInputPort("measured_angles", p)
        # Optional second prediction model for the samples where the reference is at rest
        # (rest_schedule[k] true): e.g. the model with the Coulomb friction's slope DC/ε, the
        # large damping the arm has near zero velocity. The gain L is kept (it must stay stable
        # for that model too: see the test).
        # A list of such designs with an integer schedule (0 the moving design, m ≥ 1 the list's
        # m-th) runs one design per sample: the rest design and the partly held ones (§7.3).
        self._models = None
        if rest_model is not None:
            # (A_r, B_r) or (A_r, B_r, L_r): a whole rest design (its own gain) when L_r is given.
            designs = rest_model if isinstance(rest_model, list) else [rest_model]
            models = [(self.A_a, self.B_a, self.L)] + [self._rest_design(m) for m in designs]
            self._rest = np.asarray(rest_schedule).astype(int)
            if self._rest.size and not 0 <= self._rest.min() <= self._rest.max() < len(models):
                raise UserInputError(f"observer rest_schedule names designs 0 … {self._rest.max()}; "
                                     f"there are {len(models)}")
            self._models = tuple(models)
        self._friction = friction_rest
        if friction_rest is not None and self._models is None:
            raise UserInputError("observer friction_rest needs a rest_model and its rest_schedule")
        # known_table (K × n): the known increments w(k) of the scheduled models, used instead of
        # the known_response port (x̂⁻ at event k adds w(k−1)).
        self._known_table = None if known_table is None else np.asarray(known_table, dtype=float)
        # prior_at_start: the initial state is the estimate x̂a⁻(0) at t = 0 itself, and the first
        # event a pure correction (no interval and no applied torque precede t = 0).
        self._prior_at_start = bool(prior_at_start)
        self._known = None
        if known_response and self._known_table is None:
            # Known state increments w over each T_s interval (the model torques along the
            # reference, model_compensation): the prediction becomes x̂⁻ = A x̂ + B u + w(k−1).
            self._known = self.DeclareVectorInputPort("known_response", self._n)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        # The innovation r(k) = y(k) − C_a x̂a⁻ of the last update (fault detection, issue 8).
        self._residual_index = self.DeclareDiscreteState(BasicVector(np.zeros(p)))
        ticket = {self.xd_ticket()}
        self.DeclareVectorOutputPort("estimated_state", self._n, self._calc_state,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("estimated_disturbance", self._nd, self._calc_disturbance,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("residual", p, self._calc_residual, prerequisites_of_calc=ticket)

    # --- initial estimate ----------------------------------------------------
    def _rest_design(self, design):
        """(A_r, B_r, L_r) of one rest design (A_r, B_r[, L_r]); without L_r the moving gain."""
        A_r, B_r, *L_r = (np.asarray(M, dtype=float) for M in design)
        L_r = L_r[0] if L_r else self.L
        if A_r.shape != self.A_a.shape or B_r.shape != self.B_a.shape or L_r.shape != self.L.shape:
            raise UserInputError("observer rest_model must have the shapes of (A_a, B_a[, L])")
        return A_r, B_r, L_r

    def _initial_vector(self, x_hat, d_hat) -> np.ndarray:
        x = np.zeros(self._n) if x_hat is None else np.asarray(x_hat, float).ravel()
        d = np.zeros(self._nd) if d_hat is None else np.asarray(d_hat, float).ravel()
        if x.size != self._n:
            raise UserInputError(f"observer initial_state has {x.size} values; the plant has {self._n} states")
        if d.size != self._nd:
            raise UserInputError(f"observer initial_disturbance has {d.size} values; the "
                                 f"{self.design.disturbance!r} disturbance model has {self._nd}")
        return np.concatenate([x, d])

    def set_initial_estimate(self, context, x_hat=None, d_hat=None):
        """Write the prior [x̂; d̂] into ``context`` (defaults: zeros)."""
        context.get_mutable_discrete_state(self._state_index).SetFromVector(
            self._initial_vector(x_hat, d_hat))

    # --- dynamics --------------------------------------------------------------
    def _update(self, context, discrete_state):
        xa = context.get_discrete_state(self._state_index).value()
        u = self._torque.Eval(context)
        y = self._measured.Eval(context)
        if self._friction is not None and context.get_time() >= 0.5 * self.period:
            xp, L = self._friction_prediction(context, xa, u)
        else:
            xp, L = self._linear_prediction(context, xa, u)
        r = y - self.C_a @ xp
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(xp + L @ r)
        discrete_state.get_mutable_vector(self._residual_index).SetFromVector(r)

    def _linear_prediction(self, context, xa, u):
        """(x̂a⁻, L): the linear model of the interval (and the known increments), sample k's gain."""
        A_a, B_a, L = self.A_a, self.B_a, self.L
        if self._models is not None:
            # the prediction over interval k−1 → k with that interval's model, the correction at k
            # with sample k's gain
            k = min(int(round(context.get_time() / self.period)), len(self._rest) - 1)
            A_a, B_a, _ = self._models[int(self._rest[max(k - 1, 0)])]
            L = self._models[int(self._rest[k])][2]
        xp = A_a @ xa + B_a @ u
        if self._prior_at_start and context.get_time() < 0.5 * self.period:
            xp = xa.copy()  # the first event: u(−1) was never applied, the prior is x̂a⁻(0)
        elif self._known_table is not None:
            k = int(round(context.get_time() / self.period))
            if 1 <= k <= len(self._known_table):
                xp[:self._n] += self._known_table[k - 1]
        elif self._known is not None:
            xp[:self._n] += self._known.Eval(context)
        return xp, L

    def _friction_prediction(self, context, xa, u):
        """(x̂a⁻, L): through the friction law (+ w(k−1) of the rigid-body terms); at rest the gain
        at the slope of x̂(k−1), while moving the moving design's gain (§7.5)."""
        k = int(round(context.get_time() / self.period))
        xp = self._friction.predict(xa, u)
        if self._known_table is not None and 1 <= k <= len(self._known_table):
            xp[:self._n] += self._known_table[k - 1]
        if self._rest[min(k, len(self._rest) - 1)]:
            L = self._friction.gains(self._friction.key(xa[:self._n]))[0]
        else:
            L = self.L
        return xp, L

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).value()[:self._n])

    def _calc_residual(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._residual_index).value())

    def _calc_disturbance(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).value()[self._n:])
