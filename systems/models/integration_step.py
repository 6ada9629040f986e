"""A fixed integration step for any arm, from its stiffest mode (DESIGN §10; §3 models).

Drake's ``RungeKutta3Integrator`` is a three-stage, third-order method: on ẋ = λx one step
multiplies x by R(hλ), R(z) = 1 + z + z²/2 + z³/6, and it is stable where |R(z)| ≤ 1 (on the
negative real axis up to |z| = 2.5127, on the imaginary axis up to √3). The other explicit
schemes have their own R (``STABILITY_POLYNOMIALS``, checked against Drake's integrators in
``tests/test_integration_step.py``): explicit Euler 1 + z (real axis to 2, never stable on the
imaginary axis), RK2 1 + z + z²/2 (real axis to 2), Bogacki–Shampine 3 the same as RK3 at
fixed steps, RK5 (Dormand–Prince) the Taylor polynomial of degree 5 + z⁶/600. The arm's stiffest
modes are those of its §3 linear model (``linear_model_from_mass_matrix``) at rest, in two
versions:

- *free*: the viscous dampings only (the gear modes),
- *stuck*: the smoothed Coulomb friction DC·tanh(v/ε) linearised at v = 0, i.e. the dampings
  D_m + DmC/ε and D_r + DrC/ε; over a light link this is the stiffest mode by far
  (DrC/ε over the smallest inertia).

``stable_step`` is the largest h with |R(hλ)| ≤ 1 for every eigenvalue λ (along each λ's
ray in the complex plane; ``rk3_stable_step`` for RK3). ``choose_fixed_step`` takes a fraction
of it (``default_safety``): ``RK3_SAFETY`` = 2/3 for every scheme but RK2. On RK3, whose R turns
negative on the real axis beyond z = −1.596, the amplification of a stiff real mode is then
R(−1.675) = −0.055 (a 5 % ring, below the exact e^−1.675 = 0.19), whereas at 0.8 of the boundary
R(−2.0) = −1/3. (The same 2/3 is kept for explicit Euler, where it gives R = −1/3 — its
error on the flagship, 11 link counts, halves with the step: the order, not the ring — and for
RK5, whose R stays above 0.17 on its real segment; DESIGN §10.) RK2's R(z) = 1 + z + z²/2
is at least 1/2 on its whole real segment [−2, 0]: it never rings, and what a longer step costs
is the decay of the stiff mode, R → 1 at the boundary. Its fraction ``RK2_SAFETY`` =
(1 + 1/√2)/2 = 0.854 is where R = 3/4, the stiff mode still losing a quarter per step (on the
two-link arm's Coulomb-stuck motor at T_s/4 = 0.5 ms, 0.83 of the limit, R = 0.72). With a
controller period it rounds the step down to T_s / m, m an integer, so that every discrete event
falls on a step. ``check_fixed_step`` warns (``IntegrationStepWarning``) when a user's
fixed step is longer than that safe step. Implicit schemes and error control are not limited
this way and are not checked.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from .design_cache import memoize
from .linear_model import linear_model_from_mass_matrix
from ..plant.parameters import ArmParameters

#: fraction of the stability limit taken as the step where R turns negative on the real axis (module docstring)
RK3_SAFETY = 2.0 / 3.0
#: RK2's fraction: where R(z) = 1 + z + z²/2 = 3/4 on the real axis, z = −(1 + 1/√2) (module docstring)
RK2_SAFETY = (1.0 + 1.0 / math.sqrt(2.0)) / 2.0


class IntegrationStepWarning(UserWarning):
    """A fixed integration step too long for the arm's stiffest mode."""


