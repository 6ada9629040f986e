"""The single-rate baselines on a sampling schedule (DESIGN §9, §8.1): T_s per segment, N = 1.

For a schedule row [t, T_s, N] a baseline runs at sub-period T_s with one input per sample, on
the sample instants t_k of the schedule (the same instants as the observer, the servo and the
encoder hold, ``SampleClock``). Both are tables computed at construction, one design per distinct
T_s, and released by one periodic event at the base tick that acts only at the t_k:

* sampled inverse: u(k) = u_r(t_k + a Δ_k), Δ_k the T_s of t_k's segment (no state);
* ZPETC: one per-joint design per distinct T_s (``zpetc_design``), each filtering y_d on its own
  grid j T_s from rest before t = 0 over the whole run (``zpetc_table``); at t_k the table of t_k's
  segment's T_s is read at j = t_k / T_s (t_k is on that grid: a switch is a frame boundary of both
  neighbours). So no filter state crosses a switch: after it the new design releases what it would
  release had it run at its T_s from t = 0 (the trajectory is known in advance).

``reference_state`` = x_r(t_k) (§5), ``known_response`` = 0 (the baselines take no model
compensation). With a one-segment schedule [[0, T_s, N]] on the base tick T_s the tables are those
of the fixed ``SampledInverseFeedforward`` / ``ZpetcFeedforward`` at T_s.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus

from ..errors import UserInputError
from ..feedforward.canonical_form import canonical_form
from ..feedforward.feedforward_system import FeedforwardSystem, check_feedforward_arguments
from ..feedforward.reference import ReferenceGenerator
from ..feedforward.sampled_inverse_feedforward import link_output_matrix
from ..feedforward.zpetc_feedforward import decoupled_joint_models, warn_dropped_preinput, zpetc_design, zpetc_table
from ..models.discretization import discretize
from .sampling_schedule import SampleClock, Schedule, single_rate


def baseline_samples(clock: SampleClock, t_final: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_k, Δ_k) in ticks for the samples in [0, t_final) and two more (a runner advances one log
    period past t_final; the fixed baselines tabulate ceil(t_final/T_s) + 3 samples)."""
    k = np.arange(clock.count(t_final) + 3)
    return clock.ticks(k), clock.periods(k)


class ScheduledTabulatedFeedforward(FeedforwardSystem):
    """Drake system releasing precomputed single-rate tables at the schedule's sample instants (§9).

    Output ports, for t ∈ [t_k, t_{k+1}): ``feedforward_torque`` (m) = u_table[k],
    ``reference_state`` (n) = x_r[k], ``known_response`` (n) = 0; beyond the table the last entry
    is held. Events: one periodic discrete update at the base tick (offset 0) that acts only where
    ``clock.index`` is a sample number; an initialization event sets the sample at or before t0.
    Attributes as ``TabulatedFeedforward``: ``T_s`` (the shortest sub-period), ``N`` = 1,
    ``T_l`` = the longest sub-period, ``cond_Bl`` = nan, ``compensation`` = None, ``x_r``,
    ``u_table``, and ``clock``, ``ticks`` (t_k), ``periods`` (Δ_k in ticks), ``times`` (t_k [s]).
    """

    def __init__(self, clock: SampleClock, ticks, periods, u_table, x_r):
        super().__init__()
        self.clock, self.base_tick = clock, clock.base_tick
        self.ticks = np.asarray(ticks, dtype=np.int64)
        self.periods = np.asarray(periods, dtype=np.int64)
        self.times = self.ticks * self.base_tick
        self.T_s = float(min(clock.schedule.sub_periods))
        self.T_l = float(max(clock.schedule.sub_periods))
        self.N, self.cond_Bl, self.compensation = 1, float("nan"), None
        self._declare_tables(u_table, x_r)
        self.DeclarePeriodicDiscreteUpdateEvent(self.base_tick, 0.0, self._on_tick)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)

    def _on_tick(self, context, discrete_state):
        k = self.clock.index_at(context.get_time())
        if k is None:
            return EventStatus.DidNothing()
        self._set_sample(discrete_state, k)
        return EventStatus.Succeeded()

    def _on_initialize(self, context, discrete_state):
        """State for a start at any time t0: the sample at or before t0."""
        tick = int(math.floor(context.get_time() / self.base_tick + 1e-9))
        self._set_sample(discrete_state, int(np.searchsorted(self.ticks, tick, side="right")) - 1)
        return EventStatus.Succeeded()

    def feedforward_table(self) -> np.ndarray:
        """u(k) for every sample of the table, shape (K, 1, m) (the baselines' layout)."""
        return self.u_table[:, None, :].copy()


def _generator(A_c, B_c, trajectory, reference: str):
    A_c = np.asarray(A_c, dtype=float)
    B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
    n, m = B_c.shape
    C_c = link_output_matrix(n, m)
    model = type("Model", (), dict(A=A_c, B=B_c, C=C_c))
    return A_c, B_c, ReferenceGenerator(model, trajectory, reference, canonical=canonical_form(A_c, B_c, C_c))


