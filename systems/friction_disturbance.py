"""Friction and disturbance torques on the flexible-joint arm (DESIGN §1).

``FrictionAndDisturbance`` computes, from the plant state, the generalized forces that the
URDF's joint damping and springs do not produce:

    f_φ = −DmC ∘ tanh(φ'/ε) + d_motor                 (motor side, Coulomb)
    f_q = −Dr q' − DrC ∘ tanh(q'/ε) + d_link          (link side, viscous + Coulomb)

and maps them to Drake's generalized forces Q = G [f_φ; f_q] (Q_φ = f_φ + f_q, Q_δ = f_q,
see ``arm_plant``). Link viscous friction D_r is always on (it is part of the linear model
of §3); ``friction = False`` removes the Coulomb terms only. The disturbance d is piecewise
constant: zero before ``t_on``, ``torque`` from then on, on the link or the motor side; it is
a discrete state switched by a timed event at ``t_on`` so that the integrator steps exactly
onto the discontinuity.

Ports: input ``plant_state`` (Drake [q; v]), output ``generalized_force`` (nv).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from .arm_plant import ArmIndices
from .errors import UserInputError
from .parameters import ArmParameters

_NEVER = 1e12  # period of the one-shot disturbance switch


class FrictionAndDisturbance(LeafSystem):
    """Coulomb/viscous friction and a step disturbance, as plant generalized forces (§1)."""

    def __init__(self, params: ArmParameters, indices: ArmIndices,
                 disturbance=None, t_on: float = 0.0, side: str = "link"):
        super().__init__()
        nj = params.num_joints
        if side not in ("link", "motor"):
            raise UserInputError(f"disturbance.side = {side!r}: must be \"link\" or \"motor\"")
        d = np.zeros(nj) if disturbance is None else np.asarray(disturbance, dtype=float).ravel()
        if d.shape != (nj,):
            raise UserInputError(f"disturbance.torque has {d.size} values; the arm has {nj} joints")
        if not (t_on >= 0):
            raise UserInputError(f"disturbance.t_on = {t_on}: must be >= 0 [s]")
        self._nj = nj
        T = indices.link_side_map()
        nq = indices.num_positions
        self._vel_map = T[2 * nj:, :]  # [φ'; q'] from [q_d; v_d]
        self._G = indices.link_force_map()
        self._inv_eps = 1.0 / params.coulomb_velocity
        coulomb = np.concatenate([params.vector("DmC"), params.vector("DrC")])
        self._coulomb = coulomb if params.friction else np.zeros(2 * nj)
        self._viscous = np.concatenate([np.zeros(nj), params.vector("Dr")])
        self._step = np.zeros(2 * nj)
        self._step[(0 if side == "motor" else nj) + np.arange(nj)] = d
        self._t_on = float(t_on)

        self._state_port = self.DeclareVectorInputPort("plant_state", nq + indices.num_velocities)
        # A discrete on/off state exists only when a step must happen during the run, so that
        # a run without one stays a purely continuous system (Drake's Linearize needs that).
        self._switched = self._t_on > 0 and bool(np.any(d != 0))
        prerequisites = {self._state_port.ticket()}
        if self._switched:
            self._on_index = self.DeclareDiscreteState(BasicVector([0.0]))
            self.DeclarePeriodicDiscreteUpdateEvent(_NEVER, self._t_on, self._switch_on)
            prerequisites.add(self.xd_ticket())
        self.DeclareVectorOutputPort("generalized_force", indices.num_velocities, self._calc_force,
                                     prerequisites_of_calc=prerequisites)

    def _switch_on(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._on_index).SetAtIndex(0, 1.0)

    def disturbance_on(self, context) -> bool:
        if self._switched:
            return context.get_discrete_state(self._on_index).GetAtIndex(0) > 0.5
        return True  # t_on <= 0 (or no disturbance at all)

    def link_side_forces(self, link_velocities: np.ndarray, disturbance_on: bool) -> np.ndarray:
        """[f_φ; f_q] for link-side velocities [φ'; q'] (the §1 friction laws)."""
        f = -self._coulomb * np.tanh(link_velocities * self._inv_eps) - self._viscous * link_velocities
        return f + self._step if disturbance_on else f

    def _calc_force(self, context, output):
        v = self._vel_map @ self._state_port.Eval(context)
        output.SetFromVector(self._G @ self.link_side_forces(v, self.disturbance_on(context)))
