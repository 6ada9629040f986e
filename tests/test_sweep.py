"""Tests of diagrams/studies/sweep.py: cartesian sweeps of a scenario into sweep.csv and plots (DESIGN §8)."""

import argparse
import csv

import pytest

from multirate_arm.diagrams.studies import sweep
from multirate_arm.diagrams.studies.sweep import parse_vary, run_sweep, split_top_level
from multirate_arm.systems.errors import UserInputError

FAST = ["sim.t_final=0.3", "trajectory.duration=[0.1,0.1]", "trajectory.t_start=[0.05,0.05]"]
TIMING_COLUMNS = {"wall_time_s", "realtime_factor"}


def _rows(path):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return reader.fieldnames, list(reader)


def test_split_and_parse():
    assert split_top_level("[1,2],[3,4]") == ["[1,2]", "[3,4]"]
    assert split_top_level('"a,b", c ,[[1,2],[3]]') == ['"a,b"', "c", "[[1,2],[3]]"]
    assert parse_vary("trajectory.amplitude=[1.0,0.5],[0.5,0.25]") == (
        "trajectory.amplitude", [("[1.0,0.5]", [1.0, 0.5]), ("[0.5,0.25]", [0.5, 0.25])])
    assert parse_vary("feedback.kind=lqr,\"none\"")[1] == [("lqr", "lqr"), ('"none"', "none")]
    assert parse_vary("plant.friction=true,false")[1] == [("true", True), ("false", False)]



def test_a_varied_value_is_written_to_the_csv_as_toml_that_reads_back_as_it_was_given():
    import tomllib

    spec = 'plant.locked_positions={joint_7=0.5},{joint_7=-0.25, "joint 2"=1.0}'
    _, values = parse_vary(spec)
    cells = [sweep.cell(value) for _, value in values]
    # TOML, not Python's repr ({'joint_7': 0.5}): the text a user can paste back into --vary or a file
    assert cells == ["{joint_7 = 0.5}", '{joint_7 = -0.25, "joint 2" = 1.0}']
    assert [tomllib.loads(f"v = {c}")["v"] for c in cells] == [value for _, value in values]
    assert sweep.cell((1.0, 2.5)) == "[1.0, 2.5]" and sweep.cell([True, 3]) == "[true, 3]"

def test_csv_rows_columns_and_plots(tmp_path):
    lines = []
    path = run_sweep("ptc_linear", ["trajectory.amplitude=[1.0,0.5],[0.5,0.25]", "feedforward.reference=exact,seed"],
                     1, tmp_path / "s", sets=FAST, progress=lines.append)
    fields, rows = _rows(path)
    assert fields[:6] == ["run", "trajectory.amplitude", "feedforward.reference", "status", "error", "warnings"]
    for name in ("joint1.max_error_rad", "joint2.rms_error_rad", "joint1.max_error_frames_rad", "wall_time_s",
                 "cond_Bl", "N", "integrator_steps"):
        assert name in fields
    assert [(r["run"], r["trajectory.amplitude"], r["feedforward.reference"], r["status"]) for r in rows] == [
        ("0", "[1.0, 0.5]", "exact", "ok"), ("1", "[1.0, 0.5]", "seed", "ok"),
        ("2", "[0.5, 0.25]", "exact", "ok"), ("3", "[0.5, 0.25]", "seed", "ok")]
    err = [float(r["joint1.max_error_rad"]) for r in rows]
    assert err[0] < 1e-5 < err[1]                       # §5: the seed reference leaves mm-scale errors
    assert err[1] == pytest.approx(2 * err[3], rel=1e-6)   # linear plant: error ∝ amplitude
    # one progress line per run (Progress), then the closing line
    assert len(lines) == 5 and all(f"sweep {k}/4 run_000" in lines[k - 1] and "left" in lines[k - 1]
                                   for k in range(1, 5)), lines
    assert lines[-1].startswith("sweep: 4/4 done in")
    names = sorted(p.name for p in (tmp_path / "s").iterdir())
    # one PNG per metric (both joints on one y-scale), no wall-time plot unless asked
    assert names == ["config.toml", "max_error_rad.png", "rms_error_rad.png", "sweep.csv"]
    # the CSV has the mode of the other files (the umask's), not the temporary file's 0600
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "s").iterdir()}
    assert modes["sweep.csv"] == modes["config.toml"] == 0o666 & ~_umask()


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_failing_combination_is_an_error_row(tmp_path):
    # a divergence guard of 0.5 rad trips during the 1 rad move of joint 1: that run stops
    # (a runtime failure, not bad input), the sweep goes on
    path = run_sweep("ptc_linear", ["sim.max_abs_angle=20.0,0.5,25.0"], 1, tmp_path, sets=FAST,
                     progress=lambda s: None)
    _, rows = _rows(path)
    assert [r["status"] for r in rows] == ["ok", "error", "ok"]
    assert "diverged" in rows[1]["error"] and "exceeds 0.5" in rows[1]["error"]
    assert rows[1]["joint1.max_error_rad"] == ""
    assert float(rows[2]["joint1.max_error_rad"]) < 1e-5


