"""Figures of a run in the paper's manner (PNG and SVG), from the logged columns.

Every time plot can mark the run's events (``Marks``): the disturbance step, the end of the
move (on a joint's panels that joint's own), the configured faults' starts, the fault flag
and, on error plots, the frame instants i·T_l; a diverged run's figures say so in red.
Counts axes are link-encoder counts (``link_resolution`` rad per count, DESIGN §2).
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator  # noqa: E402

from .metrics import RECOVERY_COUNTS, joint_count, recovery_time  # noqa: E402

#: Frame instants are drawn as minor ticks only when at most this many fall in the time axis
#: (denser, they would merge into a grey bar); the frame samples of e are dotted regardless.
MAX_FRAME_TICKS = 80
DIVERGED_COLOR = "#c00000"


@dataclass(frozen=True)
class Marks:
    """Events marked on a run's time plots (None: not marked).

    disturbance_on: time of the disturbance step [s]; move_end: end time of the reference
    trajectory [s]; frame_period: T_l [s] (error plots); frame_times: the frame instants [s] of a
    run whose frame period changes along the path (a sampling schedule, §9), in place of
    frame_period; diverged: the red annotation of a diverged run, e.g.
    ``"diverged at t = 0.41 s: q1 = 20.1 exceeds 20"``, with diverged_at [s]; faults: the
    configured faults' starts as (t [s], what) pairs; fault_flag: when the fault flag rose [s];
    joint_move_ends: each joint's own end of the move [s] (None: a joint that does not move),
    marked on that joint's panels in place of move_end (the whole move's end).
    """

    disturbance_on: float | None = None
    move_end: float | None = None
    frame_period: float | None = None
    diverged: str | None = None
    diverged_at: float | None = None
    frame_times: tuple | None = None
    faults: tuple = ()
    fault_flag: float | None = None
    joint_move_ends: tuple | None = None


NO_MARKS = Marks()


def save(fig, path_stem: Path, formats=("png",)) -> list[Path]:
    paths = []
    for fmt in formats:
        p = Path(f"{path_stem}.{fmt}")
        fig.savefig(p, dpi=130 if fmt == "png" else None, bbox_inches="tight")
        paths.append(p)
    plt.close(fig)
    return paths


#: the end of the move's vertical line
MOVE_END_STYLE = (0, (4, 1.5, 1, 1.5, 1, 1.5))


def _mark_events(ax, marks: Marks, joint: int | None = None) -> None:
    """Vertical lines at the disturbance step, the end of the move (with ``joint``, the index of
    the panel's joint, that joint's own end), the faults' starts, the fault flag and a divergence."""
    if marks.disturbance_on is not None:
        ax.axvline(marks.disturbance_on, color="tab:purple", ls="--", lw=0.9, alpha=0.8,
                   label=f"disturbance step (t = {marks.disturbance_on:g} s)")
    end, label = marks.move_end, "end of the move"
    ends = marks.joint_move_ends
    if joint is not None and ends is not None:
        end = ends[joint]
        if len(set(ends)) > 1:   # the joints end at different times: each panel its joint's own
            label = f"end of joint {joint + 1}'s move"
    if end is not None:
        # dash-dot-dot: apart from the ±10-count band's dotted lines, the step's dashes, the faults' dash-dots
        ax.axvline(end, color="0.45", ls=MOVE_END_STYLE, lw=1.1, label=f"{label} (t = {end:g} s)")
    for at, what in marks.faults:
        ax.axvline(at, color="tab:brown", ls="-.", lw=1.1, label=f"fault: {what} (t = {at:g} s)")
    if marks.fault_flag is not None:
        ax.axvline(marks.fault_flag, color="tab:olive", ls="--", lw=1.1,
                   label=f"fault flag raised (t = {marks.fault_flag:g} s)")
    if marks.diverged_at is not None:
        ax.axvline(marks.diverged_at, color=DIVERGED_COLOR, lw=1.2, label="diverged (log ends)")


