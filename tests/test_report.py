"""reproduce's report: tables read from the configuration and the metrics, the diagram, progress."""

import numpy as np
import pytest

from multirate_arm.diagrams.studies import reproduce as rp
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.studies.reproduce import Experiment, Progress


def fake_metrics(max_err, est=(1e-4, 2e-4), recovery=(0.2, 0.3), peak=(100.0, 30.0)):
    """metrics.json of a tracking run with the given per-joint figures."""
    joints = {}
    for k in range(2):
        e = max_err[k]
        joints[f"joint{k + 1}"] = {
            "max_error_rad": e, "rms_error_rad": e / 4, "max_error_frames_rad": e * 0.9, "final_error_rad": e / 10,
            "max_error_counts": e / 4.545e-6, "max_estimation_error_rad": est[k], "recovery_time_s": recovery[k],
            "peak_torque_Nm": peak[k]}
    return {"joints": joints, "cond_Bl": 1.8e6, "wall_time_s": 0.5, "realtime_factor": 4.0}


def _row(lines, first_cell):
    (row,) = [line for line in lines if line.startswith(f"| {first_cell} |")]
    return [cell.strip() for cell in row.strip("|").split(" | ")]


def test_parameter_table_reads_the_values_used_from_the_configuration():
    config = load_config("mr_ff_observer", sets=["plant.k=[12000.0, 3000.0]", "sensors.motor_ppr=8196"])
    lines = rp.parameter_table(config)
    assert _row(lines, "kn1, kn2")[1:4] == ["10000, 3000 Nm/rad", "≠ 12000, 3000", "N m/rad"]
    assert _row(lines, "kn1, kn2")[5] == "set in this run's configuration"
    assert _row(lines, "Resm")[2] == "8196"               # as printed: not marked
    assert _row(lines, "Mr1")[2] == "2.21"                # from ArmParameters' geometry
    assert _row(lines, "sampling time T_s")[2] == "2 ms"
    from multirate_arm.systems.estimation.observer_design import table2_observer_poles

    poles = _row(lines, "poles of the observer")       # the default: a Kalman gain (DESIGN §6)
    assert poles[2].startswith("≠ Kalman gain") and poles[3] == "`observer.gain`"
    placed = _row(rp.parameter_table(load_config("mr_ff_observer", sets=['observer.gain="poles"'])),
                  "poles of the observer")
    assert placed[2] == "≠ " + ", ".join(f"{p:g}" for p in table2_observer_poles(10))
    assert "0.66, 0.67" in placed[4]


def test_parameter_table_explains_the_lqr_weights_with_computed_poles():
    from multirate_arm.diagrams.wiring.controllers import controller_model, lqr_weights
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, table2_lqr_weights

    config = load_config("mr_ff_observer")
    q = _row(rp.parameter_table(config), "LQR Q")
    model = controller_model(config).linear
    Q, R = lqr_weights(config, controller_model(config).params)
    slow = np.abs(design_lqr_servo(model, 0.002, Q, R).closed_loop_poles).max()
    slow2 = np.abs(design_lqr_servo(model, 0.002, *table2_lqr_weights(2)).closed_loop_poles).max()
    assert q[2].startswith("≠ diag(")
    assert f"\\|z\\| = {slow:.4f}" in q[4] and f"\\|z\\| = {slow2:.4f}" in q[4]
    # Table 2's weights (mapped) are not marked as a difference
    table2 = rp.parameter_table(load_config("mr_ff_observer", sets=['feedback.weights="table2"']))
    assert _row(table2, "LQR Q")[2] == "diag(10000 ×4, 1 ×4, 5e8, 5e7)"
    assert "one 1e4 lost" in _row(table2, "LQR Q")[4]
    assert _row(table2, "LQR R")[2] == "diag(100 ×2)"


