"""The bench compares like with like: the naive baseline solves the same equations as we do.

No timing is asserted here (speed lives in `smc-design bench`); only that the entries report both
sides and that a capped baseline is reported as a lower bound.
"""

from __future__ import annotations

import pytest
import sympy

import smc_design
from analysis.bench import format_table, naive_derivation, run_benchmarks

pytestmark = pytest.mark.slow

SMALL = {
    "name": "small",
    "model": {"builtin": "unicycle"},
    "surfaces": [
        {"expr": "theta_e", "reaching": {"law": "constant", "k": 2}},
        {"expr": "x_e + y_e", "reaching": {"law": "exponential", "k": 1, "q": 2}},
    ],
}


def test_naive_baseline_agrees_with_the_derived_law():
    design = smc_design.load_design(SMALL)
    naive = naive_derivation(design)
    point = {"x_e": 0.3, "y_e": -0.7, "theta_e": 0.4, "v_r": 2.0, "omega_r": 1.0}
    ours = design.derive().evaluate(point)
    values = {sympy.Symbol(k, real=True): v for k, v in point.items()}
    for name, expr in naive.items():
        assert float(expr.xreplace(values)) == pytest.approx(ours[name], rel=1e-12)


def test_capped_baseline_is_a_lower_bound():
    results = run_benchmarks(only=["derive"], cap_s=0.2)
    entry = results["derive"]
    assert entry["baseline_capped"] is True and entry["ratio_is_lower_bound"] is True
    assert entry["baseline_s"] == 0.2
    assert entry["ratio"] == entry["baseline_s"] / entry["ours_s"]
    assert ">=" in format_table(results)


def test_a_cap_reached_inside_a_c_extension_is_the_cap():
    """The alarm can go off while CasADi's DM.__array__ runs for python-control: CPython then
    raises a SystemError from the cap's exception, which ended the bench in an internal error
    (seen once in three whole-suite runs)."""
    from analysis import bench

    def extension_call():
        try:
            raise bench._CapReachedError
        except bench._CapReachedError as cap:
            raise SystemError(
                "<function DM.__array__> returned a result with an exception set"
            ) from cap

    with pytest.raises(bench._CapReachedError), bench._time_cap(60):
        extension_call()
    with pytest.raises(SystemError), bench._time_cap(60):  # another SystemError is not the cap's
        raise SystemError("a C extension's own")


def test_every_entry_runs_at_a_tiny_size(monkeypatch, capsys):
    """`smc-design bench` runs every entry, c_step included, through the CLI: an entry whose
    harness stops compiling or whose result lost a key fails here, not in a user's hands."""
    import json

    from analysis import bench
    from codegen import bench as c_bench
    from smc_design.cli import main

    tiny = {"BATCH_RUNS": 8, "STARTUP_REPEATS": 1, "ROBUST_SAMPLES": 16, "ROBUST_TUNE_SAMPLES": 1}
    for name, value in tiny.items():
        monkeypatch.setattr(bench, name, value)
    monkeypatch.setattr(bench, "TUNE_BUDGET_S", 0.5)
    monkeypatch.setattr(bench, "ROBUST_TUNE_DURATION", 1.0)
    monkeypatch.setattr(c_bench, "CALLS", 1000)
    assert main(["bench", "--cap", "1", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert set(results) == {"machine", "c_step", *bench.BENCHMARKS}
    for name, entry in results.items():
        if name != "machine":
            assert {"ours_s", "baseline_s", "ratio"} <= set(entry), name
    assert results["robust_cluster"]["identical"] is True
    assert results["robust_cluster"]["chunks"] >= 1
    assert results["robust_tune"]["runs"] > 0
    for heavy in ("robust", "simulate_batch", "robust_tune"):
        entry = results[heavy]
        assert entry["floor_ratio"] == pytest.approx(entry["ours_s"] / entry["floor_s"])
        assert entry["libm_floor_ratio"] == pytest.approx(entry["ours_s"] / entry["libm_floor_s"])
        # RK4 with the law at each of its four stages: paper_nsmc's four powers each time
        assert entry["libm_calls_per_step"]["pow"] == 16, heavy
        assert entry["libm_calls_per_step"]["tanh"] == 8, heavy
    calls = results["c_step"]["calls_per_step"]
    assert calls["law"]["tanh"] == 2  # paper_nsmc's two sigmoid terms
    assert calls["casadi"]["pow"] == calls["law"]["pow"] == 4
    assert "pow" not in calls["native"]  # the printer's shared log and exp instead
    c_step = results["c_step"]
    assert set(c_step["libm_ns_per_step"]) == {"native", "casadi"}
    native_libm_s = c_step["libm_ns_per_step"]["native"] * 1e-9
    assert c_step["libm_share"] == pytest.approx(native_libm_s / c_step["baseline_s"])
    assert main(["bench", "--cap", "1", "--only", "derive"]) == 0
    assert "derive" in capsys.readouterr().out
