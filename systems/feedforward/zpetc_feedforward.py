"""Single-rate baseline: Tomizuka's zero-phase-error tracking controller (DESIGN §3, §8).

Per joint i, the ZOH model at T_s of the *decoupled* SISO plant τ_i → q_i is

    G_i(z⁻¹) = z^{-d} B(z⁻¹) / A(z⁻¹),   B = B^a B^u,

d the delay (relative degree, 1 for a ZOH model), B^a the acceptable zeros (|z| < radius,
with the gain h_d), B^u = ∏ (1 − z_u z⁻¹) the zeros with |z_u| ≥ ``radius``. At the defaults
each joint has one sampling zero outside the unit circle (≈ −4.78 and −4.45 on Table 1's joints, §8.1), so exact
inversion is unstable. ZPETC cancels the poles and the acceptable zeros and replaces B^u by
its zero-phase counterpart with a DC gain correction:

    u(k) = A(q⁻¹) B^u*(q⁻¹) / (B^a(q⁻¹) B^u(1)²) · y_d(k + d + s)

B^u* = B^u with reversed coefficients, s = deg B^u. In series with the plant model,
y/y_d = B^u(z⁻¹) B^u(z) / B^u(1)²: zero phase at every frequency, gain
|B^u(e^{jω})|² / B^u(1)² (1 at DC, dropping as ω grows). The filter is non-causal by the
preview p = d + s samples (2 samples = 4 ms at the defaults): the whole trajectory is
known, so the table u(k) is computed at construction by filtering y_d on the grid k T_s.

**Why per joint (SISO).** ZPETC is a SISO design (zero-phase cancellation of a scalar
polynomial); the per-joint form is the standard industrial baseline, and each joint's
decoupled model has one unstable zero. A MIMO version would have to handle the transmission
zeros' directions. Decoupling (independent-joint control): the link-side equation of joint i
keeps only its own inertia M_ii(q*), M_ij q_j'' is dropped; M is recovered from the §3
matrices (M = K · (A_c[q'', φ])⁻¹). The coupling is then a model error of the baseline on
the real (coupled) plant: tests/test_zpetc_feedforward.py quantifies it.

``reference_state`` = x_r(k T_s) from the exact reference generator (§5), for the feedback.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from .canonical_form import canonical_form
from ..models.discretization import discretize
from ..errors import UserInputError
from .reference import ReferenceGenerator
from .feedforward_system import check_feedforward_arguments
from .sampled_inverse_feedforward import (TabulatedFeedforward, link_output_matrix,
                                          sample_times)


def decoupled_joint_models(A_c, B_c) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """Per-joint SISO models (A_i 4×4, B_i 4×1, C_i 1×4) of τ_i → q_i, coupling dropped.

    State of joint i: [φ_i, q_i, φ_i', q_i'] (the §3 order restricted to one joint). The
    motor row is exact (it involves joint i only); the link row becomes
    M_ii q_i'' = F_i x_i with F = M A_c[q''] (block-diagonal for the §3 model). Returns the
    models and the recovered link mass matrix M(q*).
    """
    A = np.asarray(A_c, dtype=float)
    B = np.asarray(B_c, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape
    if n != 4 * m:
        raise UserInputError(f"ZPETC: model with {n} states and {m} inputs is not the §3 flexible-joint "
                             "form (4 states per joint)")
    mot, lnk = slice(2 * m, 3 * m), slice(3 * m, 4 * m)
    Jinv = B[mot]
    try:
        K = np.linalg.solve(Jinv, A[mot, m:2 * m])           # Jinv K = A[φ'', q]
        M = K @ np.linalg.inv(A[lnk, :m])                      # Minv K = A[q'', φ]
    except np.linalg.LinAlgError:
        raise UserInputError("ZPETC: cannot recover the link mass matrix from the model "
                             "(zero gear stiffness?)") from None
    F = M @ A[lnk]
    models = []
    for i in range(m):
        idx = [i, m + i, 2 * m + i, 3 * m + i]
        others = [c for c in range(n) if c not in idx]
        scale = np.abs(F[i]).max()
        if np.abs(F[i, others]).max(initial=0.0) > 1e-8 * scale or np.abs(B[np.ix_(idx, [c for c in range(m) if c != i])]).max(initial=0.0) > 0:
            raise UserInputError("ZPETC: the model's joints are coupled other than through M(q*); "
                                 "the per-joint decoupling needs the §3 form")
        Ai = A[np.ix_(idx, idx)].copy()
        Ai[3] = F[i, idx] / M[i, i]
        Bi = B[idx, i:i + 1].copy()
        Ci = np.array([[0.0, 1.0, 0.0, 0.0]])
        models.append((Ai, Bi, Ci))
    return models, M


@dataclass
class ZpetcDesign:
    """ZPETC of one SISO ZOH model (coefficient arrays in increasing powers of z⁻¹)."""

    T_s: float
    poles: np.ndarray        # of the ZOH model
    zeros: np.ndarray        # all finite zeros
    unstable_zeros: np.ndarray   # |z| >= radius (B^u)
    gain: float              # h_d, first nonzero Markov parameter
    d: int                   # delay (relative degree)
    A: np.ndarray            # A(z⁻¹) = ∏ (1 − p z⁻¹)
    Ba: np.ndarray           # h_d ∏_{acceptable} (1 − z z⁻¹)
    Bu: np.ndarray           # ∏_{unstable} (1 − z z⁻¹)
    num: np.ndarray          # A' · B^u* / B^u(1)², A = (1 − z⁻¹)^r A'
    den: np.ndarray          # B^a
    integrators: int         # r: poles at z = 1 (free link angle), applied as exact differences

    @property
    def s(self) -> int:
        return len(self.Bu) - 1

    @property
    def preview(self) -> int:
        """Samples of y_d ahead that u(k) needs: d + s."""
        return self.d + self.s

    def response(self, omega) -> np.ndarray:
        """ZPETC filter F(e^{jω}) from y_d to u (with its preview z^{d+s}); ω in rad/sample."""
        zi = np.exp(-1j * np.asarray(omega, dtype=float))
        return (zi ** (-self.preview) * (1 - zi) ** self.integrators
                * np.polyval(self.num[::-1], zi) / np.polyval(self.den[::-1], zi))

    def predicted_gain(self, omega) -> np.ndarray:
        """|B^u(e^{jω})|² / B^u(1)²: the y_d → y gain of ZPETC + plant model (phase 0)."""
        zi = np.exp(-1j * np.asarray(omega, dtype=float))
        return np.abs(np.polyval(self.Bu[::-1], zi)) ** 2 / np.sum(self.Bu) ** 2

    def filter(self, y_shifted: np.ndarray, y_rest: float) -> np.ndarray:
        """u from y_d(k + d + s) (1-D), the filter started at rest at the constant y_rest.

        The plant's poles at z = 1 are applied as exact differences (1 − q⁻¹)^r first: a
        constant y_d then gives exactly u = 0 (a root of A(z) off 1 by rounding would leave a
        tiny constant torque that the free link angle integrates into a drift).
        """
        y = np.asarray(y_shifted, dtype=float)
        if self.integrators:
            y = np.diff(np.concatenate([np.full(self.integrators, float(y_rest)), y]), n=self.integrators)
            return scipy.signal.lfilter(self.num, self.den, y)
        zi = scipy.signal.lfilter_zi(self.num, self.den) * y_rest
        return scipy.signal.lfilter(self.num, self.den, y, zi=zi)[0]


def _poly(roots) -> np.ndarray:
    return np.real(np.poly(roots)) if len(roots) else np.ones(1)


def zpetc_design(A_s, B_s, C, T_s: float, radius: float = 1.0) -> ZpetcDesign:
    """ZPETC of the SISO discrete model (A_s, B_s, C) (Tomizuka 1987; module doc).

    Zeros: finite generalized eigenvalues of ([[A, B], [C, 0]], diag(I, 0)) (backward
    stable, unlike the coefficients of ss2tf); poles: eig(A_s); gain: h_d = C A^{d−1} B.
    """
    A_s, B_s, C = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (A_s, B_s, C))
    n = A_s.shape[0]
    B_s = B_s.reshape(n, 1)
    C = C.reshape(1, n)
    markov, P = [], B_s
    for _ in range(n):
        markov.append(float((C @ P)[0, 0]))
        P = A_s @ P
    scale = max(abs(h) for h in markov)
    if scale == 0:
        raise UserInputError("ZPETC: the joint model has no path from torque to link angle")
    d = next(k + 1 for k, h in enumerate(markov) if abs(h) > 1e-9 * scale)
    Mz = np.block([[A_s, B_s], [C, np.zeros((1, 1))]])
    Nz = np.zeros_like(Mz)
    Nz[:n, :n] = np.eye(n)
    w = scipy.linalg.eig(Mz, Nz, right=False)
    zeros = w[np.isfinite(w) & (np.abs(w) < 1e8)]
    if len(zeros) != n - d:
        raise UserInputError(f"ZPETC: found {len(zeros)} zeros for relative degree {d} of a {n}-state model "
                             "(numerically degenerate model)")
    zeros = zeros[np.argsort(-np.abs(zeros))]
    unstable = zeros[np.abs(zeros) >= radius]
    acceptable = zeros[np.abs(zeros) < radius]
    poles = np.linalg.eigvals(A_s)
    at_one = np.abs(poles - 1) < 1e-8                     # e^{0·T_s}: the free link angle
    Apoly = _poly(poles)
    Ba = markov[d - 1] * _poly(acceptable)
    Bu = _poly(unstable)
    if abs(np.sum(Bu)) < 1e-12:
        raise UserInputError("ZPETC: an uncancelled zero at z = 1 makes the gain correction B^u(1)² zero")
    num = np.convolve(_poly(poles[~at_one]), Bu[::-1]) / np.sum(Bu) ** 2
    return ZpetcDesign(float(T_s), poles, zeros, unstable, markov[d - 1], d,
                       Apoly, Ba, Bu, num, Ba, int(at_one.sum()))


def zpetc_table(designs, trajectory, T_s: float, count: int) -> tuple[np.ndarray, float]:
    """u(k) (count, m) for k = 0 … count−1 on the grid k T_s, joint i by ``designs[i]``, each filter
    started at rest before t = 0 (far enough for its preview and its order); and the largest |u|
    the filters asked for before t = 0 (dropped: the table starts at k = 0)."""
    u = np.zeros((count, len(designs)))
    dropped = 0.0
    for i, dz in enumerate(designs):
        pre = dz.preview + len(dz.num)                    # start at rest this far before t = 0
        k = np.arange(-pre, count)
        y = trajectory.evaluate((k + dz.preview) * T_s, 0)[0][:, i]
        ui = dz.filter(y, float(trajectory.evaluate([0.0], 0)[0, 0, i]))
        dropped = max(dropped, float(np.abs(ui[:pre]).max()))
        u[:, i] = ui[pre:]
    return u, dropped


def warn_dropped_preinput(dropped: float, u: np.ndarray, preview: int) -> None:
    """One-line RuntimeWarning when the preview asked for inputs before t = 0 (the move starts too early)."""
    if dropped > 1e-9 * max(np.abs(u).max(), 1e-300):
        warnings.warn(f"ZPETC feedforward: the move starts within the {preview}-sample preview after "
                      f"t = 0; inputs due before t = 0 (up to {dropped:.3g} N m) are dropped",
                      RuntimeWarning, stacklevel=3)


class ZpetcFeedforward(TabulatedFeedforward):
    """Per-joint ZPETC feedforward at T_s on the decoupled ZOH models (§8; see module doc).

    A_c, B_c: the §3 model; trajectory, t_final: as ``MultirateFeedforward``; ``radius``:
    zeros with |z| >= radius are not cancelled (0 < radius <= 1; default 1, the unit
    circle). ``reference``: mode of the reference generator for ``reference_state``.
    Extra attributes: ``designs`` (one ``ZpetcDesign`` per joint), ``joint_models``
    (continuous SISO (A_i, B_i, C_i)), ``M`` (recovered M(q*)), ``preview`` (samples,
    max over joints), ``generator``, ``radius``, ``dropped_preinput`` (largest |u| the
    filter asked for before t = 0; nonzero only when the move starts within the preview).
    """

    def __init__(self, A_c, B_c, T_s: float, trajectory, t_final: float, radius: float = 1.0,
                 reference: str = "exact"):
        A_c = np.asarray(A_c, dtype=float)
        B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
        n, m = B_c.shape
        check_feedforward_arguments("ZPETC feedforward", T_s, trajectory, t_final, reference, None)
        if isinstance(radius, bool) or not (isinstance(radius, (int, float, np.floating))
                                            and math.isfinite(radius) and 0 < radius <= 1):
            raise UserInputError(f"ZPETC zero-cancellation radius = {radius!r}: must be in (0, 1] (zeros with "
                                 "|z| >= radius are not cancelled; cancelling |z| > 1 would be unstable)")
        if trajectory.num_joints != m:
            raise UserInputError(f"ZPETC feedforward: trajectory has {trajectory.num_joints} joints, the model "
                                 f"has {m} inputs")
        T_s = float(T_s)
        self.radius = float(radius)
        self.joint_models, self.M = decoupled_joint_models(A_c, B_c)
        self.designs = [zpetc_design(*discretize(Ai, Bi, T_s), Ci, T_s, self.radius)
                        for Ai, Bi, Ci in self.joint_models]
        self.preview = max(dz.preview for dz in self.designs)
        times = sample_times(T_s, float(t_final))
        u, self.dropped_preinput = zpetc_table(self.designs, trajectory, T_s, len(times))
        warn_dropped_preinput(self.dropped_preinput, u, self.preview)
        C_c = link_output_matrix(n, m)
        model = type("Model", (), dict(A=A_c, B=B_c, C=C_c))
        self.reference_mode = reference
        self.generator = ReferenceGenerator(model, trajectory, reference, canonical=canonical_form(A_c, B_c, C_c))
        super().__init__(T_s, u, self.generator.states(times))