def test_claims_are_computed_from_the_metrics():
    configs = {n: load_config("mr_ff_observer") for n in ("mr_ff_observer", "fb_observer")}
    metrics = {"mr_ff_observer": fake_metrics((1e-3, 2e-3), recovery=(0.25, None)),
               "fb_observer": fake_metrics((3e-3, 5e-3))}
    lines = rp.claims_table(metrics, configs)
    fig7 = _row(lines, "Fig. 6 vs Fig. 7")
    assert "×3 / 2.5" in fig7[2] and fig7[3] == "holds"
    fig10 = _row(lines, "Fig. 10")
    assert "0.25 s / never" in fig10[2] and fig10[3] == "does not hold within the run on joint(s) 2"
    worse = rp.claims_table({"mr_ff_observer": metrics["fb_observer"], "fb_observer": metrics["mr_ff_observer"]},
                            configs)
    assert _row(worse, "Fig. 6 vs Fig. 7")[3] == "does not hold"
    # the comparison claim from the sweep series at T_l = 8 ms
    series = {("full + feedback", "multirate"): [(0.008, 1e-3, 1e-3, "ok")],
              ("full + feedback", "zpetc"): [(0.008, 4e-3, 4e-3, "ok")],
              ("full + feedback", "multirate (no compensation)"): [(0.008, 5e-3, 5e-3, "ok")]}
    row = _row(rp.claims_table(metrics, configs, series), "Abstract, conclusion")
    assert "multirate 1.00e-03 rad, best single-rate 4.00e-03 rad (×4)" in row[2]
    assert row[3].startswith("holds; on the full plant the advantage comes from the model compensation")


def test_report_embeds_an_svg_diagram_and_links_a_dot_file():
    rows = [(Experiment("mr_ff_observer", "mr_ff_observer", "Fig. 6"), fake_metrics((1e-3, 2e-3)))]
    svg = rp.report_markdown(rows, "mr_ff_observer_diagram.svg", 1.0)
    assert "![the wired diagram of mr_ff_observer](mr_ff_observer_diagram.svg)" in svg
    assert "![the wired controller of mr_ff_observer](mr_ff_observer_controller.svg)" in svg   # no loggers
    dot = rp.report_markdown(rows, "mr_ff_observer_diagram.dot", 1.0, diagram_note="no renderer")
    assert "](mr_ff_observer_diagram.dot)" in dot
    assert "![" not in dot.split("## The flagship diagram")[1].split("## ")[0]   # a link, not an image
    assert sum(line.startswith("Note: no renderer") for line in dot.splitlines()) == 1


def test_report_has_the_overlay_claims_and_parameters_of_this_run():
    config = load_config("mr_ff_observer")
    rows = [(Experiment("mr_ff_observer", "mr_ff_observer", "Fig. 6"), fake_metrics((1.25e-3, 2e-3)))]
    text = rp.report_markdown(rows, "d.svg", 1.0, configs={"mr_ff_observer": config},
                              logs={"mr_ff_observer": {}}, overlay="error_overlay.png")
    assert "![error overlay](error_overlay.png)" in text
    assert "## The paper's claims beside what this run measured" in text
    assert "max \\|q_d − q\\| = 0.00125 / 0.002 rad" in text     # Fig. 6's row, from the metrics
    assert "| Resm | 8196 Pls/rev | ≠ 8192 |" in text


