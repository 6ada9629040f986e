"""``multirate-arm sweep``: one scenario over the cartesian product of ``--vary`` values (DESIGN §8).

    multirate-arm sweep SCENARIO --vary KEY=V1,V2,... [--vary ...] [--jobs J] [--out DIR]
                                 [--executor local|dask] [--scheduler ADDRESS]
                                 [--config FILE] [--set KEY=VALUE]...

Each combination is one run exactly as ``simulate`` makes it (``load_config`` with the
``--set`` overrides, then the varied keys, then ``simulate_config``), without the per-run
files. Runs go to worker processes that import the simulation once and run many (the
"forkserver" context with the simulation modules preloaded; "spawn" where forkserver does not
exist), or with ``--executor dask`` to Dask distributed workers (a ``LocalCluster`` of
``--jobs`` one-thread processes, or the cluster of ``--scheduler ADDRESS``; the optional extra
``multirate-arm[distributed]``). Drake diagrams do not pickle: each worker receives the
configuration's raw table and builds the diagram itself. ``--jobs 1`` runs them one after
another in this process. Each combination is built once: the build that validates it
(below) is kept by the worker that made it, which runs it first (``execute``).

Values are TOML like ``--set`` (numbers, true/false, "strings", [lists], a bare word is a
string), separated by top-level commas: ``--vary 'trajectory.duration=[0.5,0.5],[1.0,1.0]'``.

Written to DIR: ``sweep.csv`` (one row per run: ``run``, the varied keys, ``status`` ok |
error, ``error`` text, ``warnings``, then every scalar metric of ``metrics.json`` with the
per-joint ones flattened as ``joint1.max_error_rad``), appended as results arrive and
rewritten sorted by run at the end (also on Ctrl-C, which cancels the pending runs; exit
130); ``config.toml`` (the configuration before the varied keys); one PNG per main metric
(``max_error_rad.png``, ``rms_error_rad.png``: one panel per joint on one shared y-scale)
against the first varied key, one series per combination of the others (markers only when
that key is categorical), ``wall_time_s.png`` only with ``--plot-wall-time``. A failed or
diverged run is a row with its error, never a lost sweep.

Every combination is built (``load_config`` + ``build_scenario``, the validation of
``simulate``, on the workers) before the first run: bad input (unknown key or a bad value in any combination,
an unparseable value, an empty ``--vary``, ``--jobs`` < 1, no ``--vary``, ``--scheduler``
without ``--executor dask``, ``--executor dask`` without Dask installed) is a one-line
``UserInputError`` and nothing is written. The command prints every file it wrote, one line
per finished run on stderr (``--quiet``: none), and at the end the warnings of the runs
(e.g. cond(B_l) > 1e7) and the failed runs, once each, on stderr. Its exit status is 0 when at
least one run succeeded and 3 when every run failed (diverged or raised): the CSV is still
written, with every run's error.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import os
import signal
import sys
import tempfile
import warnings
from pathlib import Path

from multirate_arm.systems.errors import UserInputError

from .. import config as cfg
from ..config import default_folder
from ..progress import Progress
from ..schema import ScenarioConfig

#: per-joint metrics plotted (one PNG per metric, one panel per joint), then run metrics
PLOTTED_JOINT_METRICS = ("max_error_rad", "rms_error_rad")
PLOTTED_RUN_METRICS = ("wall_time_s",)      # only with plot_wall_time (timing noise otherwise)
FIXED_COLUMNS = ("status", "error", "warnings")


# --- parsing --------------------------------------------------------------------------------
def split_top_level(text: str) -> list[str]:
    """Split at commas outside [brackets], {braces} and quotes: '[1,2],[3,4]' → 2 items."""
    items, depth, quote, start, i = [], 0, None, 0, 0
    while i < len(text):
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 1
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
        i += 1
    items.append(text[start:])
    return [s.strip() for s in items]


def parse_vary(spec: str) -> tuple[str, list[tuple[str, object]]]:
    """``KEY=V1,V2,...`` → (KEY, [(text, value), ...]); values parsed like ``--set``."""
    if "=" not in spec:
        raise UserInputError(f"--vary {spec!r}: expected KEY=V1,V2,..., e.g. timing.Ts=0.001,0.002")
    key, _, values = spec.partition("=")
    key = key.strip()
    if not values.strip():
        raise UserInputError(f"--vary {spec!r}: no values (the sweep would be empty)")
    out = []
    for text in split_top_level(values):
        if not text:
            raise UserInputError(f"--vary {spec!r}: an empty value between commas")
        try:
            node = cfg.parse_set(f"{key}={text}")
        except UserInputError as err:
            raise UserInputError(str(err).replace("--set", "--vary", 1).replace(
                f"'{key}={text}'", repr(spec), 1)) from None
        for part in key.split("."):
            node = node[part]
        twin = next((t for t, v in out if v == node), None)
        if twin is not None:
            raise UserInputError(f"--vary {spec!r}: {text} repeats {twin} (the same run twice); give each value once")
        out.append((text, node))
    return key, out


def cell(value) -> str:
    """CSV text of a configuration value or metric (lists, tables and booleans as TOML, as
    ``--vary`` takes them)."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, list, tuple, dict)):
        return cfg._toml_value(value)
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)   # NaN: empty, as metrics.json's null (cond_Bl, single-rate)
    return str(value)


