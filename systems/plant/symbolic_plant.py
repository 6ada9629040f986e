"""A fast plant from the same URDF: the arm's equations of motion as a C++ ``SymbolicVectorSystem``.

``symbolic_arm_dynamics`` parses the arm's URDF into the MultibodyPlant of ``arm_plant``,
converts it to Drake's symbolic scalar type (``MultibodyPlant_[Expression]``) and takes from
it, with Drake's state x = [q_d; v_d] (q_d = (φ_i, δ_i), δ = q − φ), the actuation u and the
applied generalized force Q as symbolic variables (DESIGN §1):

    M_d(q_d) v_d' = B u + Q + τ_g(q_d) − C_d(q_d, v_d) v_d + τ_el(q_d, v_d) = r,    q_d' = v_d

(``CalcMassMatrix``, ``MakeActuationMatrix``, ``CalcGravityGeneralizedForces``,
``CalcBiasTerm``, and ``CalcForceElementsContribution``: the ``RevoluteSpring`` elements and
the joint damping). It does not invert the 2n×2n matrix M_d symbolically but uses the
structure of ``arm_plant``'s chain: in (φ, δ) blocks M_d = [[M + J_m, M], [M, M]] with the link
mass matrix M(q) (n×n) and the constant diagonal J_m, so the motor rows decouple,

    J_m φ'' = r_φ − r_δ = τ − D_m φ' + k δ + d_n δ' + f_φ,
    q'' = adj M(q) r_δ / det M(q),    δ'' = q'' − φ''.

The expressions are kept small: the massive bodies move with q_i = φ_i + δ_i (the rotor bodies
are massless, motor and spring joints coaxial), so M, C_d v_d and τ_g are taken at positions
(q, 0) and velocities (q', 0), M and C_d v_d with the first link angle at 0 (the kinetic
energy does not depend on it); the rigid-body terms are then polynomials in cos q_i, sin q_i
and q_i', reduced with cos² + sin² = 1, and adj M, det M and adj M · r_δ are formed on those
polynomials. Every one of these facts is checked when the dynamics are built (structure of M_d,
linearity of the motor rows, and the derivatives against the MultibodyPlant's at random
states); a URDF that breaks one gets the MultibodyPlant with a note.

``add_symbolic_arm_plant`` returns what ``arm_plant.add_arm_plant`` returns, (plant,
``ArmIndices``); the plant is a ``SymbolicArmPlant`` diagram, or in a builder its two systems
added flat (``SymbolicArmSystems``), with the MultibodyPlant's state layout and units and the
ports the arm diagram uses. The expressions grow about eightfold per joint
(adj M). Measured on this machine (scaled n-joint arms, no gravity; expression tree nodes,
build time, µs per ``CalcTimeDerivatives`` against the MultibodyPlant's): 1 joint 53,
0.005 s, 1.0 vs 3.9; 2 joints 263, 0.007 s, 3.6 vs 5.9 (with gravity 373 nodes, 5.0 vs 6.2);
3 joints 2,176, 0.03 s, 27 vs 8.6; 4 joints 14,526, 0.28 s, 207 vs 10; 5 joints 77,423,
5.7 s, 1,343 vs 11; 6 joints did not finish building within 400 s (7 was stopped after three
minutes). From 3 joints on the symbolic plant is slower than the MultibodyPlant, so above
``MAX_SYMBOLIC_JOINTS`` = 2 ``add_symbolic_arm_plant`` returns the MultibodyPlant with a
``SymbolicPlantFallback`` warning.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.tree import MultibodyForces_
from pydrake.symbolic import (Expression, ExpressionKind, MakeVectorVariable, Polynomial, SinCos, Substitute,
                              Variables, cos, sin)
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Multiplexer, SymbolicVectorSystem

from .arm_plant import ArmIndices, add_arm_plant
from .parameters import ArmParameters

#: Largest joint count built symbolically; above it add_symbolic_arm_plant uses the MultibodyPlant.
MAX_SYMBOLIC_JOINTS = 2

#: Relative tolerance of the build-time check against the MultibodyPlant's derivatives.
CHECK_TOLERANCE = 1e-10


class SymbolicPlantFallback(UserWarning):
    """The symbolic plant was not built; the MultibodyPlant is used instead (one-line reason)."""


class SymbolicStructureError(ValueError):
    """The URDF's chain does not have the motor/spring structure the symbolic form relies on."""


