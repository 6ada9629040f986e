"""Multirate feedforward (PTC) on a scheduled sampling period (DESIGN §9, §4 Eq. 41).

Frame i runs at its segment's (T_s, N) with that pair's lifted model:
u_f(i) = B_l,i⁻¹ (x_r(i+1) − A_l,i x_r(i)), x_r(i+1) taken at the next frame instant (the
first frame instant of the next segment at a switch); its N sub-inputs u_f(i, j) are released
at the segment's sub-sample instants. One lifted pair and LU factorisation per distinct
(T_s, N), precomputed (:func:`sampling_schedule.lifted_pairs`).

Model compensation (§4.2) is computed once on the base-tick grid (a ``ModelCompensation`` at
T_b with N = 1): x_r gains its offset Δx at every tick, and the forced response over a frame or
a sample interval [a, b) is composed exactly from the per-tick responses,
w(a, b) = Σ_j A_b^{b−1−j} w_b(j) (:func:`sampling_schedule.composed_response`). Only Method 2
(physical coordinates, x_r = S⁻¹ z_r) is offered.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from pydrake.systems.framework import EventStatus

from ..feedforward.canonical_form import canonical_form
from ..errors import UserInputError
from ..feedforward.feedforward_system import FeedforwardSystem, check_feedforward_arguments
from ..feedforward.multirate_feedforward import _link_output_matrix
from ..feedforward.reference import ReferenceGenerator
from .sampling_schedule import Schedule, composed_response, lifted_pairs, scheduled_ptc_feedforward


class ScheduledMultirateFeedforward(FeedforwardSystem):
    """Drake system: PTC feedforward whose (T_s, N) follows a :class:`Schedule` (§9).

    Output ports (discrete states, as :class:`FeedforwardSystem`): ``feedforward_torque`` (m)
    = u_f(i, j) and ``reference_state`` (n) = x_r(t_k) on [t_k, t_{k+1}) between consecutive
    sub-sample instants t_k of the schedule; ``known_response`` (n) = w(t_k, t_{k+1}), the known
    forced response over that interval (zero without compensation).

    Events: one periodic discrete update at the base tick T_b (offset 0). At a tick that is a
    sub-sample instant of its segment it releases u_f(i, j) (at a frame instant, j = 0, it loads
    frame i's u_f(i), precomputed by Eq. 41 with the segment's pair); at any other tick it does
    nothing. Discrete state groups:
    ``frame_inputs`` (N_max m: u_f(i) of the current frame), the three held outputs.

    Args: A_c, B_c (continuous model, n = N m for every N of the schedule), schedule,
    trajectory, t_final (the reference is tabulated up to the frame that contains t_final and
    held beyond it), reference 'exact' | 'seed' (§5), C_c (default the link angles),
    max_cond / warn_cond on cond₂(B_l) per distinct (T_s, N); compensation: None or a factory
    ``f(generator, T_b, ticks)`` returning a ``ModelCompensation`` on the base-tick grid
    (Ts = T_b, N = 1, ``ticks`` intervals).

    Attributes: ``schedule``, ``pairs`` ({(T_s ticks, N): LiftedPair}), ``cond_Bl`` (max over
    the pairs), ``base_tick``, ``generator``, ``frame_ticks``, ``frame_segments``,
    ``frame_inputs_table`` (list of (N_i, m) arrays, the batch
    :func:`scheduled_ptc_feedforward`).
    """

    def __init__(self, A_c, B_c, schedule: Schedule, trajectory, t_final: float, reference: str = "exact",
                 C_c=None, max_cond: float = 1e9, warn_cond: float = 1e7, compensation=None):
        super().__init__()
        A_c = np.asarray(A_c, dtype=float)
        B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
        n, m = B_c.shape
        if not isinstance(schedule, Schedule):
            raise UserInputError("scheduled feedforward: schedule must be a Schedule (Schedule.from_entries)")
        check_feedforward_arguments("feedforward", None, trajectory, t_final, reference)
        C_c = _link_output_matrix(n, m) if C_c is None else np.asarray(C_c, dtype=float)

        # --- design (§3, §4, §9) --------------------------------------------------------
        self.schedule, self.base_tick, self.n, self.m = schedule, schedule.base_tick, n, m
        self.pairs = lifted_pairs(schedule, A_c, B_c, max_cond, warn_cond)
        self.cond_Bl = max(p.cond_Bl for p in self.pairs.values())
        cf = canonical_form(A_c, B_c, C_c)
        model = type("Model", (), dict(A=A_c, B=B_c, C=C_c))
        self.generator = ReferenceGenerator(model, trajectory, reference, canonical=cf)
        self.t_final = float(t_final)
        # Reference tabulated at every sub-sample instant of [0, t_final) and the last frame's end;
        # the batch table and the events read the same values.
        subs = schedule.subsample_instants(t_final)
        last_end = int(schedule.frame_end(schedule.frame_instants(t_final)[-1:])[0])
        self._sub_ticks = np.append(subs, last_end)
        self._x_r = self.reference_states(self._sub_ticks)
        self._sub_index = {int(k): i for i, k in enumerate(self._sub_ticks)}
        # Known model torques (§4.2) on the base-tick grid, one frame past the last frame's end.
        self.compensation = None
        self._w_tick = np.zeros((1, n))
        self._A_tick = np.eye(n)
        if compensation is not None:
            Tl_max = max(seg.Tl for seg in schedule.segments)
            self.compensation = compensation(self.generator, self.base_tick, last_end + Tl_max)
            self._x_r = self._x_r + self.compensation.state_offset[self._sub_ticks]
            self._w_tick = self.compensation.interval_response
            self._A_tick = scipy.linalg.expm(A_c * self.base_tick)
        w_at = None if compensation is None else self.known_increments
        self.frame_ticks, self.frame_segments, self.frame_inputs_table = scheduled_ptc_feedforward(
            schedule, self.pairs, lambda ticks: np.array([self._ref_at(k) for k in ticks]), t_final, w_at)
        # w over each tabulated sample interval [t_k, t_{k+1}) (the known_response output)
        self._known = (self.known_increments(self._sub_ticks[:-1], self._sub_ticks[1:])
                       if compensation is not None else np.zeros((len(self._sub_ticks) - 1, n)))
        self._frame_index = {int(k): i for i, k in enumerate(self.frame_ticks)}
        self._Nmax = max(s.N for s in schedule.segments)
        self._starts = np.array([s.start for s in schedule.segments])
        self._lu = {key: (np.ascontiguousarray(p.A_l), p.lu[0], p.lu[1]) for key, p in self.pairs.items()}
        self._zero = np.zeros(n)

        # --- Drake declarations -----------------------------------------------------------
        u0 = self._padded(self.frame_inputs_table[0])
        self._g_frame = self.DeclareDiscreteState(u0)
        self._declare_held_outputs(u0[:m], self._x_r[0], self._known_at(0))
        self.DeclarePeriodicDiscreteUpdateEvent(self.base_tick, 0.0, self._on_tick)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)

    # --- maths --------------------------------------------------------------------------------
    def reference_states(self, ticks) -> np.ndarray:
        """x_r at integer tick counts (seconds = ticks·T_b, one rounding), shape (len, n)."""
        return self.generator.states(np.asarray(ticks, dtype=np.int64) * self.base_tick)

    def known_increments(self, starts, ends) -> np.ndarray:
        """w(a, b) (len, n): the known forced response over the tick intervals [a, b) (§4.2)."""
        if self.compensation is None:
            return np.zeros((len(starts), self.n))
        return composed_response(self._w_tick, self._A_tick, starts, ends)

    def _known_at(self, tick: int) -> np.ndarray:
        """w over the sample interval starting at ``tick`` (held past the table)."""
        i = self._sub_index.get(int(tick))
        if i is None or i >= len(self._known):
            i = len(self._known) - 1
        return self._known[i]

    def frame_inputs(self, frame_tick: int) -> np.ndarray:
        """u_f(i) (N_i, m) of the frame starting at ``frame_tick``: the precomputed table in
        [0, t_final); beyond it Eq. 41 with the segment's pair and the reference held at its
        last tabulated value."""
        i = self._frame_index.get(int(frame_tick))
        if i is not None:
            return self.frame_inputs_table[i]
        seg = self.schedule.segments[int(self.schedule.segment_at(frame_tick))]
        A_l, lu, piv = self._lu[(seg.Ts, seg.N)]
        x0 = self._ref_at(frame_tick)
        x1 = self._ref_at(frame_tick + seg.Tl)
        w = self.known_increments([frame_tick], [frame_tick + seg.Tl])[0]
        return lapack.dgetrs(lu, piv, x1 - A_l @ x0 - w)[0].reshape(seg.N, self.m)

    def _ref_at(self, tick: int) -> np.ndarray:
        i = self._sub_index.get(int(tick))
        if i is None:
            i = len(self._sub_ticks) - 1 if tick > self._sub_ticks[-1] else None
        if i is None:
            x = self.reference_states([tick])[0]
            if self.compensation is not None:
                x = x + self.compensation.state_offset[min(int(tick), len(self.compensation.state_offset) - 1)]
            return x
        return self._x_r[i]

    @property
    def x_r(self) -> np.ndarray:
        """x_r at the tabulated sample instants (row 0: t = 0), offset included."""
        return self._x_r

    def _padded(self, U) -> np.ndarray:
        out = np.zeros(self._Nmax * self.m)
        out[:U.size] = U.ravel()
        return out

    def _locate(self, tick: int):
        """(segment, frame start tick, j) of the sub-sample instant at or before ``tick``."""
        s = self.schedule.segments[int(np.searchsorted(self._starts, tick, side="right") - 1)]
        q = (tick - s.start) // s.Ts
        return s, s.start + (q // s.N) * s.Tl, q % s.N, s.start + q * s.Ts

    # --- event handlers ------------------------------------------------------------------------
    def _on_tick(self, context, discrete_state):
        tick = int(round(context.get_time() / self.base_tick))
        seg, frame, j, sub = self._locate(tick)
        if sub != tick:
            return EventStatus.DidNothing()
        if j == 0:
            u = self._padded(self.frame_inputs(frame))
            discrete_state.get_mutable_vector(self._g_frame).SetFromVector(u)
        else:
            u = context.get_discrete_state(self._g_frame).get_value()
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[j * self.m:(j + 1) * self.m])
        discrete_state.get_mutable_vector(self._g_ref).SetFromVector(self._ref_at(tick))
        discrete_state.get_mutable_vector(self._g_known).SetFromVector(self._known_at(tick))
        return EventStatus.Succeeded()

    def _on_initialize(self, context, discrete_state):
        """State for a start at any time t0: the sub-sample at or before t0 of its frame."""
        tick = int(math.floor(context.get_time() / self.base_tick + 1e-9))
        seg, frame, j, sub = self._locate(tick)
        u = self._padded(self.frame_inputs(frame))
        discrete_state.get_mutable_vector(self._g_frame).SetFromVector(u)
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[j * self.m:(j + 1) * self.m])
        discrete_state.get_mutable_vector(self._g_ref).SetFromVector(self._ref_at(sub))
        discrete_state.get_mutable_vector(self._g_known).SetFromVector(self._known_at(sub))
        return EventStatus.Succeeded()

    # --- convenience ------------------------------------------------------------------------------
    def released_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(sub-sample ticks, u_f held from each) in [0, t_final) from the batch table:
        exactly what the events release."""
        ticks, U = [], []
        for f, s, u in zip(self.frame_ticks, self.frame_segments, self.frame_inputs_table):
            seg = self.schedule.segments[s]
            ticks.extend(f + np.arange(seg.N) * seg.Ts)
            U.extend(u)
        ticks, U = np.array(ticks), np.array(U)
        keep = ticks < self.schedule.ticks(self.t_final)
        return ticks[keep], U[keep]