class SweepPlan:
    """The validated runs of a sweep: keys, per run the (text, value) pairs and its config."""

    def __init__(self, scenario: str, varies, config_file=None, sets=()):
        varies = list(varies)
        if not varies:
            raise UserInputError("sweep: give at least one --vary KEY=V1,V2,...")
        parsed = [parse_vary(v) for v in varies]
        self.keys = [k for k, _ in parsed]
        dup = {k for k in self.keys if self.keys.count(k) > 1}
        if dup:
            raise UserInputError(f"sweep: --vary {sorted(dup)[0]} given more than once; list all its values in one --vary")
        both = [k for k in self.keys if any(s.split("=", 1)[0].strip() == k for s in sets)]
        if both:   # the --vary values replace the --set one: said, as it was silent
            import warnings

            warnings.warn(f"sweep: --vary {', '.join(both)} replaces the --set value of the same key in every run",
                          UserWarning, stacklevel=2)
        self.base = cfg.load_config(scenario, config_file, list(sets))
        self.combinations = list(itertools.product(*(values for _, values in parsed)))
        self.configs = []
        for combo in self.combinations:
            extra = [f"{k}={text}" for k, (text, _) in zip(self.keys, combo)]
            try:
                self.configs.append(cfg.load_config(scenario, config_file, list(sets) + extra))
            except UserInputError as err:
                raise UserInputError(f"{err} (in the sweep combination {self.describe(combo)})") from None

    def validate(self) -> None:
        """Build every combination as ``simulate`` would (design and wiring checks included),
        so that a bad value in any of them is a one-line error before the first run."""
        from ..wiring.scenario_builders import build_scenario

        for combo, config in zip(self.combinations, self.configs):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")      # the runs report their warnings
                    build_scenario(config)
            except UserInputError as err:
                raise UserInputError(f"{err} (in the sweep combination {self.describe(combo)})") from None

    def describe(self, combo) -> str:
        return ", ".join(f"{k}={text}" for k, (text, _) in zip(self.keys, combo))

    def __len__(self) -> int:
        return len(self.configs)


# --- one run (in a worker) ------------------------------------------------------------------
def flatten_metrics(metrics: dict) -> dict:
    """Scalar metrics; nested tables flattened with dots (``joints`` drops its own name)."""
    flat = {}

    def walk(prefix, table):
        for key, value in table.items():
            if isinstance(value, dict):
                walk("" if key == "joints" and not prefix else f"{prefix}{key}.", value)
            elif not isinstance(value, (list, tuple)):
                flat[prefix + key] = value
    walk("", metrics)
    return flat


def _typed(config) -> ScenarioConfig:
    """A ``ScenarioConfig`` from itself or from its raw table (what the workers receive)."""
    if isinstance(config, dict):
        from ..schema import parse

        return parse(config)
    return config


def _first_lines(caught) -> list[str]:
    return list(dict.fromkeys(str(w.message).splitlines()[0] for w in caught))


def run_one(index: int, config, scenario=None, build_warnings=()) -> dict:
    """Simulate one configuration (a ``ScenarioConfig`` or its raw table); a row fragment
    {run, status, error, warnings, metrics...}. ``scenario``: its diagram already built (by the
    validation) with the warnings that build gave, ``build_warnings``."""
    from ..outputs.runner import simulate_config
    from ..wiring.simulation import SimulationDiverged

    row = {"run": index, "status": "ok", "error": "", "warnings": ""}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            _, _, metrics = simulate_config(_typed(config), scenario)
            row.update(flatten_metrics(metrics))
        except SimulationDiverged as err:
            row.update(flatten_metrics(getattr(err, "metrics", {}) or {}))
            row.update(status="error", error=str(err).splitlines()[0])
        except Exception as err:  # noqa: BLE001 — a failed run is a row, not a lost sweep
            text = str(err).splitlines()[0] if str(err) else ""
            row.update(status="error", error=f"{type(err).__name__}: {text}" if not isinstance(
                err, UserInputError) else text)
    messages = list(dict.fromkeys([*build_warnings, *_first_lines(caught)]))
    row["warnings"] = "; ".join(messages)
    row[WARNING_LIST] = messages
    return row


#: key of the run's warnings as a list in a row from ``run_one`` (taken out before the CSV)
WARNING_LIST = "_warning_list"

#: diagrams built by the validation and kept for their run, in this (worker) process:
#: {token: (scenario, build warnings)}; at most CACHE_SIZE (≈ 3 MB each), the others rebuilt
_BUILT: dict = {}
CACHE_SIZE = 32


def check_build(token: str, config) -> tuple[str | None, bool]:
    """Build one configuration as ``simulate`` would (the design and wiring checks): returns
    (the ``UserInputError`` text or None, whether the diagram was kept for ``run_built``)."""
    from ..wiring.scenario_builders import build_scenario

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenario = build_scenario(_typed(config))
        except UserInputError as err:
            return str(err), False
        except Exception:  # noqa: BLE001 — not bad input: the run reports it as its error row
            return None, False
    if len(_BUILT) >= CACHE_SIZE:
        return None, False
    _BUILT[token] = (scenario, _first_lines(caught))
    return None, True


def run_built(index: int, token: str, config) -> dict:
    """``run_one`` on the diagram ``check_build`` kept in this process for ``token``, else built anew."""
    scenario, messages = _BUILT.pop(token, (None, ()))
    return run_one(index, config, scenario, messages)


def _dask_check(token: str, config):
    """``check_build`` on a Dask worker, with that worker's address (where the diagram stays)."""
    from distributed import get_worker

    return (*check_build(token, config), get_worker().address)


def _worker_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C
    warnings.simplefilter("ignore")


