"""Model-mismatch Monte Carlo (issue 8): seeded draws, one row per draw, clean bad input."""

import csv

import numpy as np
import pytest

from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.montecarlo import DRAWN, draw_model_errors

SHORT = ["sim.t_final=0.4", "trajectory.duration=[0.2, 0.2]", "trajectory.t_start=[0.05, 0.05]"]


def test_draws_are_seeded_and_within_the_spread():
    config = load_config("mr_ff_observer")
    a = draw_model_errors(config, 5, 0.2, seed=3)
    b = draw_model_errors(config, 5, 0.2, seed=3)
    c = draw_model_errors(config, 5, 0.2, seed=4)
    assert a == b and a != c
    for factors, sets in a:
        assert set(factors) == set(DRAWN)
        f = np.concatenate([factors[n] for n in DRAWN])
        assert np.all((f >= 0.8) & (f <= 1.2))
        assert all(s.startswith("model.") for s in sets)
    # Each set line makes a valid configuration whose model differs from the plant.
    cfgd = load_config("mr_ff_observer", None, a[0][1])
    assert cfgd["model"]["k"] != cfgd["plant"]["k"]


def test_montecarlo_command_writes_one_row_per_draw(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["montecarlo", "mr_ff_observer", "--runs", "3", "--spread", "0.1", "--jobs", "1", "--out", str(out)]
    for s in SHORT:
        args += ["--set", s]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "montecarlo.csv")))
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    assert {"k_factor1", "DrC_factor2", "stable", "joint1.max_error_rad"} <= set(rows[0])
    assert (out / "summary.json").exists()


@pytest.mark.parametrize("args,needle", [
    (["--runs", "0"], "--runs 0: must be a whole number >= 1"),
    (["--spread", "1.5"], "--spread 1.5: must be a fraction in (0, 0.9)"),
    (["--jobs", "0"], "--jobs 0: must be a whole number >= 1"),
])
def test_bad_input(args, needle, tmp_path, capsys):
    assert main(["montecarlo", "mr_ff_observer", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()