@dataclass
class SymbolicArmDynamics:
    """The arm's equations of motion as symbolic expressions of Drake's state and inputs.

    ``derivatives`` (4n expressions) is x' = f(x, u, Q) with x = ``state`` (Drake's [q_d; v_d]),
    u = ``actuation`` (n), Q = ``generalized_force`` (2n). ``mass_matrix`` is the link mass
    matrix M(q) (n×n expressions of x), ``motor_inertia`` the constant diagonal J_m of M_d.
    """

    state: np.ndarray
    actuation: np.ndarray
    generalized_force: np.ndarray
    derivatives: np.ndarray
    mass_matrix: np.ndarray
    motor_inertia: np.ndarray
    indices: ArmIndices
    build_time_s: float = 0.0

    @property
    def inputs(self) -> np.ndarray:
        """The SymbolicVectorSystem's input vector [u; Q]."""
        return np.concatenate([self.actuation, self.generalized_force])

    def size(self) -> int:
        """Nodes of the derivative expressions' trees (shared subtrees counted each time)."""
        return sum(expression_size(e) for e in self.derivatives)


def expression_size(e) -> int:
    """Nodes in the expression tree of ``e`` (what ``Expression.Evaluate`` visits)."""
    if not isinstance(e, Expression):
        return 1
    _, args = e.Unapply()
    if len(args) == 1 and not isinstance(args[0], Expression):
        return 1   # a constant or a variable
    return 1 + sum(expression_size(a) for a in args)


def _constant(a) -> bool:
    return not isinstance(a, Expression) or a.get_kind() == ExpressionKind.Constant


def _scaled_terms(e: Expression, scale: float, terms: list) -> None:
    """Append scale · e to ``terms`` as (coefficient, term) pairs (term None: a constant),
    distributing constants over sums."""
    kind = e.get_kind()
    if kind == ExpressionKind.Constant:
        terms.append((scale * e.Evaluate(), None))
        return
    if kind in (ExpressionKind.Add, ExpressionKind.Mul):
        args = e.Unapply()[1]
        factors = [a for a in args if not _constant(a)]
        if kind == ExpressionKind.Add:
            for a in args:
                if _constant(a):
                    terms.append((scale * float(Expression(a).Evaluate()), None))
                else:
                    _scaled_terms(a, scale, terms)
            return
        if len(factors) == 1:   # c · (one factor): distribute c into it
            c = math.prod(float(Expression(a).Evaluate()) for a in args if _constant(a))
            _scaled_terms(factors[0], scale * c, terms)
            return
    terms.append((scale, collected_sums(e)))


def collected_sums(e: Expression) -> Expression:
    """``e`` with every constant multiple of a sum distributed into the sum it sits in, so that
    equal terms meet in one sum and cancel or add (Drake keeps c · (a + b) as a product, and
    its ``Expand`` also multiplies out products of sums, which makes the tree larger). Values are
    unchanged up to rounding. On the two-link arm with the friction law inside: the Coulomb
    terms of a link acting through both its motor and its spring coordinate cancel in δ'', the
    tanh evaluations per derivative evaluation go from 16 to 8, the tree from 483 to 341 nodes,
    and the plant alone integrates 1.31× faster (40,000 evaluations: 0.130 against 0.170 s)."""
    kind = e.get_kind()
    if kind in (ExpressionKind.Constant, ExpressionKind.Var):
        return e
    if kind == ExpressionKind.Add or (kind == ExpressionKind.Mul
                                      and sum(not _constant(a) for a in e.Unapply()[1]) == 1):
        terms: list = []
        _scaled_terms(e, 1.0, terms)
        total = Expression(0.0)
        for c, term in terms:
            total = total + (c if term is None else c * term)
        return total
    function, args = e.Unapply()
    return function(*[collected_sums(a) if isinstance(a, Expression) else a for a in args])


# --- sparse polynomials in (cos θ_i, sin θ_i, other variables), reduced by cos² + sin² = 1 ---
# A polynomial is a dict {exponents: (value, magnitude)}; exponents index a fixed variable list
# whose first 2n entries are the pairs (c_i, s_i). ``magnitude`` bounds the absolute values of
# the contributions to the coefficient: a coefficient below rounding of it is zero and dropped.

