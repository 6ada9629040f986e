"""Friction and disturbance torques on the flexible-joint arm (DESIGN §1).

``FrictionAndDisturbance`` computes, from the plant state, the generalized forces that the
URDF's joint damping and springs do not produce:

    f_φ = −DmC ∘ tanh(φ'/ε) + d_motor                 (motor side, Coulomb)
    f_q = −Dr q' − DrC ∘ tanh(q'/ε) + d_link          (link side, viscous + Coulomb)

and maps them to Drake's generalized forces Q = G [f_φ; f_q] (Q_φ = f_φ + f_q, Q_δ = f_q,
see ``arm_plant``). Link viscous friction D_r is always on (it is part of the linear model
of §3); ``friction = False`` removes the Coulomb terms only. The disturbance d is piecewise
constant: zero before ``t_on``, ``torque`` from then on, on the link or the motor side.

``add_friction_and_disturbance`` adds its systems to a builder (the arm diagram: flat, no
sub-diagram, DESIGN §7.4); ``FrictionAndDisturbance`` is the same as one Diagram. The friction
is evaluated at every derivative evaluation of the integrator, so its systems are C++: the
friction law a ``SymbolicVectorSystem`` of the 2 n_j link-side rates (a ``MatrixGain`` selects
them from the plant state; on the full state its evaluation cost about twice as much), the
disturbance a ``DisturbanceStep`` whose output is a discrete state switched by a timed event
at ``t_on`` (so the integrator steps exactly onto the discontinuity, and the value is cached
between events), and an ``Adder`` sums them.

Ports: input ``plant_state`` (Drake [q; v]), output ``generalized_force`` (nv).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.symbolic import Variable, tanh
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, MatrixGain, SymbolicVectorSystem

from .arm_plant import ArmIndices
from ..errors import UserInputError
from .parameters import ArmParameters

_NEVER = 1e12  # period of the one-shot disturbance switch


class DisturbanceStep(LeafSystem):
    """Output ``generalized_force`` = 0 before ``t_on``, ``value`` from then on (discrete state)."""

    def __init__(self, value: np.ndarray, t_on: float):
        super().__init__()
        value = np.asarray(value, dtype=float)
        self._value = value
        self._index = self.DeclareDiscreteState(BasicVector(value if t_on <= 0 else np.zeros_like(value)))
        if t_on > 0 and np.any(value != 0):
            self.DeclarePeriodicDiscreteUpdateEvent(_NEVER, float(t_on), self._switch_on)
        self.DeclareStateOutputPort("generalized_force", self._index)

    def _switch_on(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._index).SetFromVector(self._value)


def _linear(matrix: np.ndarray, terms) -> list:
    """matrix @ terms for symbolic terms, keeping only the nonzero coefficients."""
    out = []
    for row in matrix:
        expr = 0.0
        for coefficient, term in zip(row, terms):
            if coefficient != 0:
                expr = expr + coefficient * term
        out.append(expr)
    return out


def friction_expressions(params: ArmParameters, indices: ArmIndices, state_variables):
    """Q = G [f_φ; f_q] of the friction laws as symbolic expressions of the plant state."""
    nj = params.num_joints
    v = _linear(indices.link_side_map()[2 * nj:, :], state_variables)   # [φ'; q'] from [q_d; v_d]
    return velocity_friction_expressions(params, indices, v)


def velocity_friction_expressions(params: ArmParameters, indices: ArmIndices, v):
    """Q = G [f_φ; f_q] of the friction laws as symbolic expressions of the link-side rates
    v = [φ'; q'] (2 n_j)."""
    nj = params.num_joints
    coulomb = np.concatenate([params.vector("DmC"), params.vector("DrC")]) if params.friction else np.zeros(2 * nj)
    viscous = np.concatenate([np.zeros(nj), params.vector("Dr")])
    inv_eps = 1.0 / params.coulomb_velocity
    f = [-coulomb[i] * tanh(v[i] * inv_eps) - viscous[i] * v[i] for i in range(2 * nj)]
    return _linear(indices.link_force_map(), f)


@dataclass
class FrictionPorts:
    """The friction and disturbance systems of ``add_friction_and_disturbance`` in a builder:
    ``plant_state`` the input port to connect the plant's state to (None without the friction
    law), ``generalized_force`` the output port Q, ``step`` the ``DisturbanceStep``."""

    plant_state: object
    generalized_force: object
    step: DisturbanceStep

    # the port API of the ``FrictionAndDisturbance`` diagram, for code that takes either
    def num_input_ports(self) -> int:
        return 0 if self.plant_state is None else 1

    def get_input_port(self):
        return self.plant_state

    def get_output_port(self):
        return self.generalized_force


def add_friction_and_disturbance(builder: DiagramBuilder, params: ArmParameters, indices: ArmIndices,
                                 disturbance=None, t_on: float = 0.0, side: str = "link",
                                 friction: bool = True) -> FrictionPorts:
    """Add the systems of the module doc to ``builder`` (flat, no sub-diagram: a nested diagram
    costs about 0.5 µs per integrator step in Drake's change propagation, its systems alone
    0.3 µs each). ``friction = False``: the disturbance step alone (a plant whose equations
    include the friction law, ``SymbolicArmPlant``)."""
    nj = params.num_joints
    if side not in ("link", "motor"):
        raise UserInputError(f"disturbance.side = {side!r}: must be \"link\" or \"motor\"")
    d = np.zeros(nj) if disturbance is None else np.asarray(disturbance, dtype=float).ravel()
    if d.shape != (nj,):
        raise UserInputError(f"disturbance.torque has {d.size} values; the arm has {nj} joints")
    if not (t_on >= 0):
        raise UserInputError(f"disturbance.t_on = {t_on}: must be >= 0 [s]")
    step = np.zeros(2 * nj)
    step[(0 if side == "motor" else nj) + np.arange(nj)] = d
    disturbance_step = builder.AddNamedSystem("disturbance_step", DisturbanceStep(indices.link_force_map() @ step, t_on))
    if not friction:
        return FrictionPorts(None, disturbance_step.get_output_port(), disturbance_step)
    v = [Variable(f"v{i}") for i in range(2 * nj)]
    # Drake 1.51's SymbolicVectorSystem needs a continuous state: in a diagram, one without a state
    # or with a discrete one aborts in DoCalcTimeDerivatives (tried; the process exits)
    dummy = Variable("unused")
    # the law on the 2 n_j link-side rates only (a C++ MatrixGain selects them): its symbolic
    # evaluation, at every derivative evaluation, then binds 2 n_j + 1 variables instead of 4 n_j + 1
    rates = builder.AddNamedSystem("link_side_rates", MatrixGain(indices.link_side_map()[2 * nj:, :]))
    law = builder.AddNamedSystem("friction_law", SymbolicVectorSystem(
        state=[dummy], input=v, dynamics=[0.0 * dummy], output=velocity_friction_expressions(params, indices, v)))
    builder.Connect(rates.get_output_port(), law.get_input_port())
    total = builder.AddNamedSystem("friction_and_disturbance", Adder(2, indices.num_velocities))
    builder.Connect(law.get_output_port(), total.get_input_port(0))
    builder.Connect(disturbance_step.get_output_port(), total.get_input_port(1))
    return FrictionPorts(rates.get_input_port(), total.get_output_port(), disturbance_step)


class FrictionAndDisturbance(Diagram):
    """Coulomb/viscous friction and a step disturbance, as plant generalized forces (§1): the
    systems of ``add_friction_and_disturbance`` as one Diagram (for use on its own; the arm
    diagram adds them flat)."""

    def __init__(self, params: ArmParameters, indices: ArmIndices,
                 disturbance=None, t_on: float = 0.0, side: str = "link", friction: bool = True):
        super().__init__()
        builder = DiagramBuilder()
        ports = add_friction_and_disturbance(builder, params, indices, disturbance, t_on, side, friction)
        self.step = ports.step
        if ports.plant_state is not None:
            builder.ExportInput(ports.plant_state, "plant_state")
        builder.ExportOutput(ports.generalized_force, "generalized_force")
        builder.BuildInto(self)