#: R(z) of each explicit Drake scheme at fixed steps, as coefficients of 1, z, z², …
STABILITY_POLYNOMIALS = {
    "explicit_euler": (1.0, 1.0),
    "runge_kutta2": (1.0, 1.0, 1 / 2),
    "runge_kutta3": (1.0, 1.0, 1 / 2, 1 / 6),
    "bogacki_shampine3": (1.0, 1.0, 1 / 2, 1 / 6),
    "runge_kutta5": (1.0, 1.0, 1 / 2, 1 / 6, 1 / 24, 1 / 120, 1 / 600),
}
#: semi-explicit (symplectic) Euler: v⁺ = v + h v̇(q, v), q⁺ = q + h v⁺. Its step matrix depends on
#: the model's position/velocity structure, not on the eigenvalues alone (``semi_explicit_euler_matrix``)
SEMI_EXPLICIT_EULER = "semi_explicit_euler"
#: every scheme whose fixed step this module limits
CHECKED_SCHEMES = (*STABILITY_POLYNOMIALS, SEMI_EXPLICIT_EULER)
#: schemes without an error estimate: Drake always steps them at the maximum step
NO_ERROR_ESTIMATE = ("explicit_euler", "runge_kutta2", SEMI_EXPLICIT_EULER)
#: schemes with an error estimate among those checked: on a stiff arm from its URDF they switch to error control
ERROR_ESTIMATE = tuple(scheme for scheme in CHECKED_SCHEMES if scheme not in NO_ERROR_ESTIMATE)
#: how the warnings name the schemes
SCHEME_NAMES = {"explicit_euler": "explicit Euler", "runge_kutta2": "RK2", "runge_kutta3": "RK3",
                "bogacki_shampine3": "Bogacki-Shampine 3", "runge_kutta5": "RK5",
                SEMI_EXPLICIT_EULER: "semi-explicit Euler"}


def default_safety(scheme: str) -> float:
    """The fraction of the stability limit ``choose_fixed_step`` takes for ``scheme``: RK2's
    ``RK2_SAFETY`` (its R never turns negative), every other scheme ``RK3_SAFETY``."""
    return RK2_SAFETY if scheme == "runge_kutta2" else RK3_SAFETY


def _coefficients(scheme: str):
    try:
        return STABILITY_POLYNOMIALS[scheme]
    except KeyError:
        raise UserInputError(f"integration scheme {scheme!r} has no fixed-step stability polynomial here; "
                             f"known: {', '.join(STABILITY_POLYNOMIALS)}") from None


def amplification(z, scheme: str = "runge_kutta3") -> complex:
    """R(z), the scheme's growth factor per step on ẋ = λx (z = hλ)."""
    z = np.asarray(z, dtype=complex)
    return sum(c * z ** k for k, c in enumerate(_coefficients(scheme)))


def rk3_amplification(z) -> complex:
    """R(z) = 1 + z + z²/2 + z³/6, RK3's growth factor per step on ẋ = λx (z = hλ)."""
    return amplification(z, "runge_kutta3")


def stability_radius(eigenvalue: complex, scheme: str = "runge_kutta3") -> float:
    """|z| where the ray from 0 through ``eigenvalue`` leaves the scheme's stability region.

    inf for λ = 0 (a rigid-body mode does not limit the step); 0 for Re λ > 0 (an unstable
    mode cannot be integrated stably at any step; it is not the integrator's to limit) and for
    a ray that leaves the region at once (explicit Euler on an undamped mode).
    """
    lam = complex(eigenvalue)
    if lam == 0:
        return math.inf
    if lam.real > 0:
        return 0.0
    u = lam / abs(lam)
    # |R(r u)|² − 1 = r Q(r), Q(r) = Σ_{m≥1} p_m r^(m−1), p_m = Σ_{j+k=m} c_j c_k Re(u^(j−k)):
    # the constant terms cancel exactly, so Q's sign is right even where |R| is within rounding of 1
    c = np.asarray(_coefficients(scheme))
    p = np.zeros(2 * len(c) - 1)
    for j, cj in enumerate(c):
        for k, ck in enumerate(c):
            p[j + k] += cj * ck * (u ** (j - k)).real
    q_coefficients = p[1:][::-1]              # highest power first, for np.polyval

    def excess(r):
        return np.polyval(q_coefficients, r)

    grid = np.linspace(0.0, 8.0, 8001)        # every scheme here leaves its region before |z| = 8
    values = excess(grid)
    if abs(values[0]) <= 1e-14 and values[1] > 0:   # Q(0) = 2 Re u <= 0 here
        return 0.0                            # outside at once (explicit Euler on an undamped mode)
    above = np.nonzero(values[1:] > 0)[0]
    if above.size == 0:
        return math.inf
    k = above[0] + 1
    return float(_bisect(lambda r: excess(r) > 0, grid[k - 1], grid[k]))