@pytest.mark.parametrize("varies,jobs,needle", [
    ([], 1, "at least one --vary"),
    (["plant.Kx=1,2"], 1, "unknown key 'plant.Kx'"),
    (["timing.Ts=0.002,[1"], 1, "--vary 'timing.Ts=0.002,[1': '[1' is not a TOML value"),
    (["timing.Ts="], 1, "no values"),
    (["timing.Ts=0.002,,0.001"], 1, "empty value"),
    (["timing.Ts"], 1, "expected KEY=V1,V2"),
    (["timing.Ts=0.002,true"], 1, "timing.Ts = true: must be a number (like 0.002) (in the sweep combination timing.Ts=true)"),
    (["timing.Ts=0.002", "timing.Ts=0.001"], 1, "more than once"),
    (["timing.Ts=0.002"], 0, "--jobs 0"),
    (["feedback.kind=\"lqx\",lqr"], 1, "feedback.kind = 'lqx'"),      # the first combination is built
    # every combination is built before the first run: a bad value in a later one is bad input
    (["timing.Ts=0.001,-0.002"], 1,
     "timing.Ts = -0.002: must be a positive number (in the sweep combination timing.Ts=-0.002)"),
    (["feedback.kind=lqr,\"lqx\""], 1, "feedback.kind = 'lqx'"),
    (["sim.t_final=0.3,0.1"], 1, "(in the sweep combination sim.t_final=0.1)"),   # ends before the move
    (["timing.Ts=0.002,0.001,2e-3"], 1, "--vary 'timing.Ts=0.002,0.001,2e-3': 2e-3 repeats 0.002 (the same run twice)"),
])
def test_bad_input(tmp_path, varies, jobs, needle):
    with pytest.raises(UserInputError) as e:
        run_sweep("ptc_linear", varies, jobs, tmp_path / "out", sets=FAST, progress=lambda s: None)
    assert needle in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()                          # nothing written


def test_parallel_rows_equal_sequential_and_interrupt(tmp_path):
    varies = ["feedforward.reference=exact,seed", "trajectory.amplitude=[1.0,0.5],[0.5,0.25]"]
    rows = {}
    for jobs in (1, 2):
        fields, got = _rows(run_sweep("ptc_linear", varies, jobs, tmp_path / f"j{jobs}", sets=FAST,
                                      progress=lambda s: None))
        rows[jobs] = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in got]
    assert rows[1] == rows[2] and len(rows[1]) == 4

    def interrupt(line):
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):                           # Ctrl-C after the first finished run
        run_sweep("ptc_linear", ["sim.t_final=0.3,0.31,0.32,0.33,0.34,0.35"], 2, tmp_path / "int", sets=FAST[1:],
                  progress=interrupt)
    _, kept = _rows(tmp_path / "int" / "sweep.csv")
    assert [r["status"] for r in kept] == ["ok"]


