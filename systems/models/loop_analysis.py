"""Linear analysis of the sampled LQR + observer loop (DESIGN §3, §6, §7), plain numpy.

Plant (ZOH at T_s, §3): x(k+1) = A_s x(k) + B_s u(k), y(k) = C_m x(k) (the measured angles;
the encoders are sampled at the controllers' event, no quantization in the linear analysis).

Compensator from y to u_fb, the reference held at zero, exactly as the LeafSystems step
(``disturbance_observer``, ``lqr_servo``; all updates at k T_s read the pre-event context)::

    x̂a(k) = P (A_a x̂a(k−1) + B_a u(k−1)) + L y(k),      P = I − L C_a (current estimator)
    v(k)  = v(k−1) + T_s C_i x̂(k−1)                      (x̂ = the first n entries of x̂a)
    u(k)  = −K_x x̂(k) − K_v v(k) − G_d d̂(k) = −F [x̂a(k); v(k)],   F = [K_x, G_d, K_v]

With the compensator state c(k) = [x̂a(k−1); v(k−1)] (what is known before the sample y(k))
and u(k−1) = −F c(k), this is c(k+1) = A_c c(k) + B_c y(k), u(k) = C_c c(k) + D_c y(k) with::

    A_c = [[P (A_a − B_a F_a), −P B_a K_v], [T_s C_i S, I]],   B_c = [L; 0]
    C_c = −F A_c,   D_c = −F B_c = −F_a L                        (F_a = [K_x, G_d], S = [I_n, 0])

D_c ≠ 0: the torque after the event at k T_s already uses y(k). The compensator's own poles
are eig(A_c) (its dynamics with the measurement held at zero). The closed loop on [x; c] is
A_cl = [[A_s + B_s D_c C_m, B_s C_c], [B_c C_m, A_c]].

Frequency responses at z = e^{jωT_s}; the loop is broken at the plant input:
L_in(z) = −K(z) G(z) (return difference I + L_in), at the output L_out = −G K with
S = (I + L_out)⁻¹ and T = L_out S. Per-channel margins with the other loops closed use
l_i = 1/[(I + L_in)⁻¹]_ii − 1; the disk ("simultaneous") margin is α = min_ω σ_min(I + L_in),
guaranteeing gains in [1/(1+α), 1/(1−α)] and phases ±2 arcsin(α/2) in every channel at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .discretization import discretize
from .loop_certificates import compensator_matrices, lqr_compensator


@dataclass(frozen=True)
class StateSpace:
    """Discrete x(k+1) = A x + B u, y = C x + D u at period ``period``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    period: float

    @property
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)


def sampled_plant(A, B, C_meas, period: float) -> StateSpace:
    """The continuous linear plant (A, B) ZOH-discretized at T_s, measured through C_meas (§3)."""
    A_s, B_s = discretize(A, B, period)
    C = np.atleast_2d(np.asarray(C_meas, float))
    return StateSpace(A_s, B_s, C, np.zeros((C.shape[0], B_s.shape[1])), float(period))


def compensator_state_space(A_a, B_a, C_a, L, K_x, K_v, C_i, period: float, G_d=None) -> StateSpace:
    """The observer + LQR servo as one discrete system from y(k) to u_fb(k) (module docstring).

    A_a, B_a: the observer's prediction model (n_a = n + n_d states); C_a, L its measurement
    and current-estimator gain; K_x (m × n), K_v (m × p), C_i (p × n) the servo; G_d (m × n_d)
    the disturbance compensation or None (no compensation). State c = [x̂a(k−1); v(k−1)]; the
    matrices are ``loop_certificates.compensator_matrices`` of the same loop.
    """
    c = lqr_compensator(A_a, B_a, C_a, L, K_x, K_v, C_i, period, G_d)
    A_c, B_c, C_c, D_c = compensator_matrices(c, np.atleast_2d(K_x).shape[1])
    return StateSpace(A_c, B_c, C_c, D_c, float(period))


