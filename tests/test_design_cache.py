"""The per-process design cache (systems/models/design_cache.py, DESIGN §7.4)."""

import warnings

import numpy as np
import pytest

from multirate_arm.systems.models import design_cache as dc


def _counting():
    calls = []

    @dc.memoize
    def design(A, weights, mode="x"):
        calls.append(1)
        if mode == "warn":
            warnings.warn("design warning", RuntimeWarning)
        return {"K": A @ np.asarray(weights, float)}["K"]

    return design, calls


def test_equal_inputs_hit_and_other_inputs_miss():
    design, calls = _counting()
    A = np.arange(4.0).reshape(2, 2)
    first = design(A, [1.0, 2.0])
    again = design(A.copy(), [1.0, 2.0])                               # equal values, new objects
    assert again is first and len(calls) == 1
    design(A + 1e-15, [1.0, 2.0])                                      # one bit off: a new design
    design(A, [1.0, 2.0], mode="y")                                    # another keyword value
    design(A.astype(np.float32), [1.0, 2.0])                           # another dtype
    assert len(calls) == 4


def test_cached_arrays_are_read_only_and_warnings_are_given_again():
    design, calls = _counting()
    A = np.eye(2)
    with pytest.warns(RuntimeWarning, match="design warning"):
        K = design(A, [1.0, 1.0], mode="warn")
    with pytest.raises(ValueError):
        K[0] = 5.0                                                      # shared: must not be changed
    with pytest.warns(RuntimeWarning, match="design warning"):          # the hit warns as the first call
        assert design(A, [1.0, 1.0], mode="warn") is K
    assert len(calls) == 1


def test_every_cached_design_function_says_in_its_docstring_that_its_arrays_are_read_only():
    """A caller who edits a returned matrix gets "assignment destination is read-only": each cached
    public function's help says so, and how to get an array to edit."""
    from multirate_arm.systems.models.discretization import discretize
    from multirate_arm.systems.estimation.observer_design import design_disturbance_observer, design_kalman_observer
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    for function in (discretize, design_lqr_servo, design_kalman_observer, design_disturbance_observer):
        assert function.__doc__.rstrip().endswith(dc.CACHED_NOTE), function.__name__
        assert function.__doc__.count(dc.CACHED_NOTE) == 1
    A_s, _ = discretize(np.array([[0.0, 1.0], [-4.0, -0.4]]), np.array([[0.0], [1.0]]), 0.01)
    with pytest.raises(ValueError, match="read-only"):
        A_s[0, 0] = 1.0
    edited = A_s.copy()
    edited[0, 0] = 1.0


def test_an_unkeyable_input_bypasses_and_the_switch_turns_it_off(monkeypatch):
    design, calls = _counting()
    A = np.eye(2)
    w = np.array([object(), object()], dtype=object)
    with pytest.raises(TypeError):
        design(A, w)                                                   # called (bypassed), then fails inside
    monkeypatch.setenv("MULTIRATE_ARM_DESIGN_CACHE", "0")
    design(A, [1.0, 2.0]); design(A, [1.0, 2.0])
    assert len(calls) == 3


def test_a_second_build_with_another_disturbance_reuses_the_designs_and_runs_the_same():
    """The sweep case: another disturbance value needs no new design (every design call hits),
    and a run from cached designs is bit-identical to one designed afresh."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
    from multirate_arm.diagrams.wiring.simulation import run

    sets = ["sim.t_final=1.2"]
    dc.clear()
    build_scenario(load_config("mr_ff_observer", None, sets))
    before = dc.statistics()
    cached = build_scenario(load_config("mr_ff_observer", None, [*sets, "disturbance.torque=[4.0, 2.0]"]))
    after = dc.statistics()
    assert after["misses"] == before["misses"] and after["hits"] > before["hits"]
    dc.clear()
    fresh = build_scenario(load_config("mr_ff_observer", None, [*sets, "disturbance.torque=[4.0, 2.0]"]))
    a, b = run(cached).columns, run(fresh).columns
    assert all(a[k].tobytes() == b[k].tobytes() for k in b)


def test_a_key_holds_a_digest_of_an_array_not_its_bytes():
    # Keys live as long as the cache: a key that copied its arrays kept 22 MB alive after one
    # 60 s flagship build. The digest still tells arrays apart by value, dtype and shape.
    import pickle

    big = np.linspace(0.0, 1.0, 100_000)
    key = dc._key(big)
    assert len(pickle.dumps(key)) < 200 < big.nbytes
    changed = big.copy()
    changed[-1] = np.nextafter(changed[-1], 2.0)
    assert dc._key(big.copy()) == key and dc._key(changed) != key
    assert dc._key(big.reshape(1000, 100)) != key and dc._key(big.astype(np.float32)) != key


def test_cached_results_are_kept_within_a_byte_budget(monkeypatch):
    # Long runs make large tables (about 85 MB of cached results for a 60 s flagship at 1 ms); the
    # cache keeps at most MAX_BYTES of arrays in all, the least recently used dropped first.
    dc.clear()
    monkeypatch.setattr(dc, "MAX_BYTES", 3 * 8000)
    calls = []

    @dc.memoize
    def table(seed):
        calls.append(seed)
        return np.full(1000, float(seed))                   # 8,000 bytes each

    for seed in range(5):
        table(seed)
    assert dc.held_bytes() == 3 * 8000 and calls == [0, 1, 2, 3, 4]
    table(2)                                                 # kept, and now the most recent
    table(0)                                                 # dropped: made again
    assert calls == [0, 1, 2, 3, 4, 0] and dc.held_bytes() <= dc.MAX_BYTES
    table(2)
    assert calls[-1] == 0                                    # still kept: it was used last but one
    monkeypatch.setattr(dc, "MAX_BYTES", 4000)
    assert table(99)[0] == 99.0 and table(99)[0] == 99.0 and calls[-2:] == [99, 99]   # larger than the budget: not kept
    dc.clear()
    assert dc.held_bytes() == 0