def _check_schedule(what: str, schedule) -> SampleClock:
    if not isinstance(schedule, Schedule):
        raise UserInputError(f"{what}: schedule must be a Schedule (Schedule.from_entries)")
    return SampleClock(single_rate(schedule))


class ScheduledSampledInverseFeedforward(ScheduledTabulatedFeedforward):
    """Sampled inverse on a schedule: u(k) = u_r(t_k + advance · Δ_k), held on [t_k, t_{k+1}) (§9, §8.1).

    Arguments as ``SampledInverseFeedforward`` with a :class:`Schedule` instead of T_s (its N are
    not used: one input per sample). Extra attributes: ``advance``, ``generator``, ``schedule``.
    """

    def __init__(self, A_c, B_c, schedule: Schedule, trajectory, t_final: float, advance: float = 0.0,
                 reference: str = "exact"):
        what = "scheduled sampled-inverse feedforward"
        clock = _check_schedule(what, schedule)
        check_feedforward_arguments(what, None, trajectory, t_final, reference, 1)
        if isinstance(advance, bool) or not (isinstance(advance, (int, float, np.floating))
                                             and math.isfinite(advance) and 0 <= advance < 1):
            raise UserInputError(f"sampled-inverse feedforward advance = {advance!r}: must be a fraction of "
                                 "T_s in [0, 1) (0: none, 0.5: half-sample advance)")
        A_c, B_c, self.generator = _generator(A_c, B_c, trajectory, reference)
        self.schedule, self.advance, self.reference_mode = schedule, float(advance), reference
        ticks, periods = baseline_samples(clock, float(t_final))
        T_b = clock.base_tick
        u = self.generator.inputs(ticks * T_b + self.advance * (periods * T_b))
        super().__init__(clock, ticks, periods, u, self.generator.states(ticks * T_b))


class ScheduledZpetcFeedforward(ScheduledTabulatedFeedforward):
    """Per-joint ZPETC on a schedule: at t_k the design of t_k's segment's T_s, read on its own grid (§9, §8.1).

    Arguments as ``ZpetcFeedforward`` with a :class:`Schedule` instead of T_s. Extra attributes:
    ``designs`` ({T_s ticks: per-joint ``ZpetcDesign`` list}), ``tables`` ({T_s ticks: u on the grid
    j T_s, j = 0 … the last sample of that period}), ``joint_models``, ``M``, ``preview`` (samples,
    max over joints and periods), ``radius``, ``generator``, ``schedule``, ``dropped_preinput``.
    """

    def __init__(self, A_c, B_c, schedule: Schedule, trajectory, t_final: float, radius: float = 1.0,
                 reference: str = "exact"):
        what = "scheduled ZPETC feedforward"
        clock = _check_schedule(what, schedule)
        check_feedforward_arguments(what, None, trajectory, t_final, reference, None)
        if isinstance(radius, bool) or not (isinstance(radius, (int, float, np.floating))
                                            and math.isfinite(radius) and 0 < radius <= 1):
            raise UserInputError(f"ZPETC zero-cancellation radius = {radius!r}: must be in (0, 1] (zeros with "
                                 "|z| >= radius are not cancelled; cancelling |z| > 1 would be unstable)")
        A_c, B_c, self.generator = _generator(A_c, B_c, trajectory, reference)
        m = B_c.shape[1]
        if trajectory.num_joints != m:
            raise UserInputError(f"ZPETC feedforward: trajectory has {trajectory.num_joints} joints, the model "
                                 f"has {m} inputs")
        self.schedule, self.radius, self.reference_mode = schedule, float(radius), reference
        self.joint_models, self.M = decoupled_joint_models(A_c, B_c)
        ticks, periods = baseline_samples(clock, float(t_final))
        T_b = clock.base_tick
        self.designs, self.tables = {}, {}
        u = np.zeros((len(ticks), m))
        self.dropped_preinput = 0.0
        for p in dict.fromkeys(int(v) for v in periods):
            Ts = p * T_b
            self.designs[p] = [zpetc_design(*discretize(Ai, Bi, Ts), Ci, Ts, self.radius)
                               for Ai, Bi, Ci in self.joint_models]
            rows = np.flatnonzero(periods == p)
            j = ticks[rows] // p                               # t_k on the grid j T_s (exact: ticks)
            self.tables[p], dropped = zpetc_table(self.designs[p], trajectory, Ts, int(j.max()) + 1)
            self.dropped_preinput = max(self.dropped_preinput, dropped)
            u[rows] = self.tables[p][j]
        self.preview = max(dz.preview for ds in self.designs.values() for dz in ds)
        warn_dropped_preinput(self.dropped_preinput, u, self.preview)
        super().__init__(clock, ticks, periods, u, self.generator.states(ticks * T_b))