def test_command_line_entry(tmp_path, capsys, monkeypatch):
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    # T_s = 1 ms gives cond(B_l) ≈ 1.5e7 > 1e7 (a warning, DESIGN §4); T_s = 2 ms none
    argv = ["ptc_linear", "--vary", "timing.Ts=0.001,0.002", "--jobs", "1",
            "--out", str(tmp_path / "c"), *sum((["--set", s] for s in FAST), [])]
    assert sweep.command(parser.parse_args(argv)) == 0
    out, err = capsys.readouterr()
    listed = out.splitlines()
    written = sorted(str(p) for p in (tmp_path / "c").iterdir())
    assert sorted(listed) == written and str(tmp_path / "c" / "sweep.csv") in listed   # every file, once
    lines = err.splitlines()
    assert [line.split(" run_")[0] for line in lines[:2]] == ["sweep 1/2", "sweep 2/2"]   # progress on stderr
    assert lines[2].startswith("sweep: 2/2 done in")
    _, rows = _rows(tmp_path / "c" / "sweep.csv")
    assert "cond" in rows[0]["warnings"] and rows[1]["warnings"] == ""
    # the summary: each warning once, naming its run, the same text as in the CSV
    assert lines[3:] == [f"sweep: warning (run 0): {rows[0]['warnings']}"]

    argv[argv.index("--out") + 1] = str(tmp_path / "q")   # --out once (a second one is refused)
    assert sweep.command(parser.parse_args(argv + ["--quiet", "--plot-wall-time"])) == 0
    out, err = capsys.readouterr()
    assert err.splitlines() == [f"sweep: warning (run 0): {rows[0]['warnings']}"]       # no progress lines
    assert str(tmp_path / "q" / "wall_time_s.png") in out.splitlines()                  # asked for
    assert not (tmp_path / "c" / "wall_time_s.png").exists()                            # not asked for

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(sweep, "sweep", stop)
    assert sweep.command(parser.parse_args(argv)) == 130