_ROUNDING = 64 * np.finfo(float).eps


def _canonical(poly: dict, pairs: int) -> dict:
    """``poly`` with every c_i^p, p ≥ 2, replaced by c_i^(p mod 2) (1 − s_i²)^(p div 2)."""
    out: dict = {}
    for exps, (value, magnitude) in poly.items():
        terms = [(exps, value, magnitude)]
        for i in range(pairs):
            if exps[2 * i] < 2:
                continue
            expanded = []
            for e, a, b in terms:
                m, r = divmod(e[2 * i], 2)
                for k in range(m + 1):
                    f = math.comb(m, k)
                    e2 = list(e)
                    e2[2 * i], e2[2 * i + 1] = r, e[2 * i + 1] + 2 * k
                    expanded.append((tuple(e2), a * f * (-1) ** k, b * f))
            terms = expanded
        for e, a, b in terms:
            v, w = out.get(e, (0.0, 0.0))
            out[e] = (v + a, w + b)
    return {e: (a, b) for e, (a, b) in out.items() if abs(a) > _ROUNDING * b}


def _combine(p: dict, q: dict, sign: float = 1.0) -> dict:
    """p + sign·q, dropping coefficients that cancel to rounding."""
    out = dict(p)
    for e, (a, b) in q.items():
        v, w = out.get(e, (0.0, 0.0))
        out[e] = (v + sign * a, w + b)
    return {e: (a, b) for e, (a, b) in out.items() if abs(a) > _ROUNDING * b}


def _product(p: dict, q: dict, pairs: int) -> dict:
    out: dict = {}
    for e1, (a1, b1) in p.items():
        for e2, (a2, b2) in q.items():
            e = tuple(i + j for i, j in zip(e1, e2))
            v, w = out.get(e, (0.0, 0.0))
            out[e] = (v + a1 * a2, w + b1 * b2)
    return _canonical(out, pairs)


def _scaled(p: dict, factor: float) -> dict:
    return {e: (a * factor, b * abs(factor)) for e, (a, b) in p.items()}


def _determinant(M, rows: tuple, cols: tuple, pairs: int, memo: dict) -> dict:
    """det of M[rows, cols] (Laplace expansion along the first row, minors memoized)."""
    if len(rows) == 1:
        return M[rows[0]][cols[0]]
    key = (rows, cols)
    if key not in memo:
        total: dict = {}
        for k, c in enumerate(cols):
            if M[rows[0]][c]:
                minor = _determinant(M, rows[1:], cols[:k] + cols[k + 1:], pairs, memo)
                total = _combine(total, _product(M[rows[0]][c], minor, pairs), (-1.0) ** k)
        memo[key] = total
    return memo[key]


