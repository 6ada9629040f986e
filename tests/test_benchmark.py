"""The benchmark in quick mode: it runs, and its JSON has the documented fields (no timing asserts)."""

import contextlib
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from multirate_arm.benchmarks import bench as benchmark


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def quick_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    parser = __import__("argparse").ArgumentParser()
    benchmark.add_arguments(parser)
    stderr = io.StringIO()
    import warnings

    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert benchmark.command(parser.parse_args(["--quick", "--out", str(out)])) == 0
    return out, json.loads(out.read_text()), stderr.getvalue().splitlines(), [str(w.message) for w in caught]


def test_progress_one_line_per_part_with_elapsed_and_estimate(quick_result):
    lines = [line for line in quick_result[2] if line.startswith("bench")]
    parts = ["build time", "flagship 1.2 s x 1", "flagship, symbolic plant", "plant alone (floor)",
             "flagship, per-block systems",
             "numpy baseline", "per-event costs", "growth with duration", "integration accuracy",
             "flagship, fastest certified integrator", "profile"]          # quick mode: no memory run, no sweep
    assert [line.split(" done")[0] for line in lines[:-1]] == \
        [f"bench {i}/{len(parts)} {p}" for i, p in enumerate(parts, 1)]
    assert all(" elapsed, ~" in line and line.endswith(" left") for line in lines[:-1])
    assert lines[-1].startswith(f"bench: {len(parts)}/{len(parts)} done in ")


def test_acceptance_rows_say_pass_or_miss_against_the_issue_goals(quick_result):
    """Each acceptance row holds its measured value and goal; PASS exactly when the value meets
    the goal (the real-time factors against 20 and 40, the numpy speed-up against 2)."""
    _, r, _, _ = quick_result
    rows = {a["measure"]: a for a in r["acceptance"]}
    f = rows[f"flagship {r['flagship']['t_final_s']:g} s, MultibodyPlant, default integrator"]
    assert f["value"] == r["flagship"]["realtime_factor"] and f["result"] == ("PASS" if f["value"] >= 20 else "MISS")
    s = rows[f"flagship {r['flagship']['t_final_s']:g} s, symbolic plant, default integrator"]
    assert s["result"] == ("PASS" if s["value"] >= 40 else "MISS")
    d = rows["Drake flagship against the numpy loop"]
    assert d["value"] == pytest.approx(1 / r["drake_over_baseline_wall_time"])
    assert r["per_event"]["fused_controller"]["update_us"] > 0
    assert r["flagship_fastest_certified"]["integrator_option"] == r["integration"]["fastest_within_half_count"]


def test_plant_floor_runs_the_flagships_integrator(quick_result):
    """The floors run the flagship's plant on its integrator: fixed RK3 steps of T_s/4 over the
    run, 3 derivative evaluations each (RK2: 2), for the plant alone and the arm diagram; each
    bound has its acceptance row."""
    _, r, _, _ = quick_result
    rows = {a["measure"]: a for a in r["acceptance"]}
    steps = r["plant_floor"]["MultibodyPlant"]["t_final_s"] / (0.002 / 4)
    for name, stages in (("MultibodyPlant", 3), ("symbolic", 3), ("MultibodyPlant, RK2", 2), ("symbolic, RK2", 2)):
        for part in ("plant", "arm"):
            floor = r["plant_floor"][name][part]
            assert floor["derivative_evaluations"] == pytest.approx(stages * steps, rel=1e-3)
            assert _positive(floor["realtime_factor"])
    for name, goal in (("MultibodyPlant", 20), ("symbolic", 40)):
        row = rows[f"upper bound: the {name} plant system alone, default integrator, no controller"]
        assert row["value"] == r["plant_floor"][name]["plant"]["realtime_factor"]
        assert row["result"] == ("PASS" if row["value"] >= goal else "MISS")