def test_bad_sweep_from_the_command_line_writes_nothing(tmp_path, capsys):
    from multirate_arm.diagrams.cli import main

    out = tmp_path / "bad"
    code = main(["sweep", "ptc_linear", "--vary", "timing.Ts=0.001,-0.002", "--out", str(out), "--jobs", "1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "timing.Ts = -0.002: must be a positive number" in err, err
    assert not out.exists()


def test_sweep_of_failed_runs_only_exits_3_and_keeps_their_rows(tmp_path, capsys):
    # a divergence guard of 0.5 rad trips in every run (joint 1 moves 1 rad): nothing to compare,
    # so the command does not exit 0; the CSV is still written, with every run's error
    from multirate_arm.diagrams.cli import main

    out = tmp_path / "all_failed"
    code = main(["sweep", "ptc_linear", "--vary", "sim.max_abs_angle=0.5,0.4", "--out", str(out), "--jobs", "1",
                 "--quiet", *sum((["--set", s] for s in FAST), [])])
    err = capsys.readouterr().err.splitlines()
    assert code == 3, err
    assert err[-1] == f"multirate-arm: sweep: every run failed (2 of 2); their errors are in {out / 'sweep.csv'}"
    _, rows = _rows(out / "sweep.csv")
    assert [r["status"] for r in rows] == ["error", "error"] and all("diverged" in r["error"] for r in rows)
    # one run of two succeeding is a result: exit 0
    assert main(["sweep", "ptc_linear", "--vary", "sim.max_abs_angle=0.5,20.0", "--out", str(tmp_path / "one"),
                 "--jobs", "1", "--quiet", *sum((["--set", s] for s in FAST), [])]) == 0


def test_worker_server_starts_once_and_only_where_workers_fork(monkeypatch):
    import multiprocessing
    from multiprocessing import forkserver

    started = []
    monkeypatch.setattr(forkserver, "ensure_running", lambda: started.append(
        list(forkserver._forkserver._preload_modules)))
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["fork", "spawn", "forkserver"])
    assert not sweep.start_worker_server("local", None, 1)             # one job: runs in this process
    assert not sweep.start_worker_server("dask", "tcp://host:8786", 2)  # a remote cluster's own workers
    assert sweep.start_worker_server("local", None, 2)
    assert sweep.start_worker_server("dask", None, 1)                   # a local cluster of one worker
    assert started == [["multirate_arm.diagrams.outputs.runner"],
                       ["distributed", "multirate_arm.diagrams.outputs.runner"]]
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    assert not sweep.start_worker_server("local", None, 2)             # no forkserver here: spawn


def _plan(varies):
    return sweep.SweepPlan("ptc_linear", varies, None, FAST)


def _fake_rows(plan, value):
    """A finished row per run with max errors value(run, joint) (the plots read nothing else)."""
    return [{"run": i, "status": "ok", **{f"joint{j}.max_error_rad": value(i, j) for j in (1, 2)},
             "wall_time_s": 0.1} for i in range(len(plan))]


def test_sweep_plot_of_categories():
    plan = _plan(['feedforward.kind="multirate","zpetc"', "timing.Ts=0.001,0.002"])
    rows = _fake_rows(plan, lambda i, j: 10.0 ** (-i) * j)            # 1e-3 … 2: a log y-scale
    assert [m for m, _ in sweep.plotted_metrics(rows)] == ["max_error_rad"]              # no wall time
    assert [m for m, _ in sweep.plotted_metrics(rows, plot_wall_time=True)] == ["max_error_rad", "wall_time_s"]
    fig = sweep.sweep_figure(rows, plan, "max_error_rad", ["joint1.max_error_rad", "joint2.max_error_rad"])
    axes = fig.axes[:2]
    for ax in axes:
        # category ticks without TOML quotes, markers only (no line joins categories)
        assert [t.get_text() for t in ax.get_xticklabels()] == ["multirate", "zpetc"]
        assert all(line.get_linestyle() == "None" and line.get_marker() == "o" for line in ax.get_lines())
        assert ax.get_xlabel() == "feedforward"
    # one y-scale for the whole figure: both panels log, same limits
    assert [ax.get_yscale() for ax in axes] == ["log", "log"] and axes[0].get_ylim() == axes[1].get_ylim()
    assert axes[0].get_ylabel().endswith("[rad]")
    # the series: run 0 (multirate, T_s = 1 ms) at the first tick, left of run 1 (T_s = 2 ms)
    (x0, y0), (x1, y1) = (line.get_xydata()[0] for line in axes[0].get_lines())
    assert x0 < 0 < x1 and (y0, y1) == (1.0, 0.1)
    legend = [t.get_text() for t in axes[1].get_legend().get_texts()]
    assert legend == ["sub-period $T_s$ = 0.001 s", "sub-period $T_s$ = 0.002 s"]
    # the whole description, wrapped, not cut
    title = fig._suptitle.get_text().replace("\n", " ")
    assert plan.base.scenario.description in title
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_sweep_plot_of_numbers_and_units():
    plan = _plan(["timing.Ts=0.001,0.002,0.004", "plant.friction=true,false"])
    rows = _fake_rows(plan, lambda i, j: 1.0 + i)                       # 1 … 6: linear y-scale
    fig = sweep.sweep_figure(rows, plan, "max_error_rad", ["joint1.max_error_rad", "joint2.max_error_rad"])
    ax = fig.axes[0]
    assert ax.get_xlabel() == "sub-period $T_s$ [s]" and ax.get_yscale() == "linear"
    lines = ax.get_lines()
    assert len(lines) == 2 and all(line.get_linestyle() == "-" for line in lines)   # numbers: joined
    assert list(lines[0].get_xdata()) == [0.001, 0.002, 0.004] and list(lines[0].get_ydata()) == [1.0, 3.0, 5.0]
    assert sweep.axis_label("plant.k") == "gear stiffness [N m/rad]"           # from defaults.toml
    assert sweep.axis_label("model.k") == "model gear stiffness [N m/rad]"
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_a_long_key_doc_is_not_an_axis_label_and_long_ticks_wrap():
    """A key whose doc is a paragraph (timing.schedule's syntax, timing.tolerance's sentence) is
    labelled by the key itself (the doc had run across both panels); a list value's tick label is
    wrapped; the title names what every run changed (--set), as a run's figures do."""
    plan = _plan(['timing.schedule=[],[[0.0, 0.008, 4], [0.096, 0.002, 4], [0.48, 0.008, 4]]'])
    rows = _fake_rows(plan, lambda i, j: 1.0 + i)
    fig = sweep.sweep_figure(rows, plan, "max_error_rad", ["joint1.max_error_rad", "joint2.max_error_rad"])
    ax = fig.axes[0]
    assert ax.get_xlabel() == "timing.schedule"
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks[0] == "[]" and ticks[1].count("\n") >= 2
    assert all(len(line) <= sweep.TICK_WRAP_CHARS for t in ticks for line in t.split("\n"))
    title = fig._suptitle.get_text().replace("\n", " ")
    assert "sim.t_final=0.3, " in title and "changed from the shipped scenario (Perfect tracking" in title
    # a key the sweep varies is not listed as changed, even where a --set gave it a value first
    varied = sweep.SweepPlan("ptc_linear", ["sim.t_final=0.3,0.4"], None, FAST)
    fig2 = sweep.sweep_figure(_fake_rows(varied, lambda i, j: 1.0), varied, "max_error_rad",
                              ["joint1.max_error_rad", "joint2.max_error_rad"])
    assert "sim.t_final" not in fig2._suptitle.get_text() and "trajectory.duration" in fig2._suptitle.get_text()
    import matplotlib.pyplot as plt
    plt.close(fig2)
    assert sweep.axis_label("timing.tolerance") == "timing.tolerance [rad]"
    assert len(sweep.axis_label("plant.k")) <= sweep.MAX_NAME_CHARS + 10     # a short doc stays the label
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_a_runs_caption_names_its_urdf_first():
    """The figures' list of changed keys shows four: the URDF (which arm it is) comes first, before
    the per-joint values that would otherwise hide it behind "and 18 more"."""
    from dataclasses import replace

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.outputs.runner import run_caption

    config = load_config("ptc_linear", None, ["plant.k=[9000.0, 3000.0]", "plant.Im=[1e-4, 1e-4]",
                                              "plant.Dm=[1.0, 1.0]", "plant.Dr=[1.0, 1.0]", "plant.dn=[1.0, 1.0]"])
    config = replace(config, plant=replace(config.plant, urdf="arms/my_arm.urdf"))
    caption = run_caption(config)
    # the URDF by its file name (the folder says nothing about the run)
    assert caption.startswith('plant.urdf="my_arm.urdf", ') and "and 2 more, changed from the shipped" in caption


def test_each_combination_is_built_once(tmp_path, monkeypatch):
    # the validation's build (the design checks) is the run's diagram: one build per run
    from multirate_arm.diagrams.wiring import scenario_builders

    built = []
    real = scenario_builders.build_scenario
    monkeypatch.setattr(scenario_builders, "build_scenario", lambda c: built.append(c) or real(c))
    monkeypatch.setattr("multirate_arm.diagrams.outputs.runner.build_scenario", lambda c: built.append(c) or real(c))
    path = run_sweep("ptc_linear", ["timing.Ts=0.001,0.002"], 1, tmp_path / "b", sets=FAST, progress=lambda s: None)
    _, rows = _rows(path)
    assert len(built) == 2 and [r["status"] for r in rows] == ["ok", "ok"]
    # the build's warning (cond(B_l) > 1e7 at T_s = 1 ms) still reaches the row of its run
    assert "cond" in rows[0]["warnings"] and rows[1]["warnings"] == ""
    assert sweep._BUILT == {}                          # nothing left behind


def test_bad_combination_found_by_the_workers(tmp_path):
    # with worker processes the combinations are built there (in parallel); the error is the same
    with pytest.raises(UserInputError) as e:
        run_sweep("ptc_linear", ["sim.t_final=0.3,0.1,0.35"], 2, tmp_path / "out", sets=FAST, progress=lambda s: None)
    assert "(in the sweep combination sim.t_final=0.1)" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()


def test_run_queue_order():
    # worker 0 kept the diagrams of runs 0, 2; worker 1 of run 1; runs 3, 4 were not kept
    q = sweep._RunQueue(5, {0: 0, 2: 0, 1: 1})
    assert [q.next_for(1), q.next_for(1), q.next_for(1)] == [1, 3, 4]     # its own, then the unbuilt
    assert q.next_for(1) == 2                                            # then steals from worker 0's end
    assert q.next_for(0) == 0 and q.next_for(0) is None and not q.left()
    q = sweep._RunQueue(3, {0: 0, 1: 0})
    q.orphan(0)                                        # worker 0 lost: its runs go to the others
    assert q.next_for(1) == 0 and q.retry(0) and q.next_for(1) == 0      # rerun first
    assert q.retry(0) and not q.retry(0)                                 # at most ATTEMPTS = 3 in all


def test_a_worker_whose_memory_grew_retires_and_a_fresh_one_takes_its_place(tmp_path, monkeypatch):
    # pydrake 1.51 never frees a diagram holding Python systems, so a long study's workers would
    # grow without bound; a worker retires after a run once its memory grew by
    # WORKER_MEMORY_GROWTH_MB. With a budget below any growth every run retires its worker: the
    # rows must be those of workers that never retire, none lost, none run twice.
    varies = ["sim.t_final=0.3,0.31,0.32,0.33,0.34"]
    started = []
    real_context = sweep._mp_context

    class CountingContext:
        def __init__(self, ctx):
            self._ctx = ctx

        def __getattr__(self, name):
            return getattr(self._ctx, name)

        def Process(self, *args, **kwargs):
            started.append(kwargs.get("args", args)[-1])
            return self._ctx.Process(*args, **kwargs)

    monkeypatch.setattr(sweep, "_mp_context", lambda: CountingContext(real_context()))
    _, kept = _rows(run_sweep("ptc_linear", varies, 2, tmp_path / "kept", sets=FAST[1:], progress=lambda s: None))
    assert len(started) == 2 and started[0] == sweep.WORKER_MEMORY_GROWTH_MB * 1024
    started.clear()
    monkeypatch.setattr(sweep, "WORKER_MEMORY_GROWTH_MB", -1e9)
    _, retired = _rows(run_sweep("ptc_linear", varies, 2, tmp_path / "retired", sets=FAST[1:],
                                 progress=lambda s: None))
    assert len(started) == 2 + 5                       # two at the start, one after each of the 5 runs
    strip = [[{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows] for rows in (kept, retired)]
    assert strip[0] == strip[1] and [r["status"] for r in retired] == ["ok"] * 5


def test_a_key_given_by_set_and_by_vary_is_said_to_be_replaced(tmp_path):
    """--set timing.Ts=0.004 --vary timing.Ts=0.001,0.002: the --vary values replace the --set one
    in every run (the base a sweep varies); that was silent. A one-line warning says it."""
    with pytest.warns(UserWarning, match=r"sweep: --vary sim.t_final replaces the --set value of the same key"):
        plan = sweep.SweepPlan("ptc_linear", ["sim.t_final=1.2,1.3"], sets=["sim.t_final=2.0"])
    assert [c.sim.t_final for c in plan.configs] == [1.2, 1.3]


def test_an_error_figure_says_the_disturbance_steps_response_is_in_it():
    """With a disturbance step configured, a sweep's error figure says its max |e| is over the
    whole run, the step's response included: in a sweep of move durations a move that ends
    before the step had looked the most accurate (a trial: 0.3 s moves under 0.5 s ones)."""
    import matplotlib.pyplot as plt

    for sets, noted in (([], True), (["disturbance.torque=[0.0, 0.0]"], False)):
        plan = sweep.SweepPlan("mr_ff_observer", ["trajectory.duration=0.3,0.5"], None, sets)
        fig = sweep.sweep_figure(_fake_rows(plan, lambda i, j: 1e-4), plan, "max_error_rad",
                                 ["joint1.max_error_rad", "joint2.max_error_rad"])
        title = fig._suptitle.get_text()
        assert ("the move and the response to the disturbance step at t = 0.5 s" in title) == noted, title
        plt.close(fig)
