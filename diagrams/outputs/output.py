"""Writing a run's results: log.csv, metrics.json, config.toml and figures, all or nothing."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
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
    in a folder of one's own is replaced (``ResultWriter``), with the analysis of the configuration
    it replaces."""
    out = Path(out)
    if not out.is_dir():
        return
    check_output_names(out, kind)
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


def check_schedule_folder(out: str | Path) -> None:
    """Refuse, before anything is designed or written, a folder holding a study's results (a
    reproduce report, a sweep, a Monte Carlo study) for ``schedule``'s schedule.json and figure:
    they wrote into a report's root beside report.md."""
    out = Path(out)
    found = _results_kind(out.resolve()) if out.is_dir() else None
    if found is not None:
        raise UserInputError(f"output folder {str(out)!r} holds {_WHAT[found]}; write the schedule into another "
                             "folder (--out DIR)")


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


def check_not_a_report_part(out: str | Path, kind: str) -> None:
    """Refuse, for the sweep and montecarlo commands, a folder holding results inside a reproduce
    report (its comparison sweeps, its robustness studies): they replaced the report's data without
    a word. ``reproduce`` itself reruns them (it calls the studies, not this check)."""
    out = Path(out)
    where = out.resolve()
    if not out.is_dir() or _results_kind(where) is None:
        return
    report = next((folder for folder in where.parents if _is_report(folder)), None)
    if report is not None:
        raise UserInputError(f"output folder {str(out)!r} is part of the reproduce report in {str(report)!r}; "
                             f"write the {kind} into another folder (--out DIR)")


#: rows turned into Python floats at a time by ``write_csv`` (the whole table at once took 1.6 GB for a
#: million rows of 34 columns)
CSV_CHUNK_ROWS = 10_000


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """The columns as CSV, a header of names, each number as the shortest text that reads back to the
    same float (Python's repr: t = 0.004, not %.17g's 0.0040000000000000001)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(names) + "\n")
        for start in range(0, len(data), CSV_CHUNK_ROWS):   # a chunk at a time as Python floats: bounded memory
            f.writelines(",".join(map(repr, row)) + "\n" for row in data[start:start + CSV_CHUNK_ROWS].tolist())


def read_csv_columns(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a log.csv ``write_csv`` wrote (header of names, rows of numbers), or a
    one-line UserInputError naming the file and the first row that is not such a row (a log cut
    short, edited by hand, or not a log)."""
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as f:
            names = f.readline().strip().split(",")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # "input contained no data": said below, in one line
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except OSError as err:
        raise UserInputError(f"{path}: cannot be read ({err.strerror or err})") from None
    except (ValueError, UnicodeDecodeError):
        raise UserInputError(f"{path}: {_first_bad_row(path)}; not a log.csv as simulate writes it") from None
    if data.shape[0] == 0 or data.shape[1] != len(names):
        raise UserInputError(f"{path}: no rows, or rows that do not match its {len(names)} column names")
    return {name: data[:, k] for k, name in enumerate(names)}


def _first_bad_row(path: Path) -> str:
    """Where a CSV of numbers stops being one: 'line L has C values, the header names H columns' or
    'line L holds a value that is not a number' (L the file's line, the header line 1; blank
    lines, which the reader skips, are passed over)."""
    with path.open(encoding="utf-8", errors="replace") as f:
        width = len(f.readline().strip().split(","))
        for line_number, line in enumerate(f, start=2):
            if not line.strip():
                continue
            cells = line.strip().split(",")
            if len(cells) != width:
                return (f"line {line_number} has {len(cells)} value{'s' if len(cells) != 1 else ''}, the header "
                        f"names {width} columns (the file is cut short or damaged)")
            try:
                [float(c) for c in cells]
            except ValueError:
                return f"line {line_number} holds a value that is not a number"
    return "its rows are not numbers"


#: every file name each command writes into its output folder (figures as stems: .png and .svg;
#: ``animate``'s animation.html with simulate's: an earlier run's would replay another motion)
FIGURE_STEMS = {"simulate": ("response", "angles", "control", "error"),
                "analyze": ("poles", "sensitivity", "loop_gain"), "schedule": ("schedule",)}
OUTPUT_FILES = {"simulate": ("log.csv", "metrics.json", "config.toml", "animation.html"),
                "analyze": ("analysis.json",), "schedule": ("schedule.json",)}