# --- the CSV, appended as rows arrive ---------------------------------------------------------
def _file_mode() -> int:
    """The mode of a new file under this process's umask (0644 under the usual 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_UMASKED_FILE_MODE = _file_mode()


class _CsvSink:
    def __init__(self, path: Path, lead: list[str]):
        self.path = path
        self.fields = ["run", *lead, *FIXED_COLUMNS]
        self.rows: list[dict] = []
        self._rewrite(self.rows)

    def add(self, row: dict) -> None:
        self.rows.append(row)
        new = [k for k in row if k not in self.fields]
        if new:
            self.fields += new
            self._rewrite(self.rows)
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.fields, restval="").writerow({k: cell(v) for k, v in row.items()})

    def finalize(self) -> None:
        self._rewrite(sorted(self.rows, key=lambda r: r["run"]))

    def _rewrite(self, rows) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".sweep-", suffix=".csv")
        os.chmod(tmp, _UMASKED_FILE_MODE)   # mkstemp's 0600 would make the CSV private to its owner
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.DictWriter(f, self.fields, restval="")
            w.writeheader()
            for row in rows:
                w.writerow({k: cell(v) for k, v in row.items()})
        os.replace(tmp, self.path)


class SweepResult:
    """What a sweep wrote and found: ``csv`` (sweep.csv), ``files`` (every file written),
    ``rows``, ``warnings`` ({message: [runs]}), ``failed`` ({run: error})."""

    def __init__(self, csv_path: Path, files: list[Path], rows: list[dict], warnings_by_message: dict,
                 failed: dict):
        self.csv, self.files, self.rows = csv_path, files, rows
        self.warnings, self.failed = warnings_by_message, failed

    def summary_lines(self) -> list[str]:
        """The warnings and failures, once each: ``sweep: warning (runs 0, 2): MESSAGE``."""
        def runs(ids):
            return f"run {ids[0]}" if len(ids) == 1 else "runs " + ", ".join(map(str, ids))
        lines = [f"sweep: warning ({runs(ids)}): {message}" for message, ids in self.warnings.items()]
        lines += [f"sweep: run {run} failed: {error}" for run, error in sorted(self.failed.items())]
        return lines


@contextlib.contextmanager
def plotting_preloaded():
    """Within the block, import the plotting module (matplotlib, 0.4 s) in a background thread:
    while the workers start and run, this process only waits; joined when the block ends."""
    import threading

    def load():
        try:
            from ..outputs import plotting  # noqa: F401
        except Exception:  # noqa: BLE001 — the plots import it again and report the error there
            pass

    thread = threading.Thread(target=load, name="preload-plotting", daemon=True)
    thread.start()
    try:
        yield
    finally:
        thread.join()


def sweep(scenario: str, varies: list[str], jobs: int, out: Path, config_file=None, sets=(),
          progress=None, quiet: bool = False, plot_wall_time: bool = False, executor: str = "local",
          scheduler: str | None = None) -> SweepResult:
    """Run the sweep into ``out`` (module doc); returns what it wrote and found.

    ``progress(line)`` receives the progress lines (default: stderr, none with ``quiet``):
    one per finished run, then a closing line. ``executor``/``scheduler``: where the runs go
    (``execute``). On KeyboardInterrupt the pending runs are cancelled, the workers stopped,
    the CSV keeps the finished rows, and the KeyboardInterrupt is re-raised.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UserInputError(f"--jobs {jobs!r}: must be a whole number >= 1")
    check_executor(executor, scheduler)
    start_worker_server(executor, scheduler, jobs)   # its imports overlap the plan's parsing
    plan = SweepPlan(scenario, varies, config_file, sets)
    from ..outputs.output import check_study_folder, prepare_output_dir, retire_stale_outputs

    check_study_folder(out, "sweep")

    state: dict = {}

    def ready() -> None:
        """Every combination built: now the folder and the CSV."""
        state["out"] = prepare_output_dir(out)
        (state["out"] / "config.toml").write_text(cfg.dumps_toml(plan.base))
        state["sink"] = _CsvSink(state["out"] / "sweep.csv", plan.keys)

    total = len(plan)
    ticker = Progress(total, "sweep", quiet=quiet, write=progress)
    found: dict[str, list[int]] = {}
    failed: dict[int, str] = {}

    def record(row: dict) -> None:
        messages = row.pop(WARNING_LIST, None) or []
        combo = plan.combinations[row["run"]]
        row = {"run": row["run"], **{k: v for k, (_, v) in zip(plan.keys, combo)}, **row}
        state["sink"].add(row)
        for message in messages:
            found.setdefault(message, []).append(row["run"])
        if row["status"] != "ok":
            failed[row["run"]] = row["error"]
        ticker.step(f"run_{row['run']:04d}", "failed" if row["status"] != "ok" else "")

    try:
        with plotting_preloaded():
            execute(plan.configs, jobs, record, ready, validate=range(total),
                    describe=lambda i: f"in the sweep combination {plan.describe(plan.combinations[i])}",
                    executor=executor, scheduler=scheduler)
    except KeyboardInterrupt:
        if "sink" in state:
            state["sink"].finalize()
        raise
    sink, out = state["sink"], state["out"]
    sink.finalize()
    ticker.done(f"{len(failed)} failed" if failed else "")
    for ids in found.values():
        ids.sort()
    figures = plot_sweep(sink.rows, plan, out, plot_wall_time)
    retire_stale_outputs(out, figures, {f"{m}.png" for m in PLOTTED_JOINT_METRICS + PLOTTED_RUN_METRICS})
    return SweepResult(out / "sweep.csv", [out / "config.toml", out / "sweep.csv", *figures],
                       sorted(sink.rows, key=lambda r: r["run"]), found, failed)


def run_sweep(scenario: str, varies: list[str], jobs: int, out: Path, config_file=None, sets=(),
              progress=None, quiet: bool = False, plot_wall_time: bool = False, executor: str = "local",
              scheduler: str | None = None) -> Path:
    """``sweep(...)``, returning only the path of ``sweep.csv``."""
    return sweep(scenario, varies, jobs, out, config_file, sets, progress, quiet, plot_wall_time,
                 executor, scheduler).csv


#: thread-pool sizes of the numeric libraries, set to 1 for the workers unless the user set them
_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class _one_blas_thread_per_worker:
    """Workers inherit one BLAS thread each: J workers × multi-threaded BLAS on small (8×8)
    matrices oversubscribe the CPUs (measured: 16 flagship runs on 2 CPUs, 26.6 s vs 18.7 s)."""

    def __enter__(self):
        self.saved = {k: os.environ.get(k) for k in _THREAD_VARIABLES}
        for k in _THREAD_VARIABLES:
            os.environ.setdefault(k, "1")

    def __exit__(self, *exc):
        for k, v in self.saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# --- executing the runs -------------------------------------------------------------------------
