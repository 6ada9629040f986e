"""The common Drake face of every feedforward (DESIGN §4, §8): three held outputs.

Each feedforward — the multirate PTC (``MultirateFeedforward``) and the single-rate baselines
(``TabulatedFeedforward``: sampled inverse, ZPETC) — releases, for t ∈ [k T_s, (k+1) T_s):

  out ``feedforward_torque`` (m)  the torque u_f(k) to add to the feedback
  out ``reference_state``    (n)  x_r(k), the state the feedback tracks
  out ``known_response``     (n)  w(k), the known model response over the interval (zero
                                  without model compensation)

Each output is a discrete state of its own, exposed by ``DeclareStateOutputPort`` (no Python
callback: Drake copies the state), written only by the system's own events.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError
from .reference import MODES, REQUIRED_SMOOTHNESS


class FeedforwardSystem(LeafSystem):
    """Base of the feedforward systems: declares the three held states and their output ports."""

    def _declare_held_outputs(self, torque0, reference0, known0) -> None:
        self._g_held = self.DeclareDiscreteState(BasicVector(np.asarray(torque0, dtype=float).copy()))
        self._g_ref = self.DeclareDiscreteState(BasicVector(np.asarray(reference0, dtype=float).copy()))
        self._g_known = self.DeclareDiscreteState(BasicVector(np.asarray(known0, dtype=float).copy()))
        self.DeclareStateOutputPort("feedforward_torque", self._g_held)
        self.DeclareStateOutputPort("reference_state", self._g_ref)
        self.DeclareStateOutputPort("known_response", self._g_known)

    def _declare_tables(self, u_table, x_r) -> None:
        """The tabulated kinds: keep u_table (K, m) and x_r (K, n), held from their first rows."""
        self.u_table = np.ascontiguousarray(u_table, dtype=float)
        self.x_r = np.ascontiguousarray(x_r, dtype=float)
        self._last = len(self.x_r) - 1
        self.n, self.m = self.x_r.shape[1], self.u_table.shape[1]
        self._declare_held_outputs(self.u_table[0], self.x_r[0], np.zeros(self.n))

    def _set_sample(self, discrete_state, k: int) -> None:
        """Hold row k of ``u_table`` and ``x_r`` (clamped to the tables) as the outputs (tabulated kinds)."""
        k = min(max(k, 0), self._last)
        discrete_state.get_mutable_vector(self._g_held).SetFromVector(self.u_table[k])
        discrete_state.get_mutable_vector(self._g_ref).SetFromVector(self.x_r[k])


def check_feedforward_arguments(what: str, T_s, trajectory, t_final, reference: str, need_order: int | None = None):
    """The checks every feedforward makes of its arguments (one-line ``UserInputError``): T_s > 0
    (``None``: not checked here), a known reference mode, t_final > 0, the trajectory inside
    [0, t_final] and smooth enough for the reference (``REQUIRED_SMOOTHNESS[reference][need_order]``)."""
    if T_s is not None and not (isinstance(T_s, (int, float, np.floating)) and not isinstance(T_s, bool)
            and math.isfinite(T_s) and T_s > 0):
        raise UserInputError(f"{what} T_s = {T_s}: must be a finite number > 0 [s]")
    if reference not in MODES:
        raise UserInputError(f"{what} reference = {reference!r}: use one of {list(MODES)}")
    if not (isinstance(t_final, (int, float, np.floating)) and math.isfinite(t_final) and t_final > 0):
        raise UserInputError(f"{what} t_final = {t_final}: must be a finite number > 0 [s]")
    if trajectory.t_start < 0:
        raise UserInputError(f"{what}: trajectory starts at {trajectory.t_start:g} s; it must start at >= 0")
    if trajectory.t_end > t_final:
        raise UserInputError(f"{what}: trajectory ends at {trajectory.t_end:g} s, after t_final = "
                             f"{t_final:g} s; use t_final >= {trajectory.t_end:g}")
    need = REQUIRED_SMOOTHNESS[reference][0 if need_order is None else need_order]
    if trajectory.smoothness < need:
        raise UserInputError(f"{what} with reference '{reference}' needs a C^{need} trajectory; this one is "
                             f"C^{trajectory.smoothness} (use a smoother profile, e.g. 'nonic')")
