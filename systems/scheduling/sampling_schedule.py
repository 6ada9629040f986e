"""A sampling period scheduled along the path: segments, integer instants, lifted pairs (DESIGN §9).

A schedule is a sequence of segments [t_k, t_{k+1}), each with its own sub-period T_s,k and
lifting ratio N_k (frame period T_l,k = N_k T_s,k); the last segment runs on forever. Every
period and every instant is an integer count of one base tick T_b (the controller hardware's
clock, default the smallest T_s of the schedule), so nothing drifts: frame i of segment k
starts at tick t_k + i·N_k·T_s,k exactly, and seconds are only computed at the end as
ticks·T_b (one rounding, no accumulation).

Rules (each broken one is a one-line ``UserInputError`` naming the entry):
* at least one segment; every entry is [t_k, T_s,k, N_k] with t_0 = 0, T_s,k > 0, N_k an integer ≥ 1;
* every T_s,k is an integer multiple of T_b;
* times strictly increase;
* a switch time t_k (k ≥ 1) is a frame boundary of both neighbours: a multiple of T_l,k−1
  and of T_l,k on the global frame grid (so segment k−1 holds whole frames and segment k's
  frames are where a fixed-rate run at (T_s,k, N_k) would have them);
* for the multirate feedforward: N_k·m = n (B_l square) and cond₂(B_l) ≤ ``max_cond`` for every
  distinct (T_s, N) (:func:`lifted_pairs`).

Functions of the instants count in ticks and treat [0, t_final): an event exactly at
t_final is not counted (Drake's ``AdvanceTo(t_final)`` returns before handling it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..models.discretization import check_lifted_input_matrix, check_lifting_ratio, discretize, lift
from ..errors import UserInputError

#: a value counts as an integer number of ticks when within this many ticks of one.
TICK_TOLERANCE = 1e-6


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise UserInputError(f"{what} = {value!r}: must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise UserInputError(f"{what} = {value}: must be finite")
    return value


#: the most base ticks a schedule's time may count (the run's tables cover every tick); also the
#: most sampling instants of a run (``diagrams.wiring.scenario_builders.MAX_SAMPLES``)
MAX_TICKS = 5_000_000


def to_ticks(value: float, base_tick: float, what: str) -> int:
    """value / T_b as an exact integer; UserInputError unless value is a multiple of T_b."""
    r = value / base_tick
    if not math.isfinite(r) or abs(r) > MAX_TICKS:
        raise UserInputError(f"{what} = {value:g} s is more base ticks than a run may count (the base tick T_b = "
                             f"{base_tick * 1e3:.6g} ms; at most {MAX_TICKS:,} ticks, {MAX_TICKS * base_tick:g} s)")
    k = int(round(r))
    if abs(r - k) > TICK_TOLERANCE:
        raise UserInputError(f"{what} = {value * 1e3:.6g} ms is not an integer multiple of the base tick "
                             f"timing.base_tick = {base_tick * 1e3:.6g} ms ({r:.12g} ticks, {abs(r - k):.2g} from {k}; "
                             f"allowed {TICK_TOLERANCE:g})")
    return k


@dataclass(frozen=True)
class Segment:
    """One segment of a schedule, in base ticks: starts at ``start``, sub-period ``Ts`` ticks,
    ``N`` sub-inputs per frame (frame period ``Tl = N·Ts`` ticks)."""

    start: int
    Ts: int
    N: int

    @property
    def Tl(self) -> int:
        return self.N * self.Ts


@dataclass(frozen=True)
class Schedule:
    """Validated segments [t_k, T_s,k, N_k] on a base tick T_b [s] (DESIGN §9).

    Build with :meth:`from_entries`. ``segments`` are in ticks; ``start_times``,
    ``sub_periods``, ``frame_periods`` give seconds.
    """

    base_tick: float
    segments: tuple[Segment, ...]

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_entries(cls, entries, base_tick: float | None = None, what: str = "timing.schedule") -> "Schedule":
        """From [[t0, Ts0, N0], [t1, Ts1, N1], …] (seconds, seconds, integer)."""
        if isinstance(entries, (str, bytes)) or not hasattr(entries, "__len__"):
            raise UserInputError(f"{what} = {entries!r}: must be a list of [start time s, sub-period s, N] entries")
        if len(entries) == 0:
            raise UserInputError(f"{what} is empty: give at least one [start time s, sub-period s, N] entry "
                                 "(the first starting at 0)")
        rows = []
        for k, e in enumerate(entries):
            if isinstance(e, (str, bytes)) or not hasattr(e, "__len__") or len(e) != 3:
                raise UserInputError(f"{what}[{k}] = {e!r}: must be [start time s, sub-period s, N]")
            t = _number(e[0], f"{what}[{k}] start time")
            Ts = _number(e[1], f"{what}[{k}] sub-period")
            Nk = _number(e[2], f"{what}[{k}] N")
            if Ts <= 0:
                raise UserInputError(f"{what}[{k}] sub-period = {Ts}: must be > 0 [s]")
            if Nk < 1 or not Nk.is_integer():
                raise UserInputError(f"{what}[{k}] N = {e[2]!r}: must be an integer >= 1")
            if t < 0:
                raise UserInputError(f"{what}[{k}] start time = {t}: must be >= 0 [s]")
            rows.append((t, Ts, int(Nk)))
        if rows[0][0] != 0:
            raise UserInputError(f"{what}[0] start time = {rows[0][0]}: the first segment must start at 0")
        for k in range(1, len(rows)):
            if rows[k][0] <= rows[k - 1][0]:
                raise UserInputError(f"{what}[{k}] start time {rows[k][0]} s is not after {what}[{k - 1}]'s "
                                     f"{rows[k - 1][0]} s: start times must strictly increase")
        if base_tick is None:
            base_tick = min(r[1] for r in rows)
        base_tick = _number(base_tick, "timing.base_tick")
        if base_tick <= 0:
            raise UserInputError(f"timing.base_tick = {base_tick}: must be > 0 [s]")
        segments = []
        for k, (t, Ts, Nk) in enumerate(rows):
            segments.append(Segment(to_ticks(t, base_tick, f"{what}[{k}] start time"),
                                    to_ticks(Ts, base_tick, f"{what}[{k}] sub-period"), Nk))
        for k in range(1, len(segments)):
            s = segments[k].start
            for side, seg in (("previous", segments[k - 1]), ("next", segments[k])):
                if s % seg.Tl:
                    raise UserInputError(
                        f"{what}[{k}] switch time {rows[k][0]:.6g} s is not a frame boundary of the {side} "
                        f"segment (T_l = {seg.Tl * base_tick * 1e3:.6g} ms): a switch must be a multiple of "
                        f"both neighbours' frame periods")
        return cls(float(base_tick), tuple(segments))

    @classmethod
    def fixed(cls, Ts: float, N: int, base_tick: float | None = None) -> "Schedule":
        """Today's fixed-rate timing as a one-segment schedule."""
        return cls.from_entries([[0.0, Ts, N]], base_tick)

    # --- seconds ----------------------------------------------------------------------------
    @property
    def start_times(self) -> np.ndarray:
        return np.array([s.start for s in self.segments]) * self.base_tick

    @property
    def sub_periods(self) -> np.ndarray:
        return np.array([s.Ts for s in self.segments]) * self.base_tick

    @property
    def frame_periods(self) -> np.ndarray:
        return np.array([s.Tl for s in self.segments]) * self.base_tick

    @property
    def distinct_timings(self) -> list[tuple[int, int]]:
        """Distinct (T_s ticks, N) in order of first use."""
        return list(dict.fromkeys((s.Ts, s.N) for s in self.segments))

    def entries(self) -> list[list]:
        """[[t_k s, T_s,k s, N_k], …] (round trip of :meth:`from_entries`; seconds rounded to 1e-12)."""
        b = self.base_tick
        return [[round(s.start * b, 12), round(s.Ts * b, 12), s.N] for s in self.segments]

    def ticks(self, t: float) -> int:
        """Smallest tick count ≥ t − rounding (t_final in ticks)."""
        return int(math.ceil(t / self.base_tick - TICK_TOLERANCE))

    # --- instants (all in ticks) -----------------------------------------------------------
    def segment_at(self, ticks) -> np.ndarray:
        """Index of the segment holding each tick (ticks ≥ 0)."""
        starts = np.array([s.start for s in self.segments])
        return np.searchsorted(starts, np.asarray(ticks), side="right") - 1

    def _instants(self, t_final: float, frames: bool) -> np.ndarray:
        end = self.ticks(t_final)
        out = []
        for k, seg in enumerate(self.segments):
            stop = self.segments[k + 1].start if k + 1 < len(self.segments) else max(end, seg.start)
            stop = min(stop, end)
            if stop > seg.start:
                out.append(np.arange(seg.start, stop, seg.Tl if frames else seg.Ts, dtype=np.int64))
        return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)

    def frame_instants(self, t_final: float) -> np.ndarray:
        """Ticks of the frame starts in [0, t_final)."""
        return self._instants(t_final, frames=True)

    def subsample_instants(self, t_final: float) -> np.ndarray:
        """Ticks of the sub-sample instants (frame starts included) in [0, t_final)."""
        return self._instants(t_final, frames=False)

    def frame_end(self, frame_start) -> np.ndarray:
        """Tick of the next frame instant after each frame start (x_r(i+1) is taken there)."""
        frame_start = np.asarray(frame_start, dtype=np.int64)
        Tl = np.array([s.Tl for s in self.segments], dtype=np.int64)
        return frame_start + Tl[self.segment_at(frame_start)]

    def frames(self, t_final: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start tick, end tick, segment index) of every frame starting in [0, t_final)."""
        f = self.frame_instants(t_final)
        return f, self.frame_end(f), self.segment_at(f)


def single_rate(schedule: Schedule) -> Schedule:
    """The schedule with N = 1 in every segment: the single-rate baselines' timing (§9; T_s per
    segment, one input per sample; the same sample instants, a switch stays on the T_s grid)."""
    return Schedule(schedule.base_tick, tuple(Segment(s.start, s.Ts, 1) for s in schedule.segments))


@dataclass(frozen=True)
class LiftedPair:
    """Lifted model of one (T_s, N) (§3, Eq. 36) with B_l's LU factorisation."""

    Ts: float
    N: int
    A_s: np.ndarray
    B_s: np.ndarray
    A_l: np.ndarray
    B_l: np.ndarray
    lu: tuple
    cond_Bl: float

    def solve(self, rhs) -> np.ndarray:
        """B_l⁻¹ rhs (rhs: n or n × k)."""
        return scipy.linalg.lu_solve(self.lu, rhs)