def _frame_instants(t, marks: Marks) -> np.ndarray | None:
    """The frame instants within the log's span: the schedule's, or i T_l (None: not marked)."""
    if len(t) == 0:
        return None
    lo, hi = t[0], t[-1]
    if marks.frame_times is not None:
        times = np.asarray(marks.frame_times, dtype=float)
        return times[(times >= lo - 1e-9) & (times <= hi + 1e-9)]
    T = marks.frame_period
    if T is None:
        return None
    return np.arange(np.ceil(lo / T - 1e-9), np.floor(hi / T + 1e-9) + 1) * T


def _mark_frames(ax, t, e, marks: Marks) -> None:
    """Error plots: dots at the frame samples e(i T_l) (or at the schedule's frames), and the frame ticks."""
    frames = _frame_instants(t, marks)
    if frames is None:
        return
    if marks.frame_times is None:
        T = marks.frame_period
        at_frames = np.abs(t / T - np.round(t / T)) < 1e-6
    elif frames.size:
        k = np.clip(np.searchsorted(frames, t), 1, max(1, frames.size - 1))
        nearest = np.minimum(np.abs(t - frames[k - 1]), np.abs(t - frames[np.minimum(k, frames.size - 1)]))
        at_frames = nearest < 1e-8
    else:
        at_frames = np.zeros(len(t), dtype=bool)
    if np.count_nonzero(at_frames) < len(t):  # the log has samples between the frames
        label = ("at the schedule's frame instants" if marks.frame_times is not None
                 else f"at frame instants $i T_l$ ($T_l$ = {1e3 * marks.frame_period:g} ms)")
        ax.plot(t[at_frames], e[at_frames], ".", ms=2.5, color="C1", alpha=0.9, label=label)
    _frame_ticks(ax, t, marks)


def _frame_ticks(ax, t, marks: Marks) -> None:
    """Minor x-ticks at the frame instants, when at most MAX_FRAME_TICKS fit the axis."""
    frames = _frame_instants(t, marks)
    if frames is None:
        return
    if len(frames) <= MAX_FRAME_TICKS + 1:
        ax.xaxis.set_minor_locator(FixedLocator(frames))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(axis="x", which="minor", length=3, color="C1")


def _counts_axis(ax, link_resolution: float, quantity: str):
    """A right-hand axis in link-encoder counts mirroring the left one in rad."""
    right = ax.secondary_yaxis("right", functions=(lambda x: x / link_resolution, lambda c: c * link_resolution))
    right.set_ylabel(f"{quantity} [link-encoder counts]")
    return right


#: what each kind of time figure shows: the first line of its title (the run's name and caption
#: follow on the next line; the caption says which set-up the run is, e.g. the paper's Fig. 6)
HEADLINES = {"response": "Open-loop response: link and motor angles, gear deflection, applied torque",
             "angles": "Link angles: reference, true and estimated (as the paper's Figs. 6–8)",
             "angles_unobserved": "Link angles: reference and true",
             "control": "Control torques: applied τ, feedforward and feedback (as the paper's Fig. 9)",
             "error": "Tracking error q_d − q (as the paper's Fig. 10)"}


def _suptitle(fig, title: str, marks: Marks, headline: str | None = None) -> None:
    """The figure's title: ``headline`` (what the figure shows), then ``title`` (the run), then a
    diverged run's reason in red; each line wrapped to the figure's width."""
    width = max(60, int(15 * fig.get_figwidth()))
    text = textwrap.fill(title, width)
    if headline:
        text = textwrap.fill(headline, width) + "\n" + text
    if marks.diverged:
        fig.suptitle(text + "\n" + textwrap.fill(marks.diverged, width), fontsize=10, color=DIVERGED_COLOR)
    else:
        fig.suptitle(text, fontsize=10)


#: per-joint panels side by side up to this many joints; more wrap into further rows of panels
MAX_JOINT_COLUMNS = 4


