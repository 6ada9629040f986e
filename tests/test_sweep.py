"""Tests of diagrams/sweep.py: cartesian sweeps of a scenario into sweep.csv and plots (DESIGN §8)."""

import argparse
import csv

import pytest

from multirate_arm.diagrams import sweep
from multirate_arm.diagrams.sweep import parse_vary, run_sweep, split_top_level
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
    assert len(lines) == 4 and lines[-1].startswith("sweep: 4/4 runs done") and "left" in lines[-1]
    names = sorted(p.name for p in (tmp_path / "s").iterdir())
    assert names == ["config.toml", "joint1.max_error_rad.png", "joint1.rms_error_rad.png",
                     "joint2.max_error_rad.png", "joint2.rms_error_rad.png", "sweep.csv", "wall_time_s.png"]


def test_failing_combination_is_an_error_row(tmp_path):
    # t_final = 0.1 s ends before the move (0.05 … 0.15 s): that run fails, the sweep goes on
    path = run_sweep("ptc_linear", ["sim.t_final=0.3,0.1,0.2"], 1, tmp_path, sets=FAST[1:], progress=lambda s: None)
    _, rows = _rows(path)
    assert [r["status"] for r in rows] == ["ok", "error", "ok"]
    assert "after sim.t_final = 0.1 s" in rows[1]["error"] and rows[1]["joint1.max_error_rad"] == ""
    assert float(rows[2]["joint1.max_error_rad"]) < 1e-5


@pytest.mark.parametrize("varies,jobs,needle", [
    ([], 1, "at least one --vary"),
    (["plant.Kx=1,2"], 1, "unknown key 'plant.Kx'"),
    (["timing.Ts=0.002,[1"], 1, "--vary 'timing.Ts=0.002,[1': '[1' is not a TOML value"),
    (["timing.Ts="], 1, "no values"),
    (["timing.Ts=0.002,,0.001"], 1, "empty value"),
    (["timing.Ts"], 1, "expected KEY=V1,V2"),
    (["timing.Ts=0.002,true"], 1, "timing.Ts = True: must be a number (like 0.002) (in the sweep combination timing.Ts=true)"),
    (["timing.Ts=0.002", "timing.Ts=0.001"], 1, "more than once"),
    (["timing.Ts=0.002"], 0, "--jobs 0"),
    (["feedback.kind=\"lqx\",lqr"], 1, "feedback.kind = 'lqx'"),      # the first combination is built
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
    args = parser.parse_args(["ptc_linear", "--vary", "feedforward.reference=exact,seed", "--jobs", "1",
                              "--out", str(tmp_path / "c"), *sum((["--set", s] for s in FAST), [])])
    assert sweep.command(args) == 0
    out, err = capsys.readouterr()
    assert out.strip() == str(tmp_path / "c" / "sweep.csv")
    assert "sweep: 2/2 runs done" in err and "sweep: 2 runs in" in err     # progress on stderr

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(sweep, "run_sweep", stop)
    assert sweep.command(args) == 130
