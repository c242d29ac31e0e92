"""``smc-design bench``: each entry runs the toolkit and its baseline side by side, in one process.

Speed is only ever measured here, never asserted in a test: the machines are shared and noisy.
Every entry reports both sides and their ratio; a baseline that hits its time cap is reported as
``>= cap`` and the ratio as a lower bound.
"""

from __future__ import annotations

import functools
import importlib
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
from smc_design.core import ToolchainError
from smc_design.models import unicycle
from smc_design.simulation import PORTABLE_FLAGS
from smc_design.studies import LibmFloor, step_libm_floor
from smc_design.synthesis import surface_rates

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
    except SystemError as exc:
        # the alarm went off in a C extension's call (CasADi's DM.__array__ in the
        # python-control baseline): CPython reports its exception as that call's SystemError
        if _caused_by_cap(exc):
            raise _CapReachedError from None
        raise
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _caused_by_cap(exc: BaseException | None) -> bool:
    """Whether ``exc`` or an exception it was raised from is the cap's."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, _CapReachedError):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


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
    """The route docs/architecture.md avoids: ``sympy.solve`` on sdot = R(s), then ``simplify``."""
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


def _times(action: Callable[[], Any], repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return times


def _median_time(action: Callable[[], Any], repeats: int) -> float:
    return statistics.median(_times(action, repeats))


def bench_simulate(cap_s: float, progress: Progress) -> dict[str, Any]:
    """paper_nsmc, 10 s at 1 ms: smc_design.simulate against python-control's
    input_output_response of the same closed loop (RK45, max_step = dt)."""
    import control as ct
    import numpy as np

    from smc_design.simulation import ClosedLoop
    from smc_design.synthesis import unicycle_plant_iosystem

    progress("simulate: smc_design.simulate(paper_nsmc), 10 s at 1 ms")
    design = smc_design.load_design("paper_nsmc")
    law = design.derive()
    ours = smc_design.simulate(design)
    ours_s = _median_time(lambda: smc_design.simulate(design), 5)
    loop = ClosedLoop(law, design.scenario)
    rollout_s = _median_time(lambda: loop.run(), 5)

    progress(f"simulate: python-control input_output_response (capped at {cap_s:g} s)")
    closed = ct.interconnect(
        [unicycle_plant_iosystem(), law.to_iosystem()],
        inplist=["v_r", "omega_r", "v_r_dot", "omega_r_dot"],
        outlist=["x_e", "y_e", "theta_e"],
    )
    t = ours.t
    signals = np.vstack([2 * np.ones_like(t), np.ones_like(t), 0 * t, 0 * t])
    start = time.perf_counter()
    capped, difference = False, None
    try:
        with _time_cap(cap_s):
            response = ct.input_output_response(
                closed,
                t,
                signals,
                X0=[1, 1, -1, 2, 1, 2],
                solve_ivp_method="RK45",
                solve_ivp_kwargs={"max_step": design.scenario.dt},
            )
    except _CapReachedError:
        capped = True
    baseline_s = cap_s if capped else time.perf_counter() - start
    if not capped:
        difference = float(np.abs(response.outputs.T - ours.states).max())
    return {
        "what": "closed-loop simulation of paper_nsmc, 10 s at dt = 1 ms (10,001 samples)",
        "ours_s": ours_s,
        "ours_note": (
            "simulate() of the same design repeated (the compiled rollout reused), median of 5;"
            f" the rollout alone {rollout_s * 1e3:.1f} ms; target repeat <= 20 ms"
        ),
        "repeat_s": ours_s,
        "ours_rollout_s": rollout_s,
        "baseline": "python-control input_output_response, RK45 with max_step = dt",
        "baseline_s": baseline_s,
        "baseline_capped": capped,
        "max_state_difference": difference,
        "ratio": baseline_s / ours_s,
        "ratio_is_lower_bound": capped,
        "target": "ratio >= 300, repeat_s <= 0.020",
    }


_C_LOOP = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "step_metrics.h"

int main(void) {
    long runs, samples, nza, nw, npar, r, k, i;
    double dt;
    if (scanf("%ld %ld %ld %ld %ld %lf", &runs, &samples, &nza, &nw, &npar, &dt) != 6) return 2;
    double *start = malloc(sizeof(double) * (size_t)(runs * nza));
    double *par = malloc(sizeof(double) * (size_t)(runs * npar));
    for (i = 0; i < runs * nza; ++i) if (scanf("%lf", &start[i]) != 1) return 2;
    for (i = 0; i < runs * npar; ++i) if (scanf("%lf", &par[i]) != 1) return 2;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    step_metrics_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = malloc(sizeof(casadi_real *) * (size_t)sz_arg);
    casadi_real **res = malloc(sizeof(casadi_real *) * (size_t)sz_res);
    casadi_int *iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
    casadi_real *w = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
    double *a = malloc(sizeof(double) * (size_t)nza), *b = malloc(sizeof(double) * (size_t)nza);
    double *noise = calloc((size_t)nw, sizeof(double));
    double one = 1.0, t, *swap;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (r = 0; r < runs; ++r) {
        for (i = 0; i < nza; ++i) a[i] = start[r * nza + i];
        for (k = 0; k < samples; ++k) {
            t = (double)k * dt;
            arg[0] = a; arg[1] = &t; arg[2] = noise; arg[3] = &one; arg[4] = &par[r * npar];
            res[0] = b;
            step_metrics(arg, res, iw, w, 0);
            swap = a; a = b; b = swap;
        }
        printf("%.17g\n", a[ITAE]);
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    fprintf(stderr, "%.9f\n",
            (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec));
    return 0;
}
"""