def _grid(nrows: int, nj: int, height: float = 3.6, width: float = 5.5):
    """A figure of ``nrows`` stacked panels per joint; returns (fig, axes) with ``axes[r, j]`` panel
    r of joint j. Up to ``MAX_JOINT_COLUMNS`` joints side by side, the rest wrapped into further
    rows (a 7-joint arm: two rows of 4 and 3 joints, not one unreadable row of 7)."""
    cols = min(nj, MAX_JOINT_COLUMNS)
    blocks = -(-nj // cols)
    fig, real = plt.subplots(nrows * blocks, cols, figsize=(width * cols, height * nrows * blocks),
                             sharex="col", squeeze=False)
    axes = np.empty((nrows, nj), dtype=object)
    for j in range(nj):
        for r in range(nrows):
            axes[r, j] = real[(j // cols) * nrows + r, j % cols]
    for j in range(nj, blocks * cols):   # the last row of panels is not full
        for r in range(nrows):
            fig.delaxes(real[(j // cols) * nrows + r, j % cols])
    fig.time_axes = [axes[nrows - 1, j] for j in range(nj) if j + cols >= nj]   # the lowest of each column
    for ax in fig.time_axes:
        ax.xaxis.set_tick_params(labelbottom=True)
    return fig, axes


def plot_open_loop(columns: dict, title: str, marks: Marks = NO_MARKS):
    nj = joint_count(columns)
    t = columns["t"]
    fig, axes = _grid(3, nj, height=2.5, width=5.0)
    for j in range(nj):
        i = j + 1
        ax = axes[0, j]
        ax.plot(t, columns[f"q{i}"], label="link angle q")
        ax.plot(t, columns[f"phi{i}"], "--", label="motor angle φ (link side)")
        ax.set_ylabel("angle [rad]")
        ax.set_title(f"joint {i}")
        ax = axes[1, j]
        ax.plot(t, (columns[f"q{i}"] - columns[f"phi{i}"]) * 1e3, color="C2")
        ax.set_ylabel("gear deflection q − φ [mrad]")
        ax = axes[2, j]
        ax.step(t, columns[f"tau{i}"], where="post", color="C3")
        ax.set_ylabel("applied torque τ [N m]")
        ax.set_xlabel("time [s]")
        for ax in axes[:, j]:
            _mark_events(ax, marks, j)
    _suptitle(fig, title, marks, HEADLINES["response"])
    _figure_legend(fig, list(axes.flat))
    return fig


def _figure_legend(fig, axes, ncol: int = 6, fontsize: int = 8) -> None:
    """One legend for the whole figure, below the axes (off the data): each label once."""
    handles = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    if not handles:
        fig.tight_layout()
        return
    rows = -(-len(handles) // ncol)
    bottom = (0.12 + 0.2 * rows) / fig.get_figheight()   # legend rows in figure fraction
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(ncol, len(handles)),
               fontsize=fontsize, frameon=False, bbox_to_anchor=(0.5, 0.0))


def _finish(fig, axes, title: str, marks: Marks, headline: str | None = None):
    """Common labelling of the per-joint time figures (axes: flat list): grid, time label on the
    bottom row, the title (``headline`` first), and one legend below the axes."""
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax in getattr(fig, "time_axes", ()) or ax.get_subplotspec().is_last_row():
            ax.set_xlabel("time [s]")
    _suptitle(fig, title, marks, headline)
    _figure_legend(fig, axes)
    return fig


def plot_angles(columns: dict, title: str, link_resolution: float | None = None, marks: Marks = NO_MARKS):
    """Fig. 6–8 style: reference, true and estimated link angles per joint (top row) and, with an
    observer, the estimation error q̂ − q (bottom row, rad; with ``link_resolution`` also in
    link-encoder counts on the right)."""
    t = columns["t"]
    nj = joint_count(columns)
    estimated = all(f"q{i}_hat" in columns for i in range(1, nj + 1))
    fig, axes = _grid(2 if estimated else 1, nj)
    used = []
    for j in range(nj):
        i = j + 1
        ax = axes[0, j]
        ax.plot(t, columns[f"q{i}_ref"], color="k", lw=2.2, alpha=0.35, label="reference $q_d$")
        ax.plot(t, columns[f"q{i}"], color="C0", lw=1.2, label="true $q$")
        if estimated:
            ax.plot(t, columns[f"q{i}_hat"], "--", color="C1", lw=1.0, label=r"estimated $\hat q$")
        _mark_events(ax, marks, j)
        ax.set_title(f"joint {i}")
        ax.set_ylabel(f"link angle $q_{i}$ [rad]")
        used.append(ax)
        if estimated:
            ax = axes[1, j]
            est = columns[f"q{i}_hat"] - columns[f"q{i}"]
            ax.plot(t, est, color="C1", lw=0.9, label=r"estimation error $\hat q - q$")
            _mark_events(ax, marks, j)
            _frame_ticks(ax, t, marks)
            ax.set_title(f"joint {i}: estimation error, max |q̂ − q| = {np.nanmax(np.abs(est)):.3g} rad", fontsize=9)
            ax.set_ylabel(rf"estimation error $\hat q_{i} - q_{i}$ [rad]")
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
            if link_resolution:
                _counts_axis(ax, link_resolution, rf"$\hat q_{i} - q_{i}$")
            used.append(ax)
    return _finish(fig, used, title, marks, HEADLINES["angles" if estimated else "angles_unobserved"])


def plot_control(columns: dict, title: str, marks: Marks = NO_MARKS):
    """Fig. 9 style: applied torque split into feedforward and feedback."""
    t = columns["t"]
    fig, axes = _grid(1, joint_count(columns))
    used = []
    for j, ax in enumerate(axes[0]):
        i = j + 1
        ax.step(t, columns[f"tau{i}"], where="post", color="k", lw=1.4, label="applied τ")
        if f"uff{i}" in columns:
            ax.step(t, columns[f"uff{i}"], where="post", color="C2", lw=1.0, label="feedforward $u_{ff}$")
        if f"ufb{i}" in columns:
            ax.step(t, columns[f"ufb{i}"], where="post", color="C3", lw=1.0, label="feedback $u_{fb}$")
        _mark_events(ax, marks, j)
        ax.set_title(f"joint {i}")
        ax.set_ylabel(f"torque $\\tau_{i}$ [N m] (link side)")
        used.append(ax)
    return _finish(fig, used, title, marks, HEADLINES["control"])


def _recovery_note(t, e, marks: Marks, link_resolution: float) -> str:
    """The panel title's note on the recovery after the disturbance step (``metrics.recovery_time``,
    the figure ``metrics.json`` reports as recovery_time_s), '' without a step."""
    if marks.disturbance_on is None:
        return ""
    recovery = recovery_time(t, e, marks.disturbance_on, RECOVERY_COUNTS * link_resolution)
    if recovery is None:
        return f"; not back within {RECOVERY_COUNTS} counts by the end"
    return f"; back within {RECOVERY_COUNTS} counts {recovery:.3g} s after the step"


def plot_error(columns: dict, title: str, link_resolution: float, marks: Marks = NO_MARKS):
    """Fig. 10 style: tracking error q_d − q in rad (left axis) and link-encoder counts (right),
    with the frame samples e(i T_l) dotted; with a disturbance step, the ±10-count band of the
    recovery time and, in each panel's title, that time."""
    t = columns["t"]
    fig, axes = _grid(1, joint_count(columns))
    used = []
    for j, ax in enumerate(axes[0]):
        i = j + 1
        e = columns[f"q{i}_ref"] - columns[f"q{i}"]
        ax.plot(t, e, color="C0", lw=1.0, label="tracking error $q_d - q$")
        _mark_frames(ax, t, e, marks)
        _mark_events(ax, marks, j)
        if marks.disturbance_on is not None:
            band = RECOVERY_COUNTS * link_resolution
            for sign in (1, -1):
                ax.axhline(sign * band, color="k", ls=":", lw=0.8,
                           label=f"±{RECOVERY_COUNTS} link-encoder counts (recovery)")
        ax.set_title(f"joint {i}: max |e| = {np.nanmax(np.abs(e)):.3g} rad"
                     + _recovery_note(t, e, marks, link_resolution), fontsize=9)
        ax.set_ylabel(f"tracking error $q_{{d,{i}}} - q_{i}$ [rad]")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
        _counts_axis(ax, link_resolution, f"$q_{{d,{i}}} - q_{i}$")
        used.append(ax)
    return _finish(fig, used, title, marks, HEADLINES["error"])


def plot_error_overlay(runs: dict, title: str, link_resolution: float, marks: Marks = NO_MARKS):
    """|q_d − q| of several runs on a log axis, one axes per joint (``runs``: name → columns),
    with the 10-count line (the recovery threshold of ``metrics.recovery_time``)."""
    nj = min(joint_count(c) for c in runs.values())
    fig, axes = _grid(1, nj, height=3.8)
    used = []
    styles = ("-", "--", "-.", ":")
    for j, ax in enumerate(axes[0]):
        i = j + 1
        for k, (name, c) in enumerate(runs.items()):
            e = np.abs(c[f"q{i}_ref"] - c[f"q{i}"])
            ax.semilogy(c["t"], np.maximum(e, 1e-12), ls=styles[k % len(styles)], color=f"C{k}", lw=0.9, label=name)
        ax.axhline(RECOVERY_COUNTS * link_resolution, color="k", ls=":", lw=1,
                   label=f"{RECOVERY_COUNTS} link-encoder counts")
        _mark_events(ax, marks, j)
        _frame_ticks(ax, next(iter(runs.values()))["t"], marks)
        ax.set_ylim(bottom=max(1e-8, ax.get_ylim()[0]))
        ax.set_title(f"joint {i}")
        ax.set_ylabel(f"$|q_{{d,{i}}} - q_{i}|$ [rad]")
        ax.grid(alpha=0.3, which="both")
        used.append(ax)
    for ax in used:
        ax.set_xlabel("time [s]")
    _suptitle(fig, title, marks)
    _figure_legend(fig, used, ncol=4)
    return fig


#: Line style per feedforward in the comparison figure (marker, linestyle): distinct, so that
#: coinciding curves stay distinguishable.
COMPARISON_STYLES = {"multirate": ("o", "-"), "multirate (no compensation)": ("s", "--"),
                     "sampled_inverse": ("^", "-."), "zpetc": ("D", ":")}


def plot_comparison(series: dict, plants, frame_periods, offset: float = 0.03):
    """Max tracking error against the frame period, one axes per plant.

    ``series``: (plant, feedforward) → [(T_l [s], max error [rad], ...), ...]. x ticks exactly at
    ``frame_periods`` (in ms); each feedforward has its own marker and line style and is drawn
    shifted by a factor (1 ± offset)^k in T_l so that equal values do not hide one another; the
    legend sits below the axes, off the data.
    """
    plants = list(plants)
    kinds = list(dict.fromkeys(kind for _, kind in sorted(series)))
    fig, axes = plt.subplots(1, len(plants), figsize=(5.2 * len(plants), 4.2), squeeze=False)
    axes = axes[0]
    ticks = [1e3 * T for T in frame_periods]
    for ax, plant in zip(axes, plants):
        for k, kind in enumerate(kinds):
            points = sorted(series.get((plant, kind), []))
            if not points:
                continue
            shift = (1 + offset) ** (k - (len(kinds) - 1) / 2)
            marker, ls = COMPARISON_STYLES.get(kind, ("x", "-"))
            ax.loglog([1e3 * T * shift for T, *_ in points], [p[1] for p in points], marker=marker, ls=ls,
                      color=f"C{k}", ms=5, mfc="none", label=kind)
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.set_xticklabels([f"{v:g}" for v in ticks])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xlim(ticks[0] / 1.25, ticks[-1] * 1.25)
        ax.set_xlabel("frame period $T_l = 4 T_s$ [ms]")
        ax.set_ylabel("max link tracking error, both joints [rad]")
        ax.set_title(plant, fontsize=10)
        ax.grid(alpha=0.3, which="both")
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=len(handles), fontsize=9,
               frameon=False, bbox_to_anchor=(0.5, 0.0),
               title=f"feedforward (points shifted by ×(1 ± {offset:g})ᵏ in $T_l$ so that equal values stay visible)",
               title_fontsize=8)
    return fig
