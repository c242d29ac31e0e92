"""``smc-design bench`` entry ``c_step``: nanoseconds per ``_step`` call of the generated C.

Three builds of the same law, same flags (gcc -O2), one harness: this toolkit's native printer,
the CasADi backend, and a plain ``sympy.cse`` + ``sympy.ccode`` print of the law (no checks).
Each build is a shared library with the same timing loop, all loaded in one process and run in
turn, repetition after repetition, so that a change of the machine's load meets every build.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import sympy

import smc_design
from smc_design.core import ToolchainError, run_tool
from smc_design.studies import (
    LIBM_FUNCTIONS,
    LibmFloor,
    link_flags,
    recorder_source,
    replay,
)

from .package import _vectors, c_member, generate, literal
from .precision import PRECISIONS, REFERENCE
from .targets import cortex_m4, tools_available

__all__ = ["bench_c_step"]

CALLS = 1_000_000
REPEATS = 7
_HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <time.h>
#include "%(name)s.h"
#include "%(name)s_bench_inputs.h"

int plain_step(const %(name)s_params *p, const %(name)s_real *x, const %(name)s_real *r,
               %(name)s_real *u);

volatile %(name)s_real bench_sink;

/* One repetition: ns per call over `calls` calls cycling the inputs. */
double bench_once(long calls) {
    %(name)s_params p;
    %(name)s_real u[%(n_u)d], sink = 0;
    long k;
    struct timespec t0, t1;
    %(name)s_default_params(&p);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < calls; ++k) {
        const %(name)s_real *row = inputs[k %% %(rows)d];
        STEP(&p, row, row + %(n_x)d, u);
        sink += u[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    bench_sink = sink;
    return ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec))
           / (double)calls;
}
"""


def _plain_source(law: smc_design.ControlLaw) -> str:
    """The same law printed the naive way, sympy.cse + sympy.ccode, into the same signature."""
    name = law.name
    model = law.model
    signals = [*model.states, *model.references, *model.reference_rates]
    nx = len(model.states)
    as_c = {s: sympy.Symbol(f"x[{i}]" if i < nx else f"r[{i - nx}]") for i, s in enumerate(signals)}
    as_c.update(
        {
            sym: sympy.Symbol(f"p->{c_member(sym.name, 'parameters')}")
            for sym in law.parameter_symbols
        }
    )
    outputs = [e.xreplace(as_c) for e in law.inputs.values()]
    replacements, reduced = sympy.cse(outputs)
    lines = [
        f'#include <math.h>\n#include "{name}.h"',
        f"int plain_step(const {name}_params *p, const {name}_real *x,"
        f" const {name}_real *r, {name}_real *u);",
        f"int plain_step(const {name}_params *p, const {name}_real *x,"
        f" const {name}_real *r, {name}_real *u) {{",
    ]
    lines += [f"    const double {sym} = {sympy.ccode(expr)};" for sym, expr in replacements]
    lines += [f"    u[{i}] = {sympy.ccode(expr)};" for i, expr in enumerate(reduced)]
    lines += ["    return 0;", "}"]
    return "\n".join(lines) + "\n"


def _library(
    folder: Path, sources: list[str], step: str, context: dict[str, Any], counted: bool = False
) -> Path:
    """A shared library of one build with its timing loop (`_HARNESS`) around ``step``;
    ``counted``: its libm calls counted and recorded too (`smc_design.studies.libm_floor`)."""
    (folder / f"harness_{step}.c").write_text(_HARNESS % context)
    library = folder / f"bench_{step}{'_counted' if counted else ''}.so"
    extra: list[str] = []
    if counted:
        (folder / "recorder.c").write_text(recorder_source())
        extra = [str(folder / "recorder.c"), *link_flags()]
    built = run_tool(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-fPIC",
            "-shared",
            f"-DSTEP={step}",
            "-o",
            str(library),
            str(folder / f"harness_{step}.c"),
            *sources,
            *extra,
            "-lm",
        ]
    )
    if built.returncode != 0:
        raise ToolchainError("the c_step benchmark does not compile", built.stderr)
    return library


def _interleaved(
    libraries: dict[str, Path], recorded: dict[str, tuple[ctypes.CDLL, int]]
) -> tuple[dict[str, float], dict[str, LibmFloor]]:
    """Best ns per call of each build, the builds' repetitions interleaved in one process
    (one after the other they meet different loads on a shared machine: the ratio then
    measures the load, not the code), and with them the replay of each ``recorded`` build's
    libm calls (`_recorded`: the library and its steps), the best of its passes per function.
    Each library is loaded on its own (RTLD_LOCAL), so the builds' equal symbol names do not
    meet."""
    loaded = {}
    for key, path in libraries.items():
        function = ctypes.CDLL(str(path)).bench_once
        function.restype, function.argtypes = ctypes.c_double, [ctypes.c_long]
        loaded[key] = function
    best = dict.fromkeys(loaded, math.inf)
    floors: dict[str, LibmFloor] = {}
    for _ in range(REPEATS):
        for key, function in loaded.items():
            best[key] = min(best[key], function(CALLS))
        for key, (library, steps) in recorded.items():
            once = replay(library, steps, repeats=1)
            if key in floors:
                kept = floors[key].seconds
                once = replace(once, seconds={f: min(s, kept[f]) for f, s in once.seconds.items()})
            floors[key] = once
    return best, floors


LIBM_PASSES = 40
"""Passes through the inputs whose libm calls are recorded for the replay."""


