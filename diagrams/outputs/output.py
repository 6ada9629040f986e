"""Writing a run's results: log.csv, metrics.json, config.toml and figures, all or nothing."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError

from ..config import dumps_toml
from ..schema import ScenarioConfig


def prepare_output_dir(out: str | Path) -> Path:
    """Create ``out`` if needed and prove it writable, before any simulation runs."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"output folder {str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as err:
        raise UserInputError(f"cannot write to output folder {str(out)!r}: {err.strerror or err}") from None
    return out


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


#: every file name each command writes into its output folder (figures as stems: .png and .svg;
#: ``animate``'s animation.html with simulate's: an earlier run's would replay another motion)
FIGURE_STEMS = {"simulate": ("response", "angles", "control", "error"),
                "analyze": ("poles", "sensitivity", "loop_gain"), "schedule": ("schedule",)}
OUTPUT_FILES = {"simulate": ("log.csv", "metrics.json", "config.toml", "animation.html"),
                "analyze": ("analysis.json",), "schedule": ("schedule.json",)}


def command_outputs(kind: str) -> set[str]:
    """The names ``kind``'s command may write into its folder (``FIGURE_STEMS``, ``OUTPUT_FILES``)."""
    return ({f"{stem}.{fmt}" for stem in FIGURE_STEMS.get(kind, ()) for fmt in ("png", "svg")}
            | set(OUTPUT_FILES.get(kind, ())))


def retire_stale_outputs(out: Path, written, names) -> list[Path]:
    """Delete from ``out`` the files named in ``names`` (what this kind of command may write) that
    this run did not write: a folder reused for another run must not keep the earlier run's
    figures beside this run's data (an open_loop run's response.png beside a tracking run's
    log). Other files, the user's, are never touched. Returns the paths deleted."""
    out = Path(out)
    keep = {Path(p).name for p in written}
    stale = [out / n for n in sorted(set(names) - keep) if (out / n).is_file()]
    for path in stale:
        path.unlink()
    return stale


class ResultWriter:
    """Stages files in a hidden folder inside ``out`` and moves them in only on ``commit``, where
    the files of an earlier ``kind`` run that this one did not write go (``retire_stale_outputs``)."""

    def __init__(self, out: Path, kind: str = "simulate"):
        self.out = Path(out)
        self.kind = kind
        self.stage = Path(tempfile.mkdtemp(dir=self.out, prefix=".staging-"))

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_log(self, columns) -> None:
        write_csv(self.path("log.csv"), columns)

    def write_metrics(self, metrics: dict) -> None:
        self.path("metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=True) + "\n")

    def write_config(self, config: ScenarioConfig) -> None:
        self.path("config.toml").write_text(dumps_toml(config))

    def commit(self) -> list[Path]:
        written = []
        for item in sorted(self.stage.iterdir()):
            target = self.out / item.name
            os.replace(item, target)
            written.append(target)
        self.stage.rmdir()
        retire_stale_outputs(self.out, written, command_outputs(self.kind))
        return written

    def discard(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)