def test_quick_json_fields(quick_result):
    out, r, _, _ = quick_result
    assert r["mode"] == "quick" and r["schema_version"] == benchmark.SCHEMA_VERSION
    f = r["flagship"]
    for key in ("wall_time_s", "realtime_factor", "integrator_steps", "derivative_evaluations"):
        assert _positive(f[key]), key
    b = r["baseline"]
    assert b["substeps_per_Ts"] >= 1 and _positive(b["wall_time_s"])
    assert _positive(r["drake_over_baseline_wall_time"])
    # the baseline implements the same equations as Drake's plant
    assert b["dynamics_max_relative_mismatch"] < 1e-8
    # same closed loop: during the move the link angles agree to encoder-count level
    assert b["max_link_angle_difference_drake_vs_baseline_rad"] < 1e-3
    pe = r["per_event"]
    for name in ("disturbance_observer", "lqr_servo"):
        assert _positive(pe[name]["update_us"]) and _positive(pe[name]["cpp_update_us"]) and _positive(pe[name]["ratio"])
    assert _positive(pe["lqr_servo"]["output_us"]) and _positive(pe["lqr_servo"]["cpp_output_us"])
    assert _positive(pe["multirate_feedforward"]["simulator_step_us"])
    assert _positive(pe["friction_and_disturbance"]["output_us"]) and _positive(pe["friction_and_disturbance"]["cpp_output_us"])
    assert _positive(pe["multibody_plant"]["derivatives_us"])
    # the 7-joint closed loop is timed in full mode only
    assert "seven_joint" not in r and r["targets"]["seven_joint_realtime_factor_ge_5"] is None
    assert _positive(r["build"]["median_s"]) and _positive(r["build"]["first_s"])
    g = r["growth"]
    assert len(g["durations"]) >= 2 and all(_positive(row["wall_time_s"]) for row in g["durations"])
    assert all(_positive(row["wall_time_s"]) for row in g["log_periods"])
    assert r["profile"]["top"] and all("function" in row for row in r["profile"]["top"])
    assert set(r["targets"]) >= {"realtime_factor_ge_20", "symbolic_realtime_factor_ge_40", "drake_2x_faster_than_baseline",
                                 "build_lt_1s"}
    assert r["flagship_symbolic"]["integrator_steps"] == r["flagship"]["integrator_steps"]   # same integration
    # the symbolic goal at integration error <= 0.5 count: the fastest certified option's run
    certified = r.get("flagship_symbolic_fastest_certified")
    assert r["targets"]["symbolic_certified_realtime_factor_ge_40"] == (
        None if certified is None else certified["realtime_factor"] >= 40)
    assert out.with_suffix(".md").read_text().startswith("# multirate-arm benchmark")


def test_wrapper_help():
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, str(root / "benchmarks" / "run.py"), "--help"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "--quick" in done.stdout