def closed_loop_matrices(plant: StateSpace, compensator: StateSpace) -> np.ndarray:
    """A_cl of the sampled loop u = K y on the state [x; c] (plant without feedthrough)."""
    if np.any(plant.D):
        raise ValueError("closed_loop_matrices: the sampled plant must have D = 0")
    Ap, Bp, Cp = plant.A, plant.B, plant.C
    Ac, Bc, Cc, Dc = compensator.A, compensator.B, compensator.C, compensator.D
    return np.block([[Ap + Bp @ Dc @ Cp, Bp @ Cc], [Bc @ Cp, Ac]])


def spectral_radius(A) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if np.size(A) else 0.0


def eigenvalues_and_conditions(A) -> tuple[np.ndarray, np.ndarray]:
    """(λ_i, κ_i) with κ_i = ‖y_i‖ ‖x_i‖ / |y_iᴴ x_i| (left/right eigenvectors y_i, x_i): a
    perturbation E of A moves λ_i by about κ_i ‖E‖ (so λ_i is known to about κ_i ε ‖A‖)."""
    import scipy.linalg

    w, left, right = scipy.linalg.eig(A, left=True, right=True)
    return w, (np.linalg.norm(left, axis=0) * np.linalg.norm(right, axis=0)
               / np.abs(np.sum(left.conj() * right, axis=0)))


def frequency_response(system: StateSpace, omega) -> np.ndarray:
    """H(e^{jωT}) = C (zI − A)⁻¹ B + D for each ω [rad/s] → (len(ω), outputs, inputs)."""
    omega = np.atleast_1d(np.asarray(omega, float))
    z = np.exp(1j * omega * system.period)
    n = system.A.shape[0]
    M = z[:, None, None] * np.eye(n) - system.A
    X = np.linalg.solve(M, np.broadcast_to(system.B.astype(complex), (len(z),) + system.B.shape))
    return system.C @ X + system.D


def input_loop(plant: StateSpace, compensator: StateSpace, omega) -> np.ndarray:
    """L_in(e^{jωT}) = −K G (m × m per frequency): the loop broken at the plant input."""
    return -frequency_response(compensator, omega) @ frequency_response(plant, omega)


def output_sensitivities(plant: StateSpace, compensator: StateSpace, omega):
    """(S, T) at the plant output: S = (I + L_out)⁻¹, T = L_out S, L_out = −G K."""
    Lo = -frequency_response(plant, omega) @ frequency_response(compensator, omega)
    I = np.eye(Lo.shape[1])
    S = np.linalg.inv(I + Lo)
    return S, Lo @ S


def channel_loops(L_in: np.ndarray) -> np.ndarray:
    """l_i(ω) = 1/[(I + L)⁻¹]_ii − 1: channel i's loop with the other loops closed → (nω, m)."""
    S = np.linalg.inv(np.eye(L_in.shape[-1]) + L_in)
    return 1.0 / np.diagonal(S, axis1=-2, axis2=-1) - 1.0


def disk_margin(L_in: np.ndarray, omega):
    """(α, ω at the minimum) with α = min_ω σ_min(I + L_in(e^{jωT})) on the grid ``omega``."""
    sv = np.linalg.svd(np.eye(L_in.shape[-1]) + L_in, compute_uv=False)[:, -1]
    k = int(np.argmin(sv))
    return float(sv[k]), float(np.asarray(omega)[k])


def disk_margin_bounds(alpha: float) -> dict:
    """Gains and phases every channel tolerates at once, from the disk margin α (module docstring)."""
    lo = 1.0 / (1.0 + alpha)
    hi = math.inf if alpha >= 1 else 1.0 / (1.0 - alpha)
    phase = 180.0 if alpha >= 2 else math.degrees(2 * math.asin(alpha / 2))
    return {"gain_range": [lo, hi], "gain_range_dB": [20 * math.log10(lo), 20 * math.log10(hi) if math.isfinite(hi) else math.inf],
            "phase_deg": phase}


def _refine(f, a: float, b: float) -> float:
    from scipy.optimize import brentq

    return float(brentq(f, a, b, xtol=1e-12 * max(1.0, b), rtol=1e-13))