def test_report_names_the_libraries_and_the_blas_kernel_its_figures_come_from():
    """The closed-loop figures move in the third digit with the BLAS kernel numpy picks for the CPU
    (DESIGN §7.4): the report's first line names drake, numpy (with the OpenBLAS kernel) and
    scipy; OPENBLAS_CORETYPE forces a kernel and the report says which."""
    import subprocess
    import sys
    from importlib.metadata import version

    rows = [(Experiment("mr_ff_observer", "mr_ff_observer", "Fig. 6"), fake_metrics((1.25e-3, 2e-3)))]
    text = rp.report_markdown(rows, "d.svg", 1.0, configs={"mr_ff_observer": load_config("mr_ff_observer")})
    first = text.splitlines()[2]
    for name in ("drake", "numpy", "scipy"):
        assert f"{name} {version(name)}" in first
    if rp.blas_kernel() is None:
        pytest.skip("numpy here has no OpenBLAS to ask for its kernel")
    assert f"(OpenBLAS kernel {rp.blas_kernel()})" in first
    from test_blas_kernels import runnable_kernels

    if "Sandybridge" not in runnable_kernels():
        pytest.skip("this CPU cannot run the Sandybridge kernel (AVX) to force it")
    forced = subprocess.run([sys.executable, "-c", "from multirate_arm.diagrams.studies.reproduce import "
                             "blas_kernel; print(blas_kernel())"], capture_output=True, text=True, check=True,
                            env={**__import__("os").environ, "OPENBLAS_CORETYPE": "Sandybridge"}).stdout.strip()
    assert forced == "Sandybridge"


def test_progress_lines_estimate_the_rest_from_the_weights():
    """The rest is estimated once a tenth of the weight is done (the first step of 12 units is
    1/12); no step time is printed (steps in parallel: the gap between two lines is neither's)."""
    lines = []
    clock = iter([0.0, 1.0, 2.0, 4.0, 9.0]).__next__
    progress = Progress([1, 1, 2, 8], write=lines.append, clock=clock)
    progress.done("a")
    progress.done("b", " (detail)")
    progress.done("c")
    progress.done("d")
    assert lines == ["[1/4] a done; 1 s elapsed, the rest estimated after more steps",   # 1/12 done
                     "[2/4] b done (detail); 2 s elapsed, about 10 s left",              # 1 s per unit, 10 left
                     "[3/4] c done; 4 s elapsed, about 8 s left",
                     "[4/4] d done; 9 s elapsed, done"]
    assert len(rp.step_weights([load_config("ptc_linear")] * 10, 2.0, 2)) == 10 + 4 + 4 + 2


def _without_timing(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in ("wall_time_s", "realtime_factor", "controller_updates_per_s")}


def test_experiments_on_two_workers_write_what_one_process_writes(tmp_path):
    """reproduce's experiments run on 2 worker processes (each draws its own runs' figures): the
    same metrics, log.csv and figure files as in one process, in the experiments' order, one
    progress line per experiment, and each run's warning raised again with its experiment's name
    (experiment b, ptc_linear at T_s = 1 ms: cond B_l 1.5e7 > 1e7)."""
    experiments = [Experiment("a", "ptc_linear", "the nominal case"),
                   Experiment("b", "ptc_linear", "at 1 ms", ["timing.Ts=0.001"])]
    configs = [(e, rp.experiment_config(e)) for e in experiments]
    runs = {}
    for jobs in (1, 2):
        lines = []
        out = tmp_path / f"jobs{jobs}"
        out.mkdir()
        with pytest.warns(RuntimeWarning, match="cond") as caught:
            runs[jobs] = rp.run_experiments(configs, out, Progress([1, 1], write=lines.append), jobs)
        labels = [line.split(" done")[0].split() for line in lines]     # in the order the runs finish
        assert [c for c, _ in labels] == ["[1/2]", "[2/2]"] and sorted(n for _, n in labels) == ["a", "b"]
        if jobs == 2:
            assert any(str(w.message).startswith("b: lifted input matrix B_l has cond") for w in caught)
    assert [e.name for e, _ in runs[2]] == ["a", "b"]
    for (_, one), (_, two) in zip(runs[1], runs[2]):
        assert _without_timing(one) == _without_timing(two)
    for name in ("a", "b"):
        one, two = tmp_path / "jobs1" / name, tmp_path / "jobs2" / name
        assert sorted(p.name for p in one.iterdir()) == sorted(p.name for p in two.iterdir())
        assert (one / "log.csv").read_bytes() == (two / "log.csv").read_bytes()
        assert {"angles.png", "angles.svg", "error.png", "control.svg"} <= {p.name for p in two.iterdir()}


