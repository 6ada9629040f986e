"""Robustness (issue 8): determinism, and malformed input always ends in a clean error."""

import json
import string

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import defaults

TIMING_FIELDS = {"wall_time_s", "realtime_factor"}


def test_same_configuration_gives_identical_results(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        assert main(["simulate", "mr_ff_observer", "--out", str(out), "--set", "sim.t_final=1.2",
                     "--set", "faults.noise_t=0.2", "--set", "faults.seed=5"]) == 0
        outs.append(out)
    assert (outs[0] / "log.csv").read_bytes() == (outs[1] / "log.csv").read_bytes()
    m0, m1 = (json.loads((o / "metrics.json").read_text()) for o in outs)
    # Everything but the wall-clock figures is identical.
    assert {k: v for k, v in m0.items() if k not in TIMING_FIELDS} == \
        {k: v for k, v in m1.items() if k not in TIMING_FIELDS}
    assert (outs[0] / "config.toml").read_bytes() == (outs[1] / "config.toml").read_bytes()


def test_diverging_run_exits_3_and_keeps_its_log(tmp_path, capsys):
    out = tmp_path / "div"
    code = main(["simulate", "passivity_observer", "--out", str(out), "--set", 'feedback.passivity_rates="link"',
                 "--set", "feedback.Lambda=[40.0, 40.0]",
                 "--set", "feedback.KD=[600.0, 150.0]", "--set", "feedback.KI=[6000.0, 1500.0]"])
    err = capsys.readouterr().err
    lines = err.splitlines()
    # one line for the error; before it at most the design's one-line warning (these gains fail the
    # stability certificates, which is why the run diverges) and the observer's fault flag, which
    # rose before the stop with no fault configured (one line each)
    assert code == 3 and "simulation diverged at t = " in lines[-1], err
    assert all(line.startswith(("multirate-arm: warning: the feedback design is not certified",
                                "multirate-arm: warning: the fault flag rose at t = ")) for line in lines[:-1])
    assert len(lines) <= 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["incomplete"] is True and "diverged" in metrics["error"]
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) > 10 and rows[0].startswith("t,phi1")


_KEYS = sorted(f"{table}.{key}" for table, keys in defaults().items() for key in keys) + \
    ["plant.nope", "nope.k", "plant", "plant.k.x", ".k", "model.k", "model.q_star"]
_VALUES = st.one_of(
    st.integers(-10, 10).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["true", "false", '"lqr"', '"link"', "[]", "[1.0]", "[0.5, 0.5]", "[1e4, 3e3]",
                     "[[1.0, 2.0], [3.0, 4.0]]", "0", "-1", "1e-9", "1e9", "1e-7", "nan", "inf", '"', "[", "{}", "x y"]),
    st.text(alphabet=string.printable, max_size=12))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sets=st.lists(st.tuples(st.sampled_from(_KEYS), _VALUES), min_size=1, max_size=3),
       scenario=st.sampled_from(["mr_ff_observer", "ptc_linear", "open_loop", "passivity_observer",
                                 "scheduled_observer", "zpetc_observer", "sr_ff_observer", "mr_ff_link_encoder"]))
@example(sets=[("plant.Mr1", "419999999999.0")], scenario="mr_ff_observer")   # found: M(q*) printed on two lines
@example(sets=[("plant.n", "2.325558381449861e-129")], scenario="mr_ff_observer")   # found: zero encoder ticks, 0/0
@example(sets=[("plant.l1", "1.3407807929942597e+154")], scenario="mr_ff_observer")   # found: l1² overflowed
@example(sets=[("plant.DmC", "4.7454256127202106e+39")], scenario="mr_ff_observer")   # found: a NaN ZOH, SVD traceback
@example(sets=[("timing.min_dwell", "49392124.0")], scenario="scheduled_observer")   # found: a 92 GiB frame array
def test_random_overrides_end_in_a_build_or_a_one_line_error(sets, scenario, tmp_path, capsys):
    args = ["diagram", scenario, "--out", str(tmp_path / "d.dot")]
    for key, value in sets:
        args += ["--set", f"{key}={value}"]
    code = main(args)   # any exception other than a clean error fails the test
    err = capsys.readouterr().err
    assert code in (0, 2), (code, err)
    if code == 2:   # one line for the error, after at most the design's one-line warnings
        lines = err.splitlines()
        assert lines[-1].startswith("multirate-arm: error: "), err
        assert all(line.startswith("multirate-arm: warning: ") for line in lines[:-1]), err
        assert "Traceback" not in err


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_malformed_config_files_are_clean_errors(text, tmp_path, capsys):
    path = tmp_path / "user.toml"
    path.write_text(text)
    code = main(["config", "mr_ff_observer", "--config", str(path)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    if code == 2:
        assert err.count("\n") == 1 and err.startswith("multirate-arm: error: "), err