EXECUTORS = ("local", "dask")
DASK_EXTRA = 'pip install "multirate-arm[distributed]"'
#: attempts of a run whose worker was lost (Dask's ``retries`` + 1; the local pool the same)
ATTEMPTS = 3


def _dask_installed() -> bool:
    """Whether Dask distributed can be imported, found without importing it (its import, 0.2 s,
    runs in the worker server started next, on the second core)."""
    import importlib.util

    if "distributed" in sys.modules:
        return sys.modules["distributed"] is not None
    try:
        return importlib.util.find_spec("distributed") is not None
    except (ImportError, ValueError):
        return False


def check_executor(executor: str, scheduler: str | None) -> None:
    """One-line errors for ``--executor`` / ``--scheduler`` (and a missing Dask) before any work."""
    if executor not in EXECUTORS:
        raise UserInputError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if scheduler is not None and executor != "dask":
        raise UserInputError(f"--scheduler {scheduler}: only with --executor dask")
    if executor == "dask":
        if not _dask_installed():
            raise UserInputError(f"--executor dask needs Dask distributed, an optional extra: {DASK_EXTRA}")


def execute(configs, jobs: int, record, ready, validate=(), describe=None, executor: str = "local",
            scheduler: str | None = None) -> None:
    """Run every configuration and hand each row to ``record`` as it arrives.

    First the configurations at the indices ``validate`` are built (in the workers, in
    parallel); the first ``UserInputError`` is raised (``describe(i)`` appended) before
    ``ready()`` is called, i.e. before anything is written. Each worker keeps the diagrams it
    built and runs them itself first (no second build), then takes the rest: the other
    configurations, built where they run, and those of busy workers. ``executor``:
    ``"local"`` (this process with ``jobs == 1``, else ``jobs`` worker processes) or
    ``"dask"`` (a ``LocalCluster`` of ``jobs`` one-thread worker processes, or the cluster
    of ``scheduler``); workers receive the raw configuration tables, never Drake objects,
    and a lost worker's runs are run again elsewhere (``ATTEMPTS`` in all).
    """
    import uuid

    sweep_id = uuid.uuid4().hex[:12]
    tables = [c.to_dict() if hasattr(c, "to_dict") else c for c in configs]
    tokens = [f"{sweep_id}-{i}" for i in range(len(tables))]
    runner = _execute_dask if executor == "dask" else (
        _execute_here if jobs == 1 or len(tables) == 1 else _execute_pool)
    runner(tables, tokens, jobs, record, ready, sorted(set(validate)), describe or (lambda i: ""),
           scheduler)


def _raise_first(errors: dict, describe) -> None:
    if errors:
        i = min(errors)
        note = describe(i)
        raise UserInputError(f"{errors[i]} ({note})" if note else errors[i])


def _execute_here(tables, tokens, jobs, record, ready, validate, describe, scheduler):
    errors = {}
    try:
        for i in validate:
            err, _ = check_build(tokens[i], tables[i])
            if err is not None:
                errors[i] = err
                break
        _raise_first(errors, describe)
        ready()
        for i, table in enumerate(tables):
            record(run_built(i, tokens[i], table))
    finally:
        for token in tokens:
            _BUILT.pop(token, None)


#: what the forkserver of the worker processes imports before it forks them, per executor
_PRELOAD = {"local": ["multirate_arm.diagrams.outputs.runner"],
            "dask": ["distributed", "multirate_arm.diagrams.outputs.runner"]}


def start_worker_server(executor: str = "local", scheduler: str | None = None, jobs: int = 2) -> bool:
    """Start, now, the forkserver that the worker processes of ``execute`` fork from, with the
    simulation (and, for ``"dask"``, Dask) preloaded: its imports then run on the second core
    while this process parses the configurations and imports Dask, instead of after. Nothing
    for one local job (the runs go in this process), a remote scheduler, or where there is no
    forkserver; a server already running is kept (its preload then stays what it was). True
    when a server runs. It inherits this process's environment with one BLAS thread per worker
    (``_one_blas_thread_per_worker``)."""
    import multiprocessing

    if ((executor == "local" and jobs < 2) or scheduler is not None
            or "forkserver" not in multiprocessing.get_all_start_methods()):
        return False
    from multiprocessing import forkserver

    with _one_blas_thread_per_worker():
        multiprocessing.get_context("forkserver").set_forkserver_preload(_PRELOAD[executor])
        forkserver.ensure_running()
    return True


def _mp_context():
    """"forkserver" with the simulation modules preloaded (imported once, then each worker is
    a cheap fork of that clean server process, never of this one), else "spawn"."""
    import multiprocessing

    if start_worker_server("local"):
        return multiprocessing.get_context("forkserver")
    return multiprocessing.get_context("spawn")


#: a local worker retires after a run once its resident memory has grown this much since its
#: first run, and a fresh one takes its place: pydrake 1.51 never frees a diagram that holds Python
#: systems (on the flagship about 1.5 MB per 2 s run; a 160-run Monte Carlo grew each of its two
#: workers by 115 MB), so a long study would otherwise grow without bound
WORKER_MEMORY_GROWTH_MB = 512


