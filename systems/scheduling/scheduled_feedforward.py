"""Multirate feedforward (PTC) on a scheduled sampling period (DESIGN §9, §4 Eq. 41).

Frame i runs at its segment's (T_s, N) with that pair's lifted model:
u_f(i) = B_l,i⁻¹ (x_r(i+1) − A_l,i x_r(i)), x_r(i+1) taken at the next frame instant (the
first frame instant of the next segment at a switch); its N sub-inputs u_f(i, j) are released
at the segment's sub-sample instants. One lifted pair and LU factorisation per distinct
(T_s, N), precomputed (:func:`sampling_schedule.lifted_pairs`).

This first version has no model compensation: ``known_response`` is zero (the fixed-rate
``MultirateFeedforward`` keeps its ``compensation`` option), and only Method 2 (physical
coordinates, x_r = S⁻¹ z_r) is offered.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from pydrake.systems.framework import EventStatus

from ..feedforward.canonical_form import canonical_form
from ..errors import UserInputError
from ..feedforward.feedforward_system import FeedforwardSystem, check_feedforward_arguments
from ..feedforward.multirate_feedforward import _link_output_matrix
from ..feedforward.reference import ReferenceGenerator
from .sampling_schedule import Schedule, lifted_pairs, scheduled_ptc_feedforward


class ScheduledMultirateFeedforward(FeedforwardSystem):
    """Drake system: PTC feedforward whose (T_s, N) follows a :class:`Schedule` (§9).

    Output ports (discrete states, as :class:`FeedforwardSystem`): ``feedforward_torque`` (m)
    = u_f(i, j) and ``reference_state`` (n) = x_r(t_k) on [t_k, t_{k+1}) between consecutive
    sub-sample instants t_k of the schedule; ``known_response`` (n) = 0 (no compensation).

    Events: one periodic discrete update at the base tick T_b (offset 0). At a tick that is a
    sub-sample instant of its segment it releases u_f(i, j) (at a frame instant, j = 0, it loads
    frame i's u_f(i), precomputed by Eq. 41 with the segment's pair); at any other tick it does
    nothing. Discrete state groups:
    ``frame_inputs`` (N_max m: u_f(i) of the current frame), the three held outputs.

    Args: A_c, B_c (continuous model, n = N m for every N of the schedule), schedule,
    trajectory, t_final (the reference is tabulated up to the frame that contains t_final and
    held beyond it), reference 'exact' | 'seed' (§5), C_c (default the link angles),
    max_cond / warn_cond on cond₂(B_l) per distinct (T_s, N).

    Attributes: ``schedule``, ``pairs`` ({(T_s ticks, N): LiftedPair}), ``cond_Bl`` (max over
    the pairs), ``base_tick``, ``generator``, ``frame_ticks``, ``frame_segments``,
    ``frame_inputs_table`` (list of (N_i, m) arrays, the batch
    :func:`scheduled_ptc_feedforward`).
    """

    def __init__(self, A_c, B_c, schedule: Schedule, trajectory, t_final: float, reference: str = "exact",
                 C_c=None, max_cond: float = 1e9, warn_cond: float = 1e7):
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
        self.frame_ticks, self.frame_segments, self.frame_inputs_table = scheduled_ptc_feedforward(
            schedule, self.pairs, lambda ticks: np.array([self._ref_at(k) for k in ticks]), t_final)
        self._frame_index = {int(k): i for i, k in enumerate(self.frame_ticks)}
        self._Nmax = max(s.N for s in schedule.segments)
        self._starts = np.array([s.start for s in schedule.segments])
        self._lu = {key: (np.ascontiguousarray(p.A_l), p.lu[0], p.lu[1]) for key, p in self.pairs.items()}
        self._zero = np.zeros(n)

        # --- Drake declarations -----------------------------------------------------------
        u0 = self._padded(self.frame_inputs_table[0])
        self._g_frame = self.DeclareDiscreteState(u0)
        self._declare_held_outputs(u0[:m], self._x_r[0], self._zero)
        self.DeclarePeriodicDiscreteUpdateEvent(self.base_tick, 0.0, self._on_tick)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)

    # --- maths --------------------------------------------------------------------------------
    def reference_states(self, ticks) -> np.ndarray:
        """x_r at integer tick counts (seconds = ticks·T_b, one rounding), shape (len, n)."""
        return self.generator.states(np.asarray(ticks, dtype=np.int64) * self.base_tick)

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
        return lapack.dgetrs(lu, piv, x1 - A_l @ x0)[0].reshape(seg.N, self.m)

    def _ref_at(self, tick: int) -> np.ndarray:
        i = self._sub_index.get(int(tick))
        if i is None:
            i = len(self._sub_ticks) - 1 if tick > self._sub_ticks[-1] else None
        if i is None:
            return self.reference_states([tick])[0]
        return self._x_r[i]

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
        return EventStatus.Succeeded()

    def _on_initialize(self, context, discrete_state):
        """State for a start at any time t0: the sub-sample at or before t0 of its frame."""
        tick = int(math.floor(context.get_time() / self.base_tick + 1e-9))
        seg, frame, j, sub = self._locate(tick)
        u = self._padded(self.frame_inputs(frame))
        discrete_state.get_mutable_vector(self._g_frame).SetFromVector(u)
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(u[j * self.m:(j + 1) * self.m])
        discrete_state.get_mutable_vector(self._g_ref).SetFromVector(self._ref_at(sub))
        discrete_state.get_mutable_vector(self._g_known).SetFromVector(self._zero)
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