class _Polynomials:
    """Conversion between Drake expressions and the sparse polynomials above.

    ``angles`` are the variables the MultibodyPlant took sin/cos of; ``variables`` the
    polynomial's variables (first the 2n pairs (c_i, s_i)); ``values`` what each variable
    stands for when a polynomial is turned back into an expression.
    """

    def __init__(self, angles, variables, values):
        self.angles = list(angles)
        self.pairs = len(self.angles)
        self.variables = list(variables)
        self.index = {v.get_id(): i for i, v in enumerate(self.variables)}
        self.substitution = {a: SinCos(s=self.variables[2 * i + 1], c=self.variables[2 * i])
                             for i, a in enumerate(self.angles)}
        self.values = list(values)

    def of(self, expression) -> dict:
        if not isinstance(expression, Expression):
            expression = Expression(expression)
        e = Substitute(expression, self.substitution)
        polynomial = Polynomial(e, Variables(self.variables))
        terms = {}
        for monomial, coefficient in polynomial.monomial_to_coefficient_map().items():
            exps = [0] * len(self.variables)
            for var, power in monomial.get_powers().items():
                exps[self.index[var.get_id()]] = power
            terms[tuple(exps)] = float(coefficient.Evaluate())
        # Each coefficient is the result of the plant's arithmetic at the scale of the largest:
        # one that is rounding of it (Drake's expansion leaves such residues) is dropped.
        scale = max([abs(a) for a in terms.values()] + [0.0])
        return _canonical({e: (a, scale) for e, a in terms.items()}, self.pairs)

    def constant(self, value: float) -> dict:
        return {(0,) * len(self.variables): (value, abs(value))}

    def depends_only_on(self, poly: dict, allowed) -> bool:
        allowed = set(allowed)
        return all(all(p == 0 or k in allowed for k, p in enumerate(e)) for e in poly)

    def linear_row(self, poly: dict, variables) -> np.ndarray:
        """Coefficients of ``variables`` in a polynomial that is linear in them (ValueError else)."""
        position = {self.index[v.get_id()]: k for k, v in enumerate(variables)}
        row = np.zeros(len(variables))
        for e, (a, _) in poly.items():
            used = [k for k, p in enumerate(e) if p]
            if len(used) != 1 or e[used[0]] != 1 or used[0] not in position:
                raise ValueError("not linear")
            row[position[used[0]]] += a
        return row

    def expression(self, poly: dict) -> Expression:
        """Σ over trigonometric monomials t of t · (polynomial in the other variables)."""
        groups: dict = {}
        n_trig = 2 * self.pairs
        for e, (a, _) in sorted(poly.items()):
            groups.setdefault(e[:n_trig], []).append((e[n_trig:], a))
        total = Expression(0.0)
        for trig, terms in groups.items():
            inner = Expression(0.0)
            for rest, a in terms:
                term = Expression(a)
                for value, power in zip(self.values[n_trig:], rest):
                    if power:
                        term = term * value ** power
                inner = inner + term
            factor = Expression(1.0)
            for value, power in zip(self.values[:n_trig], trig):
                if power:
                    factor = factor * value ** power
            total = total + factor * inner
        return total


def _dot(row, variables) -> Expression:
    """Σ row_k variables_k over the nonzero coefficients."""
    total = Expression(0.0)
    for coefficient, variable in zip(row, variables):
        if coefficient != 0:
            total = total + coefficient * variable
    return total


def _evaluate(expressions, env) -> np.ndarray:
    return np.array([e.Evaluate(env) for e in np.asarray(expressions).ravel()]).reshape(np.shape(expressions))


_STRUCTURE = ("the mass matrix is not [[M + J_m, M], [M, M]] with a constant diagonal J_m in the "
              "motor/spring coordinates")