def lifted_pair(A_c, B_c, Ts: float, N: int, max_cond: float = 1e9, warn_cond: float = 1e7,
                what: str = "timing.schedule") -> LiftedPair:
    """Discretize at T_s, lift by N, check cond₂(B_l) ≤ max_cond and factorise (§3)."""
    A_c = np.asarray(A_c, dtype=float)
    B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
    try:
        check_lifting_ratio(A_c.shape[0], B_c.shape[1], N)
        c = check_lifted_input_matrix(A_c, B_c, Ts, N, max_cond, warn_cond)
    except UserInputError as exc:
        raise UserInputError(f"{what}: {exc}") from None
    A_s, B_s = discretize(A_c, B_c, Ts)
    A_l, B_l = lift(A_s, B_s, N)
    return LiftedPair(float(Ts), int(N), A_s, B_s, A_l, B_l, scipy.linalg.lu_factor(B_l), c)


def lifted_pairs(schedule: Schedule, A_c, B_c, max_cond: float = 1e9,
                 warn_cond: float = 1e7) -> dict[tuple[int, int], LiftedPair]:
    """One :class:`LiftedPair` per distinct (T_s ticks, N) of the schedule, precomputed.

    An N with N·m ≠ n or a B_l with cond₂ > max_cond raises a one-line error naming the
    first schedule entry that uses it (``timing.max_cond`` is the key of max_cond).
    """
    out = {}
    for key in schedule.distinct_timings:
        k = next(i for i, s in enumerate(schedule.segments) if (s.Ts, s.N) == key)
        out[key] = lifted_pair(A_c, B_c, key[0] * schedule.base_tick, key[1], max_cond, warn_cond,
                               what=f"timing.schedule[{k}]")
    return out


