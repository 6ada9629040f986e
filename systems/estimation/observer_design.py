"""Design of the discrete disturbance observer (DESIGN §6), plain numpy/scipy.

Augmented model x_a = [x; d] with a constant disturbance (d' = 0), ZOH-discretized at T_s::

    x_a(k+1) = A_a x_a(k) + B_a u(k),      y(k) = C_a x_a(k)

Current-estimator form (the observer's event at k T_s *is* the sampler, §6 and the project
timing semantics: the torque input shows u(k−1), the measurement y(k))::

    prediction   x̂a⁻ = A_a x̂a(k−1) + B_a u(k−1)
    correction   x̂a(k) = x̂a⁻ + L (y(k) − C_a x̂a⁻)

The estimation error obeys e(k) = (I − L C_a) A_a e(k−1) = (A_a − L (C_a A_a)) e(k−1), so L
is a state-feedback gain of the dual pair (A_aᵀ, (C_a A_a)ᵀ): ``place_poles(A_aᵀ, (C_a A_a)ᵀ)``
gives Lᵀ directly (no A_a⁻¹ needed; (A_a, C_a A_a) is observable iff (A_a, C_a) is, since
A_a = e^{A T} is invertible).

Disturbance models (where d enters, §1/§6):
  * ``"link"``  — link-side torque, ẋ += E d (n_d = n_j), the paper's model;
  * ``"motor"`` — motor-side torque (link-side units), ẋ += B d (n_d = n_j);
  * ``"both"``  — d = [d_link; d_motor] (n_d = 2 n_j). Needs link *and* motor encoders: with
    either alone the pair d_motor = −d_link (spring wound up against it) is unobservable.
Measurements: ``"motor"`` (φ, the motor encoders, default), ``"link"`` (q) or ``"both"`` ([φ; q]).

ZOH discretization (§3 Eq. 32) is ``discretization.discretize`` (re-exported as :func:`zoh`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..models.discretization import discretize
from ..errors import UserInputError
from ..models.design_cache import memoize
from ..models.linear_model import LinearModel

DISTURBANCE_MODELS = ("link", "motor", "both")
MEASUREMENTS = ("motor", "link", "both")

#: Table 2 "poles of 1st OB" (8 values; the default design adds 0.66, 0.67, see table2_observer_poles).
TABLE2_OBSERVER_POLES = (0.68, 0.69, 0.70, 0.71, 0.72, 0.73, 0.74, 0.75)
#: Relative PBH threshold below which a mode counts as unobservable / unstabilizable (measured on
#: the arm models: observable modes ≥ 3e-7, the unobservable "both"/"motor" direction ≤ 1e-22).
PBH_TOLERANCE = 1e-12


def zoh(A: np.ndarray, B: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretization (§3 Eq. 32) → (A_s, B_s); delegates to ``discretization.discretize``."""
    return discretize(A, B, period)


def check_period(period: float, what: str = "period") -> float:
    period = float(period)
    if not (np.isfinite(period) and period > 0):
        raise UserInputError(f"{what} = {period}: the sampling period must be a finite number > 0 [s]")
    return period


def _choice(value, allowed, what):
    if value not in allowed:
        raise UserInputError(f"{what} = {value!r}: allowed values are {', '.join(map(repr, allowed))}")
    return value


def disturbance_input_matrix(model: LinearModel, disturbance: str = "link") -> np.ndarray:
    """E_d (n × n_d): how the modelled disturbance enters ẋ (§6; order d = [d_link; d_motor])."""
    _choice(disturbance, DISTURBANCE_MODELS, "observer.disturbance")
    return {"link": model.E, "motor": model.B,
            "both": np.hstack([model.E, model.B])}[disturbance].astype(float)