def test_unusable_out_is_refused_before_running(tmp_path, capsys):
    from multirate_arm.diagrams.cli import main

    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["bench", "--quick", "--out", str(tmp_path / "missing" / "b.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    # JSON into bench.md would be overwritten by the Markdown table written beside it (.md)
    for name in ("bench.md", "res.txt", "bench"):
        assert main(["bench", "--quick", "--out", str(tmp_path / name)]) == 2
        assert "give a file name ending in .json" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_the_quick_run_prints_no_warning_of_its_own_variants(quick_result):
    """The single-design variant the numpy loop is compared with is not certified at rest on
    purpose: its design warning is not printed (the others would say which part gave them); nor are
    the integrator options beyond the safe step that the accuracy table measures on purpose."""
    assert not [message for message in quick_result[3] if "not certified stable at rest" in message]
    assert not [message for message in quick_result[3] if "too coarse for fixed-step RK3" in message]


def test_integration_accuracy_is_certified_against_the_reference(quick_result):
    """Each option's error is measured against RK5 at 1e-12 with fine encoders; the certificate
    is half a link-encoder count (2.3e-6 rad); the fastest certified option is one within it whose step
    is not beyond the safe step of the stuck mode (that one warns)."""
    _, r, _, _ = quick_result
    acc = r["integration"]
    assert set(acc["options"]) == set(benchmark.INTEGRATOR_OPTIONS)
    for name, o in acc["options"].items():
        assert math.isfinite(o["max_link_angle_error_rad"]) and o["max_link_angle_error_rad"] >= 0
        assert o["within_half_count"] == (o["max_link_angle_error_rad"] <= benchmark.HALF_COUNT_RAD)
    fastest = acc["fastest_within_half_count"]
    assert fastest is None or (acc["options"][fastest]["within_half_count"]
                               and not acc["options"][fastest]["beyond_safe_step"])
    # the stuck mode's safe step on the two-link arm is 0.504 ms with RK3 (2/3 of its limit),
    # 0.514 ms with RK2 (0.854 of its): RK3's T_s/3 and T_s/2 at 2 ms lie beyond it, RK2's T_s/4
    # (its default) within
    assert [name for name, o in acc["options"].items() if o["beyond_safe_step"]] == \
        ["RK3, fixed T_s/3", "RK3, fixed T_s/2"]
    assert r["targets"]["default_integration_within_half_count"] == acc["default_within_half_count"]


def test_the_numpy_loop_is_also_compared_with_drake_on_rk2_and_on_the_symbolic_plant(quick_result):
    """Beside the default integrator's ratio (the acceptance row), the same single design on RK2 at
    its default step, and on the symbolic plant, is timed in the same run and shown as a reference row
    (neither is the default)."""
    _, r, _, _ = quick_result
    fast = r["baseline"]["drake_single_design_rk2"]
    assert 'sim.integrator="runge_kutta2"' in fast["sets"] and _positive(fast["wall_time_s"])
    assert fast["baseline_over_drake_wall_time"] == pytest.approx(r["baseline"]["wall_time_s"] / fast["wall_time_s"])
    rows = {a["measure"]: a for a in r["acceptance"]}
    row = rows["the same on RK2 at its default T_s/4 (not the default integrator) against the numpy loop"]
    assert row["value"] == fast["baseline_over_drake_wall_time"] and row["result"] is None
    # and on the symbolic plant (the fast plant, default integrator), another reference row
    plant = r["baseline"]["drake_single_design_symbolic"]
    assert 'sim.plant="symbolic"' in plant["sets"] and _positive(plant["wall_time_s"])
    assert plant["baseline_over_drake_wall_time"] == pytest.approx(r["baseline"]["wall_time_s"] / plant["wall_time_s"])
    row = rows["the same on the symbolic plant, default integrator (not the default plant) against the numpy loop"]
    assert row["value"] == plant["baseline_over_drake_wall_time"] and row["result"] is None


def test_scalar_python_loop_is_timed_beside_the_numpy_loop(quick_result):
    """The scalar-Python loop runs the numpy loop's trajectory (same equations) and is timed in
    the same run; its ratio to Drake has a reference row."""
    _, r, _, _ = quick_result
    s = r["baseline"]["scalar_python"]
    assert _positive(s["wall_time_s"]) and _positive(s["realtime_factor"])
    assert s["max_link_angle_difference_vs_numpy_rad"] <= 1e-12
    assert s["numpy_over_scalar_wall_time"] == pytest.approx(r["baseline"]["wall_time_s"] / s["wall_time_s"])
    rows = {a["measure"]: a for a in r["acceptance"]}
    row = rows["Drake flagship against the scalar-Python loop of the same equations"]
    assert row["value"] == pytest.approx(1 / s["drake_over_scalar_wall_time"]) and row["result"] is None


def test_seven_joint_bound_is_the_plant_derivative_cost():
    """The 7-joint measurement's bound is T_s / (12 × its plant's derivative cost) (run in a short
    form: 1.2 s, against the full bench's 2 s)."""
    r = benchmark.measure_seven_joint(1.2, Path(__file__).resolve().parents[1])   # this checkout's README
    assert _positive(r["plant_derivative_us"]) and _positive(r["realtime_factor"])
    assert r["realtime_bound_rk3_Ts_over_4"] == pytest.approx(0.002 / (12 * r["plant_derivative_us"] * 1e-6))
    # the Radau3 option runs the same 1.2 s at fixed steps of T_s/4
    assert r["radau3_fixed"]["steps_per_Ts"] == pytest.approx(4, abs=0.01) and _positive(r["radau3_fixed"]["realtime_factor"])
    assert r["steps_per_Ts"] > 20   # the default's error control takes far more (62 per T_s when measured)


def test_repeated_sweep_commands_keep_the_fastest_time_and_any_failure():
    """fastest_of, the rule that makes one row of a command's rounds: the least wall time among
    the rounds that exited 0, every round's time and status beside it, and the exit status of
    the first round that failed (a command that failed once does not pass the acceptance)."""
    def row(wall, status=0):
        return {"executor": "dask", "jobs": 2, "runs": 32, "t_final_s": 2.0, "wall_time_s": wall,
                "runs_per_s": 32 / wall, "exit_status": status, "stderr_tail": []}

    best = benchmark.fastest_of([row(14.0), row(12.0)])
    assert best["wall_time_s"] == 12.0 and best["runs_per_s"] == 32 / 12.0 and best["exit_status"] == 0
    best = benchmark.fastest_of([row(14.0), row(3.0, status=1), row(12.0)])
    assert best["wall_time_s"] == 12.0 and best["exit_status"] == 1
    assert best["wall_times_s"] == [14.0, 3.0, 12.0] and best["exit_statuses"] == [0, 1, 0] and best["repetitions"] == 3
    failed = benchmark.fastest_of([row(5.0, status=2), row(4.0, status=1)])
    assert failed["exit_status"] == 2 and failed["wall_time_s"] == 5.0


def test_dask_share_is_paired_round_by_round():
    """The Dask / local share is taken within each round (the same machine state), its median
    the acceptance figure; the order of the commands is reversed every other round."""
    def row(executor, wall):
        return {"executor": executor, "jobs": 2, "runs": 32, "t_final_s": 2.0, "wall_time_s": wall,
                "runs_per_s": 32 / wall, "exit_status": 0, "stderr_tail": []}

    local = [row("local", 10.0), row("local", 14.0)]
    dask = [row("dask", 12.0), row("dask", 14.0)]
    shares = benchmark.paired_shares(local, dask)
    assert shares == pytest.approx([10.0 / 12.0, 1.0], rel=1e-15)
    assert benchmark.round_order(["a", "b", "c"], 0) == ["a", "b", "c"]
    assert benchmark.round_order(["a", "b", "c"], 1) == ["c", "b", "a"]


def test_an_acceptance_value_is_printed_with_the_digits_its_verdict_needs():
    """19.997× against ">= 20" is a MISS: printed as 20 it would read as met."""
    from multirate_arm.benchmarks.bench import shown_value

    row = {"value": 19.997, "unit": "x real time", "goal": ">= 20", "result": "MISS"}
    assert shown_value(row) == "19.997 x real time"
    assert shown_value({**row, "value": 20.04, "result": "PASS"}) == "20 x real time"
    assert shown_value({"value": 0.5004, "unit": "counts", "goal": "<= 0.5 count", "result": "MISS"}) == "0.5004 counts"
    assert shown_value({"value": 0.4996, "unit": "counts", "goal": "<= 0.5 count", "result": "PASS"}) == "0.5 counts"
    assert shown_value({"value": 1.234, "unit": "x", "goal": "(reference)", "result": None}) == "1.23 x"
    assert shown_value({"value": None, "unit": "x", "goal": ">= 2", "result": None}) == "–"
    assert shown_value({**row, "value": 19.99999999999}) == "19.99999999999 x real time"
    # a MISS for another reason (a sweep that failed) keeps three digits
    assert shown_value({"value": 9.123456, "unit": "runs/s", "goal": ">= 8", "result": "MISS"}) == "9.12 runs/s"