def siso_margins(loop, omega) -> dict:
    """Gain and phase margins of a SISO loop l(e^{jωT}) with negative feedback (1 + l).

    ``loop``: callable ω → complex (evaluated on the grid ``omega`` [rad/s], crossings refined
    with brentq). Gain margin: at every phase crossover (Im l = 0, Re l < 0) the factor 1/|l|
    that puts l on −1; the reported one is the closest to 1 (in dB). Phase margin: at every
    gain crossover (|l| = 1) 180° + ∠l in (−180°, 180°] (rotating l by −PM puts it on −1); the
    reported one is the smallest in magnitude. ``gain_margin_upper`` / ``_lower``: the smallest
    factor > 1 / the largest < 1 (a conditionally stable loop has both). None where there is
    no crossing on the grid.
    """
    omega = np.asarray(omega, float)
    values = np.array([loop(w) for w in omega])
    gain_x, phase_x = [], []
    mag = np.log(np.abs(values))
    for k in np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0):
        w = _refine(lambda x: math.log(abs(loop(x))), omega[k], omega[k + 1])
        pm = math.degrees(np.angle(-loop(w)))          # 180° + ∠l, wrapped to (−180°, 180°]
        gain_x.append({"omega_rad_s": w, "phase_margin_deg": pm})
    im = values.imag
    for k in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0):
        if values[k].real >= 0 and values[k + 1].real >= 0:
            continue
        w = _refine(lambda x: loop(x).imag, omega[k], omega[k + 1])
        v = loop(w)
        if v.real < 0:
            gain = 1.0 / abs(v)
            phase_x.append({"omega_rad_s": w, "gain_margin": gain, "gain_margin_dB": 20 * math.log10(gain)})
    out = {"gain_crossovers": gain_x, "phase_crossovers": phase_x,
           "phase_margin_deg": None, "phase_crossover_rad_s": None,
           "gain_margin": None, "gain_margin_dB": None, "gain_crossover_rad_s": None,
           "gain_margin_upper": min((c["gain_margin"] for c in phase_x if c["gain_margin"] > 1), default=None),
           "gain_margin_lower": max((c["gain_margin"] for c in phase_x if c["gain_margin"] < 1), default=None)}
    if gain_x:
        worst = min(gain_x, key=lambda c: abs(c["phase_margin_deg"]))
        out["phase_margin_deg"], out["gain_crossover_rad_s"] = worst["phase_margin_deg"], worst["omega_rad_s"]
    if phase_x:
        worst = min(phase_x, key=lambda c: abs(c["gain_margin_dB"]))
        out["gain_margin"], out["gain_margin_dB"] = worst["gain_margin"], worst["gain_margin_dB"]
        out["phase_crossover_rad_s"] = worst["omega_rad_s"]
    return out


def frequency_grid(period: float, points: int = 1500, lowest_hz: float = 0.01) -> np.ndarray:
    """Log-spaced ω [rad/s] from 2π·lowest_hz to just below the Nyquist frequency π/T_s."""
    nyquist = math.pi / period
    return np.geomspace(2 * math.pi * lowest_hz, nyquist * (1 - 1e-6), points)


@dataclass
class LoopAnalysis:
    """Everything ``analyze_loop`` computes for one plant."""

    plant: StateSpace
    compensator: StateSpace
    A_cl: np.ndarray
    omega: np.ndarray
    L_in: np.ndarray
    S: np.ndarray
    T: np.ndarray
    channel_margins: list
    disk_margin: float
    disk_margin_omega: float

    @property
    def closed_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A_cl)


def analyze_loop(plant: StateSpace, compensator: StateSpace, omega=None) -> LoopAnalysis:
    """Closed loop, frequency responses and margins (input-broken, per channel and disk)."""
    omega = frequency_grid(plant.period) if omega is None else np.asarray(omega, float)
    A_cl = closed_loop_matrices(plant, compensator)
    L_in = input_loop(plant, compensator, omega)
    S, T = output_sensitivities(plant, compensator, omega)
    m = L_in.shape[-1]
    margins = []
    for i in range(m):
        def loop(w, i=i):
            return channel_loops(input_loop(plant, compensator, [w]))[0, i]
        margins.append(siso_margins(loop, omega))
    alpha, w_alpha = disk_margin(L_in, omega)
    return LoopAnalysis(plant, compensator, A_cl, omega, L_in, S, T, margins, alpha, w_alpha)