def measurement_matrix(model: LinearModel, measurement: str = "motor") -> np.ndarray:
    """C_meas (p × n) selecting φ (``"motor"``), q (``"link"``) or [φ; q] (``"both"``) (§2)."""
    _choice(measurement, MEASUREMENTS, "observer.measurement")
    nj = model.num_states // 4
    I = np.eye(model.num_states)
    return {"motor": I[:nj], "link": I[nj:2 * nj], "both": I[:2 * nj]}[measurement]


def table2_observer_poles(num_states: int) -> np.ndarray:
    """Default observer poles (§6): Table 2's 0.68 … 0.75 continued downwards in steps of 0.01.

    ``num_states`` poles 0.75 − 0.01 (num_states − 1), …, 0.74, 0.75: for the 10-state default
    (2 joints, link disturbance) that is Table 2 plus the two extra poles 0.66 and 0.67.
    """
    k = np.arange(num_states)[::-1]
    return np.round(0.75 - 0.01 * k, 10)


def augmented_discrete_model(model: LinearModel, period: float = 2e-3, disturbance: str = "link",
                             measurement: str = "motor"):
    """(A_a, B_a, C_a) of x_a = [x; d], d' = 0, ZOH-discretized at T_s (§6)."""
    period = check_period(period, "timing.Ts")
    Ed = disturbance_input_matrix(model, disturbance)
    Cm = measurement_matrix(model, measurement)
    n, nd, m = model.num_states, Ed.shape[1], model.num_inputs
    Ac = np.zeros((n + nd, n + nd))
    Ac[:n, :n], Ac[:n, n:] = model.A, Ed
    Bc = np.vstack([model.B, np.zeros((nd, m))])
    A_a, B_a = zoh(Ac, Bc, period)
    C_a = np.hstack([Cm, np.zeros((Cm.shape[0], nd))])
    return A_a, B_a, C_a


def unobservable_modes(A: np.ndarray, C: np.ndarray, tol: float = PBH_TOLERANCE) -> np.ndarray:
    """Eigenvalues λ of A with σ_min([λI − A; C]) ≤ tol·‖[A; C]‖ (PBH test)."""
    n = A.shape[0]
    stacked_norm = np.linalg.norm(np.vstack([A, C]), 2)
    bad = []
    for lam in np.linalg.eigvals(A):
        s = np.linalg.svd(np.vstack([lam * np.eye(n) - A, C]), compute_uv=False)[-1]
        if s <= tol * stacked_norm:
            bad.append(lam)
    return np.asarray(bad)


def check_poles(poles, num_states: int, num_outputs: int, what: str = "observer.poles") -> np.ndarray:
    """Validate discrete poles for place_poles; one-line UserInputError per mistake."""
    try:
        p = np.asarray(poles, dtype=complex)
    except (TypeError, ValueError):
        p = None
    if p is None or p.ndim > 1:    # a list of lists was flattened silently
        def plain(v):
            return [plain(x) for x in v] if isinstance(v, (list, tuple)) else v
        shown = plain(poles)
        raise UserInputError(f"{what} = {shown!r}: must be a list of numbers") from None
    p = p.ravel()
    if p.size != num_states:
        raise UserInputError(f"{what} has {p.size} values; the augmented model has {num_states} states, "
                             f"so it needs exactly {num_states}")
    if not np.all(np.isfinite(p)):
        raise UserInputError(f"{what}: every pole must be finite")
    if np.any(np.abs(p) >= 1):
        raise UserInputError(f"{what} = {_fmt(p)}: every discrete pole needs |p| < 1 (stable observer)")
    tol = 1e-12
    cplx = p[np.abs(p.imag) > tol]
    for z in cplx:
        if np.sum(np.abs(p - z) <= tol) != np.sum(np.abs(p - np.conj(z)) <= tol):
            raise UserInputError(f"{what}: complex pole {z:.6g} needs its conjugate {np.conj(z):.6g} "
                                 "as often as itself")
    for z in p:
        count = int(np.sum(np.abs(p - z) <= tol))
        if count > num_outputs:
            raise UserInputError(f"{what}: pole {_fmt([z])} is repeated {count} times; with "
                                 f"{num_outputs} measured outputs a pole may repeat at most {num_outputs} times")
    return np.where(np.abs(p.imag) > tol, p, p.real)


