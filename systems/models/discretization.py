"""Zero-order-hold discretization and multirate lifting (DESIGN §3, Eq. 32–38).

Indexing: the frame period is T_l = N T_s; inside frame i the input is changed at the N
sub-sample instants (i + j/N) T_l, j = 0..N−1 (the paper's u(i, j+1)), and stacked as
u(i) = [u(i,0); …; u(i,N−1)] (Eq. 34).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.linalg

from ..errors import UserInputError
from .design_cache import memoize

#: log grid of T_s scanned to tell the user which sample periods give a usable B_l.
TS_SCAN_GRID = np.geomspace(1e-4, 5e-2, 61)
#: cond₂ above which B_l is reported as numerically singular (≈ 1/(n ε)).
SINGULAR_COND = 1e13


def _zoh_pair(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A t}, ∫_0^t e^{A τ} B dτ) from one expm of [[A, B], [0, 0]] t."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * t)
    return E[:n, :n], E[:n, n:]


@memoize
def discretize(A, B, T) -> tuple[np.ndarray, np.ndarray]:
    """ZOH model at period T: A_s = e^{A T}, B_s = ∫_0^T e^{A τ} B dτ (§3, Eq. 32)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    if not (T > 0 and math.isfinite(T)):
        raise UserInputError(f"sample period T = {T}: must be a finite number > 0 [s]")
    finite = bool(np.all(np.isfinite(A)) and np.all(np.isfinite(B)))
    if finite:
        A_s, B_s = _zoh_pair(A, B, float(T))
        finite = bool(np.all(np.isfinite(A_s)) and np.all(np.isfinite(B_s)))
    if not finite:
        raise UserInputError(f"the linear model's ZOH at T = {T:g} s is not finite (|A| up to "
                             f"{np.nanmax(np.abs(A)):.3g}): a plant or model parameter is far out of range")
    return A_s, B_s


