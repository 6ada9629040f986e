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