def symbolic_arm_dynamics(params: ArmParameters, urdf_path: str | None = None,
                          check_states: int = 5, seed: int = 0) -> SymbolicArmDynamics:
    """x' = f(x, u, Q) of the arm's URDF MultibodyPlant as symbolic expressions (module doc).

    ``check_states`` random states and inputs are compared with the MultibodyPlant's
    derivatives (relative tolerance ``CHECK_TOLERANCE``); ``SymbolicStructureError`` when the
    URDF does not have the motor/spring structure.
    """
    start = time.perf_counter()
    plant, idx = add_arm_plant(None, params, urdf_path=urdf_path)
    nj, nq, nv = params.num_joints, plant.num_positions(), plant.num_velocities()
    mp, sp, mv, sv = idx.motor_positions, idx.spring_positions, idx.motor_velocities, idx.spring_velocities
    if not plant.IsVelocityEqualToQDot():
        raise SymbolicStructureError("the plant's q' is not its velocity vector")
    sym = plant.ToSymbolic()
    x = MakeVectorVariable(nq + nv, "x")
    u = MakeVectorVariable(nj, "u")
    Q = MakeVectorVariable(nv, "Q")
    qd, vd = x[:nq], x[nq:]
    # Intermediate variables, replaced by their expressions of x, u, Q at the end.
    r = MakeVectorVariable(nj, "r")             # linear part of the link rows r_δ
    theta = MakeVectorVariable(nj, "theta")     # link angles q_i = φ_i + δ_i
    omega = MakeVectorVariable(nj, "omega")     # link rates q_i' = φ_i' + δ_i'
    trig = MakeVectorVariable(2 * nj, "cs")     # (cos θ_i, sin θ_i)
    drake = list(vd) + list(qd) + list(Q) + list(u)
    variables = list(trig) + list(omega) + list(r) + drake
    values = [f(t) for t in theta for f in (cos, sin)] + list(omega) + list(r) + drake
    P = _Polynomials(theta, variables, values)
    rigid = range(3 * nj)                       # positions of (c, s) and ω in ``variables``
    r_at = 3 * nj

    # Springs and joint damping (force elements) at the actual Drake state.
    context = sym.CreateDefaultContext()
    sym.SetPositions(context, qd)
    sym.SetVelocities(context, vd)
    forces = MultibodyForces_[Expression](sym)
    sym.CalcForceElementsContribution(context, forces)
    tau_elements = forces.generalized_forces()

    # Rigid-body terms at positions (θ, 0) and velocities (ω, 0); θ_1 = 0 for M and C_d v_d.
    def collapsed(first):
        c = sym.CreateDefaultContext()
        positions = np.array([Expression(0.0)] * nq, dtype=object)
        velocities = np.array([Expression(0.0)] * nv, dtype=object)
        for i in range(nj):
            positions[mp[i]] = Expression(theta[i]) if i or first else Expression(0.0)
            velocities[mv[i]] = Expression(omega[i])
        sym.SetPositions(c, positions)
        sym.SetVelocities(c, velocities)
        return c

    rotated = collapsed(first=False)
    Md = [[P.of(e) for e in row] for row in sym.CalcMassMatrix(rotated)]
    bias = sym.CalcBiasTerm(rotated)
    gravity = sym.CalcGravityGeneralizedForces(collapsed(first=True))
    B = plant.MakeActuationMatrix()
    rhs = [_combine(_combine(P.of(_dot(B[k], u) + Q[k] + tau_elements[k]), P.of(gravity[k])), P.of(bias[k]), -1.0)
           for k in range(nv)]

    # M_d in (φ, δ) blocks: M_φδ = M_δδ = M(q), M_φφ − M_δδ = J_m, constant diagonal.
    J = np.zeros(nj)
    for i in range(nj):
        for j in range(nj):
            scale = max([abs(c) for c, _ in Md[sv[i]][sv[j]].values()] + [1.0])
            coupling = _combine(Md[mv[i]][sv[j]], Md[sv[i]][sv[j]], -1.0)
            motor = _combine(Md[mv[i]][mv[j]], Md[sv[i]][sv[j]], -1.0)
            constant = motor.pop((0,) * len(variables), (0.0, 0.0))[0]
            residue = [abs(c) for c, _ in list(coupling.values()) + list(motor.values())]
            if max(residue + [0.0]) > 1e-12 * scale or (i != j and abs(constant) > 1e-12 * scale) \
                    or (i == j and not constant > 0):
                raise SymbolicStructureError(_STRUCTURE)
            J[i] = constant if i == j else J[i]
    M_link = [[Md[sv[i]][sv[j]] for j in range(nj)] for i in range(nj)]

    # Motor rows: φ'' = (r_φ − r_δ) / J_m, linear in x, u, Q (the rigid-body parts of the motor
    # and link rows are equal). Link rows: r_δ = r + R(θ, ω), r linear in x, u, Q.
    z = list(x) + list(u) + list(Q)
    phi_dd, r_values, rigid_terms = [], [], []
    try:
        for i in range(nj):
            phi_dd.append(_dot(P.linear_row(_scaled(_combine(rhs[mv[i]], rhs[sv[i]], -1.0), 1.0 / J[i]), z), z))
            linear = {e: c for e, c in rhs[sv[i]].items() if any(e) and not any(e[k] for k in rigid)}
            rest = {e: c for e, c in rhs[sv[i]].items() if e not in linear}
            r_values.append(_dot(P.linear_row(linear, z), z))
            if not P.depends_only_on(rest, rigid):
                raise ValueError("mixed terms")
            rigid_terms.append(rest)
    except ValueError:
        raise SymbolicStructureError("the motor rows are not J_m φ'' = τ + terms linear in the state and "
                                     "inputs, or the link rows mix rigid-body terms with the springs") from None
    substitution = {r[i]: r_values[i] for i in range(nj)}
    substitution |= {theta[i]: qd[mp[i]] + qd[sp[i]] for i in range(nj)}
    substitution |= {omega[i]: vd[mv[i]] + vd[sv[i]] for i in range(nj)}

    def final(poly: dict) -> Expression:
        return P.expression(poly).Substitute(substitution)

    # q'' = adj M (r + R) / det M on the reduced polynomials; of two equal forms of each
    # numerator (expanded, or Σ_j cofactor_ij · (r_j + R_j)) the smaller tree is kept.
    memo: dict = {}
    everything = tuple(range(nj))
    det = final(_determinant(M_link, everything, everything, P.pairs, memo))
    unit = (0,) * len(variables)
    q_dd = []
    for i in range(nj):
        expanded, factored = {}, Expression(0.0)
        for j in range(nj):
            rows = tuple(k for k in everything if k != j)
            cols = tuple(k for k in everything if k != i)
            cofactor = _determinant(M_link, rows, cols, P.pairs, memo) if nj > 1 else P.constant(1.0)
            cofactor = _scaled(cofactor, (-1.0) ** (i + j))
            r_j = {unit[:r_at + j] + (1,) + unit[r_at + j + 1:]: (1.0, 1.0)}
            force = _combine(rigid_terms[j], r_j)
            expanded = _combine(expanded, _product(cofactor, force, P.pairs))
            factored = factored + final(cofactor) * final(force)
        expanded = final(expanded)
        numerator = expanded if expression_size(expanded) <= expression_size(factored) else factored
        q_dd.append(numerator / det)
    vdot = np.empty(nv, dtype=object)
    vdot[mv] = phi_dd
    vdot[sv] = [q_dd[i] - phi_dd[i] for i in range(nj)]
    derivatives = np.concatenate([np.array([Expression(v) for v in vd]), vdot])
    dynamics = SymbolicArmDynamics(state=x, actuation=u, generalized_force=Q, derivatives=derivatives,
                                   mass_matrix=np.array([[final(e) for e in row] for row in M_link]),
                                   motor_inertia=J, indices=idx)
    if check_states > 0:
        error = derivative_mismatch(dynamics, plant, np.random.default_rng(seed), check_states)
        if not error <= CHECK_TOLERANCE:
            raise SymbolicStructureError(f"its derivatives differ from the MultibodyPlant's by {error:.2g} "
                                         "(relative; the motor and spring joints must be coaxial, the rotors "
                                         "massless)")
    dynamics.build_time_s = time.perf_counter() - start
    return dynamics