def _c_loop(loop: Any, starts: Any, parameters: Any) -> tuple[float, list[float]]:
    """The same step (RK4 + metrics) generated to C by CasADi, looped in plain C, one core."""
    import shutil
    import tempfile
    from pathlib import Path

    import casadi

    compiler = shutil.which("gcc")
    if compiler is None:
        raise ToolchainError("gcc not found")
    step = loop.step_with_metrics()
    with tempfile.TemporaryDirectory() as folder:
        where = Path(folder)
        generator = casadi.CodeGenerator("step_metrics.c", {"with_header": True})
        generator.add(step)
        generator.generate(f"{folder}/")
        itae = loop.metric_layout.index("itae")
        (where / "main.c").write_text(_C_LOOP.replace("ITAE", str(itae)))
        subprocess.run(
            [
                compiler,
                *PORTABLE_FLAGS,  # the same code generation as ours: a fair ratio
                "-o",
                str(where / "loop"),
                str(where / "main.c"),
                str(where / "step_metrics.c"),
                "-lm",
            ],
            check=True,
        )
        runs, nza = starts.shape
        header = f"{runs} {loop.scenario.steps + 1} {nza} {len(loop.law.state_names)} "
        header += f"{parameters.shape[1]} {loop.scenario.dt!r}\n"
        body = "\n".join(" ".join(repr(float(v)) for v in row) for row in (*starts, *parameters))
        done = subprocess.run(
            [str(where / "loop")], input=header + body, capture_output=True, text=True, check=True
        )
    return float(done.stderr.strip()), [float(v) for v in done.stdout.split()]


FLOOR_RUNS = 4


def compiled_step_s(design: smc_design.Design, runs: int | None = None) -> float:
    """Seconds of one compiled loop step (RK4, the law at each stage, the metrics), measured
    on one core: the design's scenario run ``runs`` times in the native driver, best of 3."""
    import numpy as np

    from smc_design.simulation import NativeBatch

    runs = runs or FLOOR_RUNS
    loop = _compiled_loop(design)
    samples = loop.scenario.steps + 1
    native = NativeBatch(loop.step_with_metrics(), samples, loop.scenario.dt)
    starts = np.tile(loop.metric_start(design.scenario), (runs, 1))
    parameters = np.tile(loop.law.parameter_vector(), (runs, 1))
    flags = loop.update_flags()
    best = min(_times(lambda: native.run(starts, parameters, flags, threads=1), 3))
    return best / (runs * samples)


FLOOR_SAMPLES = 24


def study_step_s(design: smc_design.Design, samples: int | None = None) -> float:
    """Seconds of one closed-loop step of the design's robustness study as it runs (each
    sample's plant, noise drawn and added, the metrics), measured on one core: ``samples``
    samples through the study's own runner with one thread, best of 3."""
    samples = samples or FLOOR_SAMPLES
    runner = _study_runner(design)
    runner.run(0, range(2))  # compiled before the clock
    best = min(_times(lambda: runner.run(0, range(samples)), 3))
    return best / (samples * (runner.scenario.steps + 1))


