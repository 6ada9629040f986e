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

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class FeedforwardSystem(LeafSystem):
    """Base of the feedforward systems: declares the three held states and their output ports."""

    def _declare_held_outputs(self, torque0, reference0, known0) -> None:
        self._g_held = self.DeclareDiscreteState(BasicVector(np.asarray(torque0, dtype=float).copy()))
        self._g_ref = self.DeclareDiscreteState(BasicVector(np.asarray(reference0, dtype=float).copy()))
        self._g_known = self.DeclareDiscreteState(BasicVector(np.asarray(known0, dtype=float).copy()))
        self.DeclareStateOutputPort("feedforward_torque", self._g_held)
        self.DeclareStateOutputPort("reference_state", self._g_ref)
        self.DeclareStateOutputPort("known_response", self._g_known)