def _fmt(p) -> str:
    p = np.asarray(p)
    if np.all(p.imag == 0):
        return "[" + ", ".join(f"{v:.6g}" for v in p.real) + "]"
    return "[" + ", ".join(f"{v:.6g}" for v in p) + "]"


def match_poles(achieved, requested) -> float:
    """Largest |achieved − requested| after optimally pairing the two sets."""
    from scipy.optimize import linear_sum_assignment   # scipy.optimize costs 0.3 s to import: only here

    a, r = np.asarray(achieved, complex), np.asarray(requested, complex)
    cost = np.abs(a[:, None] - r[None, :])
    i, j = linear_sum_assignment(cost)
    return float(cost[i, j].max())


def _require_observable(A_a, C_a, detectable: bool = False) -> None:
    """A one-line UserInputError when (A_a, C_a) has an unobservable mode (PBH test), or with
    ``detectable`` (a Kalman filter) only one on or outside the unit circle."""
    bad = unobservable_modes(A_a, C_a)
    if detectable:
        bad = bad[np.abs(bad) >= 1 - 1e-9]
    if bad.size:
        raise UserInputError(f"observer: (A_a, C_a) is not observable (mode(s) at z = {_fmt(bad)}); "
                             "measure more outputs or model fewer disturbance states")


def _check_disturbance_model(disturbance: str, measurement: str) -> None:
    """observer.disturbance = "both" needs motor and link encoders: with one kind the pair
    d_motor = −d_link is unobservable, whatever the numbers say (a Riccati equation may still
    return: at 8 ms on the linear plant it did, with gains that drove the torque to 1.6 kN m)."""
    if disturbance == "both" and measurement != "both":
        raise UserInputError(f"observer.disturbance = \"both\" with feedback.measurement = \"{measurement}\": a "
                             "motor-side and a link-side disturbance are not told apart by one kind of encoder "
                             "(d_motor = -d_link is unobservable); set feedback.measurement = \"both\" or "
                             "observer.disturbance = \"link\" or \"motor\"")


def observer_gain(A_a: np.ndarray, C_a: np.ndarray, poles, tolerance: float = 1e-3) -> np.ndarray:
    """Current-estimator gain L with eig((I − L C_a) A_a) = poles (§6).

    Dual placement: (I − L C_a) A_a = A_a − L (C_a A_a), so Lᵀ = place_poles(A_aᵀ, (C_a A_a)ᵀ).
    Raises UserInputError when (A_a, C_a) is unobservable or the poles are invalid.
    """
    A_a, C_a = np.asarray(A_a, float), np.asarray(C_a, float)
    na = A_a.shape[0]
    poles = check_poles(poles, na, np.linalg.matrix_rank(C_a))
    _require_observable(A_a, C_a)
    from scipy.signal import place_poles  # here: scipy.signal costs 0.5 s to import (sweep workers)

    with warnings.catch_warnings():
        # YT's robustness iteration rarely meets its own tolerance here (more iterations do not
        # improve cond(V) for these models, measured); the poles are still placed.
        warnings.simplefilter("ignore", UserWarning)
        try:
            result = place_poles(A_a.T, (C_a @ A_a).T, poles, method="YT", maxiter=5)
        except ValueError as exc:
            raise UserInputError(f"observer.poles: pole placement failed ({exc})") from None
    L = np.real(result.gain_matrix.T)
    achieved = np.linalg.eigvals((np.eye(na) - L @ C_a) @ A_a)
    # Clustered poles with few outputs are very sensitive (Table 2 / motor encoders: cond(V) ≈ 3e11,
    # rounding L alone moves them by ~3e-6), so only a gross miss counts as failure.
    if match_poles(achieved, poles) > tolerance:
        raise UserInputError(f"observer.poles: placement missed the requested poles (got {_fmt(achieved)})")
    return L