def test_a_diverged_experiment_on_a_worker_stops_reproduce_with_its_name(tmp_path):
    """A worker's divergence is raised here as SimulationDiverged (the command's exit status 3),
    named by its experiment, and the log up to the stop is kept (the bound 0.1 rad is crossed
    during the 1 rad move)."""
    from multirate_arm.diagrams.wiring.simulation import SimulationDiverged

    experiments = [Experiment("fine", "ptc_linear", "fine"),
                   Experiment("bounded", "ptc_linear", "too tight a bound", ["sim.max_abs_angle=0.1"])]
    configs = [(e, rp.experiment_config(e)) for e in experiments]
    with pytest.raises(SimulationDiverged, match=r"^bounded: simulation diverged at t = "):
        rp.run_experiments(configs, tmp_path, Progress([1, 1], write=None), 2)
    assert (tmp_path / "bounded" / "log.csv").is_file()


@pytest.mark.parametrize("argv,quiet", [(["reproduce"], False), (["reproduce", "--quiet"], True)])
def test_reproduce_quiet_silences_the_progress_lines(argv, quiet, monkeypatch, tmp_path, capsys):
    from multirate_arm.diagrams.cli import main

    seen = {}
    monkeypatch.setattr(rp, "reproduce", lambda out, progress: seen.update(out=out, progress=progress))
    assert main(argv + ["--out", str(tmp_path)]) == 0
    assert (seen["progress"] is None) == quiet
    if not quiet:
        seen["progress"]("[1/18] ptc_linear: 1.0 s")
        assert capsys.readouterr().err == "[1/18] ptc_linear: 1.0 s\n"   # stderr, one line


def test_settling_figures_from_a_log():
    """The settling figures are the stated windows of the log: the move before the step, the peak
    after it over |d|/k, max |e| at rest and std(u_fb) there (a synthetic log with known values)."""
    config = load_config("mr_ff_observer")
    t = np.arange(0, 2.0 + 1e-9, 0.002)
    e1 = np.where(t < 0.5, 2e-5, np.where(t < 1.4, 8e-4, 3e-6))
    e2 = np.where(t < 0.5, 1e-5, np.where(t < 1.4, 9e-4, -4e-6))
    ref = np.where(t > 0.1, 0.5, 0.0)
    cols = {"t": t, "q1_ref": ref, "q2_ref": ref, "q1": ref - e1, "q2": ref - e2,
            "ufb1": np.where(t >= 1.5, np.where(np.arange(t.size) % 2, 1.0, -1.0), 50.0), "ufb2": np.zeros_like(t)}
    metrics = {"joints": {"joint1": {"recovery_time_s": 0.2}, "joint2": {"recovery_time_s": None}},
               "closed_loop_spectral_radius_free": 0.98}
    f = rp.settling_figures(cols, config, metrics)
    np.testing.assert_allclose(f["move_max_error_rad"], [2e-5, 1e-5])
    np.testing.assert_allclose(f["peak_over_d_over_k"], [8e-4 / (5 / 1e4), 9e-4 / (2.5 / 3e3)])
    np.testing.assert_allclose(f["rest_max_error_rad"], [3e-6, 4e-6])
    np.testing.assert_allclose(f["rest_feedback_std_Nm"], [1.0, 0.0], atol=1e-3)
    assert f["recovery_time_s"] == [0.2, None] and f["closed_loop_spectral_radius_free"] == 0.98
    text = "\n".join(rp.settling_table({"mr_ff_observer": cols}, {"mr_ff_observer": config},
                                       {"mr_ff_observer": metrics}))
    assert "| mr_ff_observer | 2.00e-05 / 1.00e-05 | 1.60 / 1.08 | 3.00e-06 / 4.00e-06 |" in text
    assert "0.200 / none" in text


