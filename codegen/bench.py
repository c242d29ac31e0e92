"""``smc-design bench`` entry ``c_step``: nanoseconds per ``_step`` call of the generated C.

Three builds of the same law, same flags (gcc -O2), one harness: this toolkit's native printer,
the CasADi backend, and a plain ``sympy.cse`` + ``sympy.ccode`` print of the law (no checks).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import sympy

import smc_design
from smc_design.core import ToolchainError, run_tool

from .package import _vectors, c_member, generate, literal
from .precision import PRECISIONS, REFERENCE
from .targets import cortex_m4, tools_available

__all__ = ["bench_c_step"]

CALLS = 1_000_000
_HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "%(name)s.h"
#include "%(name)s_bench_inputs.h"

int plain_step(const %(name)s_params *p, const %(name)s_real *x, const %(name)s_real *r,
               %(name)s_real *u);

int main(void) {
    %(name)s_params p;
    %(name)s_real u[%(n_u)d], sink = 0;
    long k;
    int repeat;
    double best = 1e300;
    struct timespec t0, t1;
    %(name)s_default_params(&p);
    for (repeat = 0; repeat < 7; ++repeat) {  /* best of 7: the least disturbed run */
        double ns;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < %(calls)d; ++k) {
            const %(name)s_real *row = inputs[k %% %(rows)d];
            STEP(&p, row, row + %(n_x)d, u);
            sink += u[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec))
             / %(calls)d.0;
        if (ns < best) best = ns;
    }
    printf("%%.6f %%g\n", best, (double)sink);
    return 0;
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


def _time(folder: Path, name: str, sources: list[str], step: str, context: dict[str, Any]) -> float:
    (folder / "harness.c").write_text(_HARNESS % context)
    program = folder / f"bench_{step}"
    built = run_tool(
        [
            "gcc",
            "-std=c99",
            "-O2",
            f"-DSTEP={step}",
            "-o",
            str(program),
            str(folder / "harness.c"),
            *sources,
            "-lm",
        ]
    )
    if built.returncode != 0:
        raise ToolchainError("the c_step benchmark does not compile", built.stderr)
    ran = run_tool([str(program)], tool="program")
    if ran.returncode != 0:
        raise ToolchainError(f"the c_step benchmark failed (exit {ran.returncode})", ran.stderr)
    return float(ran.stdout.split()[0])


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
    results: dict[str, float] = {}
    for real in PRECISIONS:
        for backend in ("native", "casadi"):
            progress(f"c_step: {backend} {real}")
            package = generate(law, real, backend, vectors=rows)
            with tempfile.TemporaryDirectory() as name:
                folder = Path(name)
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
                context = {"name": law.name, "n_u": 2, "n_x": 3, "rows": len(rows), "calls": CALLS}
                results[f"{backend}_{real}"] = _time(
                    folder, law.name, [str(folder / f"{law.name}.c")], f"{law.name}_step", context
                )
                if backend == "native" and PRECISIONS[real] is REFERENCE:
                    progress("c_step: plain sympy.ccode + cse, double")
                    (folder / "plain.c").write_text(_plain_source(law))
                    results["sympy_ccode_double"] = _time(
                        folder,
                        law.name,
                        [str(folder / "plain.c"), str(folder / f"{law.name}.c")],
                        "plain_step",
                        context,
                    )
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
    return {
        "what": "ns per paper_nsmc _step call (gcc -O2, 256 random inputs cycled, one harness,"
        " best of 7 repetitions of 1e6 calls)",
        "ours_s": ours * 1e-9,
        "ours_note": f"native double {ours:.1f} ns, float {results['native_float']:.1f} ns",
        "baseline": "CasADi backend (Function.generate behind the same ABI)",
        "baseline_s": casadi_ns * 1e-9,
        "baseline_capped": False,
        "ratio": casadi_ns / ours,
        "ratio_is_lower_bound": False,
        "ns_per_step": results,
        "cortex_m4_float": size,
        "target": "native <= 0.75x CasADi's time",
    }
