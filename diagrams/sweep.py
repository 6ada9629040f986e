"""``multirate-arm sweep``: one scenario over the cartesian product of ``--vary`` values (DESIGN §8).

    multirate-arm sweep SCENARIO --vary KEY=V1,V2,... [--vary ...] [--jobs J] [--out DIR]
                                 [--config FILE] [--set KEY=VALUE]...

Each combination is one run exactly as ``simulate`` makes it (``load_config`` with the
``--set`` overrides, then the varied keys, then ``simulate_config``), without the per-run
files. Runs go to worker processes (``ProcessPoolExecutor`` with the "forkserver" context,
the simulation modules preloaded in the server; "spawn" where forkserver does not exist).
Drake diagrams do not pickle, so the configuration dict is shipped and the diagram is
built in the worker. ``--jobs 1`` runs them one after another in this process.

Values are TOML like ``--set`` (numbers, true/false, "strings", [lists], a bare word is a
string), separated by top-level commas: ``--vary 'trajectory.duration=[0.5,0.5],[1.0,1.0]'``.

Written to DIR: ``sweep.csv`` (one row per run: ``run``, the varied keys, ``status`` ok |
error, ``error`` text, ``warnings``, then every scalar metric of ``metrics.json`` with the
per-joint ones flattened as ``joint1.max_error_rad``), appended as results arrive and
rewritten sorted by run at the end (also on Ctrl-C, which cancels the pending runs; exit
130); ``config.toml`` (the configuration before the varied keys); one PNG per main metric
(``joint<i>.max_error_rad``, ``joint<i>.rms_error_rad``, ``wall_time_s``) against the first
varied key, one line per combination of the others. A failed or diverged run is a row with
its error, never a lost sweep. Bad input (unknown key or wrong type in any combination, an
unparseable value, an empty ``--vary``, ``--jobs`` < 1, no ``--vary``, a first combination
that cannot be built) is a one-line ``UserInputError`` before anything runs.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import signal
import sys
import tempfile
import time
import warnings
from pathlib import Path

from multirate_arm.systems.errors import UserInputError

from . import config as cfg

#: per-joint metrics plotted (one PNG per joint and metric), then run metrics
PLOTTED_JOINT_METRICS = ("max_error_rad", "rms_error_rad")
PLOTTED_RUN_METRICS = ("wall_time_s",)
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
        out.append((text, node))
    return key, out


def cell(value) -> str:
    """CSV text of a configuration value or metric (lists and booleans as TOML)."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, list)):
        return cfg._toml_value(value)
    if isinstance(value, float):
        return repr(value)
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
        self.base = cfg.load_config(scenario, config_file, list(sets))
        self.combinations = list(itertools.product(*(values for _, values in parsed)))
        self.configs = []
        for combo in self.combinations:
            extra = [f"{k}={text}" for k, (text, _) in zip(self.keys, combo)]
            try:
                self.configs.append(cfg.load_config(scenario, config_file, list(sets) + extra))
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


def run_one(index: int, config: dict) -> dict:
    """Simulate one configuration; a row fragment {run, status, error, warnings, metrics...}."""
    from .runner import simulate_config
    from .simulation import SimulationDiverged

    row = {"run": index, "status": "ok", "error": "", "warnings": ""}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            _, _, metrics = simulate_config(config)
            row.update(flatten_metrics(metrics))
        except SimulationDiverged as err:
            row.update(flatten_metrics(getattr(err, "metrics", {}) or {}))
            row.update(status="error", error=str(err).splitlines()[0])
        except Exception as err:  # noqa: BLE001 — a failed run is a row, not a lost sweep
            text = str(err).splitlines()[0] if str(err) else ""
            row.update(status="error", error=f"{type(err).__name__}: {text}" if not isinstance(
                err, UserInputError) else text)
    row["warnings"] = "; ".join(dict.fromkeys(str(w.message).splitlines()[0] for w in caught))
    return row


