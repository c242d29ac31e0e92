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