def kalman_gain(A_a: np.ndarray, C_a: np.ndarray, W: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Steady-state current-estimator (filter) gain L = P C_aᵀ (C_a P C_aᵀ + V)⁻¹ (§6).

    P is the prior covariance of x_a(k+1) = A_a x_a(k) + w, y = C_a x_a + ν (cov w = W, cov ν = V),
    the stabilizing solution of the filter Riccati equation (``solve_discrete_are`` on the dual
    pair). The error transition (I − L C_a) A_a is then stable.
    """
    import scipy.linalg

    A_a, C_a, W, V = (np.atleast_2d(np.asarray(M, float)) for M in (A_a, C_a, W, V))
    # Whiten the measurements (y → S y with S Sᵀ = V⁻¹) so that the Riccati equation is well scaled:
    # encoder variances ~1e-12 rad² beside process terms ~1e-3 lose digits otherwise.
    S = np.linalg.inv(np.linalg.cholesky(V))
    Cw = S @ C_a
    try:
        P = scipy.linalg.solve_discrete_are(A_a.T, Cw.T, W, np.eye(C_a.shape[0]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UserInputError(f"observer: the Kalman filter Riccati equation has no stabilizing solution ({exc})") from None
    return np.linalg.solve(Cw @ P @ Cw.T + np.eye(C_a.shape[0]), Cw @ P).T @ S


def quantization_noise(resolution) -> np.ndarray:
    """Covariance Δ²/12 of a uniform quantization error per channel of resolution Δ [rad]."""
    return np.diag(np.asarray(resolution, float) ** 2 / 12.0)


#: the friction rule's time [s]: joint i's disturbance random walk reaches its Coulomb friction
#: DmC_i + DrC_i (one standard deviation) in this time (§6)
FRICTION_WALK_TIME = 16.0


def friction_disturbance_noise(DmC, DrC) -> np.ndarray:
    """Random-walk intensities q_i = (DmC_i + DrC_i)² / 16 s [(N m)²/s] of the friction rule (§6):
    the unknown torque the observer follows is mostly friction the model compensation gets wrong,
    so each joint's walk reaches its own Coulomb friction level in FRICTION_WALK_TIME. For Table 1
    [48.7, 18.4]; the two-joint default, chosen on the flagship for the peak after the step and
    robustness to model error (§7.3), is [300, 40])."""
    level = np.asarray(DmC, float).ravel() + np.asarray(DrC, float).ravel()
    if not np.all(level > 0):
        raise UserInputError(f"observer.disturbance_noise = []: the friction rule needs DmC + DrC > 0 on every "
                             f"joint (got {level.tolist()} N m); give one intensity per joint [(N m)^2/s]")
    return level ** 2 / FRICTION_WALK_TIME


@memoize
def design_kalman_observer(model: LinearModel, period: float, resolution, disturbance_noise,
                           disturbance: str = "link", measurement: str = "motor",
                           torque_noise=0.0) -> "ObserverDesign":
    """Augmented model (§6) with a Kalman gain: measurement noise Δ²/12 from the encoder
    resolution, the disturbance a random walk of intensity ``disturbance_noise`` [(N m)²/s]
    per disturbance channel (process covariance T_s q on d) and, with ``torque_noise`` q_t (one
    value or one per joint), an unmodelled motor torque (T_s B diag(q_t) Bᵀ on the plant states)."""
    A_a, B_a, C_a = augmented_discrete_model(model, period, disturbance, measurement)
    n = model.num_states
    na = A_a.shape[0]
    q = np.asarray(disturbance_noise, float).ravel()
    if q.size and (na - n) % q.size == 0:   # one value, one per joint (tiled for "both"), or per channel
        q = np.tile(q, (na - n) // q.size)
    if q.size != na - n:
        raise UserInputError(f"observer.disturbance_noise has {q.size} values; it needs 1, one per joint or "
                             f"{na - n} (one per disturbance channel)")
    if not np.all(np.isfinite(q)) or np.any(q <= 0):
        raise UserInputError(f"observer.disturbance_noise = {q.tolist()}: every value must be > 0 [(N m)^2/s]")
    W = np.zeros((na, na))
    W[n:, n:] = np.diag(q) * period
    qt = np.broadcast_to(np.asarray(torque_noise, float), (model.num_inputs,))
    if not np.all(np.isfinite(qt)) or np.any(qt < 0):
        raise UserInputError(f"observer.torque_noise = {qt.tolist()}: every value must be >= 0 [(N m)^2 s]")
    if np.ndim(torque_noise) == 0 and torque_noise:  # unmodelled motor torque: T_s q_t B Bᵀ on the plant states
        W[:n, :n] += float(torque_noise) * period * (model.B @ model.B.T)
    elif np.any(qt):                                  # one intensity per joint: T_s B diag(q_t) Bᵀ
        W[:n, :n] += period * (model.B @ np.diag(qt) @ model.B.T)
    res = np.asarray(resolution, float).ravel()
    if res.size != C_a.shape[0] or np.any(res <= 0):
        raise UserInputError(f"observer: need {C_a.shape[0]} positive encoder resolutions, got {res.tolist()}")
    _check_disturbance_model(disturbance, measurement)
    try:
        L = kalman_gain(A_a, C_a, W, quantization_noise(res))
    except UserInputError:   # say why where the cause is an undetectable mode (the Riccati's message hid it)
        _require_observable(A_a, C_a, detectable=True)
        raise
    poles = np.linalg.eigvals((np.eye(na) - L @ C_a) @ A_a)
    return ObserverDesign(A_a=A_a, B_a=B_a, C_a=C_a, L=L, poles=poles, period=float(period),
                          disturbance=disturbance, measurement=measurement, num_states=n,
                          num_disturbances=na - n)


@dataclass(frozen=True)
class ObserverDesign:
    """Everything the observer needs, precomputed (§6)."""

    A_a: np.ndarray   # (n_a × n_a) augmented ZOH transition
    B_a: np.ndarray   # (n_a × m)
    C_a: np.ndarray   # (p × n_a)
    L: np.ndarray     # (n_a × p) current-estimator gain
    # eig((I − L C_a) A_a): the requested poles (pole placement, checked to be reached), the achieved ones (Kalman)
    poles: np.ndarray
    period: float
    disturbance: str
    measurement: str
    num_states: int        # n (plant states)
    num_disturbances: int  # n_d

    @property
    def num_augmented_states(self) -> int:
        return self.A_a.shape[0]

    @property
    def num_outputs(self) -> int:
        return self.C_a.shape[0]

    @property
    def error_dynamics(self) -> np.ndarray:
        """(I − L C_a) A_a, the estimation-error transition matrix."""
        return (np.eye(self.num_augmented_states) - self.L @ self.C_a) @ self.A_a


@memoize
def design_disturbance_observer(model: LinearModel, period: float = 2e-3, poles=None,
                                disturbance: str = "link", measurement: str = "motor",
                                tolerance: float = 1e-3) -> ObserverDesign:
    """Augmented model + gain (§6). ``poles=None`` → :func:`table2_observer_poles`."""
    A_a, B_a, C_a = augmented_discrete_model(model, period, disturbance, measurement)
    na = A_a.shape[0]
    if poles is None:
        poles = table2_observer_poles(na)
    _check_disturbance_model(disturbance, measurement)   # before observer_gain's generic PBH message
    L = observer_gain(A_a, C_a, poles, tolerance)
    n = model.num_states
    return ObserverDesign(A_a=A_a, B_a=B_a, C_a=C_a, L=L,
                          poles=check_poles(poles, na, C_a.shape[0]), period=float(period),
                          disturbance=disturbance, measurement=measurement,
                          num_states=n, num_disturbances=na - n)