def study_libm_floor(design: smc_design.Design) -> LibmFloor:
    """The libm floor of one step of the design's robustness study
    (`smc_design.studies.libm_floor`): its nominal sample's run, with the scenario's noise,
    through the study's own step."""
    loop = _study_runner(design).batch(None).loop
    return _loop_libm_floor(loop, loop.step_with_probe())


def compiled_libm_floor(design: smc_design.Design) -> LibmFloor:
    """The libm floor of one step of the design's nominal compiled loop (`compiled_step_s`'s
    step)."""
    loop = _compiled_loop(design)
    return _loop_libm_floor(loop, loop.step_with_metrics())


@functools.lru_cache(maxsize=4)
def _study_runner(design: smc_design.Design) -> Any:
    """The study's runner on one thread, built once per design: its step is timed and its
    libm calls recorded from the same compiled loop."""
    from smc_design.studies import SampleRunner

    return SampleRunner(design, threads=1)


@functools.lru_cache(maxsize=4)
def _compiled_loop(design: smc_design.Design) -> Any:
    """The design's nominal compiled loop, built once per design (`compiled_step_s` and
    `compiled_libm_floor`)."""
    from smc_design.simulation import ClosedLoop

    return ClosedLoop(design.derive(), design.scenario, compiled=True)


def _loop_libm_floor(loop: Any, step: Any) -> LibmFloor:
    scenario = loop.scenario
    noise = loop.noise().T if loop.noise_levels() else None
    start = loop.metric_start(scenario)
    return step_libm_floor(
        step, start, loop.parameter_vector(), loop.update_flags(), scenario.dt, noise
    )


def floor_fields(
    steps: float, step_s: float, cores: int, ours_s: float, libm: LibmFloor | None = None
) -> dict[str, Any]:
    """The compute floor of ``steps`` loop steps at ``step_s`` each on ``cores``, and how far
    ``ours_s`` is above it; with ``libm``, also the floor of the libm calls alone (the same
    steps at ``libm.step_s``).

    Examples
    --------
    >>> floor_fields(1e8, 5e-7, 2, 30.0)["floor_ratio"]
    1.2
    >>> libm = LibmFloor(1, {"pow": 16}, {"pow": 3e-7})
    >>> floor_fields(1e8, 5e-7, 2, 30.0, libm)["libm_floor_s"]
    15.0
    """
    floor_s = steps * step_s / cores
    fields = {
        "floor_s": floor_s,
        "floor_ratio": ours_s / floor_s,
        "floor_note": f"{steps:.3g} steps x {step_s * 1e9:.0f} ns (one compiled step, measured"
        f" on one core) / {cores} cores = {floor_s:.3g} s; ours {ours_s / floor_s:.2f}x the floor",
    }
    if libm is not None:
        libm_s = steps * libm.step_s / cores
        fields.update(
            {
                "libm_floor_s": libm_s,
                "libm_floor_ratio": ours_s / libm_s,
                "libm_step_ns": libm.step_s * 1e9,
                "libm_calls_per_step": libm.calls_per_step,
            }
        )
        fields["floor_note"] += (
            f"; the step's libm calls alone ({libm.summary()}, replayed with their own"
            f" arguments) {libm.step_s * 1e9:.0f} ns: {libm_s:.3g} s, ours"
            f" {ours_s / libm_s:.2f}x that"
        )
    return fields


def _cores() -> int:
    import os

    return os.cpu_count() or 1


BATCH_RUNS = 1000