def random_state_and_inputs(rng, indices: ArmIndices):
    """A random Drake state [q_d; v_d], actuation u and generalized force Q of the arm's scale.

    Motor angles in ±π, spring deflections δ in ±0.05 rad, rates in ±3 rad/s, torques in
    ±100 N m, generalized forces in ±50 N m.
    """
    nj, nq, nv = indices.num_joints, indices.num_positions, indices.num_velocities
    q = rng.uniform(-np.pi, np.pi, nq)
    q[indices.spring_positions] = rng.uniform(-0.05, 0.05, nj)
    v = rng.uniform(-3.0, 3.0, nv)
    return np.concatenate([q, v]), rng.uniform(-100, 100, nj), rng.uniform(-50, 50, nv)


def derivative_mismatch(dynamics: SymbolicArmDynamics, plant, rng, samples: int) -> float:
    """Largest |f_sym − f_MBP| / max|f_MBP| over ``samples`` random states and inputs."""
    context = plant.CreateDefaultContext()
    worst = 0.0
    for _ in range(samples):
        xs, us, Qs = random_state_and_inputs(rng, dynamics.indices)
        plant.SetPositionsAndVelocities(context, xs)
        plant.get_actuation_input_port().FixValue(context, us)
        plant.get_applied_generalized_force_input_port().FixValue(context, Qs)
        reference = plant.EvalTimeDerivatives(context).CopyToVector()
        env = (dict(zip(dynamics.state, xs)) | dict(zip(dynamics.actuation, us))
               | dict(zip(dynamics.generalized_force, Qs)))
        value = _evaluate(dynamics.derivatives, env)
        worst = max(worst, float(np.abs(value - reference).max() / np.abs(reference).max()))
    return worst