def test_json_files_are_strict_json():
    """NaN and ±inf have no JSON spelling: every JSON file the tool writes spells them null
    (`json_text`), through nested dicts and lists, and keeps finite numbers exactly."""
    import json

    import numpy as np

    from multirate_arm.diagrams.outputs.output import json_text

    data = {"a": float("nan"), "b": [1.5, float("inf"), {"c": -float("inf"), "d": np.float64("nan")}],
            "e": (0.1, 2), "f": None, "g": "NaN"}
    text = json_text(data)
    assert json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the JSON")) == \
        {"a": None, "b": [1.5, None, {"c": None, "d": None}], "e": [0.1, 2], "f": None, "g": "NaN"}


def test_log_csv_numbers_are_the_shortest_text_that_reads_back_exactly(tmp_path):
    """log.csv writes each float as Python's repr (t = 0.004, not %.17g's 0.0040000000000000001),
    which reads back to the same bits, NaN, ±inf and −0.0 included."""
    from multirate_arm.diagrams.outputs.output import read_csv_columns, write_csv

    columns = {"t": np.arange(4) * 0.004, "x": np.array([np.nan, -np.inf, -0.0, 2.0 / 3.0])}
    write_csv(tmp_path / "log.csv", columns)
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines == ["t,x", "0.0,nan", "0.004,-inf", "0.008,-0.0", "0.012,0.6666666666666666"]
    back = read_csv_columns(tmp_path / "log.csv")
    assert all(np.array_equal(back[k], columns[k], equal_nan=True) for k in columns)
    assert np.signbit(back["x"][2])


def test_time_figures_are_to_the_picosecond():
    """A recovery time is a difference of sample instants: 0.708 − 0.5 is 0.20799999999999996 in
    binary; metrics.json gives 0.208 (within 1e-12 s of it)."""
    from multirate_arm.diagrams.outputs.metrics import recovery_time, seconds

    assert seconds(0.708 - 0.5) == 0.208 and abs(seconds(0.708 - 0.5) - (0.708 - 0.5)) < 1e-12
    t = np.arange(0, 1.0, 0.002)
    e = np.where((t >= 0.5) & (t < 0.706), 1.0, 0.0)
    assert recovery_time(t, e, 0.5, 0.5) == 0.206


def test_fig9_verdict_tells_a_settled_torque_a_chatter_within_the_criterion_and_a_swing_apart():
    """The last 10 % of the run: a span below 5 % of the peak is settled; above it, a feedback
    torque whose std at rest meets the at-rest criterion (2 N m) settles in the mean (the
    flagship's joint 2: a quantization chatter of about 2 N m peak to peak against a 38 N m peak);
    beyond that criterion the torque still swings."""
    configs = {"mr_ff_observer": load_config("mr_ff_observer")}
    t = np.linspace(0.0, 2.0, 1001)
    tail = t >= 1.8

    def verdict(chatter, spread):
        metrics = fake_metrics((1e-3, 2e-3))
        for j, name in enumerate(("joint1", "joint2")):
            metrics["joints"][name].update(peak_torque_Nm=40.0, rest_feedback_torque_std_Nm=spread[j])
        logs = {"mr_ff_observer": {"t": t, "tau1": np.where(tail, 5.0, 0.0),
                                   "tau2": np.where(tail, 5.0 + chatter * np.sign(np.sin(300 * t)), 0.0)}}
        return _row(rp.claims_table({"mr_ff_observer": metrics}, configs, logs=logs), "Fig. 9")[3]

    assert verdict(0.5, (0.1, 0.3)) == "holds: settled (span below 5 % of the peak)"   # span 1 N m = 2.5 %
    chatter = verdict(1.1, (0.1, 0.6))                                                # span 2.2 N m = 5.5 %
    assert chatter.startswith("holds in the mean") and "5.5 % of its peak" in chatter
    assert verdict(1.1, (0.1, 2.5)).startswith("does not hold: the torque still swings")
