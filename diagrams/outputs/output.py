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


def finite_or_null(data):
    """``data`` with every NaN and ±inf float replaced by None (JSON has no spelling for them:
    Python's ``NaN`` token is refused by strict parsers), through dicts, lists and tuples."""
    if isinstance(data, dict):
        return {k: finite_or_null(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_or_null(v) for v in data]
    if isinstance(data, (float, np.floating)) and not np.isfinite(data):
        return None
    return data


def json_text(data) -> str:
    """Strict JSON (RFC 8259) of ``data``, indented, a non-finite number written as null."""
    return json.dumps(finite_or_null(data), indent=2, allow_nan=False) + "\n"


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


def _is_report(folder: Path) -> bool:
    """A `reproduce` report: report.md beside the aggregate metrics.json it writes."""
    return (folder / "report.md").is_file() and (folder / "metrics.json").is_file()


def _report_experiments(folder: Path) -> set[str]:
    """The experiment names of the report in ``folder`` (the keys of its metrics.json)."""
    try:
        data = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    return set(data) if isinstance(data, dict) else set()


def holds_run(folder: Path) -> bool:
    return (folder / "log.csv").is_file() and (folder / "config.toml").is_file()


def _results_kind(folder: Path) -> str | None:
    """The study whose results ``folder`` holds (reproduce, sweep, montecarlo), or None."""
    if _is_report(folder):
        return "reproduce"
    for name, kind in (("sweep.csv", "sweep"), ("montecarlo.csv", "montecarlo")):
        if (folder / name).is_file():
            return kind
    return None


_WHAT = {"reproduce": "the report of `reproduce` (report.md)", "sweep": "the results of `sweep` (sweep.csv)",
         "montecarlo": "the results of `montecarlo` (montecarlo.csv)", "run": "a run (log.csv, config.toml)"}


def same_configuration(toml_text: str, config: ScenarioConfig) -> bool:
    """Whether a written config.toml is ``config``, its scenario's description aside (``reproduce``
    words each experiment's description itself)."""
    import tomllib

    try:
        earlier = tomllib.loads(toml_text)
    except tomllib.TOMLDecodeError:
        return False
    now = tomllib.loads(dumps_toml(config))
    for table in (earlier, now):
        table.get("scenario", {}).pop("description", None)
    return earlier == now


def check_run_folder(out: str | Path, config: ScenarioConfig, kind: str = "simulate") -> None:
    """Refuse, before anything runs, an output folder where this run would lose or contradict
    what is there: a folder holding a study's results (a reproduce report, a sweep, a Monte Carlo
    study), an experiment folder of a reproduce report (its parent is the report and names it)
    with another configuration, and for ``analyze`` a folder holding a run of another
    configuration (its analysis would sit beside that run's log). A run of another configuration
    in a folder of one's own is replaced (``ResultWriter``)."""
    out = Path(out)
    if not out.is_dir():
        return
    where = out.resolve()
    found = _results_kind(where)
    if found is not None:
        raise UserInputError(f"output folder {str(out)!r} holds {_WHAT[found]}; write this run into another "
                             "folder (--out DIR, or out= in Python)")
    earlier = where / "config.toml"
    if not earlier.is_file() or same_configuration(earlier.read_text(encoding="utf-8", errors="replace"), config):
        return
    if _is_report(where.parent) and where.name in _report_experiments(where.parent):
        raise UserInputError(f"output folder {str(out)!r} is an experiment of the reproduce report in "
                             f"{str(where.parent)!r} and holds another configuration; write this run into another "
                             "folder (--out DIR, or out= in Python)")
    if kind == "analyze" and holds_run(where):   # only an earlier analysis there: it is replaced
        raise UserInputError(f"output folder {str(out)!r} holds a run of another configuration (its config.toml); "
                             "analyze into another folder (--out DIR, or out= in Python), or simulate this configuration there first")


def check_study_folder(out: str | Path, kind: str, experiments=()) -> None:
    """Refuse, before anything runs, a folder for a study (``kind``: reproduce, sweep, montecarlo)
    that holds a run or another command's results; for ``reproduce`` also, where the folder is
    not already its report, an experiment folder (``experiments``: (name, configuration) pairs)
    holding a run that is not that experiment's (an interrupted reproduce's runs are its own)."""
    out = Path(out)
    if not out.is_dir():
        return
    where = out.resolve()
    found = _results_kind(where) or ("run" if holds_run(where) else None)
    if found is not None and found != kind:
        raise UserInputError(f"output folder {str(out)!r} holds {_WHAT[found]}; write the {kind} into another "
                             "folder (--out DIR, or out= in Python)")
    if kind == "reproduce" and found is None:
        taken = sorted(name for name, config in experiments if holds_run(where / name)
                       and not same_configuration((where / name / "config.toml").read_text(encoding="utf-8",
                                                                                            errors="replace"), config))
        if taken:
            raise UserInputError(f"output folder {str(out)!r} is not a reproduce report but {str(out / taken[0])!r} "
                                 f"holds a run; write the report into another folder (--out DIR, or out= in Python)")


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
        earlier = self.out / "config.toml"
        self._earlier_config = earlier.read_text(encoding="utf-8", errors="replace") if earlier.is_file() else None
        self._config = None
        self.stage = Path(tempfile.mkdtemp(dir=self.out, prefix=".staging-"))

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_log(self, columns) -> None:
        write_csv(self.path("log.csv"), columns)

    def write_metrics(self, metrics: dict) -> None:
        self.path("metrics.json").write_text(json_text(metrics))

    def write_config(self, config: ScenarioConfig) -> None:
        self._config = config
        self.path("config.toml").write_text(dumps_toml(config))

    def commit(self) -> list[Path]:
        written = []
        for item in sorted(self.stage.iterdir()):
            target = self.out / item.name
            os.replace(item, target)
            written.append(target)
        self.stage.rmdir()
        names = command_outputs(self.kind)
        if self.kind == "simulate" and self._earlier_config is not None and self._config is not None \
                and not same_configuration(self._earlier_config, self._config):
            names |= command_outputs("analyze")   # the analysis of the configuration this run replaced
        retire_stale_outputs(self.out, written, names)
        return written

    def discard(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)