def _equations_of_motion(dynamics: SymbolicArmDynamics, friction) -> SymbolicVectorSystem:
    """The ``SymbolicVectorSystem`` of ``dynamics`` (input [u; Q], output the state), with the
    friction law's Q_f(x) inside (Q = Q_f(x) + Q_ext) where ``friction`` is given, sums collected."""
    derivatives = dynamics.derivatives
    if friction is not None:
        total = {q: Expression(q) + f for q, f in zip(dynamics.generalized_force, friction)}
        derivatives = np.array([e.Substitute(total) for e in derivatives])
    derivatives = np.array([collected_sums(e) for e in derivatives])
    return SymbolicVectorSystem(state=dynamics.state, input=dynamics.inputs, dynamics=derivatives,
                                output=dynamics.state)


class _ArmPlantMethods:
    """The MultibodyPlant methods the arm's diagrams call, for the symbolic plant's forms."""

    def num_positions(self) -> int:
        return self._nq

    def num_velocities(self) -> int:
        return self._nv

    def num_actuated_dofs(self) -> int:
        return self._nu

    def _init_sizes(self, dynamics: SymbolicArmDynamics, friction) -> tuple[int, int]:
        self.dynamics = dynamics
        self.indices = dynamics.indices
        nj, nv = len(dynamics.actuation), len(dynamics.generalized_force)
        self._nq, self._nv, self._nu = dynamics.indices.num_positions, nv, nj
        self.includes_friction = friction is not None
        return nj, nv


class SymbolicArmPlant(_ArmPlantMethods, Diagram):
    """The arm's equations of motion (``symbolic_arm_dynamics``) as a C++ ``SymbolicVectorSystem``.

    Continuous, no period. Inputs ``actuation`` (n, link-side motor torques τ) and
    ``applied_generalized_force`` (2n, Drake's generalized forces); output ``state`` (4n,
    Drake's [q_d; v_d]): the MultibodyPlant's ports, layout and units. A ``Multiplexer`` stacks
    the two inputs into the system's one input. Also has the MultibodyPlant methods the arm's
    diagrams call (``SetPositionsAndVelocities``, ``num_positions`` …). A diagram of its own, for
    use on its own; ``add_symbolic_arm_plant`` adds the same two systems to a builder flat
    (``SymbolicArmSystems``).
    """

    def __init__(self, dynamics: SymbolicArmDynamics, friction=None):
        """``friction``: the generalized friction forces Q_f(x) (2n expressions of the state,
        ``friction_disturbance.friction_expressions``) evaluated inside the equations, Q = Q_f(x)
        + Q_ext: ``applied_generalized_force`` is then the external force Q_ext alone (one C++
        system on the derivative path instead of the friction path's four)."""
        super().__init__()
        nj, nv = self._init_sizes(dynamics, friction)
        builder = DiagramBuilder()
        self.equations = builder.AddNamedSystem("equations_of_motion", _equations_of_motion(dynamics, friction))
        mux = builder.AddNamedSystem("inputs", Multiplexer([nj, nv]))
        builder.Connect(mux.get_output_port(), self.equations.get_input_port())
        self._actuation = builder.ExportInput(mux.get_input_port(0), "actuation")
        self._force = builder.ExportInput(mux.get_input_port(1), "applied_generalized_force")
        self._state = builder.ExportOutput(self.equations.get_output_port(), "state")
        builder.BuildInto(self)

    def get_actuation_input_port(self):
        return self.get_input_port(self._actuation)

    def get_applied_generalized_force_input_port(self):
        return self.get_input_port(self._force)

    def get_state_output_port(self):
        return self.get_output_port(self._state)

    def SetPositionsAndVelocities(self, context, x) -> None:
        """Set Drake's [q_d; v_d] in this plant's context (as the MultibodyPlant's method)."""
        self.GetMutableSubsystemContext(self.equations, context).SetContinuousState(np.asarray(x, dtype=float))

    def GetPositionsAndVelocities(self, context) -> np.ndarray:
        return self.GetSubsystemContext(self.equations, context).get_continuous_state_vector().CopyToVector()


