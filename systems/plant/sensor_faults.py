"""Encoder faults injected between the quantizer and everything that reads the encoders.

``SensorFaults`` passes the quantized readings through, except (each from its own start time,
on one named channel or on all for the noise):

* **stuck**: from ``stuck_t`` the channel keeps the reading it had at ``stuck_t``;
* **glitch**: the one sample at ``glitch_t``, or the first after it where ``glitch_t`` is not a
  sampling instant, is off by ``glitch_counts`` encoder counts;
* **noise**: from ``noise_t`` every channel gets Gaussian noise of ``noise_counts`` counts
  standard deviation, from a seeded table (the same seed gives the same run).

Ports: input ``angles`` (p), output ``faulty_angles`` (p). The output is read by the discrete
systems at their sampling instants (k T_s, or a schedule's instants: ``sample_instant``); it
depends on time, the input and the captured stuck value (a discrete state set by an event at
``stuck_t``).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import UserInputError

_NEVER = 1e12


def grid_instant(Ts: float):
    """The first instant k T_s at or after t (to 1e-9 of a period): the samples of a fixed T_s."""
    return lambda t: float(np.ceil(t / Ts - 1e-9)) * Ts


class SensorFaults(LeafSystem):
    def __init__(self, Ts: float, resolution, channel_names, t_final: float,
                 stuck=None, glitch=None, noise=None, sample_instant=None):
        """stuck = (t, channel); glitch = (t, channel, counts); noise = (t, counts, seed);
        ``sample_instant``: t ↦ the first sampling instant at or after t (default the k T_s grid,
        ``grid_instant``; a schedule's clock for a scheduled run, whose T_s is its base tick)."""
        super().__init__()
        names = list(channel_names)
        p = len(names)
        self._Ts = float(Ts)
        self._res = np.asarray(resolution, dtype=float)

        def index(channel, key):
            if channel not in names:
                raise UserInputError(f"{key} = {channel!r}; allowed: {', '.join(names)}")
            return names.index(channel)

        self._stuck_t, self._stuck_i = (np.inf, 0) if stuck is None else (float(stuck[0]), index(stuck[1], "faults.stuck_channel"))
        at = sample_instant or grid_instant(self._Ts)
        self._glitch_at, self._glitch_i, self._glitch = (-np.inf, 0, 0.0) if glitch is None else (
            at(float(glitch[0])), index(glitch[1], "faults.glitch_channel"), float(glitch[2]))
        self._noise = None
        if noise is not None:
            t0, counts, seed = noise
            if not counts >= 0:
                raise UserInputError(f"faults.noise_counts = {counts}: must be >= 0")
            k0 = int(np.ceil(t0 / self._Ts - 1e-9))
            table = np.random.default_rng(int(seed)).normal(size=(int(np.ceil(t_final / self._Ts)) + 3, p))
            table *= counts * self._res
            table[:k0] = 0.0
            self._noise = table
        self._in = self.DeclareVectorInputPort("angles", p)
        self._held = self.DeclareDiscreteState(BasicVector(np.zeros(p)))
        if np.isfinite(self._stuck_t):
            self.DeclarePeriodicDiscreteUpdateEvent(_NEVER, self._stuck_t, self._capture)
        self.DeclareVectorOutputPort("faulty_angles", p, self._calc,
                                     prerequisites_of_calc={self._in.ticket(), self.time_ticket(), self.xd_ticket()})

    def _capture(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._held).SetFromVector(self._in.Eval(context))

    def _calc(self, context, output):
        y = np.array(self._in.Eval(context), copy=True)
        t = context.get_time()
        k = int(round(t / self._Ts))
        if t > self._stuck_t:
            y[self._stuck_i] = context.get_discrete_state(self._held).GetAtIndex(self._stuck_i)
        if abs(t - self._glitch_at) < 0.25 * self._Ts:
            y[self._glitch_i] += self._glitch * self._res[self._glitch_i]
        if self._noise is not None:
            y += self._noise[min(k, len(self._noise) - 1)]
        output.SetFromVector(y)
