"""Multivariable controllable canonical form (DESIGN §5, Eq. 24–26).

H = [b_1, A b_1, …, A^{N−1} b_1, b_2, …, A^{N−1} b_m]  (N = n/m, all controllability
indices equal to N), h_i = row N·i (1-indexed) of H⁻¹, S = [h_1; h_1 A; …; h_1 A^{N−1};
h_2; …], z = S x. In z each block i is a chain of integrators
z_{iN+k}' = z_{iN+k+1} (k < N−1) whose last row carries the dynamics and an identity
input column; the flat outputs are ζ_i = z_{iN} (0-indexed). With spring damping the
link angles are y = C S⁻¹ z = V0 ζ + V1 ζ' (§5).

Numerics: H is badly scaled (cond ≈ 2e7 at the defaults). S is computed in scaled
coordinates — time scaled by 1/ω0 (ω0 = spectral radius of A), states balanced by a
power-of-2 diagonal (``scipy.linalg.matrix_balance``), inputs normalized — and mapped back
exactly, so the definition above is unchanged (scaled H has cond ≈ 10).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import UserInputError

#: relative weight of C S⁻¹ on ζ'', ζ''' (scaled coordinates) accepted as rounding.
HIGHER_DERIVATIVE_TOL = 1e-8


@dataclass(frozen=True)
class CanonicalForm:
    """z = S x, A_z = S A S⁻¹, B_z = S B, C_z = C S⁻¹ = [V0 on ζ, V1 on ζ'] (§5, Eq. 26)."""

    S: np.ndarray
    S_inv: np.ndarray
    A_z: np.ndarray
    B_z: np.ndarray
    C_z: np.ndarray
    V0: np.ndarray
    V1: np.ndarray
    block_size: int          # N = n/m
    cond_H: float            # cond₂ of the unscaled H of Eq. 24 (for reporting)
    cond_H_scaled: float     # cond₂ of H in the scaled coordinates actually inverted

    @property
    def num_blocks(self) -> int:
        return self.B_z.shape[1]

    @property
    def flat_indices(self) -> np.ndarray:
        """Indices of ζ_i = z_{iN} in z (0-indexed)."""
        return np.arange(self.num_blocks) * self.block_size

    @property
    def last_rows(self) -> np.ndarray:
        """Indices of the last row of each canonical block (where u enters)."""
        return self.flat_indices + self.block_size - 1

    def zeros(self) -> np.ndarray:
        """Roots of det(V1 s + V0) = eigenvalues of −V1⁻¹ V0 (the plant zeros, §5)."""
        return np.linalg.eigvals(-np.linalg.solve(self.V1, self.V0))


def _krylov_blocks(A, B, N):
    cols = []
    for i in range(B.shape[1]):
        v = B[:, i]
        for _ in range(N):
            cols.append(v)
            v = A @ v
    return np.column_stack(cols)


def _s_rows(A, Hinv, N, m):
    rows = []
    for i in range(m):
        h = Hinv[N * (i + 1) - 1]
        for _ in range(N):
            rows.append(h)
            h = h @ A
    return np.vstack(rows)


def canonical_form(A, B, C) -> CanonicalForm:
    """Controllable canonical form of (A, B, C) per Eq. 24–26 (§5).

    Raises UserInputError if n is not a multiple of m, if the controllability indices
    are not all N = n/m (H singular), or if C S⁻¹ weighs ζ'' or higher derivatives.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, m = B.shape
    if n % m:
        raise UserInputError(f"canonical form needs n = {n} states to be a multiple of m = {m} inputs")
    N = n // m
    # --- scaled coordinates: t̃ = ω0 t, x = T x_b, b̃_i = c_i b_i -------------------
    w0 = float(np.max(np.abs(np.linalg.eigvals(A)))) or 1.0
    tau = 1.0 / w0
    Ab, T = scipy.linalg.matrix_balance(A * tau, permute=False)
    t = np.diag(T)
    Bb = B / t[:, None]
    c = 2.0 ** -np.round(np.log2(np.linalg.norm(Bb, axis=0)))   # exact power-of-2 scaling
    Bb = Bb * c
    Hb = _krylov_blocks(Ab, Bb, N)
    cond_Hb = np.linalg.cond(Hb)
    if not np.isfinite(cond_Hb) or cond_Hb > 1e12:
        raise UserInputError(
            f"canonical form: H of Eq. 24 is singular (scaled cond {cond_Hb:.3g}); the "
            f"controllability indices must all equal N = n/m = {N}")
    Sb = _s_rows(Ab, np.linalg.inv(Hb), N, m)
    # S = D1 S_b T⁻¹ with D1 = diag(c_i τ^{N−1−k})  (maps the scaled z back to Eq. 25's z)
    d1 = np.array([c[i] * tau ** (N - 1 - k) for i in range(m) for k in range(N)])
    Sb_inv = np.linalg.inv(Sb)
    S = d1[:, None] * Sb / t[None, :]
    S_inv = t[:, None] * Sb_inv / d1[None, :]
    A_z = d1[:, None] * (Sb @ Ab @ Sb_inv) / d1[None, :] / tau
    B_z = d1[:, None] * (Sb @ Bb) / c[None, :]
    Czb = C @ (t[:, None] * Sb_inv)          # output weights on the scaled z
    C_z = Czb / d1[None, :]
    flat = np.arange(m) * N
    if N > 2:
        higher = np.delete(np.arange(n), np.concatenate([flat, flat + 1]))
        rel = np.max(np.abs(Czb[:, higher])) / np.max(np.abs(Czb))
        if rel > HIGHER_DERIVATIVE_TOL:
            raise UserInputError(
                f"canonical form: C S⁻¹ weighs ζ'' or higher (relative {rel:.2g}); only "
                f"outputs y = V0 ζ + V1 ζ' (relative degree >= N−1 = {N - 1}) are supported")
    return CanonicalForm(
        S=S, S_inv=S_inv, A_z=A_z, B_z=B_z, C_z=C_z,
        V0=C_z[:, flat].copy(), V1=C_z[:, flat + 1].copy() if N > 1 else np.zeros((C.shape[0], m)),
        block_size=N, cond_H=float(np.linalg.cond(_krylov_blocks(A, B, N))),
        cond_H_scaled=float(cond_Hb))