def _worker_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C
    warnings.simplefilter("ignore")


# --- the CSV, appended as rows arrive ---------------------------------------------------------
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
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.DictWriter(f, self.fields, restval="")
            w.writeheader()
            for row in rows:
                w.writerow({k: cell(v) for k, v in row.items()})
        os.replace(tmp, self.path)


def _stderr_progress(line: str, end: bool = False) -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\r\033[K" + line + ("\n" if end else ""))
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _duration(s: float) -> str:
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def run_sweep(scenario: str, varies: list[str], jobs: int, out: Path, config_file=None, sets=(),
              progress=None) -> Path:
    """Run the sweep into ``out``; returns the path of ``sweep.csv`` (module doc).

    ``progress(line)`` receives one status line per finished run (default: stderr). On
    KeyboardInterrupt the pending runs are cancelled, the workers stopped, the CSV keeps the
    finished rows, and the KeyboardInterrupt is re-raised.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UserInputError(f"--jobs {jobs!r}: must be a whole number >= 1")
    plan = SweepPlan(scenario, varies, config_file, sets)
    from .output import prepare_output_dir
    from .scenario_builders import build_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        build_scenario(plan.configs[0])            # the first combination must build
    out = prepare_output_dir(out)
    (out / "config.toml").write_text(cfg.dumps_toml(plan.base))
    report = progress or _stderr_progress
    sink = _CsvSink(out / "sweep.csv", plan.keys)
    total, start, errors = len(plan), time.perf_counter(), 0

    def record(row: dict) -> None:
        nonlocal errors
        combo = plan.combinations[row["run"]]
        row = {"run": row["run"], **{k: v for k, (_, v) in zip(plan.keys, combo)}, **row}
        sink.add(row)
        errors += row["status"] != "ok"
        done = len(sink.rows)
        elapsed = time.perf_counter() - start
        left = elapsed / done * (total - done)
        report(f"sweep: {done}/{total} runs done" + (f" ({errors} failed)" if errors else "")
               + f", elapsed {_duration(elapsed)}, about {_duration(left)} left")

    try:
        if jobs == 1 or total == 1:
            for i, config in enumerate(plan.configs):
                record(run_one(i, config))
        else:
            _run_parallel(plan, min(jobs, total), record)
    except KeyboardInterrupt:
        sink.finalize()
        raise
    sink.finalize()
    if progress is None:
        _stderr_progress(f"sweep: {total} runs in {_duration(time.perf_counter() - start)}"
                         + (f", {errors} failed" if errors else "") + f"; {out / 'sweep.csv'}", end=True)
    plot_sweep(sink.rows, plan, out)
    return out / "sweep.csv"


def _mp_context():
    """"forkserver" with the simulation modules preloaded (imported once, ≈ 3 s, then each
    worker is a cheap fork of that clean server process, never of this one), else "spawn"."""
    import multiprocessing

    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["multirate_arm.diagrams.runner"])
        return ctx
    return multiprocessing.get_context("spawn")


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


def _run_parallel(plan: SweepPlan, workers: int, record) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    executor = ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context(), initializer=_worker_init)
    futures = {}
    try:
        with _one_blas_thread_per_worker():          # workers start during the submits
            futures = {executor.submit(run_one, i, c): i for i, c in enumerate(plan.configs)}
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except Exception as err:  # noqa: BLE001 — e.g. a worker process died
                row = {"run": futures[fut], "status": "error",
                       "error": f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else 'worker failed'}",
                       "warnings": ""}
            record(row)
    except BaseException:
        for fut in futures:
            fut.cancel()
        for proc in list((getattr(executor, "_processes", None) or {}).values()):
            proc.terminate()
        executor.shutdown(wait=False, cancel_futures=True)
        raise
    executor.shutdown(wait=True)


# --- plots -------------------------------------------------------------------------------------
def plotted_metrics(rows) -> list[str]:
    names = []
    columns = {k for r in rows for k in r}
    joints = sorted({k.split(".")[0] for k in columns if k.startswith("joint") and "." in k},
                    key=lambda s: int(s[5:]) if s[5:].isdigit() else 0)
    for metric in PLOTTED_JOINT_METRICS:
        names += [f"{j}.{metric}" for j in joints if f"{j}.{metric}" in columns]
    return names + [m for m in PLOTTED_RUN_METRICS if m in columns]


def plot_sweep(rows, plan: SweepPlan, out: Path) -> list[Path]:
    """One PNG per main metric against the first varied key (module doc)."""
    from .plotting import plt, save

    key0, others = plan.keys[0], plan.keys[1:]
    values0 = list(dict.fromkeys(text for text, _ in (c[0] for c in plan.combinations)))
    value_of = {text: v for text, v in (c[0] for c in plan.combinations)}
    numeric = all(isinstance(value_of[t], (int, float)) and not isinstance(value_of[t], bool) for t in values0)
    xs = {t: (float(value_of[t]) if numeric else float(k)) for k, t in enumerate(values0)}
    by_run = {r["run"]: r for r in rows}
    paths = []
    for metric in plotted_metrics(rows):
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        groups: dict[str, list] = {}
        for i, combo in enumerate(plan.combinations):
            label = ", ".join(f"{k}={text}" for k, (text, _) in zip(others, combo[1:]))
            r = by_run.get(i, {})
            y = r.get(metric) if r.get("status") == "ok" else None
            y = float(y) if isinstance(y, (int, float)) and not isinstance(y, bool) else math.nan
            groups.setdefault(label, []).append((xs[combo[0][0]], y))
        finite = []
        for label, points in groups.items():
            points.sort()
            ax.plot([p[0] for p in points], [p[1] for p in points], "o-", label=label or None)
            finite += [p[1] for p in points if math.isfinite(p[1])]
        if finite and min(finite) > 0 and max(finite) / min(finite) > 30:
            ax.set_yscale("log")
        if numeric:
            positive = [x for x in xs.values()]
            if min(positive) > 0 and max(positive) / min(positive) > 30:
                ax.set_xscale("log")
        else:
            ax.set_xticks([xs[t] for t in values0], values0, rotation=20 if len(values0) > 4 else 0)
        ax.set_xlabel(key0)
        ax.set_ylabel(metric)
        ax.set_title(f"{plan.base['scenario'].get('description', '')[:70]}", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        if others:
            ax.legend(fontsize=7, loc="best")
        paths += save(fig, out / metric, ("png",))
    return paths


# --- command line ------------------------------------------------------------------------------
def add_arguments(p) -> None:
    """The ``sweep`` subcommand's arguments (register with ``add_arguments(sub.add_parser("sweep"))``)."""
    p.add_argument("scenario", help="a shipped scenario name (see 'scenarios') or a scenario .toml file")
    p.add_argument("--vary", metavar="KEY=V1,V2,...", action="append", default=[], dest="varies",
                   help="a key and its values in TOML syntax, split at top-level commas (repeatable: "
                        "the sweep is the cartesian product)")
    p.add_argument("--jobs", metavar="J", type=int, default=None,
                   help="worker processes (default: the number of CPUs, at most the number of runs)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: results/sweep_SCENARIO)")
    p.add_argument("--config", metavar="FILE", help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="sets",
                   help="override one key for every run, the value in TOML syntax (repeatable)")


def command(args) -> int:
    """Run the ``sweep`` subcommand; 0 on success (even with failed runs), 130 on Ctrl-C."""
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    out = Path(args.out or Path("results") / f"sweep_{Path(args.scenario).stem}")
    try:
        path = run_sweep(args.scenario, args.varies, jobs, out, args.config, args.sets)
    except KeyboardInterrupt:
        print(f"\nmultirate-arm: sweep interrupted; finished runs kept in {out / 'sweep.csv'}", file=sys.stderr)
        return 130
    print(path)
    return 0