def _recorded(library: Path, rows: int) -> tuple[ctypes.CDLL, int]:
    """A ``counted`` `_library` loaded, with the libm calls of `LIBM_PASSES` passes through
    its ``rows`` inputs recorded (what runs, after the compiler's own merging such as sin
    and cos into sincos), and the steps that made them."""
    loaded = ctypes.CDLL(str(library))
    loaded.bench_once.restype, loaded.bench_once.argtypes = ctypes.c_double, [ctypes.c_long]
    loaded.smc_libm_record(1)
    loaded.bench_once(rows * LIBM_PASSES)
    loaded.smc_libm_record(0)
    return loaded, rows * LIBM_PASSES


def law_counts(law: smc_design.ControlLaw) -> dict[str, float]:
    """The same count in the law's own expressions (shared subexpressions once, as
    ``sympy.cse`` finds them): a power with a non-integer exponent counts as pow, except
    square roots."""
    replacements, reduced = sympy.cse(list(law.inputs.values()))
    nodes = [*reduced, *(expr for _, expr in replacements)]
    out = dict.fromkeys(LIBM_FUNCTIONS, 0.0)
    for expr in nodes:
        for node in sympy.preorder_traversal(expr):
            if isinstance(node, sympy.Pow) and not node.exp.is_Integer:
                out["sqrt" if node.exp == sympy.Rational(1, 2) else "pow"] += 1
            elif isinstance(node, sympy.Function) and node.func.__name__ in out:
                out[node.func.__name__] += 1
    return {name: count for name, count in out.items() if count}


def bench_c_step(cap_s: float, progress: Callable[[str], None]) -> dict[str, Any]:
    """ns per step of paper_nsmc: native, CasADi backend, plain sympy.ccode; double and float."""
    if shutil.which("gcc") is None:
        return {
            "what": "ns per _step call",
            "ours_s": None,
            "baseline_s": None,
            "baseline_capped": False,
            "ratio": None,
            "ratio_is_lower_bound": False,
            "ours_note": "gcc not found",
        }
    law = smc_design.load_design("paper_nsmc").derive()
    rows = _vectors(law, 256, seed=3)
    libraries: dict[str, Path] = {}
    counts: dict[str, dict[str, float]] = {"law": law_counts(law)}
    recorded: dict[str, tuple[ctypes.CDLL, int]] = {}
    with tempfile.TemporaryDirectory() as name:
        for real in PRECISIONS:
            for backend in ("native", "casadi"):
                progress(f"c_step: build {backend} {real}")
                key = f"{backend}_{real}"
                folder = Path(name) / key
                folder.mkdir()
                package = generate(law, real, backend, vectors=rows)
                for file_name, text in package.files.items():
                    (folder / file_name).write_text(text)
                precision = PRECISIONS[real]
                body = ",\n".join(
                    "{" + ", ".join(literal(float(v), precision) for v in row) + "}" for row in rows
                )
                (folder / f"{law.name}_bench_inputs.h").write_text(
                    f"static const {law.name}_real inputs[{len(rows)}][{rows.shape[1]}] = "
                    f"{{\n{body}\n}};\n"
                )
                context = {"name": law.name, "n_u": 2, "n_x": 3, "rows": len(rows)}
                sources = [str(folder / f"{law.name}.c")]
                libraries[key] = _library(folder, sources, f"{law.name}_step", context)
                if real == "double":
                    counted = _library(folder, sources, f"{law.name}_step", context, True)
                    recorded[backend] = _recorded(counted, len(rows))
                if backend == "native" and PRECISIONS[real] is REFERENCE:
                    progress("c_step: build plain sympy.ccode + cse, double")
                    (folder / "plain.c").write_text(_plain_source(law))
                    libraries["sympy_ccode_double"] = _library(
                        folder, [str(folder / "plain.c"), *sources], "plain_step", context
                    )
        progress(
            f"c_step: {len(libraries)} builds and the double builds' libm calls alone,"
            f" interleaved, best of {REPEATS} x {CALLS}"
        )
        try:
            results, floors = _interleaved(libraries, recorded)
        finally:
            for library, _ in recorded.values():
                library.smc_libm_forget()
    counts.update({backend: floor.calls_per_step for backend, floor in floors.items()})
    libm_ns = {backend: floor.step_s * 1e9 for backend, floor in floors.items()}
    size: dict[str, Any] = {}
    if not tools_available():
        progress("c_step: Cortex-M4F code size (float, native and casadi)")
        for backend in ("native", "casadi"):
            report = cortex_m4(generate(law, "float", backend), law)
            size[backend] = {
                "text_bytes": report["text_bytes"],
                "double_routines": report["double_routines"],
            }
    ours, casadi_ns = results["native_double"], results["casadi_double"]
    share = {real: results[f"native_{real}"] / results[f"casadi_{real}"] for real in PRECISIONS}
    return {
        "what": "ns per paper_nsmc _step call (gcc -O2, 256 random inputs cycled, one harness,"
        f" the builds' repetitions interleaved in one process, best of {REPEATS} x {CALLS})",
        "ours_s": ours * 1e-9,
        "ours_note": f"native double {ours:.1f} ns ({share['double']:.2f}x CasADi's; its libm"
        f" calls alone {libm_ns['native']:.1f} ns, {libm_ns['native'] / casadi_ns:.2f}x), float"
        f" {results['native_float']:.1f} ns ({share['float']:.2f}x CasADi's)",
        "baseline": "CasADi backend (Function.generate behind the same ABI)",
        "baseline_s": casadi_ns * 1e-9,
        "baseline_capped": False,
        "ratio": casadi_ns / ours,
        "ratio_is_lower_bound": False,
        "ns_per_step": results,
        "cortex_m4_float": size,
        "calls_per_step": counts,
        "libm_ns_per_step": libm_ns,
        # the native double step's libm calls alone, against CasADi's whole step: no code
        # that makes these calls can take a smaller share
        "libm_share": libm_ns["native"] / casadi_ns,
        "time_share": share,
        "target": "native <= 0.5x CasADi's time (double and float)",
    }