def scheduled_ptc_feedforward(schedule: Schedule, pairs: dict, x_r_at, t_final: float, w_at=None):
    """Eq. 41 frame by frame across switches (§9): u_f(i) = B_l,i⁻¹ (x_r(i+1) − A_l,i x_r(i) − w(i)).

    x_r_at: function of an integer tick array → reference states (len, n) at those ticks
    (e.g. ``lambda k: generator.states(k * T_b)``); x_r(i+1) is taken at the next frame instant
    of frame i's own segment (the next segment's first frame instant at a switch). w_at: None
    (w = 0) or a function (start ticks, end ticks) → (len, n) known forced responses over the
    frames (§4.2, :func:`composed_response`).
    Returns (start ticks (F,), segment indices (F,), list of F arrays u_f(i) of shape (N_i, m)).
    """
    start, end, seg = schedule.frames(t_final)
    X0, X1 = x_r_at(start), x_r_at(end)
    if w_at is not None:
        X1 = X1 - w_at(start, end)
    U = [None] * len(start)
    for key, pair in pairs.items():
        idx = np.flatnonzero([(schedule.segments[s].Ts, schedule.segments[s].N) == key for s in seg])
        if idx.size == 0:
            continue
        rhs = X1[idx] - X0[idx] @ pair.A_l.T
        sol = pair.solve(rhs.T).T
        for i, u in zip(idx, sol):
            U[i] = u.reshape(pair.N, -1)
    return start, seg, U