def _bisect(beyond, low: float, high: float) -> float:
    """The boundary in [low, high] where ``beyond`` turns true (false at low, true at high), to
    the last bits, by bisection: the last point found not beyond (here rather than scipy.optimize,
    whose import costs 0.3 s at every build)."""
    for _ in range(200):
        mid = 0.5 * (low + high)
        if mid in (low, high):
            break
        if beyond(mid):
            high = mid
        else:
            low = mid
    return low


def rk3_stability_radius(eigenvalue: complex) -> float:
    """``stability_radius`` for RK3."""
    return stability_radius(eigenvalue, "runge_kutta3")


def stable_step(eigenvalues, scheme: str = "runge_kutta3") -> tuple[float, complex]:
    """(largest h with |R(hλ)| ≤ 1 for all λ, the λ that limits it)."""
    best, limiting = math.inf, 0j
    for lam in np.ravel(eigenvalues):
        if abs(lam) < 1e-9:
            continue
        if lam.real > 0:
            continue  # physically unstable mode (e.g. gravity without feedback): not a step limit
        h = stability_radius(lam, scheme) / abs(lam)
        if h < best:
            best, limiting = h, complex(lam)
    return best, limiting


def rk3_stable_step(eigenvalues) -> tuple[float, complex]:
    """``stable_step`` for RK3."""
    return stable_step(eigenvalues, "runge_kutta3")