def lift(As, Bs, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Lifted frame model x(i+1) = A_l x(i) + B_l u(i) (§3, Eq. 36).

    A_l = A_s^N, B_l = [A_s^{N−1} B_s, A_s^{N−2} B_s, …, B_s] (Eq. 38's B_j).
    """
    As = np.asarray(As, dtype=float)
    Bs = np.asarray(Bs, dtype=float)
    N = _check_N(N)
    blocks = [Bs]
    for _ in range(N - 1):
        blocks.append(As @ blocks[-1])
    Bl = np.hstack(blocks[::-1])
    return np.linalg.matrix_power(As, N), Bl


def lifted_output(A, B, C, T_l, N: int, v=None) -> tuple[np.ndarray, np.ndarray]:
    """Lifted output map y(i) = C_l x(i) + D_l u(i) of Eq. 38 (§3).

    The output is sampled at (i + v_k) T_l, by default v_k = (k−1)/N (k = 1..N); the
    input u(i, j) is held on [μ_{j−1}, μ_j) T_l with μ_j = j/N. Block k of C_l is
    C_k = C e^{A v_k T_l}; block (k, j) of D_l is
    C ∫_{(v_k−μ_j)T_l}^{(v_k−μ_{j−1})T_l} e^{Aτ}B dτ if μ_j < v_k,
    C ∫_0^{(v_k−μ_{j−1})T_l} e^{Aτ}B dτ if μ_{j−1} < v_k ≤ μ_j, and 0 otherwise.
    Returns C_l (N p × n) and D_l (N p × N m), p = number of outputs.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.atleast_2d(np.asarray(C, dtype=float))
    N = _check_N(N)
    if not (T_l > 0 and math.isfinite(T_l)):
        raise UserInputError(f"frame period T_l = {T_l}: must be a finite number > 0 [s]")
    v = np.arange(N) / N if v is None else np.asarray(v, dtype=float).ravel()
    if np.any(v < 0) or np.any(v >= 1) or np.any(np.diff(v) <= 0):
        raise UserInputError(f"output sample fractions v = {list(v)}: must increase within [0, 1)")
    mu = np.arange(N + 1) / N
    p, m = C.shape[0], B.shape[1]
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def pair(frac):
        key = round(float(frac), 15)
        if key not in cache:
            cache[key] = _zoh_pair(A, B, key * T_l)
        return cache[key]

    Cl = np.zeros((len(v) * p, A.shape[0]))
    Dl = np.zeros((len(v) * p, N * m))
    for k, vk in enumerate(v):
        Cl[k * p:(k + 1) * p] = C @ pair(vk)[0]
        for j in range(1, N + 1):
            if mu[j] < vk:
                blk = C @ (pair(vk - mu[j - 1])[1] - pair(vk - mu[j])[1])
            elif mu[j - 1] < vk <= mu[j]:
                blk = C @ pair(vk - mu[j - 1])[1]
            else:
                continue
            Dl[k * p:(k + 1) * p, (j - 1) * m:j * m] = blk
    return Cl, Dl


def _check_N(N) -> int:
    if isinstance(N, bool) or not float(N).is_integer() or int(N) < 1:
        raise UserInputError(f"lifting ratio N = {N}: must be an integer >= 1")
    return int(N)


def check_lifting_ratio(n: int, m: int, N: int) -> None:
    """Raise unless N·m == n, i.e. B_l (n × N m) is square (§3: N = n/m)."""
    N = _check_N(N)
    if N * m != n:
        allowed = (f"N = n/m = {n // m}" if n % m == 0
                   else f"no integer N works (n/m = {n}/{m} is not an integer)")
        raise UserInputError(
            f"lifting ratio N = {N} with n = {n} states and m = {m} inputs makes B_l "
            f"{n}×{N * m}, not square; {allowed}")


def lifted_input_condition(A, B, T_s, N: int) -> float:
    """cond₂(B_l) of the lifted model at sample period T_s (∞ if B_l is singular, or so badly
    scaled that its SVD does not converge, e.g. an absurd stiffness)."""
    Bl = lift(*discretize(A, B, T_s), N)[1]
    with np.errstate(all="ignore"):
        try:
            c = np.linalg.cond(Bl)
        except np.linalg.LinAlgError:
            return math.inf
    return float(c) if np.isfinite(c) else math.inf


def _ranges_text(grid, ok) -> str:
    """'[a, b] ms, [c, d] ms' for the runs of True in ok over grid."""
    runs, start = [], None
    for t, good in zip(list(grid) + [None], list(ok) + [False]):
        if good and start is None:
            start = prev = t
        elif good:
            prev = t
        elif start is not None:
            runs.append(f"[{start * 1e3:.3g}, {prev * 1e3:.3g}] ms")
            start = None
    return " and ".join(runs)


def check_lifted_input_matrix(A, B, T_s, N: int, max_cond: float = 1e9,
                              warn_cond: float = 1e7) -> float:
    """cond₂(B_l) at T_s; raise UserInputError if B_l is singular or cond > max_cond (§3).

    The error names T_s and the T_s range that works on a log grid from 0.1 to 50 ms;
    a ``warnings.warn`` (RuntimeWarning) is issued when warn_cond < cond ≤ max_cond.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    check_lifting_ratio(A.shape[0], B.shape[1], N)
    c = lifted_input_condition(A, B, T_s, N)
    if c > max_cond:
        grid = np.union1d(TS_SCAN_GRID, [T_s])       # T_s itself splits the ranges it breaks
        ok = np.array([lifted_input_condition(A, B, t, N) <= max_cond for t in grid])
        works = (f"T_s in {_ranges_text(grid, ok)} works"
                 if ok.any() else "no T_s in 0.1–50 ms works")
        what = ("singular" if c > SINGULAR_COND
                else f"ill-conditioned (cond {c:.3g} > {max_cond:.3g})")
        raise UserInputError(
            f"lifted input matrix B_l is {what} at T_s = {T_s * 1e3:.4g} ms, N = {N}; "
            f"{works} (log grid 0.1–50 ms)")
    if c > warn_cond:
        warnings.warn(f"lifted input matrix B_l has cond {c:.3g} > {warn_cond:.3g} at "
                      f"T_s = {T_s * 1e3:.4g} ms: the feedforward amplifies reference "
                      f"errors by up to that factor", RuntimeWarning, stacklevel=2)
    return c