def bench_simulate_batch(cap_s: float, progress: Progress) -> dict[str, Any]:
    """1000 paper_nsmc runs of 10 s (random gains and initial poses): compiled batch against a
    plain C loop over the same generated step."""
    import numpy as np

    from smc_design import simulate_batch
    from smc_design.simulation import ClosedLoop

    runs = BATCH_RUNS
    design = smc_design.load_design("paper_nsmc")
    law = design.derive()
    rng = np.random.default_rng(7)
    p = np.tile(law.parameter_vector(), (runs, 1))
    names = list(law.parameters)
    for name in ("alpha11", "alpha12", "alpha21", "alpha22"):
        p[:, names.index(name)] = rng.uniform(12, 18, runs)
    base = design.document["scenario"]
    scenarios = [
        smc_design.parse_scenario(
            {
                **base,
                # near the paper pose: RK4 at 1 ms is unstable for the paper gains when |s2(0)|
                # is large (d/ds of 15 |s|^(13/5) exceeds 2.8/dt)
                "robot_pose": [float(v) for v in rng.uniform([0.8, 0.8, -1.2], [1.2, 1.2, -0.8])],
            },
            law.model,
        )
        for _ in range(runs)
    ]
    progress(f"simulate_batch: {runs} runs of 10 s, compiled, 2 threads")
    batch = simulate_batch(design, scenarios, p, compiled=True)
    progress("simulate_batch: the same step in a plain C loop (one core)")
    loop = ClosedLoop(law, design.scenario, compiled=False)
    starts = np.array([loop.metric_start(sc) for sc in scenarios])
    try:
        c_s, c_itae = _c_loop(loop, starts, p)
        agree = float(np.nanmax(np.abs(np.array(c_itae) - batch.metrics["itae"])))
    except (RuntimeError, subprocess.CalledProcessError) as exc:
        c_s, agree = None, None
        progress(f"simulate_batch: C loop unavailable ({exc})")
    return {
        "what": f"{runs} closed-loop runs of paper_nsmc, 10 s at 1 ms each (random gains, poses)",
        "ours_s": batch.wall_s,
        "ours_note": "simulate_batch: generated step in a native C driver, 2 threads,"
        " compilation included",
        "baseline": "plain C loop over the same CasADi-generated step, gcc -O2, one core",
        "baseline_s": c_s,
        "baseline_capped": False,
        "itae_difference": agree,
        "diverged": int(batch.diverged.sum()),
        "ratio": None if c_s is None else c_s / batch.wall_s,
        "ratio_is_lower_bound": False,
        "target": "ours <= 10 s",
        **floor_fields(
            runs * (design.scenario.steps + 1),
            compiled_step_s(design),
            _cores(),
            batch.wall_s,
            compiled_libm_floor(design),
        ),
    }


TUNE_BUDGET_S = 20.0


def tune_entry(design: str) -> Callable[[float, Progress], dict[str, Any]]:
    """The ``tune`` benchmark of one design: differential evolution on the batch simulator
    against IPOPT on the symbolic rollout, at equal wall time, on the design's own
    ``[tuning]`` (for the paper designs: the issue's limits, with and without D1, D2)."""

    def bench_tune(cap_s: float, progress: Progress) -> dict[str, Any]:
        from smc_design.studies import tune

        budget = min(TUNE_BUDGET_S, cap_s)
        progress(f"tune {design}: differential evolution, {budget:g} s")
        evolution = tune(design, method="differential_evolution", budget=budget, seed=0)
        progress(f"tune {design}: IPOPT, {budget:g} s")
        gradient = tune(design, method="ipopt", budget=budget, seed=0)
        return {
            "what": f"tune {design} ([tuning] of the design), {budget:g} s each, same objective",
            "ours_s": evolution.wall_s,
            "ours_note": (
                f"differential evolution: objective {evolution.objective_before:.4g} ->"
                f" {evolution.objective_after:.4g} in {evolution.evaluations} runs;"
                f" IPOPT: -> {gradient.objective_after:.4g} in {gradient.wall_s:.1f} s"
            ),
            "baseline": "IPOPT on the symbolic rollout (L-BFGS, ranked restarts)",
            "baseline_s": gradient.wall_s,
            "baseline_capped": False,
            "objective_paper_gains": evolution.objective_before,
            "objective_differential_evolution": evolution.objective_after,
            "objective_ipopt": gradient.objective_after,
            "convergence_time_after": {
                "differential_evolution": [m["convergence_time"] for m in evolution.metrics_after],
                "ipopt": [m["convergence_time"] for m in gradient.metrics_after],
                "paper_gains": [m["convergence_time"] for m in evolution.metrics_before],
            },
            "ratio": gradient.objective_after / evolution.objective_after,
            "ratio_is_lower_bound": False,
            "target": "objective <= 0.5x the paper gains', convergence <= 0.7x",
        }

    return bench_tune


STARTUP_REPEATS = 5