def semi_explicit_euler_matrix(A: np.ndarray, h: float) -> np.ndarray:
    """One semi-explicit Euler step of ẋ = A x, x = [positions; velocities], A = [[0, I], [A₂₁, A₂₂]]:
    v⁺ = A₂₁ h q + (I + h A₂₂) v, q⁺ = q + h v⁺ = (I + h² A₂₁) q + h (I + h A₂₂) v."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0] // 2
    I = np.eye(n)
    if A.shape != (2 * n, 2 * n) or not (np.array_equal(A[:n, :n], np.zeros((n, n))) and np.array_equal(A[:n, n:], I)):
        raise UserInputError("semi-explicit Euler needs a model x = [positions; velocities] with A = [[0, I], [., .]]")
    A21, A22 = A[n:, :n], A[n:, n:]
    return np.block([[I + h * h * A21, h * (I + h * A22)], [h * A21, I + h * A22]])


def semi_explicit_euler_stable_step(matrices) -> float:
    """The largest h with ρ(S(h)) ≤ 1 for every A and every shorter step (a log scan from 1e-8 s
    to 10 s, then bisection); inf when no step up to 10 s leaves the region."""
    # an undamped mode sits at ρ = 1 exactly (the scheme is symplectic), a double zero eigenvalue
    # (a rigid-body mode without damping) at 1 + O(√eps): 1e-6 is above that rounding, far below growth
    tolerance = 1e-6

    def stable(h):
        return all(max(abs(np.linalg.eigvals(semi_explicit_euler_matrix(A, h)))) <= 1 + tolerance for A in matrices)

    grid = np.logspace(-8, 1, 181)
    bad = next((k for k, h in enumerate(grid) if not stable(h)), None)
    if bad is None:
        return math.inf
    if bad == 0:
        return 0.0
    return float(_bisect(lambda h: not stable(h), grid[bad - 1], grid[bad]))


def stuck_parameters(params: ArmParameters) -> ArmParameters:
    """The parameters with the Coulomb slope at zero velocity added to the dampings (DC/ε)."""
    if not params.friction:
        return params
    eps = params.coulomb_velocity
    return params.replace(Dm=tuple(np.add(params.Dm, np.asarray(params.DmC) / eps)),
                          Dr=tuple(np.add(params.Dr, np.asarray(params.DrC) / eps)))


def _mass_matrices(params: ArmParameters, mass_matrices) -> np.ndarray:
    M = np.asarray(mass_matrices, dtype=float)
    nj = params.num_joints
    if M.ndim == 2:
        M = M[None]
    if M.ndim != 3 or M.shape[1:] != (nj, nj) or M.shape[0] == 0:
        raise UserInputError(f"mass matrices of shape {M.shape}: need one or more {nj}×{nj} matrices")
    return M


def model_matrices(params: ArmParameters, mass_matrices) -> dict[str, list[np.ndarray]]:
    """A of the free and the stuck §3 models at each given link mass matrix M(q*)."""
    M = _mass_matrices(params, mass_matrices)
    return {name: [linear_model_from_mass_matrix(p, Mi).A for Mi in M]
            for name, p in (("free", params), ("stuck", stuck_parameters(params)))}


def model_eigenvalues(params: ArmParameters, mass_matrices) -> dict[str, np.ndarray]:
    """Eigenvalues of the free and the stuck §3 models at each given link mass matrix M(q*)."""
    return {name: np.concatenate([np.linalg.eigvals(A) for A in matrices])
            for name, matrices in model_matrices(params, mass_matrices).items()}


@dataclass(frozen=True)
class StepChoice:
    """A fixed step and what limits it."""

    step: float                 # the step to use [s]
    stable_step: float          # the scheme's stability limit on the stiffest mode [s]
    stiffest_eigenvalue: complex
    model: str                  # "free" or "stuck": which model holds the limiting mode
    safety: float
    scheme: str = "runge_kutta3"


@memoize   # every build and every simulator asks again for the same arm (23 ms on the two-link arm)
def choose_fixed_step(params: ArmParameters, mass_matrices, *, period: float | None = None,
                      safety: float | None = None, scheme: str = "runge_kutta3") -> StepChoice:
    """The fixed step of ``scheme`` (RK3 unless said) for the arm: ``safety`` (by default the
    scheme's, ``default_safety``) × the stability limit of its stiffest mode.

    ``mass_matrices``: M(q*) (n×n) or several (k×n×n, e.g. along the move: the limit is the
    worst). ``period`` (T_s): the step is rounded down to T_s / m with m an integer.
    """
    if safety is None:
        safety = default_safety(scheme)
    if not (0 < safety <= 1):
        raise UserInputError(f"safety = {safety}: must be in (0, 1]")
    if scheme == SEMI_EXPLICIT_EULER:
        matrices = model_matrices(params, mass_matrices)
        limits = {}
        for name, As in matrices.items():
            eigenvalues = np.concatenate([np.linalg.eigvals(A) for A in As])
            limits[name] = (semi_explicit_euler_stable_step(As), eigenvalues[np.argmax(np.abs(eigenvalues))])
    else:
        _coefficients(scheme)
        eig = model_eigenvalues(params, mass_matrices)
        limits = {name: stable_step(values, scheme) for name, values in eig.items()}
    model = min(limits, key=lambda k: limits[k][0])
    stable, lam = limits[model]
    if not stable > 0:
        raise UserInputError(f"fixed-step {SCHEME_NAMES.get(scheme, scheme)} is unstable on this arm at every step: "
                             f"its {model} model has an undamped mode (λ = {complex(lam):.4g} 1/s); use runge_kutta3 "
                             "or runge_kutta5, or give the joints some damping (plant.Dm, plant.Dr, plant.dn)")
    step = safety * stable
    if period is not None:
        if not (period > 0 and math.isfinite(period)):
            raise UserInputError(f"period = {period}: must be > 0 [s]")
        step = period / max(1, math.ceil(period / step * (1 - 1e-12)))
    return StepChoice(step=float(step), stable_step=float(stable), stiffest_eigenvalue=complex(lam), model=model,
                      safety=float(safety), scheme=scheme)


def check_fixed_step(step: float, params: ArmParameters, mass_matrices, *, safety: float | None = None,
                     key: str = "sim.max_step", scheme: str = "runge_kutta3", name: str | None = None) -> StepChoice:
    """Warn (``IntegrationStepWarning``) when a fixed ``step`` of ``scheme`` exceeds its safe step;
    return the choice. ``name``: how the warning names the scheme (default ``SCHEME_NAMES``)."""
    if not (step > 0 and math.isfinite(step)):
        raise UserInputError(f"{key} = {step}: must be > 0 [s]")
    choice = choose_fixed_step(params, mass_matrices, safety=safety, scheme=scheme)
    if step > choice.step:
        lam = choice.stiffest_eigenvalue
        warnings.warn(
            f"{key} = {step:.3g} s is too coarse for fixed-step {name or SCHEME_NAMES[scheme]} on this arm: its stiffest mode "
            f"({choice.model} model, |λ| = {abs(lam):.3g} 1/s) needs at most {choice.step:.3g} s "
            f"({choice.safety:.2f} of the stability limit {choice.stable_step:.3g} s); use a shorter step "
            + ("or a scheme with error control (e.g. runge_kutta3 with sim.fixed_step = false)"
               if scheme in NO_ERROR_ESTIMATE else "or error control"), IntegrationStepWarning, stacklevel=2)
    return choice