class SymbolicArmSystems(_ArmPlantMethods):
    """``SymbolicArmPlant``'s two systems added to a builder flat, ``name`` (the equations) and
    ``name``_inputs (the multiplexer), with the plant's ports and the methods the arm's diagrams
    call: the handle ``add_symbolic_arm_plant`` returns. No sub-diagram on the derivative path:
    Drake's change propagation through one cost the 10 s symbolic flagship about 5 % (RK2: 42.0x
    against 44.2x flat, one BLAS thread). Not a System itself: its "context" is the equations'
    context (``GetMyMutableContextFromRoot``), which the state methods check; the input ports
    belong to ``inputs`` (fix a value in ``inputs.GetMyMutableContextFromRoot(root)``), and the
    diagram's subsystem named ``name`` is the bare ``SymbolicVectorSystem``. For a plant that is
    one System, use ``SymbolicArmPlant``."""

    def __init__(self, builder: DiagramBuilder, dynamics: SymbolicArmDynamics, friction=None,
                 name: str = "flexible_arm"):
        nj, nv = self._init_sizes(dynamics, friction)
        self.equations = builder.AddNamedSystem(name, _equations_of_motion(dynamics, friction))
        self.inputs = builder.AddNamedSystem(f"{name}_inputs", Multiplexer([nj, nv]))
        builder.Connect(self.inputs.get_output_port(), self.equations.get_input_port())

    def get_name(self) -> str:
        return self.equations.get_name()

    def get_actuation_input_port(self):
        return self.inputs.get_input_port(0)

    def get_applied_generalized_force_input_port(self):
        return self.inputs.get_input_port(1)

    def get_state_output_port(self):
        return self.equations.get_output_port()

    def GetMyContextFromRoot(self, root_context):
        return self.equations.GetMyContextFromRoot(root_context)

    def GetMyMutableContextFromRoot(self, root_context):
        return self.equations.GetMyMutableContextFromRoot(root_context)

    def SetPositionsAndVelocities(self, context, x) -> None:
        """Set Drake's [q_d; v_d] in the equations' context (as the MultibodyPlant's method; another
        system's context, the root's among them, is refused as the MultibodyPlant refuses it)."""
        self.equations.ValidateContext(context)
        context.SetContinuousState(np.asarray(x, dtype=float))

    def GetPositionsAndVelocities(self, context) -> np.ndarray:
        self.equations.ValidateContext(context)
        return context.get_continuous_state_vector().CopyToVector()

    def EvalTimeDerivatives(self, context):
        return self.equations.EvalTimeDerivatives(context)


def add_symbolic_arm_plant(builder: DiagramBuilder | None, params: ArmParameters,
                           name: str = "flexible_arm", urdf_path: str | None = None, friction=None):
    """The arm as ``SymbolicArmSystems`` added to ``builder`` (a ``SymbolicArmPlant`` diagram when
    ``builder`` is None), or the MultibodyPlant with a ``SymbolicPlantFallback`` warning.

    Same arguments as ``arm_plant.add_arm_plant``, and like it returns (plant, ``ArmIndices``); in a
    builder the plant is the ``SymbolicArmSystems`` handle (its ports and state methods, not a
    System: see there).
    Falls back above ``MAX_SYMBOLIC_JOINTS`` joints and for a URDF without the motor/spring
    structure; the warning's one line says which. ``friction``: a function (params, indices,
    state variables) → Q_f of the friction law the equations then include (``SymbolicArmPlant``).
    """
    reason = None
    if params.num_joints > MAX_SYMBOLIC_JOINTS:
        reason = (f"sim.plant = \"symbolic\": the arm has {params.num_joints} joints and the symbolic plant is "
                  f"faster than the MultibodyPlant up to {MAX_SYMBOLIC_JOINTS} only; using the MultibodyPlant")
    else:
        try:
            dynamics = symbolic_arm_dynamics(params, urdf_path=urdf_path)
        except SymbolicStructureError as err:
            reason = (f"sim.plant = \"symbolic\": the arm cannot be written symbolically ({err}); "
                      "using the MultibodyPlant")
    if reason is not None:
        warnings.warn(reason, SymbolicPlantFallback, stacklevel=2)
        return add_arm_plant(builder, params, name=name, urdf_path=urdf_path)
    law = None if friction is None else friction(params, dynamics.indices, dynamics.state)
    if builder is not None:
        return SymbolicArmSystems(builder, dynamics, law, name=name), dynamics.indices
    plant = SymbolicArmPlant(dynamics, law)
    plant.set_name(name)
    return plant, dynamics.indices