def _taken(out: Path, names) -> list[str]:
    """The names among ``names`` that something other than a file or a link holds in ``out`` (a
    folder named log.csv): a run's file cannot replace it, and it is never moved aside."""
    return sorted(n for n in names if os.path.lexists(out / n) and not ((out / n).is_file() or (out / n).is_symlink()))


def check_output_names(out: str | Path, kind: str) -> None:
    """Refuse, before anything runs, a folder where a name ``kind`` writes (``command_outputs``)
    is taken by something that is not a file (``_taken``): the run could not be moved in at the
    end."""
    out = Path(out)
    taken = _taken(out, command_outputs(kind))
    if taken:
        raise UserInputError(f"output folder {str(out)!r} has {taken[0]!r}, which is not a file, where {kind} writes "
                             "one; move it away or write into another folder (--out DIR, or out= in Python)")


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
    """Stages files in a hidden folder inside ``out`` and moves them in only on ``commit``. The
    commit is all or nothing: a folder under an output's name is refused before anything moves;
    the earlier run's files that this run replaces, and those of its kind it does not write
    (``_stale_names``: an open_loop run's response.png beside a tracking run's log), are moved
    aside and deleted once every file of this run is in; if any move fails (a locked file) every
    move is undone and the folder keeps the earlier run whole. Other files, the user's, are never
    touched."""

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

    def _stale_names(self, written: set[str]) -> set[str]:
        """What the earlier run in the folder wrote that this one does not replace: this kind's
        outputs, and for a simulate of another configuration the analysis of the one it replaces."""
        names = command_outputs(self.kind)
        if self.kind == "simulate" and self._earlier_config is not None and self._config is not None \
                and not same_configuration(self._earlier_config, self._config):
            names |= command_outputs("analyze")
        return names - written

    def commit(self) -> list[Path]:
        new = sorted(self.stage.iterdir())
        targets = [self.out / item.name for item in new]
        taken = _taken(self.out, [item.name for item in new])
        if taken:   # a folder under an output's name is the user's: never moved aside (and deleted)
            self.discard()
            raise UserInputError(f"output folder {str(self.out)!r} has {taken[0]!r}, which is not a file, "
                                 "where this run writes one; nothing was changed (move it away or write into "
                                 "another folder)")
        earlier = [t for t in targets if os.path.lexists(t)]
        earlier += [self.out / n for n in sorted(self._stale_names({item.name for item in new}))
                    if (self.out / n).is_file()]
        moved, placed, aside, current = [], [], None, None
        try:
            aside = Path(tempfile.mkdtemp(dir=self.out, prefix=".previous-"))
            for target in earlier:
                current = target
                os.replace(target, aside / target.name)
                moved.append(target)
            for item in new:
                current = self.out / item.name
                os.replace(item, current)
                placed.append(current)
        except OSError as err:
            kept = self._undo(placed, moved, aside)
            self.discard()
            reason = err.strerror or str(err)
            where = f"output folder {str(self.out)!r}"
            what = f"cannot replace {current.name!r} in {where}" if current is not None else f"cannot write into {where}"
            if kept:
                raise UserInputError(f"{what}: {reason}; nothing was changed (the earlier files are as they were)"
                                     ) from None
            raise UserInputError(f"{what}: {reason}; the folder could not be put back as it was: the earlier "
                                 f"files not back in place are in {str(aside)!r}") from None
        shutil.rmtree(aside, ignore_errors=True)
        self.stage.rmdir()
        return placed

    def _undo(self, placed: list[Path], moved: list[Path], aside: Path | None) -> bool:
        """Put the folder back as it was before ``commit``: this run's files back into the stage
        (``discard`` removes them), the earlier ones back in place. True when all went back."""
        whole = True
        for target in placed:
            try:
                os.replace(target, self.stage / target.name)
            except OSError:
                if target not in moved:        # no earlier file goes back over it: remove it
                    try:
                        target.unlink()
                    except OSError:
                        whole = False
        for target in moved:
            try:
                os.replace(aside / target.name, target)
            except OSError:
                whole = False
        if whole and aside is not None:
            shutil.rmtree(aside, ignore_errors=True)
        return whole

    def discard(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)
