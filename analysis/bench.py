"""``smc-design bench``: each entry runs the toolkit and its baseline side by side, in one process.

Speed is only ever measured here, never asserted in a test: the machines are shared and noisy.
Every entry reports both sides and their ratio; a baseline that hits its time cap is reported as
``>= cap`` and the ratio as a lower bound.
"""

from __future__ import annotations

import platform
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from typing import Any

import sympy

import smc_design
from smc_design.derivation import surface_rates
from smc_design.models import unicycle

__all__ = ["BENCHMARKS", "format_table", "run_benchmarks"]

Progress = Callable[[str], None]


class _CapReachedError(Exception):
    pass


@contextmanager
def _time_cap(seconds: float):
    """Interrupt the block after ``seconds`` (SIGALRM; pure-Python work such as sympy stops)."""
    if not hasattr(signal, "SIGALRM"):  # pragma: no cover - Windows: no cap available
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise _CapReachedError

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _import_time() -> float:
    """Seconds to import smc_design in a fresh interpreter, net of the interpreter's start."""

    def run(code: str) -> float:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        return time.perf_counter() - start

    bare = statistics.median(run("pass") for _ in range(3))
    loaded = statistics.median(run("import smc_design") for _ in range(3))
    return max(loaded - bare, 0.0)


def naive_derivation(design: smc_design.Design) -> dict[str, sympy.Expr]:
    """The route DESIGN.md warns against: ``sympy.solve`` on sdot = R(s), then ``simplify``."""
    surfaces = [s.expr for s in design.surfaces]
    split = surface_rates(design.model, surfaces)
    targets = [s.reaching.rate(s.expr, design.smoothing) for s in design.surfaces]
    equations = [sympy.Eq(rate, target) for rate, target in zip(split.rates, targets)]
    solutions = sympy.solve(equations, list(design.model.inputs), dict=True)
    return {u.name: sympy.simplify(solutions[0][u]) for u in design.model.inputs}


def bench_derive(cap_s: float, progress: Progress) -> dict[str, Any]:
    """Derive the paper's BSMC: this toolkit against sympy.solve + simplify."""
    progress("derive: import time (fresh interpreters)")
    import_s = _import_time()
    unicycle.cache_clear()
    start = time.perf_counter()
    smc_design.load_design("paper_bsmc").derive()
    cold_s = time.perf_counter() - start
    runs = []
    for _ in range(7):
        start = time.perf_counter()
        law = smc_design.load_design("paper_bsmc").derive()
        runs.append(time.perf_counter() - start)
    ours_s = statistics.median(runs)

    progress(f"derive: baseline sympy.solve + simplify (capped at {cap_s:g} s)")
    design = smc_design.load_design("paper_bsmc")
    start = time.perf_counter()
    capped, agrees = False, None
    try:
        with _time_cap(cap_s):
            baseline = naive_derivation(design)
    except _CapReachedError:
        capped = True
    baseline_s = cap_s if capped else time.perf_counter() - start
    if not capped:
        point = {"x_e": 0.3, "y_e": -0.2, "theta_e": 0.4, "v_r": 2.0, "omega_r": 1.0}
        values = {sympy.Symbol(k, real=True): v for k, v in {**point, **design.parameters}.items()}
        ours = law.evaluate(point)
        agrees = all(
            abs(
                float(baseline[n].subs(values).subs({sympy.Symbol("v_r_dot", real=True): 0}))
                - ours[n]
            )
            <= 1e-9 * (1 + abs(ours[n]))
            for n in ours
        )
    return {
        "what": "derive the paper's exact BSMC law (paper_bsmc): load + derive + verify",
        "ours_s": ours_s,
        "ours_cold_s": cold_s,
        "ours_note": "median of 7 after the first; cold includes deriving eq. 5 once per process",
        "baseline": "sympy.solve(sdot = R(s)) then sympy.simplify",
        "baseline_s": baseline_s,
        "baseline_capped": capped,
        "baseline_agrees": agrees,
        "ratio": baseline_s / ours_s,
        "ratio_is_lower_bound": capped,
        "import_s": import_s,
        "target": "ours < 0.1 s, ratio >= 1000",
    }


BENCHMARKS: Mapping[str, Callable[[float, Progress], dict[str, Any]]] = {"derive": bench_derive}


def run_benchmarks(
    only: list[str] | None = None, cap_s: float = 60.0, progress: Progress = lambda _: None
) -> dict[str, Any]:
    """Run the benchmarks (all, or those named in ``only``).

    Returns
    -------
    dict
        ``{"machine": {...}, "<entry>": {... both sides and "ratio" ...}, ...}``.
    """
    from smc_design.errors import DesignError

    unknown = [name for name in only or [] if name not in BENCHMARKS]
    if unknown:
        raise DesignError(
            "--only", f"unknown benchmark {unknown[0]!r} (one of: {', '.join(BENCHMARKS)})"
        )
    if not cap_s > 0:
        raise DesignError("--cap", "must be > 0 seconds")
    results: dict[str, Any] = {"machine": _machine()}
    for name, bench in BENCHMARKS.items():
        if only and name not in only:
            continue
        results[name] = bench(cap_s, progress)
    return results


def _machine() -> dict[str, Any]:
    import os

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "sympy": sympy.__version__,
    }


def format_table(results: Mapping[str, Any]) -> str:
    """A plain-text table of a `run_benchmarks` result."""
    machine = results["machine"]
    lines = [
        f"machine: {machine['platform']}, {machine['cpus']} CPUs, Python {machine['python']}",
        "",
        f"{'entry':<10} {'ours':>12} {'baseline':>14} {'ratio':>12}  notes",
    ]
    for name, entry in results.items():
        if name == "machine":
            continue
        base = f"{'>= ' if entry['baseline_capped'] else ''}{entry['baseline_s']:.3g} s"
        ratio = f"{'>= ' if entry['ratio_is_lower_bound'] else ''}{entry['ratio']:.0f}x"
        note = f"import {entry['import_s']:.2f} s (excluded), cold {entry['ours_cold_s']:.3f} s"
        lines.append(f"{name:<10} {entry['ours_s'] * 1e3:>9.1f} ms {base:>14} {ratio:>12}  {note}")
    return "\n".join(lines)
