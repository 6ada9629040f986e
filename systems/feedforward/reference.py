"""Reference states from a link trajectory (DESIGN §5, Eq. 43–46).

Canonical coordinates (see :mod:`canonical_form`): block i of z is ζ_i, ζ_i', ζ_i'', ζ_i'''
and the link angles are y = V0 ζ + V1 ζ'. Two modes:

``exact``  ζ solves V1 ζ' + V0 ζ = y_d from the rest steady state ζ = V0⁻¹ y_d(t_start).
           With F = −V1⁻¹V0 (eigenvalues = plant zeros, ≈ −630, −460 rad/s) the solution is
           analytic: on each polynomial piece ζ = ζ_p + e^{F(t−b_s)} c_s with the
           terminating series ζ_p = Σ_j (−V0⁻¹V1)^j V0⁻¹ y_d^{(j)}, c_s chosen so ζ is
           continuous at the break b_s. Then ζ^{(r)} = ζ_p^{(r)} + F^r e^{F(t−b_s)} c_s, which
           equals the recursion ζ^{(r+1)} = V1⁻¹(y_d^{(r)} − V0 ζ^{(r)}) of §5 without its
           ~600× amplification of rounding per order. C x_r = y_d to rounding.
           Needs y_d ∈ C² for x_r (ζ''' = V1⁻¹(y_d'' − V0 ζ'')) and C³ for u_r.
``seed``   the paper's Eq. 43–46: V1 dropped, ζ^{(r)} = V0⁻¹ y_d^{(r)}. C x_r ≠ y_d.
           Needs y_d ∈ C³ for x_r and C⁴ for u_r.

x_r = S⁻¹ z_r; the inverse input u_r comes from the last row of each canonical block:
ζ_i'''' = A_z[last_i] z + B_z[last_i] u.
"""

from __future__ import annotations

import numpy as np

from .canonical_form import CanonicalForm, canonical_form
from ..errors import UserInputError
from ..models.design_cache import memoize

MODES = ("exact", "seed")
#: smoothness of y_d needed per mode: (for states, for inputs)
REQUIRED_SMOOTHNESS = {"exact": (2, 3), "seed": (3, 4)}