def bench_startup(cap_s: float, progress: Progress) -> dict[str, Any]:
    """`smc-design simulate paper_nsmc --json` end to end in a fresh process, against a fresh
    interpreter that only imports sympy, casadi and numpy (the floor of any tool built on them)."""

    def run(arguments: list[str]) -> float:
        start = time.perf_counter()
        subprocess.run(arguments, check=True, capture_output=True)
        return time.perf_counter() - start

    command = [sys.executable, "-m", "smc_design", "simulate", "paper_nsmc", "--json"]
    imports = [sys.executable, "-c", "import sympy, casadi, numpy"]
    repeats = STARTUP_REPEATS
    progress(f"startup: smc-design simulate paper_nsmc --json, {repeats} fresh processes")
    run(command)  # the first run warms the file cache, not counted
    ours = statistics.median(run(command) for _ in range(repeats))
    progress(f"startup: python -c 'import sympy, casadi, numpy', {repeats} fresh processes")
    baseline = statistics.median(run(imports) for _ in range(repeats))
    return {
        "what": "CLI start-up: simulate paper_nsmc --json end to end, fresh process",
        "ours_s": ours,
        "ours_note": f"{ours / baseline:.2f}x the bare imports; target <= 1.5x",
        "baseline": "python -c 'import sympy, casadi, numpy'",
        "baseline_s": baseline,
        "baseline_capped": False,
        "ratio": baseline / ours,
        "ratio_is_lower_bound": False,
        "target": "ours <= 1.5 x baseline (ratio >= 0.67)",
    }


ROBUST_SAMPLES = 10_000


def bench_robust(cap_s: float, progress: Progress) -> dict[str, Any]:
    """`robustness` of paper_nsmc (10,000 samples of 10 s at 1 ms) on this machine, against
    what a user scripts without it: `simulate_batch` over the same initial poses and noise
    (the plant's speed gains cannot vary there, so the baseline does less work)."""
    from smc_design import simulate_batch
    from smc_design.studies import robustness

    progress(f"robust: {ROBUST_SAMPLES} samples of paper_nsmc, this machine")
    ours = robustness("paper_nsmc", samples=ROBUST_SAMPLES, seed=0)
    design = smc_design.load_design("paper_nsmc")
    names = ours.names
    poses = ours.values[:, [names.index(f"initial.{n}") for n in ("x", "y", "theta")]]
    noise = {
        n.split(".", 1)[1]: float(ours.values[0, k])
        for k, n in enumerate(names)
        if n.startswith("noise.")
    }
    progress("robust: the same samples scripted with simulate_batch (nominal plant)")
    start = time.perf_counter()
    scenarios = [
        design.scenario.replace(
            robot_pose=tuple(float(v) for v in pose), noise=noise, noise_seed=int(seed)
        )
        for pose, seed in zip(poses, ours.noise_seeds)
    ]
    batch = simulate_batch(design, scenarios, compiled=True)
    baseline_s = time.perf_counter() - start
    estimate, low, high = ours.probability()
    return {
        "what": f"{ROBUST_SAMPLES} samples of paper_nsmc's [uncertainty], 10 s at 1 ms each",
        "ours_s": ours.wall_s,
        "ours_note": f"P(converged by {ours.horizon:g} s) = {estimate:.4f}"
        f" [{low:.4f}, {high:.4f}], {ours.failures} failures; target <= 15 s",
        "baseline": "simulate_batch scripted over the same poses and noise (nominal plant)",
        "baseline_s": baseline_s,
        "baseline_capped": False,
        "baseline_diverged": int(batch.diverged.sum()),
        "ratio": baseline_s / ours.wall_s,
        "ratio_is_lower_bound": False,
        "target": "ours <= 15 s",
        "samples_per_s": ROBUST_SAMPLES / ours.wall_s,
        "p_converged": [estimate, low, high],
        # the study's own step: noise drawn and added, and each sample's plant, cost it
        # about a fifth more than the nominal loop's (nominal_step_ns)
        **floor_fields(
            ROBUST_SAMPLES * (design.scenario.steps + 1),
            study_step_s(design),
            _cores(),
            ours.wall_s,
            study_libm_floor(design),
        ),
        "nominal_step_ns": compiled_step_s(design) * 1e9,
    }


ROBUST_TUNE_SAMPLES = 16
ROBUST_TUNE_DURATION: float | None = None  # s; None: the design's 10 s (a test shortens it)


