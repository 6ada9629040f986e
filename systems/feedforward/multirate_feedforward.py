"""Multirate feedforward: perfect tracking control (DESIGN §4, Eq. 41).

u_f(i) = B_l⁻¹ (x_r(i+1) − A_l x_r(i)), computed once per frame T_l = N T_s and applied as
its N sub-inputs u_f(i, j) at T_s (the multirate holder).

Drake event semantics this relies on (checked in tests/test_multirate_feedforward.py):
* periodic events with offset 0 fire at t = 0, at the start of the first ``AdvanceTo``
  (not in ``Initialize``); the discrete state is correct at t = 0 anyway (model values), and
  an initialization event resets it for the context's start time;
* at a frame instant both periodic events fire; the handlers run one after another on the
  same pre-update context and write into one shared discrete-state buffer (a later handler
  sees an earlier one's writes in the buffer, not in the context). Here the frame handler
  owns the released torque and reference at frame instants and the sub-sample handler
  writes nothing there, so the result does not depend on the order of the handlers;
* event times are computed as offset + k·period (e.g. 0.30000000000000004), so the
  sub-sample index is ``round(t / T_s)``;
* a periodic publish (e.g. ``LogVectorOutput`` at T_s) at t_k runs before the discrete
  update at t_k: it logs u(k−1), the value held on [t_{k−1}, t_k).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from pydrake.systems.framework import EventStatus

from .canonical_form import canonical_form
from ..models.discretization import check_lifted_input_matrix, check_lifting_ratio, discretize, lift
from ..errors import UserInputError
from .feedforward_system import FeedforwardSystem, check_feedforward_arguments
from .reference import ReferenceGenerator


def ptc_feedforward(Al, Bl, x_r_frames, N: int) -> np.ndarray:
    """Eq. 41 for all frames: u_f(i) = B_l⁻¹(x_r(i+1) − A_l x_r(i)), shape (frames−1, N, m).

    x_r_frames: (frames, n) reference states at the frame instants i T_l (or, for Method 1,
    z_r with A_lz, B_lz). Solved by LU (backward stable: the lifted model reproduces
    x_r(i+1) to rounding even at cond(B_l) ≈ 1e6).
    """
    Al = np.asarray(Al, dtype=float)
    Bl = np.asarray(Bl, dtype=float)
    X = np.asarray(x_r_frames, dtype=float)
    n = Al.shape[0]
    if Bl.shape != (n, n) or X.ndim != 2 or X.shape[1] != n or X.shape[0] < 2:
        raise UserInputError(f"ptc_feedforward: A_l is {Al.shape}, B_l {Bl.shape}, x_r {X.shape}; "
                             f"need n×n, square n×n (N·m = n) and (frames >= 2, n)")
    if isinstance(N, bool) or not float(N).is_integer() or N < 1 or n % int(N):
        raise UserInputError(f"ptc_feedforward: N = {N} must be a positive integer dividing n = {n}")
    N = int(N)
    rhs = X[1:] - X[:-1] @ Al.T
    U = scipy.linalg.lu_solve(scipy.linalg.lu_factor(Bl), rhs.T).T
    return U.reshape(len(rhs), N, n // N)


def _link_output_matrix(n: int, m: int) -> np.ndarray:
    """C selecting q from x = [φ, q, φ', q'] (package state order, linear_model.py)."""
    C = np.zeros((m, n))
    C[:, m:2 * m] = np.eye(m)
    return C


class MultirateFeedforward(FeedforwardSystem):
    """Drake system: PTC feedforward with a multirate holder (§4, Eq. 41).

    Output ports (discrete state only, so Drake caches them between events):
    ``feedforward_torque`` (m) = u_f(i, j) and ``reference_state`` (n) = x_r((iN+j) T_s)
    for t ∈ [(iN+j) T_s, (iN+j+1) T_s); ``known_response`` (n) = w_s(iN+j), the state
    increment the known model torques cause over that interval (zero without
    ``compensation``; the observer's known input).

    ``compensation``: None or a factory ``f(generator, T_s, N, frames)`` returning a
    ``ModelCompensation``; then x_r gains its ``state_offset`` and Eq. 41 becomes
    u_f(i) = B_l⁻¹ (x_r(i+1) − A_l x_r(i) − w(i)).

    Discrete state groups: ``frame_inputs`` (N m: u_f(i) of the current frame),
    ``held_torque`` (m), ``reference`` (n).

    method 1: feedforward in canonical coordinates (A_lz = S A_l S⁻¹, B_lz = S B_l, z_r);
    method 2: on the physical model (A_l, B_l, x_r = S⁻¹ z_r). reference: 'exact' or
    'seed' (§5). The reference is tabulated at every sub-sample instant up to t_final plus
    one frame; beyond the table the last entry is held.

    Attributes: ``A_l``, ``B_l``, ``cond_Bl`` (cond₂ B_l), ``cond_Blz`` (Method 1 only),
    ``T_s``, ``T_l``, ``N``, ``times`` (sub-sample instants), ``x_r`` (table, (K, n)),
    ``z_r`` (Method 1 table or None), ``generator`` (the ReferenceGenerator).
    """

    def __init__(self, A_c, B_c, T_s: float, N: int, trajectory, t_final: float,
                 method: int = 2, reference: str = "exact", C_c=None,
                 max_cond: float = 1e9, warn_cond: float = 1e7, compensation=None):
        super().__init__()
        A_c = np.asarray(A_c, dtype=float)
        B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
        n, m = B_c.shape
        if not (isinstance(T_s, (int, float, np.floating)) and math.isfinite(T_s) and T_s > 0):
            raise UserInputError(f"feedforward T_s = {T_s}: must be a finite number > 0 [s]")
        check_lifting_ratio(n, m, N)
        N = int(N)
        if method not in (1, 2):
            raise UserInputError(f"feedforward method = {method!r}: use 1 (canonical coordinates) or 2 (physical model)")
        check_feedforward_arguments("feedforward", None, trajectory, t_final, reference)
        C_c = _link_output_matrix(n, m) if C_c is None else np.asarray(C_c, dtype=float)

        # --- design (§3, §4) --------------------------------------------------
        self.T_s, self.N, self.T_l = float(T_s), N, float(T_s) * N
        self.method, self.reference_mode = method, reference
        self.cond_Bl = check_lifted_input_matrix(A_c, B_c, self.T_s, N, max_cond, warn_cond)
        As, Bs = discretize(A_c, B_c, self.T_s)
        self.A_l, self.B_l = lift(As, Bs, N)
        cf = canonical_form(A_c, B_c, C_c)
        model = type("Model", (), dict(A=A_c, B=B_c, C=C_c))
        self.generator = ReferenceGenerator(model, trajectory, reference, canonical=cf)
        frames = int(math.ceil(t_final / self.T_l - 1e-9)) + 1        # frame index of t_final + 1 frame
        self.times = np.arange(frames * N + 1) * self.T_s
        z_r = self.generator.canonical_states(self.times)
        self.x_r = z_r @ cf.S_inv.T
        # Known model torques along the reference (model_compensation.py): offset x_r, w(i).
        self.compensation = None if compensation is None else compensation(
            self.generator, self.T_s, N, frames)
        w = np.zeros((frames, n))
        self.known_response = np.zeros((len(self.times), n))
        if self.compensation is not None:
            self.x_r = self.x_r + self.compensation.state_offset
            z_r = self.x_r @ cf.S.T
            w = self.compensation.lifted_input
            self.known_response[:-1] = self.compensation.interval_response
        if method == 1:
            self.z_r = z_r
            self.A_lz = cf.S @ self.A_l @ cf.S_inv
            self.B_lz = cf.S @ self.B_l
            self.cond_Blz = float(np.linalg.cond(self.B_lz))
            A_use, B_use, table = self.A_lz, self.B_lz, z_r
            w = w @ cf.S.T
        else:
            self.z_r, self.cond_Blz = None, None
            A_use, B_use, table = self.A_l, self.B_l, self.x_r
        self._w = w
        self._A_use = np.ascontiguousarray(A_use)
        self._lu, self._piv = scipy.linalg.lu_factor(B_use)
        self._table = table
        self._last = len(self.times) - 1
        self.n, self.m = n, m

        # --- Drake declarations ------------------------------------------------
        u0 = self._frame_inputs(0)
        self._g_frame = self.DeclareDiscreteState(u0)
        self._declare_held_outputs(u0[:m], self.x_r[0], self.known_response[0])
        self.DeclarePeriodicDiscreteUpdateEvent(self.T_l, 0.0, self._on_frame)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T_s, 0.0, self._on_subsample)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)

    # --- maths of one frame ------------------------------------------------------
    def _frame_inputs(self, i: int) -> np.ndarray:
        """u_f(i) (N m) from the table at frames i, i+1 (Eq. 41; Method 1 in z)."""
        k0 = min(i * self.N, self._last)
        k1 = min((i + 1) * self.N, self._last)
        rhs = self._table[k1] - self._A_use @ self._table[k0] - self._w[min(i, len(self._w) - 1)]
        return lapack.dgetrs(self._lu, self._piv, rhs)[0]

    def _ref(self, k: int) -> np.ndarray:
        return self.x_r[min(k, self._last)]

    def _set_subsample(self, discrete_state, k: int) -> None:
        discrete_state.get_mutable_vector(self._g_ref).SetFromVector(self._ref(k))
        discrete_state.get_mutable_vector(self._g_known).SetFromVector(self.known_response[min(k, self._last)])

    def _index(self, t: float) -> int:
        return int(round(t / self.T_s))

    # --- event handlers ------------------------------------------------------------
    def _on_frame(self, context, discrete_state):
        k = self._index(context.get_time())
        u = self._frame_inputs(k // self.N)
        discrete_state.get_mutable_vector(self._g_frame).SetFromVector(u)
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[:self.m])
        self._set_subsample(discrete_state, k)
        return EventStatus.Succeeded()

    def _on_subsample(self, context, discrete_state):
        k = self._index(context.get_time())
        j = k % self.N
        if j == 0:
            return EventStatus.DidNothing()       # the frame handler owns frame instants
        u = context.get_discrete_state(self._g_frame).get_value()
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[j * self.m:(j + 1) * self.m])
        self._set_subsample(discrete_state, k)
        return EventStatus.Succeeded()

    def _on_initialize(self, context, discrete_state):
        """State for a start at any time t0: sub-sample k = floor(t0 / T_s) of its frame."""
        k = int(math.floor(context.get_time() / self.T_s + 1e-9))
        u = self._frame_inputs(k // self.N)
        j = k % self.N
        discrete_state.get_mutable_vector(self._g_frame).SetFromVector(u)
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[j * self.m:(j + 1) * self.m])
        self._set_subsample(discrete_state, k)
        return EventStatus.Succeeded()

    # --- convenience -------------------------------------------------------------
    def held_tables(self, K: int):
        """(u_f, x_r, w) held on [k T_s, (k+1) T_s) for k = 0 … K−1, (K × m), (K × n), (K × n):
        what the events release, computed as they do (``_frame_inputs`` per frame; beyond the
        tables the last entries)."""
        k = np.arange(K)
        frames = np.array([self._frame_inputs(i) for i in range((K - 1) // self.N + 1)])
        U = frames.reshape(len(frames), self.N, self.m)[k // self.N, k % self.N]
        kc = np.minimum(k, self._last)
        return U, self.x_r[kc], self.known_response[kc]

    def feedforward_table(self) -> np.ndarray:
        """u_f(i, j) for every frame of the table, (frames, N, m): exactly what the events
        release (same per-frame solve; ``ptc_feedforward`` is the batch equivalent)."""
        frames = self._last // self.N
        return np.array([self._frame_inputs(i) for i in range(frames)]).reshape(frames, self.N, self.m)