def composed_response(w_tick, A_tick, starts, ends) -> np.ndarray:
    """Forced response over [a, b) ticks from the per-tick responses w_b(j) (§4.2, §9):
    w(a, b) = Σ_{j=a}^{b−1} A_b^{b−1−j} w_b(j), A_b = e^{A T_b} (exact: ZOH intervals compose).
    Ticks at or past the table's end use its last row (the reference at rest)."""
    w_tick = np.asarray(w_tick, dtype=float)
    last = len(w_tick) - 1
    out = np.zeros((len(starts), w_tick.shape[1]))
    for i, (a, b) in enumerate(zip(starts, ends)):
        w = np.zeros(w_tick.shape[1])
        for j in range(int(a), int(b)):
            w = A_tick @ w + w_tick[min(j, last)]
        out[i] = w
    return out


@dataclass(frozen=True)
class ControllerUpdates:
    """Controller computations over [0, t_final) (DESIGN §9: the schedule's saving)."""

    frames: int          # feedforward Eq. 41 solves (one per frame)
    subsamples: int      # feedforward releases u_f(i, j) (N per frame)
    observer: int        # observer updates (one per sub-sample T_s)
    servo: int           # servo updates (one per sub-sample T_s)
    duration: float      # t_final [s]

    @property
    def total(self) -> int:
        return self.frames + self.subsamples + self.observer + self.servo

    @property
    def per_second(self) -> float:
        return self.total / self.duration


def controller_updates(schedule: Schedule, t_final: float, feedforward: bool = True,
                       observer: bool = True, servo: bool = True) -> ControllerUpdates:
    """Count of controller computations in [0, t_final): feedforward frames and sub-samples,
    observer and servo updates (each at the segment's T_s); a part switched off counts 0."""
    if not (math.isfinite(t_final) and t_final > 0):
        raise UserInputError(f"t_final = {t_final}: must be a finite number > 0 [s]")
    F = len(schedule.frame_instants(t_final))
    S = len(schedule.subsample_instants(t_final))
    return ControllerUpdates(F if feedforward else 0, S if feedforward else 0,
                             S if observer else 0, S if servo else 0, float(t_final))


class SampleClock:
    """The sample instants t_k of a schedule, numbered k = 0, 1, … (DESIGN §9).

    Every discrete system that follows a schedule runs one periodic event at the base tick T_b
    and acts only where :meth:`index` is not None, with the matrices of sample k's segment. The
    interval k → k+1 lies in the segment of t_k (a switch is a frame boundary, hence a sample
    instant, of both neighbours), so it lasts ``period(k)`` ticks.
    """

    def __init__(self, schedule: Schedule):
        self.schedule, self.base_tick = schedule, schedule.base_tick
        self._starts = [s.start for s in schedule.segments]
        self._Ts = [s.Ts for s in schedule.segments]
        counts = [0]
        for a, b in zip(schedule.segments[:-1], schedule.segments[1:]):
            counts.append(counts[-1] + (b.start - a.start) // a.Ts)
        self._counts = counts

    def tick_at(self, t: float) -> int:
        """The tick of a Drake event time t (event times are offset + k·period: rounding)."""
        return int(round(t / self.base_tick))

    def segment(self, tick: int) -> int:
        import bisect

        return bisect.bisect_right(self._starts, int(tick)) - 1

    def index(self, tick: int):
        """k when ``tick`` is the sample instant t_k, else None."""
        s = self.segment(tick)
        off = int(tick) - self._starts[s]
        if off % self._Ts[s]:
            return None
        return self._counts[s] + off // self._Ts[s]

    def index_at(self, t: float):
        """k when the event time t is a sample instant, else None."""
        return self.index(self.tick_at(t))

    def ticks(self, k) -> np.ndarray:
        """t_k in ticks for an array of sample numbers k ≥ 0."""
        k = np.asarray(k, dtype=np.int64)
        s = np.searchsorted(self._counts, k, side="right") - 1
        return np.asarray(self._starts)[s] + (k - np.asarray(self._counts)[s]) * np.asarray(self._Ts)[s]

    def periods(self, k) -> np.ndarray:
        """Length in ticks of the interval k → k+1 (the T_s of t_k's segment)."""
        k = np.asarray(k, dtype=np.int64)
        return np.asarray(self._Ts)[np.searchsorted(self._counts, k, side="right") - 1]

    def count(self, t_final: float) -> int:
        """Number of sample instants in [0, t_final)."""
        return len(self.schedule.subsample_instants(t_final))

    def first_instant_at_or_after(self, t: float) -> float:
        """The first sample instant t_k ≥ t [s] (an instant given as t, to the ticks' rounding, is t)."""
        k = self.count(max(t - 1e-9 * self.base_tick, 0.0)) if t > 0 else 0
        return float(self.ticks([k])[0]) * self.base_tick