def robust_tuning_design() -> smc_design.Design:
    """paper_nsmc tuned robustly as the README's robust tuning example: its ``[tuning]`` with
    ``convergence_time = 1`` in the weights and ``robust = {samples = 16, risk = "cvar90"}``."""
    document = dict(smc_design.load_design("paper_nsmc").document)
    tuning = dict(document["tuning"])
    tuning["weights"] = {**tuning["weights"], "convergence_time": 1.0}
    tuning["robust"] = {"samples": ROBUST_TUNE_SAMPLES, "risk": "cvar90"}
    if ROBUST_TUNE_DURATION is not None:
        document["scenario"] = {**document["scenario"], "duration": ROBUST_TUNE_DURATION}
        horizon = min(document["uncertainty"]["horizon"], ROBUST_TUNE_DURATION)
        document["uncertainty"] = {**document["uncertainty"], "horizon": horizon}
    return smc_design.load_design({**document, "tuning": tuning})


def bench_robust_tune(cap_s: float, progress: Progress) -> dict[str, Any]:
    """Robust tuning's objective: the second generation of `tune` (differential evolution,
    seed 0) of `robust_tuning_design`, timed from the end of the first to the end of the
    second (the search's own work: no compilation, no report), against a robustness study of
    as many samples."""
    from smc_design.studies import robustness, tune

    design = robust_tuning_design()
    marks: list[tuple[float, int]] = []

    def mark(_: float, __: float, runs: int) -> None:
        marks.append((time.perf_counter(), runs))

    progress(f"robust_tune: paper_nsmc, {ROBUST_TUNE_SAMPLES} samples per candidate, 2 generations")
    result = tune(design, generations=2, seed=0, progress=mark)
    (t1, runs1), (t2, runs2) = marks[0], marks[-1]
    runs, ours_s = runs2 - runs1, t2 - t1
    progress(f"robust_tune: a robustness study of {runs} samples")
    study = robustness(design, samples=runs, seed=0)
    steps = runs * (design.scenario.steps + 1)
    return {
        "what": f"robust tuning of paper_nsmc ({ROBUST_TUNE_SAMPLES} samples per candidate and"
        f" scenario, cvar90): one generation of differential evolution, {runs} runs of"
        f" {design.scenario.duration:g} s",
        "ours_s": ours_s,
        "ours_note": f"generation 2 of tune --generations 2 ({result.evaluations} runs,"
        f" {result.wall_s:.1f} s in all)",
        "baseline": f"robustness study of {runs} samples (the same number of runs)",
        "baseline_s": study.wall_s,
        "baseline_capped": False,
        "ratio": study.wall_s / ours_s,
        "ratio_is_lower_bound": False,
        "runs": runs,
        **floor_fields(steps, study_step_s(design), _cores(), ours_s, study_libm_floor(design)),
    }


