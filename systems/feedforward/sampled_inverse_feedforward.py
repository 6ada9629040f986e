"""Single-rate feedforward baseline: the continuous inverse input sampled and held (DESIGN §5, §8).

u(k) = u_r((k + a) T_s), held on [k T_s, (k+1) T_s), where u_r(t) is the continuous-time
inverse input of the §3 linear model along the trajectory (``ReferenceGenerator.inputs``,
§5: needs y_d ∈ C³ in 'exact' mode, C⁴ in 'seed' mode) and a = ``advance``:

* a = 0   the textbook single-rate feedforward. The zero-order hold delays the signal by
          T_s/2 on average, so the plant lags the reference by ≈ T_s/2 · y_d' (≈ 2e-3 rad on
          the flagship move at T_s = 2 ms).
* a = ½   the half-sample advance: the held value is u_r at the middle of its interval, so
          the interval's mean torque matches ∫u_r to O(T_s²) (midpoint rule) and the ZOH's
          average delay is compensated; the error drops by about three orders of magnitude
          but is not zero (the single-rate model cannot place its state on x_r, §3–§4).

Both baselines of this package (this one and ``zpetc_feedforward``) are tables computed at
construction and released by one T_s-periodic discrete update; they expose the same ports
as ``MultirateFeedforward`` so that they plug into the same diagram.

Drake event semantics (as in ``multirate_feedforward``): the periodic event (offset 0) fires
at t = 0 at the start of the first ``AdvanceTo``; the default discrete state already holds
sample 0, and an initialization event sets sample floor(t0/T_s) for a start at t0. Event
times are offset + k·period, so the sample index is round(t / T_s). Outputs are state output
ports of the discrete state (``feedforward_system``).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus

from .canonical_form import canonical_form
from ..errors import UserInputError
from .feedforward_system import FeedforwardSystem, check_feedforward_arguments
from .reference import ReferenceGenerator


def link_output_matrix(n: int, m: int) -> np.ndarray:
    """C selecting q from x = [φ, q, φ', q'] (package state order, linear_model.py)."""
    C = np.zeros((m, n))
    C[:, m:2 * m] = np.eye(m)
    return C


def sample_times(T_s: float, t_final: float) -> np.ndarray:
    """k T_s for k = 0 … ceil(t_final/T_s) + 2 (a runner advances one log period past t_final)."""
    K = int(math.ceil(t_final / T_s - 1e-9)) + 2
    return np.arange(K + 1) * T_s


class TabulatedFeedforward(FeedforwardSystem):
    """Drake system releasing precomputed single-rate tables at T_s (DESIGN §8 baselines).

    Output ports, for t ∈ [k T_s, (k+1) T_s): ``feedforward_torque`` (m) = u_table[k],
    ``reference_state`` (n) = x_r[k], ``known_response`` (n) = 0 (no model compensation).
    Beyond the table the last entry is held. Attributes common to the baselines:
    ``T_s``, ``N`` = 1, ``T_l`` = T_s, ``cond_Bl`` = nan (no lifted model), ``times``,
    ``x_r`` (K, n), ``u_table`` (K, m), ``compensation`` = None.
    """

    def __init__(self, T_s: float, u_table: np.ndarray, x_r: np.ndarray):
        super().__init__()
        self.T_s, self.N, self.T_l = float(T_s), 1, float(T_s)
        self.cond_Bl = float("nan")
        self.compensation = None
        self._declare_tables(u_table, x_r)
        self.times = np.arange(len(self.x_r)) * self.T_s
        self.DeclarePeriodicDiscreteUpdateEvent(self.T_s, 0.0, self._on_sample)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)

    def _on_sample(self, context, discrete_state):
        self._set_sample(discrete_state, int(round(context.get_time() / self.T_s)))
        return EventStatus.Succeeded()

    def _on_initialize(self, context, discrete_state):
        """State for a start at any time t0: sample k = floor(t0 / T_s)."""
        self._set_sample(discrete_state, int(math.floor(context.get_time() / self.T_s + 1e-9)))
        return EventStatus.Succeeded()

    def held_tables(self, K: int):
        """(u, x_r, w = 0) held on [k T_s, (k+1) T_s) for k = 0 … K−1 (beyond the table: the last entry)."""
        k = np.minimum(np.arange(K), self._last)
        return self.u_table[k], self.x_r[k], np.zeros((K, self.n))

    def feedforward_table(self) -> np.ndarray:
        """u(k) for every sample of the table, shape (K, 1, m) (the (frames, N, m) layout of
        ``MultirateFeedforward.feedforward_table`` with N = 1)."""
        return self.u_table[:, None, :].copy()


class SampledInverseFeedforward(TabulatedFeedforward):
    """Single-rate baseline: u(k) = u_r((k + advance) T_s), held at T_s (§8; see module doc).

    A_c, B_c: the §3 model; trajectory: a ``PolynomialTrajectory``; t_final: end of the
    tables [s]. ``advance``: fraction of T_s in [0, 1) at which u_r is sampled ahead
    (0: textbook; 0.5: half-sample advance compensating the ZOH's average delay).
    ``reference``: 'exact' or 'seed' (§5) for both u_r and ``reference_state`` = x_r(k T_s).
    Extra attributes: ``advance``, ``generator`` (the ``ReferenceGenerator``).
    """

    def __init__(self, A_c, B_c, T_s: float, trajectory, t_final: float, advance: float = 0.0,
                 reference: str = "exact", C_c=None):
        A_c = np.asarray(A_c, dtype=float)
        B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
        n, m = B_c.shape
        check_feedforward_arguments("sampled-inverse feedforward", T_s, trajectory, t_final, reference, 1)
        if isinstance(advance, bool) or not (isinstance(advance, (int, float, np.floating))
                                             and math.isfinite(advance) and 0 <= advance < 1):
            raise UserInputError(f"sampled-inverse feedforward advance = {advance!r}: must be a fraction of "
                                 "T_s in [0, 1) (0: none, 0.5: half-sample advance)")
        C_c = link_output_matrix(n, m) if C_c is None else np.asarray(C_c, dtype=float)
        model = type("Model", (), dict(A=A_c, B=B_c, C=C_c))
        self.advance = float(advance)
        self.reference_mode = reference
        self.generator = ReferenceGenerator(model, trajectory, reference, canonical=canonical_form(A_c, B_c, C_c))
        times = sample_times(float(T_s), float(t_final))
        u = self.generator.inputs(times + self.advance * float(T_s))
        super().__init__(T_s, u, self.generator.states(times))