def _resident_kb() -> int | None:
    """This process's resident memory [kB] (Linux /proc), or None where it cannot be read."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
    except (OSError, ValueError, IndexError):
        return None


def _pool_worker(conn, growth_kb: int | None = None) -> None:
    """A local worker process: answers ("check", token, table) and ("run", i, token, table)
    with (status, payload, retiring) until the pipe closes; imports once, runs many, and retires
    after a run that leaves its memory more than ``growth_kb`` above where its first run left it
    (the first build's imports and design cache are not growth)."""
    _worker_init()
    start = None
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        kind, *args = message
        try:
            answer = ("ok", check_build(*args) if kind == "check" else run_built(*args))
        except Exception as err:  # noqa: BLE001
            answer = ("exception", f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")
        now = _resident_kb() if kind == "run" and growth_kb is not None else None
        if start is None:
            start = now
        retiring = now is not None and now - start > growth_kb
        conn.send((*answer, retiring))
        if retiring:
            return


class _RunQueue:
    """Which run a free worker takes next: its own kept diagrams first, then the unbuilt
    ones, then (rebuilt) the kept ones of the worker with the most left."""

    def __init__(self, n: int, owner: dict):
        self.own: dict = {}
        for i, w in sorted(owner.items()):
            self.own.setdefault(w, []).append(i)
        self.free = [i for i in range(n) if i not in owner]
        self.attempts = {i: 0 for i in range(n)}

    def next_for(self, w):
        if self.own.get(w):
            return self.own[w].pop(0)
        if self.free:
            return self.free.pop(0)
        other = max(self.own, key=lambda k: len(self.own[k]), default=None)
        if other is not None and self.own[other]:
            return self.own[other].pop()
        return None

    def orphan(self, w) -> None:
        """Worker ``w`` is gone: its kept diagrams are lost, their runs go to the others."""
        self.free = sorted(self.free + self.own.pop(w, []))

    def retry(self, i) -> bool:
        self.attempts[i] += 1
        if self.attempts[i] < ATTEMPTS:
            self.free.insert(0, i)
            return True
        return False

    def left(self) -> bool:
        return bool(self.free) or any(self.own.values())


def _lost_row(i: int, why: str) -> dict:
    return {"run": i, "status": "error", "error": why, "warnings": "", WARNING_LIST: []}


def _execute_pool(tables, tokens, jobs, record, ready, validate, describe, scheduler):
    from multiprocessing.connection import wait

    ctx = _mp_context()
    workers = min(jobs, len(tables))
    growth_kb = int(WORKER_MEMORY_GROWTH_MB * 1024)
    procs, conns = [], []

    def start_worker():
        with _one_blas_thread_per_worker():
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_pool_worker, args=(child, growth_kb), daemon=True)
            proc.start()
            child.close()
        return proc, parent

    for _ in range(workers):
        proc, conn = start_worker()
        procs.append(proc)
        conns.append(conn)
    alive = set(range(workers))
    busy: dict = {}            # worker -> index in flight

    def send(w, message, i) -> bool:
        try:
            conns[w].send(message)
        except (OSError, ValueError):
            alive.discard(w)
            return False
        busy[w] = i
        return True

    def answers():
        """(worker, index, answer or None when the worker died) as they arrive."""
        for conn in wait([conns[w] for w in busy]):
            w = conns.index(conn)
            i = busy.pop(w)
            try:
                yield w, i, conn.recv()
            except (EOFError, OSError):
                alive.discard(w)
                yield w, i, None

    def replace(w) -> None:
        """Worker ``w`` retired (its memory grew, ``WORKER_MEMORY_GROWTH_MB``): a fresh one in its
        place; the diagrams it kept are gone, their runs are built again."""
        procs[w].join(timeout=5)
        if procs[w].is_alive():
            procs[w].terminate()
        conns[w].close()
        procs[w], conns[w] = start_worker()

    clean = False
    try:
        owner, errors, pending = {}, {}, list(validate)
        while (pending and not errors) or busy:
            for w in sorted(alive - set(busy)):
                if pending and not errors:
                    i = pending.pop(0)
                    if not send(w, ("check", tokens[i], tables[i]), i):
                        pending.insert(0, i)
            if not busy:
                if not alive:
                    break          # every worker lost during the checks: the runs report it
                continue
            for w, i, answer in answers():
                if answer is not None and answer[0] == "ok":
                    err, kept = answer[1]
                    if err is not None:
                        errors[i] = err
                    elif kept:
                        owner[i] = w
        _raise_first(errors, describe)
        ready()
        plan = _RunQueue(len(tables), owner)
        for w in set(range(workers)) - alive:
            plan.orphan(w)
        while plan.left() or busy:
            for w in sorted(alive - set(busy)):
                i = plan.next_for(w)
                if i is not None and not send(w, ("run", i, tokens[i], tables[i]), i):
                    plan.orphan(w)
                    plan.free.insert(0, i)
            if not busy:
                for i in sorted(plan.free + [j for js in plan.own.values() for j in js]):
                    record(_lost_row(i, "every worker process died"))
                break
            retired = []
            for w, i, answer in answers():
                if answer is None:                      # the worker died: its runs elsewhere
                    plan.orphan(w)
                    if not plan.retry(i):
                        record(_lost_row(i, f"worker process died ({ATTEMPTS} attempts)"))
                    continue
                record(answer[1] if answer[0] == "ok" else _lost_row(i, answer[1]))
                if answer[2]:
                    retired.append(w)
            for w in retired:
                plan.orphan(w)
                replace(w)
        clean = True
    finally:
        for w in alive:
            try:
                conns[w].send(None) if clean else None
            except (OSError, ValueError):
                pass
        for proc in procs:
            if clean:
                proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        for conn in conns:
            conn.close()


def _warm() -> None:
    import importlib

    importlib.import_module("multirate_arm.diagrams.outputs.runner")
    warnings.simplefilter("ignore")


#: the local cluster's periodic bookkeeping, thinned out: its scheduler and nannies share the
#: two cores with the workers (measured on a 32-run sweep of 2 s runs: this process used
#: 0.43–0.53 s of CPU during the runs with Dask's defaults, 0.23–0.29 s with these), and the
#: workers' statistical profiler (a sample of the running thread's stack every 10 ms) is off
_QUIET_CLUSTER = {"distributed.worker.profile.enabled": False,
                  "distributed.admin.system-monitor.interval": "2s",
                  "distributed.worker.memory.monitor-interval": "1s",
                  "distributed.admin.tick.interval": "500ms",
                  "distributed.scheduler.worker-saturation": "inf"}


class _dask_forkserver:
    """The local cluster's worker processes forked from a server that imported Dask and the
    simulation once (Dask's default, "spawn", imports both in every worker: measured on 2
    loaded cores, start + first import 6.0 s and close 1.6 s, against 3.0 s and 0.05 s).
    ``forked``: whether ``start_worker_server`` runs that server (started by the caller before
    it imports Dask, so that both imports run at once)."""

    def __init__(self, forked: bool):
        self.forked = forked

    def __enter__(self):
        import dask
        import distributed  # noqa: F401  (its configuration defaults, before they are set here)

        settings = dict(_QUIET_CLUSTER)
        if self.forked:
            settings["distributed.worker.multiprocessing-method"] = "forkserver"
        self.config = dask.config.set(settings)
        self.config.__enter__()

    def __exit__(self, *exc):
        self.config.__exit__(*exc)


#: how long a --scheduler address has to complete Dask's handshake [s] (its TCP connection: 10 s)
HANDSHAKE_TIMEOUT_S = 15.0


def _probe_scheduler(address: str) -> None:
    """Open one Dask comm to ``address`` and close it, within HANDSHAKE_TIMEOUT_S: a server there
    that accepts the connection but never answers Dask's handshake (an HTTP server, a dashboard
    port) made ``Client`` wait forever, its own timeout covering the TCP connection only. Raises
    UserInputError then; OSError where nothing accepts (as Client would). Run on a thread of its
    own, so that a caller inside a running event loop (a notebook) may call it too."""
    import asyncio
    import threading

    from distributed.comm import connect
    from distributed.security import Security

    security = Security().get_connection_args("client")   # what Client passes (tls://, required encryption)

    async def probe():
        comm = await asyncio.wait_for(connect(address, timeout=10, **security), HANDSHAKE_TIMEOUT_S)
        await comm.close()

    outcome: list = []

    def run():
        try:
            asyncio.run(probe())
            outcome.append(None)
        except BaseException as err:   # handed to the caller below
            outcome.append(err)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(HANDSHAKE_TIMEOUT_S + 5)
    if not outcome:   # the thread itself still waits (a name lookup that hangs, say)
        raise UserInputError(f"--scheduler {address}: no answer within {HANDSHAKE_TIMEOUT_S + 5:g} s") from None
    err = outcome[0]
    if isinstance(err, (TimeoutError, asyncio.TimeoutError)):
        raise UserInputError(f"--scheduler {address}: something accepts connections there but did not answer "
                             f"Dask's handshake within {HANDSHAKE_TIMEOUT_S:g} s (not a Dask scheduler?)") from None
    if isinstance(err, (OSError, ValueError, TypeError)):   # nothing there, a bad address, a TLS setting
        raise err
    if err is not None:   # bytes that are not Dask's: read as a message length (a MemoryError for exabytes)
        raise UserInputError(f"--scheduler {address}: what answers there is not a Dask scheduler (its reply made "
                             f"Dask fail with {type(err).__name__})") from None


def _execute_dask(tables, tokens, jobs, record, ready, validate, describe, scheduler):
    import logging

    forked = start_worker_server("dask", scheduler)   # before Dask's import here: both imports at once
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as err:   # found by check_executor but broken
        raise UserInputError(f"--executor dask: Dask distributed does not import ({err}); {DASK_EXTRA}") from None

    cluster = None
    try:
        if scheduler is None:
            with _one_blas_thread_per_worker(), _dask_forkserver(forked):
                cluster = LocalCluster(n_workers=min(jobs, len(tables)), threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            try:
                _probe_scheduler(scheduler)
                client = Client(scheduler, timeout=10)
            except UserInputError:
                raise
            except (OSError, TimeoutError, ValueError, TypeError) as err:
                raise UserInputError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler "
                                     f"({str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise
    futures = []
    try:
        client.run(_warm)                  # every worker imports the simulation once, now
        owner, errors = {}, {}
        checks = {client.submit(_dask_check, tokens[i], tables[i], key=f"check-{tokens[i]}", pure=False,
                                retries=ATTEMPTS - 1): i for i in validate}
        futures = list(checks)
        for fut in as_completed(checks):
            err, kept, address = fut.result()
            i = checks[fut]
            if err is not None:
                errors[i] = err
            elif kept:
                owner[i] = address
        _raise_first(errors, describe)
        ready()
        runs = {client.submit(run_built, i, tokens[i], tables[i], key=f"run-{tokens[i]}", pure=False,
                              retries=ATTEMPTS - 1,
                              **({"workers": [owner[i]], "allow_other_workers": True} if i in owner else {})): i
                for i in range(len(tables))}
        futures += list(runs)
        for fut in as_completed(runs):
            try:
                row = fut.result()
            except Exception as err:  # noqa: BLE001 — e.g. every attempt lost its worker
                row = _lost_row(runs[fut], f"{type(err).__name__}: "
                                           f"{str(err).splitlines()[0] if str(err) else 'worker failed'}")
            record(row)
    finally:
        for fut in futures:
            fut.cancel()
        client.close()
        if cluster is not None:
            cluster.close()


# --- plots -------------------------------------------------------------------------------------
#: axis names of the keys swept most often; any other key: its comment in defaults.toml
#: a key's doc longer than this is not used as its axis label or legend name (the key is)
MAX_NAME_CHARS = 40
#: tick labels of categories (list values, strings) wrapped at this many characters
TICK_WRAP_CHARS = 22
AXIS_NAMES = {
    "timing.Ts": ("sub-period $T_s$", "s"),
    "timing.N": ("sub-inputs per frame $N = T_l/T_s$", ""),
    "sim.t_final": ("simulated time", "s"),
    "disturbance.t_on": ("disturbance step time", "s"),
    "plant.Mr1": ("inertia $M_{r1}$", "kg m$^2$"),
    "plant.Mr2": ("inertia $M_{r2}$", "kg m$^2$"),
    "plant.R": ("inertia coupling $R$", "kg m$^2$"),
    "feedforward.kind": ("feedforward", ""),
    "feedforward.reference": ("reference state", ""),
    "feedforward.compensation": ("model compensation", ""),
    "feedback.kind": ("feedback", ""),
    "feedback.measurement": ("observer measures", ""),
    "feedback.weights": ("LQR weights", ""),
    "observer.disturbance": ("observer disturbance model", ""),
}
METRIC_NAMES = {
    "max_error_rad": ("max link error $\\max|q_d - q|$", "rad"),
    "rms_error_rad": ("rms link error", "rad"),
    "wall_time_s": ("wall time of the run", "s"),
}


def _defaults_comments() -> dict[str, tuple[str, str]]:
    """{key: (name, unit)} from the ``# name [unit]`` comments of the packaged defaults.toml."""
    import importlib.resources
    import re

    try:
        text = (importlib.resources.files("multirate_arm.diagrams") / "scenarios" / "defaults.toml").read_text()
    except OSError:
        return {}
    table, found = "", {}
    for line in text.splitlines():
        header = re.match(r"^\[(\w+)\]", line)
        if header:
            table = header.group(1)
            continue
        m = re.match(r"^(\w+)\s*=.*?#\s*(.*?)\s*\[([^\[\]]+)\]\s*$", line)
        if m and table:
            found[f"{table}.{m.group(1)}"] = (m.group(2), "" if m.group(3) == "-" else m.group(3))
    return found


def name_and_unit(key: str) -> tuple[str, str]:
    """(readable name, unit) of a configuration key: ``("sub-period $T_s$", "s")`` for ``timing.Ts``."""
    if key in AXIS_NAMES:
        return AXIS_NAMES[key]
    comments = _defaults_comments()
    base = "plant." + key.split(".", 1)[1] if key.startswith("model.") else key
    name, unit = comments.get(base, (key.split(".")[-1].replace("_", " "), ""))
    name = name or key
    if len(name) > MAX_NAME_CHARS or "," in unit:
        # a long doc (timing.schedule's whole syntax) is no axis label: the key itself, a plain unit only
        return key, "" if "," in unit else unit
    return (f"model {name}" if key.startswith("model.") else name), unit


def axis_label(key: str) -> str:
    """A readable axis label with the unit: ``sub-period $T_s$ [s]`` for ``timing.Ts``."""
    name, unit = name_and_unit(key)
    return f"{name} [{unit}]" if unit else name


def legend_label(key: str, shown: str) -> str:
    """``sub-period $T_s$ = 0.001 s``: a series' value of a key other than the x axis's."""
    name, unit = name_and_unit(key)
    return f"{name} = {shown}" + (f" {unit}" if unit else "")


def display_value(text: str, value) -> str:
    """A value as a tick label: strings without their TOML quotes, the rest as given."""
    return value if isinstance(value, str) else text.strip()


def plotted_metrics(rows, plot_wall_time: bool = False) -> list[tuple[str, list[str]]]:
    """[(metric, [column per panel])]: the per-joint metrics, then the run metrics if asked."""
    columns = {k for r in rows for k in r}
    joints = sorted({k.split(".")[0] for k in columns if k.startswith("joint") and "." in k},
                    key=lambda s: int(s[5:]) if s[5:].isdigit() else 0)
    out = [(m, [f"{j}.{m}" for j in joints]) for m in PLOTTED_JOINT_METRICS
           if any(f"{j}.{m}" in columns for j in joints)]
    if plot_wall_time:
        out += [(m, [m]) for m in PLOTTED_RUN_METRICS if m in columns]
    return out


def sweep_series(rows, plan: SweepPlan, column: str):
    """{series label: [(x, y)]} of one plotted column (NaN for failed runs), the x positions
    of the first key's values and whether that key is numeric."""
    values0 = list(dict.fromkeys(text for text, _ in (c[0] for c in plan.combinations)))
    value_of = {text: v for text, v in (c[0] for c in plan.combinations)}
    numeric = all(isinstance(value_of[t], (int, float)) and not isinstance(value_of[t], bool) for t in values0)
    xs = {t: (float(value_of[t]) if numeric else float(k)) for k, t in enumerate(values0)}
    by_run = {r["run"]: r for r in rows}
    groups: dict[str, list] = {}
    for i, combo in enumerate(plan.combinations):
        label = ", ".join(legend_label(k, display_value(text, v)) for k, (text, v) in zip(plan.keys[1:], combo[1:]))
        r = by_run.get(i, {})
        y = r.get(column) if r.get("status") == "ok" else None
        y = float(y) if isinstance(y, (int, float)) and not isinstance(y, bool) else math.nan
        groups.setdefault(label, []).append((xs[combo[0][0]], y))
    for points in groups.values():
        points.sort()
    return groups, xs, numeric, {t: display_value(t, value_of[t]) for t in values0}


def plot_sweep(rows, plan: SweepPlan, out: Path, plot_wall_time: bool = False) -> list[Path]:
    """One PNG per main metric against the first varied key (module doc); returns the paths."""
    from ..outputs.plotting import save

    paths = []
    for metric, columns in plotted_metrics(rows, plot_wall_time):
        paths += save(sweep_figure(rows, plan, metric, columns), out / metric, ("png",))
    return paths


def sweep_figure(rows, plan: SweepPlan, metric: str, columns: list[str]):
    """The figure of one metric: a panel per column (joint), one shared y-scale, the first
    varied key on x (its unit in the label; categories as ticks, markers only), a series per
    combination of the other keys, the run caption as the title (the whole scenario description and
    the keys every run changed, ``runner.run_caption``)."""
    import textwrap

    from ..outputs.plotting import plt

    from ..outputs.runner import run_caption

    key0 = plan.keys[0]
    name = plan.base.scenario.name
    description = run_caption(plan.base, plan.keys)    # the description, and what every run changed (--set)
    title = textwrap.fill(f"sweep of {name}: {description}" if description else f"sweep of {name}", 90)
    fig, axes = plt.subplots(1, len(columns), figsize=(5.2 * len(columns), 4.2), sharey=True, squeeze=False)
    axes = axes[0]
    finite = []
    for ax, column in zip(axes, columns):
        groups, xs, numeric, ticks = sweep_series(rows, plan, column)
        width = 0.5 / max(len(groups), 1)
        for g, (label, points) in enumerate(groups.items()):
            x = [p[0] for p in points]
            y = [p[1] for p in points]
            if numeric:
                ax.plot(x, y, "o-", label=label or None)
            else:   # categories: markers only, the series side by side
                shift = (g - (len(groups) - 1) / 2) * width if len(groups) > 1 else 0.0
                ax.plot([v + shift for v in x], y, "o", linestyle="none", markersize=7, label=label or None)
            finite += [v for v in y if math.isfinite(v)]
        if numeric:
            if min(xs.values()) > 0 and max(xs.values()) / min(xs.values()) > 30:
                ax.set_xscale("log")
        else:
            labels = [textwrap.fill(ticks[t], TICK_WRAP_CHARS) for t in xs]
            long_labels = any(len(label) > TICK_WRAP_CHARS for label in ticks.values())
            ax.set_xticks(list(xs.values()), labels, rotation=20 if len(xs) > 4 and not long_labels else 0,
                          fontsize=7 if long_labels else None)
            ax.set_xlim(min(xs.values()) - 0.5, max(xs.values()) + 0.5)
        ax.set_xlabel(axis_label(key0))
        joint = column.split(".")[0] if "." in column else ""
        if joint.startswith("joint"):
            ax.set_title(f"joint {joint[5:]}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    if finite and min(finite) > 0 and max(finite) / min(finite) > 30:
        axes[0].set_yscale("log")         # shared: every panel on the same scale
    metric_name, unit = METRIC_NAMES.get(metric, (metric, ""))
    axes[0].set_ylabel(f"{metric_name} [{unit}]" if unit else metric_name)
    if len(plan.keys) > 1:
        axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    d = plan.base.disturbance
    if metric in ("max_error_rad", "rms_error_rad") and any(d.torque) and "disturbance.t_on" not in plan.keys:
        # which part of a run the error is from: the move's and the step's, whichever is larger
        title += (f"\n{metric_name.split(' $')[0]} over the whole run: the move and the response to the "
                  f"disturbance step at t = {d.t_on:g} s, during the move or after it")
    failed = [r["run"] for r in rows if r.get("status") != "ok"]
    if failed:   # a failed run has no point: say so, as the Monte Carlo figure does
        shown = ", ".join(str(k) for k in failed[:6]) + (" …" if len(failed) > 6 else "")
        title += f"\n{len(failed)} of {len(rows)} runs failed (not shown: run {shown}; sweep.csv gives the errors)"
    fig.suptitle(title, fontsize=9, color="#c00000" if failed else "black")
    fig.tight_layout()
    return fig


# --- command line ------------------------------------------------------------------------------
def add_executor_arguments(p) -> None:
    """``--executor local|dask`` and ``--scheduler ADDRESS`` (``sweep`` and ``montecarlo``)."""
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the runs go: local worker processes (default) or Dask distributed "
                        f"(optional extra: {DASK_EXTRA}); dask without --scheduler starts a local "
                        "cluster of --jobs one-thread worker processes")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="with --executor dask: the address of a running Dask scheduler, e.g. "
                        "tcp://10.0.0.5:8786 (its workers run the runs; --jobs is then unused)")


def add_arguments(p) -> None:
    """The ``sweep`` subcommand's arguments (register with ``add_arguments(sub.add_parser("sweep"))``)."""
    p.add_argument("scenario", help="a shipped scenario name (see 'scenarios') or a scenario .toml file")
    p.add_argument("--vary", metavar="KEY=V1,V2,...", action="append", default=[], dest="varies",
                   help="a key and its values in TOML syntax, split at top-level commas (repeatable: "
                        "the sweep is the cartesian product)")
    p.add_argument("--jobs", metavar="J", type=int, default=None,
                   help="worker processes (default: the number of CPUs, at most the number of runs)")
    p.add_argument("--out", metavar="DIR", action=cfg.Once, help="output folder (default: runs/sweep_SCENARIO)")
    p.add_argument("--config", metavar="FILE", action=cfg.Once, help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action=cfg.SetOnce, default=[], dest="sets",
                   help="override one key for every run, the value in TOML syntax (repeatable, each key once)")
    add_executor_arguments(p)
    p.add_argument("--plot-wall-time", action="store_true",
                   help="also plot the wall time of each run (wall_time_s.png)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def command(args) -> int:
    """Run the ``sweep`` subcommand; 0 on success (even with some failed runs), 3 when every
    run failed, 130 on Ctrl-C.

    Prints every file written (stdout), then the warnings and failed runs (stderr)."""
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    from ..outputs.output import check_not_a_report_part

    out = Path(args.out or default_folder(Path(args.scenario).stem, prefix="sweep_"))
    check_not_a_report_part(out, "sweep")
    try:
        result = sweep(args.scenario, args.varies, jobs, out, args.config, args.sets,
                       quiet=getattr(args, "quiet", False), plot_wall_time=getattr(args, "plot_wall_time", False),
                       executor=getattr(args, "executor", "local"), scheduler=getattr(args, "scheduler", None))
    except KeyboardInterrupt:
        print(f"\nmultirate-arm: sweep interrupted; finished runs kept in {out / 'sweep.csv'}", file=sys.stderr)
        return 130
    for path in result.files:
        print(path)
    for line in result.summary_lines():
        print(line, file=sys.stderr)
    if result.rows and len(result.failed) == len(result.rows):
        print(f"multirate-arm: sweep: every run failed ({len(result.rows)} of {len(result.rows)}); "
              f"their errors are in {result.csv}", file=sys.stderr)
        return 3
    return 0