def bench_robust_cluster(cap_s: float, progress: Progress) -> dict[str, Any]:
    """The same study on a two-worker Dask LocalCluster (started before the clock) against
    this machine, side by side; the per-sample results must be identical."""
    import numpy as np

    from smc_design.studies import robustness

    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return {
            "what": "robust on a two-worker LocalCluster",
            "ours_s": 0.0,
            "ours_note": "skipped: pip install 'smc-design[cluster]'",
            "baseline": "this machine",
            "baseline_s": None,
            "baseline_capped": False,
            "ratio": None,
            "ratio_is_lower_bound": False,
            "target": "ours <= 1.15 x local",
        }
    progress(f"robust_cluster: {ROBUST_SAMPLES} samples, this machine")
    local = robustness("paper_nsmc", samples=ROBUST_SAMPLES, seed=0)
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        host="127.0.0.1",  # nothing of the bench's cluster listens beyond this machine
    ) as cluster:
        # the workers import the toolkit before the clock, as this process has: a study then
        # costs them what it costs here (its loading and compilation are on the clock)
        with Client(cluster) as client:
            client.run(importlib.import_module, "smc_design.studies.robustness")
        progress(f"robust_cluster: {ROBUST_SAMPLES} samples, two-worker LocalCluster")
        chunks: list[int] = []
        remote = robustness(
            "paper_nsmc",
            samples=ROBUST_SAMPLES,
            seed=0,
            scheduler=cluster.scheduler_address,
            progress=lambda done, asked: chunks.append(done),
        )
    same = all(
        np.array_equal(local.metrics[n], remote.metrics[n], equal_nan=True) for n in local.metrics
    )
    timings = remote.chunk_seconds if remote.chunk_seconds is not None else np.zeros((1, 2))
    workers = 2
    busy_s = float(timings.sum())
    return {
        "what": f"{ROBUST_SAMPLES} samples of paper_nsmc on a two-worker Dask LocalCluster"
        " (started, the toolkit imported on its workers, before the clock)",
        "ours_s": remote.wall_s,
        "ours_note": f"{remote.wall_s / local.wall_s:.2f}x local (compilation on each worker"
        f" included); per-sample results identical: {same}; target <= 1.15x",
        "baseline": "the same study on this machine (native driver, 2 threads)",
        "baseline_s": local.wall_s,
        "baseline_capped": False,
        "ratio": local.wall_s / remote.wall_s,
        "ratio_is_lower_bound": False,
        "identical": same,
        "target": "ours <= 1.15 x baseline (ratio >= 0.87)",
        "chunks": len(chunks),
        "chunk_compute_s": float(np.median(timings[:, 1])),
        "worker_setup_s": float(timings[:, 0].sum()) / workers,
        # what a chunk costs beyond its work on the worker (scheduling, transfer, a worker
        # idle at the end): the workers' time not spent in a task, over the chunks, so a
        # user can size chunks for a real cluster
        "overhead_per_chunk_s": max(workers * remote.wall_s - busy_s, 0.0) / max(len(chunks), 1),
    }


BENCHMARKS: Mapping[str, Callable[[float, Progress], dict[str, Any]]] = {
    "derive": bench_derive,
    "simulate": bench_simulate,
    "startup": bench_startup,
    "simulate_batch": bench_simulate_batch,
    "tune": tune_entry("paper_nsmc"),
    "tune_bsmc": tune_entry("paper_bsmc"),
    "tune_bsmc_wrapped": tune_entry("paper_bsmc_wrapped"),
    "robust": bench_robust,
    "robust_tune": bench_robust_tune,
    "robust_cluster": bench_robust_cluster,
}


def run_benchmarks(
    only: list[str] | None = None,
    cap_s: float = 60.0,
    progress: Progress = lambda _: None,
    extra: Mapping[str, Callable[[float, Progress], dict[str, Any]]] | None = None,
) -> dict[str, Any]:
    """Run the benchmarks (all, or those named in ``only``).

    Returns
    -------
    dict
        ``{"machine": {...}, "<entry>": {... both sides and "ratio" ...}, ...}``.
    """
    from smc_design.core import DesignError

    entries = {**BENCHMARKS, **(extra or {})}
    unknown = [name for name in only or [] if name not in entries]
    if unknown:
        raise DesignError(
            "only", f"unknown benchmark {unknown[0]!r} (one of: {', '.join(entries)})"
        )
    if not cap_s > 0:
        raise DesignError("cap_s", "must be > 0 seconds")
    results: dict[str, Any] = {"machine": _machine()}
    for name, bench in entries.items():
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
        f"{'entry':<15} {'ours':>10} {'baseline':>14} {'ratio':>12}  notes",
    ]
    for name, entry in results.items():
        if name == "machine":
            continue
        if entry["baseline_s"] is None:
            base = ratio = "n/a"
        else:
            base = f"{'>= ' if entry['baseline_capped'] else ''}{entry['baseline_s']:.3g} s"
            ratio = f"{'>= ' if entry['ratio_is_lower_bound'] else ''}{entry['ratio']:.3g}x"
        note = entry.get("ours_note", "")
        if "libm_floor_s" in entry:
            note = f"libm floor {entry['libm_floor_s']:.3g} s; {note}"
        if "floor_ratio" in entry:
            note = f"{entry['floor_ratio']:.2f}x its floor; {note}"
        if "import_s" in entry:
            note = f"import {entry['import_s']:.2f} s (excluded), cold {entry['ours_cold_s']:.3f} s"
        ours = (
            f"{entry['ours_s'] * 1e3:.1f} ms" if entry["ours_s"] < 1 else f"{entry['ours_s']:.2f} s"
        )
        lines.append(f"{name:<15} {ours:>10} {base:>14} {ratio:>12}  {note}")
    return "\n".join(lines)
