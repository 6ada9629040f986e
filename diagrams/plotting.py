"""Figures of a run in the paper's manner (PNG and SVG), from the logged columns."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import joint_count  # noqa: E402


def save(fig, path_stem: Path, formats=("png",)) -> list[Path]:
    paths = []
    for fmt in formats:
        p = Path(f"{path_stem}.{fmt}")
        fig.savefig(p, dpi=130 if fmt == "png" else None, bbox_inches="tight")
        paths.append(p)
    plt.close(fig)
    return paths


def plot_open_loop(columns: dict, title: str):
    nj = joint_count(columns)
    t = columns["t"]
    fig, axes = plt.subplots(3, nj, figsize=(5 * nj, 7.5), sharex=True, squeeze=False)
    for j in range(nj):
        i = j + 1
        ax = axes[0, j]
        ax.plot(t, columns[f"q{i}"], label=f"link q{i}")
        ax.plot(t, columns[f"phi{i}"], "--", label=f"motor φ{i} (link side)")
        ax.set_ylabel("angle [rad]")
        ax.set_title(f"joint {i}")
        ax.legend(loc="best", fontsize=8)
        ax = axes[1, j]
        ax.plot(t, (columns[f"q{i}"] - columns[f"phi{i}"]) * 1e3, color="C2")
        ax.set_ylabel("gear deflection q − φ [mrad]")
        ax = axes[2, j]
        ax.step(t, columns[f"tau{i}"], where="post", color="C3")
        ax.set_ylabel("applied torque τ [N m]")
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _per_joint(columns: dict):
    """A figure with one axes per joint; yields (figure, [(joint number, axes), ...])."""
    nj = joint_count(columns)
    fig, axes = plt.subplots(1, nj, figsize=(5.5 * nj, 3.6), squeeze=False)
    return fig, [(j + 1, axes[0, j]) for j in range(nj)]


def _finish(fig, axes, title: str, ylabel, legend: bool = True):
    """Common labelling of the per-joint tracking figures."""
    for i, ax in axes:
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel(i))
        ax.grid(alpha=0.3)
        if legend:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_angles(columns: dict, title: str):
    """Fig. 6–8 style: reference, true and estimated link angles per joint."""
    t = columns["t"]
    fig, axes = _per_joint(columns)
    for i, ax in axes:
        ax.plot(t, columns[f"q{i}_ref"], color="k", lw=2.2, alpha=0.35, label="reference $q_d$")
        ax.plot(t, columns[f"q{i}"], color="C0", lw=1.2, label="true $q$")
        if f"q{i}_hat" in columns:
            ax.plot(t, columns[f"q{i}_hat"], "--", color="C1", lw=1.0, label=r"estimated $\hat q$")
        ax.set_title(f"joint {i}")
    return _finish(fig, axes, title, lambda i: f"link angle $q_{i}$ [rad]")


def plot_control(columns: dict, title: str):
    """Fig. 9 style: applied torque split into feedforward and feedback."""
    t = columns["t"]
    fig, axes = _per_joint(columns)
    for i, ax in axes:
        ax.step(t, columns[f"tau{i}"], where="post", color="k", lw=1.4, label="applied τ")
        if f"uff{i}" in columns:
            ax.step(t, columns[f"uff{i}"], where="post", color="C2", lw=1.0, label="feedforward $u_{ff}$")
        if f"ufb{i}" in columns:
            ax.step(t, columns[f"ufb{i}"], where="post", color="C3", lw=1.0, label="feedback $u_{fb}$")
        ax.set_title(f"joint {i}")
    return _finish(fig, axes, title, lambda i: f"torque $\\tau_{i}$ [N m] (link side)")


def plot_error(columns: dict, title: str, link_resolution: float):
    """Fig. 10 style: tracking error q_d − q in rad (left axis) and link-encoder counts (right)."""
    t = columns["t"]
    fig, axes = _per_joint(columns)
    for i, ax in axes:
        e = columns[f"q{i}_ref"] - columns[f"q{i}"]
        ax.plot(t, e, color="C0", lw=1.0)
        ax.set_title(f"joint {i}: max |e| = {np.max(np.abs(e)):.3g} rad")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    _finish(fig, axes, title, lambda i: f"tracking error $q_{{d,{i}}} - q_{i}$ [rad]", legend=False)
    for _, ax in axes:   # the counts axis mirrors the final rad limits
        right = ax.twinx()
        lo, hi = ax.get_ylim()
        right.set_ylim(lo / link_resolution, hi / link_resolution)
        right.set_ylabel("[link-encoder counts]")
    fig.tight_layout()
    return fig