class ReferenceGenerator:
    """x_r(t), z_r(t), u_r(t) of a trajectory on a linear model (§5).

    model: anything with A, B, C (e.g. ``LinearModel``); trajectory: a
    ``PolynomialTrajectory`` (needs ``evaluate``, ``evaluate_piecewise``, ``breaks``,
    ``degree``, ``smoothness``, ``num_joints``); mode: 'exact' or 'seed'.
    """

    def __init__(self, model, trajectory, mode: str = "exact", canonical: CanonicalForm | None = None):
        if mode not in MODES:
            raise UserInputError(f"reference mode '{mode}' is unknown; use one of {list(MODES)}")
        self.mode = mode
        self.trajectory = trajectory
        self.A = np.asarray(model.A, dtype=float)
        self.B = np.asarray(model.B, dtype=float)
        self.C = np.asarray(model.C, dtype=float)
        self.cf = canonical if canonical is not None else canonical_form(self.A, self.B, self.C)
        m, N = self.B.shape[1], self.cf.block_size
        if N < 2:
            raise UserInputError(f"reference: canonical blocks of size {N}; need n/m >= 2")
        if trajectory.num_joints != self.C.shape[0]:
            raise UserInputError(f"reference: trajectory has {trajectory.num_joints} joints, the model "
                                 f"has {self.C.shape[0]} outputs")
        need = REQUIRED_SMOOTHNESS[mode][0]
        if trajectory.smoothness < need:
            raise UserInputError(
                f"reference mode '{mode}' needs a C^{need} trajectory; this one is "
                f"C^{trajectory.smoothness} (use a smoother profile)")
        self.num_joints, self.N = m, N
        V0, V1 = self.cf.V0, self.cf.V1
        self._V0inv = np.linalg.inv(V0)
        self._Blast_inv = np.linalg.inv(self.cf.B_z[self.cf.last_rows])
        self._Alast = self.cf.A_z[self.cf.last_rows]
        if mode == "exact":
            self._setup_exact(V0, V1)

    # --- exact mode: analytic solution of V1 ζ' + V0 ζ = y_d ----------------------
    def _setup_exact(self, V0, V1):
        scale = np.max(np.abs(V0)) / max(np.max(np.abs(np.linalg.eigvals(self.A))), 1.0)
        self._no_zeros = np.max(np.abs(V1)) <= 1e-12 * scale    # d_n = 0: y = V0 ζ exactly
        if self._no_zeros:
            return
        if np.linalg.cond(V1) > 1e12:
            raise UserInputError("reference mode 'exact': V1 of y = V0 ζ + V1 ζ' is singular (some joints "
                                 "without spring damping); use mode 'seed' or give every joint d_n > 0")
        F = -np.linalg.solve(V1, V0)
        lam, W = np.linalg.eig(F)
        if np.any(lam.real >= 0):
            raise UserInputError(f"reference mode 'exact': plant zeros {lam} are not all stable; "
                                 "the exact inverse filter would diverge, use mode 'seed'")
        if np.linalg.cond(W) > 1e8:
            raise UserInputError("reference mode 'exact': the zero dynamics are not diagonalizable "
                                 "(repeated plant zeros)")
        self._lam, self._W, self._Winv = lam, W, np.linalg.inv(W)
        deg = self.trajectory.degree
        G = -self._V0inv @ V1
        P = [self._V0inv]
        for _ in range(deg + self.N):
            P.append(G @ P[-1])
        self._P = np.array(P)                       # P_j = (−V0⁻¹V1)^j V0⁻¹
        b = np.asarray(self.trajectory.breaks, dtype=float)
        self._b = b
        # ζ just before b_0: rest steady state; then propagate piece by piece.
        y0 = self.trajectory.evaluate_piecewise(b[:1], 0, side="left")[0, 0]
        zeta = self._V0inv @ y0
        d = np.zeros((len(b), len(lam)), dtype=complex)
        Yr = self.trajectory.evaluate_piecewise(b, deg, side="right")
        Yl = self.trajectory.evaluate_piecewise(b, deg, side="left")
        for s in range(len(b)):
            if s > 0:
                zp_left = self._particular(Yl[:, s:s + 1], 0)[0]
                hom = self._W @ (np.exp(lam * (b[s] - b[s - 1])) * d[s - 1])
                zeta = zp_left + hom.real
            c = zeta - self._particular(Yr[:, s:s + 1], 0)[0]
            d[s] = self._Winv @ c
        self._d = d

    def _particular(self, Y, r):
        """ζ_p^{(r)} = Σ_j P_j y_d^{(j+r)} from Y = (deg+1, len, nj) piecewise derivatives."""
        jmax = Y.shape[0] - 1 - r
        return np.einsum("jab,jtb->ta", self._P[:jmax + 1], Y[r:r + jmax + 1])

    def flat_outputs(self, times, order: int) -> np.ndarray:
        """ζ and its derivatives up to ``order``: array (order+1, len, m)."""
        times = np.atleast_1d(np.asarray(times, dtype=float)).ravel()
        need_input = order >= self.N
        need = REQUIRED_SMOOTHNESS[self.mode][1 if need_input else 0]
        if self.trajectory.smoothness < need:
            raise UserInputError(
                f"reference mode '{self.mode}': ζ^({order}) (for u_r) needs a C^{need} trajectory; this one "
                f"is C^{self.trajectory.smoothness} (use a smoother profile, e.g. 'nonic')")
        if self.mode == "seed" or self._no_zeros:
            Y = self.trajectory.evaluate(times, order) if self.mode == "seed" else \
                self.trajectory.evaluate_piecewise(times, order)
            return np.einsum("ab,rtb->rta", self._V0inv, Y)
        deg = self.trajectory.degree
        Y = self.trajectory.evaluate_piecewise(times, deg, side="right")
        s = np.searchsorted(self._b, times, side="right") - 1
        out = np.zeros((order + 1, len(times), self.num_joints))
        has = s >= 0
        dt = np.where(has, times - self._b[np.maximum(s, 0)], 0.0)
        e = np.exp(np.outer(dt, self._lam)) * np.where(has[:, None], self._d[np.maximum(s, 0)], 0.0)
        for r in range(order + 1):
            out[r] = self._particular(Y, r) + ((e * self._lam ** r) @ self._W.T).real
        return out

    # --- public evaluation ----------------------------------------------------
    @memoize
    def canonical_states(self, times) -> np.ndarray:
        """z_r(t) (Method 1 reference), shape (len, n)."""
        Z = self.flat_outputs(times, self.N - 1)           # (N, len, m)
        return np.transpose(Z, (1, 2, 0)).reshape(Z.shape[1], -1)

    def states(self, times) -> np.ndarray:
        """x_r(t) = S⁻¹ z_r(t) (Method 2 reference), shape (len, n)."""
        return self.canonical_states(times) @ self.cf.S_inv.T

    def inputs(self, times) -> np.ndarray:
        """Continuous inverse input u_r(t) = B_z,last⁻¹ (ζ^{(N)} − A_z,last z_r), shape (len, m)."""
        Z = self.flat_outputs(times, self.N)
        z = np.transpose(Z[:-1], (1, 2, 0)).reshape(Z.shape[1], -1)
        return (Z[-1] - z @ self._Alast.T) @ self._Blast_inv.T

    def outputs(self, times) -> np.ndarray:
        """C x_r(t), shape (len, p) (= y_d in exact mode)."""
        return self.states(times) @ self.C.T
