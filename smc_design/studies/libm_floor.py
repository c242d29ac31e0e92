"""The libm floor of compiled code: what its calls of libm functions alone cost.

A generated step (a controller's ``_step``, a study's closed-loop RK4 step) spends most of its
time in libm: pow, tanh, sin and cos of each stage. Its calls are wrapped at link time
(``-Wl,--wrap=pow`` ...): each call is counted and its arguments recorded. Replaying the
recorded calls in a tight loop, one function at a time and each call independent of the one
before, is the fastest these calls can be made on this machine. Code that must give the same
bits makes the same calls, so no such code can be faster than the replay: `LibmFloor` says
how much of a step that is.

The C text here is fixed (no name or number of a design reaches it).
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from ..core.errors import ToolchainError
from ..core.tools import run as run_tool
from ..simulation import PORTABLE_FLAGS

__all__ = [
    "LIBM_FUNCTIONS",
    "LibmFloor",
    "link_flags",
    "recorder_source",
    "replay",
    "step_libm_floor",
]

LIBM_FUNCTIONS: Mapping[str, str] = {
    "pow": "binary",
    "atan2": "binary",
    "fmod": "binary",
    "hypot": "binary",
    "exp": "unary",
    "expm1": "unary",
    "log": "unary",
    "log1p": "unary",
    "tanh": "unary",
    "sinh": "unary",
    "cosh": "unary",
    "sin": "unary",
    "cos": "unary",
    "tan": "unary",
    "asin": "unary",
    "acos": "unary",
    "atan": "unary",
    "sqrt": "unary",
    "floor": "unary",
    "sincos": "sincos",
}
"""The double libm functions that are wrapped, by their calling form: ``binary`` f(a, b),
``unary`` f(a), ``sincos`` void sincos(a, *s, *c). A function the compiler inlines (sqrt
without errno) is never called, and so never counted."""

REPLAY_REPEATS = 5
"""Passes over the recorded calls; the fastest is kept."""

_RECORDER_HEAD = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdlib.h>
#include <time.h>

/* Every call of a wrapped function: counted, and with recording on, its arguments kept. */
struct smc_libm_calls { long n, cap; double *a, *b; };
static struct smc_libm_calls smc_libm_kept[%(count)d];
long smc_libm_counts[%(count)d];
static int smc_libm_recording;
static int smc_libm_failed;

void smc_libm_record(int on) { smc_libm_recording = on; }
int smc_libm_failed_memory(void) { return smc_libm_failed; }

static void smc_libm_keep(int k, double a, double b) {
    struct smc_libm_calls *c = &smc_libm_kept[k];
    ++smc_libm_counts[k];
    if (!smc_libm_recording || smc_libm_failed) return;
    if (c->n == c->cap) {
        long cap = c->cap ? 2 * c->cap : 4096;
        double *a2 = realloc(c->a, sizeof(double) * (size_t)cap);
        double *b2 = a2 ? realloc(c->b, sizeof(double) * (size_t)cap) : 0;
        if (a2) c->a = a2;
        if (!b2) { smc_libm_failed = 1; return; }
        c->b = b2;
        c->cap = cap;
    }
    c->a[c->n] = a;
    c->b[c->n] = b;
    ++c->n;
}

long smc_libm_kept_calls(int k) { return smc_libm_kept[k].n; }

void smc_libm_forget(void) {
    int k;
    for (k = 0; k < %(count)d; ++k) {
        free(smc_libm_kept[k].a);
        free(smc_libm_kept[k].b);
        smc_libm_kept[k].a = smc_libm_kept[k].b = 0;
        smc_libm_kept[k].n = smc_libm_kept[k].cap = 0;
        smc_libm_counts[k] = 0;
    }
    smc_libm_failed = 0;
}

static double smc_libm_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

volatile double smc_libm_sink;
"""

_WRAPPER = {
    "binary": "double __real_%(f)s(double, double);\n"
    "double __wrap_%(f)s(double a, double b) {"
    " smc_libm_keep(%(k)d, a, b); return __real_%(f)s(a, b); }\n",
    "unary": "double __real_%(f)s(double);\n"
    "double __wrap_%(f)s(double a) { smc_libm_keep(%(k)d, a, 0); return __real_%(f)s(a); }\n",
    "sincos": "void __real_sincos(double, double *, double *);\n"
    "void __wrap_sincos(double a, double *s, double *c) {"
    " smc_libm_keep(%(k)d, a, 0); __real_sincos(a, s, c); }\n",
}

_CALL = {
    "binary": "sum += __real_%(f)s(c->a[i], c->b[i]);",
    "unary": "sum += __real_%(f)s(c->a[i]);",
    "sincos": "{ double s, co; __real_sincos(c->a[i], &s, &co); sum += s + co; }",
}

_REPLAY = r"""
/* Seconds of the fastest of `repeats` passes over function k's recorded calls, each call
   independent of the one before (their sum only feeds a sink). */
double smc_libm_replay(int k, int repeats) {
    const struct smc_libm_calls *c = &smc_libm_kept[k];
    double best = -1.0;
    int r;
    for (r = 0; r < repeats; ++r) {
        double sum = 0.0, t0 = smc_libm_now(), dt;
        long i;
        switch (k) {
%(cases)s
        default: break;
        }
        dt = smc_libm_now() - t0;
        smc_libm_sink = sum;
        if (best < 0.0 || dt < best) best = dt;
    }
    return best;
}
"""


def recorder_source() -> str:
    """The C of the wrappers (one per `LIBM_FUNCTIONS` entry, ``__wrap_pow`` ...) and of the
    replay: link it with `link_flags`. Its entry points are ``smc_libm_record(on)``,
    ``smc_libm_counts[k]``, ``smc_libm_kept_calls(k)``, ``smc_libm_replay(k, repeats)``,
    ``smc_libm_failed_memory()`` and ``smc_libm_forget()``, k the function's position.

    Examples
    --------
    >>> "__wrap_pow" in recorder_source() and "smc_libm_replay" in recorder_source()
    True
    """
    parts = [_RECORDER_HEAD % {"count": len(LIBM_FUNCTIONS)}]
    cases = []
    for k, (name, form) in enumerate(LIBM_FUNCTIONS.items()):
        parts.append(_WRAPPER[form] % {"f": name, "k": k})
        call = _CALL[form] % {"f": name}
        cases.append(f"        case {k}: for (i = 0; i < c->n; ++i) {call} break;")
    parts.append(_REPLAY % {"cases": "\n".join(cases)})
    return "".join(parts)


def link_flags() -> list[str]:
    """The linker options that route each `LIBM_FUNCTIONS` call through its wrapper.

    Examples
    --------
    >>> link_flags()[0]
    '-Wl,--wrap=pow'
    """
    return [f"-Wl,--wrap={name}" for name in LIBM_FUNCTIONS]


@dataclass(frozen=True)
class LibmFloor:
    """The libm calls of some number of steps and what they cost alone.

    Attributes
    ----------
    steps
        The steps whose calls were recorded.
    calls
        Calls per function over those steps (only functions called).
    seconds
        Per function, the fastest replay of all its recorded calls, s.

    Examples
    --------
    >>> floor = LibmFloor(2, {"pow": 8}, {"pow": 1e-7})
    >>> floor.calls_per_step, round(floor.step_s * 1e9, 6)
    ({'pow': 4.0}, 50.0)
    """

    steps: int
    calls: Mapping[str, int]
    seconds: Mapping[str, float] = field(default_factory=dict)

    @property
    def calls_per_step(self) -> dict[str, float]:
        """Calls of each function per step."""
        return {name: count / self.steps for name, count in self.calls.items()}

    @property
    def step_s(self) -> float:
        """Seconds of one step's libm calls, replayed alone: no code that makes these calls
        runs a step faster on this machine."""
        return sum(self.seconds.values()) / self.steps

    def summary(self) -> str:
        """The calls per step in words, most first.

        Examples
        --------
        >>> LibmFloor(2, {"tanh": 4, "pow": 8}).summary()
        '4 pow, 2 tanh'
        """
        rows = sorted(self.calls_per_step.items(), key=lambda item: -item[1])
        return ", ".join(f"{count:g} {name}" for name, count in rows)


def replay(library: ctypes.CDLL, steps: int, repeats: int = REPLAY_REPEATS) -> LibmFloor:
    """The `LibmFloor` of what a library linked with `recorder_source` recorded over
    ``steps`` steps (recording was on while they ran)."""
    library.smc_libm_replay.restype = ctypes.c_double
    library.smc_libm_replay.argtypes = [ctypes.c_int, ctypes.c_int]
    library.smc_libm_kept_calls.restype = ctypes.c_long
    library.smc_libm_kept_calls.argtypes = [ctypes.c_int]
    if library.smc_libm_failed_memory():
        raise MemoryError("the libm floor's record of calls did not fit in memory")
    counts = (ctypes.c_long * len(LIBM_FUNCTIONS)).in_dll(library, "smc_libm_counts")
    calls, seconds = {}, {}
    for k, name in enumerate(LIBM_FUNCTIONS):
        if counts[k]:
            calls[name] = int(counts[k])
            kept = library.smc_libm_kept_calls(k)
            # every call was kept, so the replay is of all of them
            if kept != counts[k]:
                raise RuntimeError(f"{name}: {kept} of {counts[k]} calls recorded")
            seconds[name] = float(library.smc_libm_replay(k, repeats))
    return LibmFloor(steps, calls, seconds)


_STEP_DRIVER = r"""
#include <string.h>
#include <stdlib.h>
#include "smc_floor_step.h"

void smc_libm_record(int on);

/* One run of `samples` steps of the study's step from `start`, its calls recorded; noise
   rows (samples, nw) or 0 for none. 2 when the step failed, 1 without memory. */
int smc_floor_run(long samples, long nza, long nw, double dt, const double *start,
                  const double *p, const double *noise, const double *flags) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    const casadi_real **arg;
    casadi_real **res, *w;
    casadi_int *iw;
    double *x, *y, *swap, t, *zeros;
    long k;
    int code = 0;
    step_metrics_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    arg = malloc(sizeof(casadi_real *) * (size_t)(sz_arg + 1));
    res = malloc(sizeof(casadi_real *) * (size_t)(sz_res + 1));
    iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
    w = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
    x = malloc(sizeof(double) * (size_t)nza);
    y = malloc(sizeof(double) * (size_t)nza);
    zeros = calloc((size_t)(nw + 1), sizeof(double));
    if (!arg || !res || !iw || !w || !x || !y || !zeros) code = 1;
    if (!code) memcpy(x, start, sizeof(double) * (size_t)nza);
    smc_libm_record(1);
    for (k = 0; !code && k < samples; ++k) {
        t = (double)k * dt;
        arg[0] = x; arg[1] = &t; arg[2] = noise ? noise + k * nw : zeros;
        arg[3] = flags + k; arg[4] = p;
        res[0] = y; res[1] = 0;
        if (step_metrics(arg, res, iw, w, 0)) code = 2;
        swap = x; x = y; y = swap;
    }
    smc_libm_record(0);
    free(arg); free(res); free(iw); free(w); free(x); free(y); free(zeros);
    return code;
}
"""


def step_libm_floor(
    step: casadi.Function,
    start: np.ndarray,
    parameters: np.ndarray,
    flags: np.ndarray,
    dt: float,
    noise: np.ndarray | None = None,
) -> LibmFloor:
    """The `LibmFloor` of one run of a closed-loop step ``step_metrics(z, t, w, update, p)``
    (`smc_design.simulation.NativeBatch`'s form) from ``start`` with ``parameters``, one step
    per entry of ``flags``; ``noise`` None or (steps, n_noise). The step is generated by
    CasADi and compiled as the native driver compiles it (`PORTABLE_FLAGS`), so its calls
    are the study's.

    Raises
    ------
    ToolchainError
        Without gcc, or when the step does not compile.
    """
    compiler = shutil.which("gcc")
    if compiler is None:
        raise ToolchainError("gcc not found: the libm floor compiles the step")
    samples = int(np.asarray(flags).size)
    start, parameters, flags = (
        np.ascontiguousarray(a, dtype=float) for a in (start, parameters, flags)
    )
    rows = None if noise is None else np.ascontiguousarray(noise, dtype=float)
    with tempfile.TemporaryDirectory(prefix="smc_libm_floor_") as name:
        folder = Path(name)
        generator = casadi.CodeGenerator("smc_floor_step.c", {"with_header": True})
        generator.add(step)
        generator.generate(f"{folder}/")
        (folder / "driver.c").write_text(_STEP_DRIVER)
        (folder / "recorder.c").write_text(recorder_source())
        library_path = folder / "libsmcfloor.so"
        built = run_tool(
            [
                compiler,
                *PORTABLE_FLAGS,
                "-shared",
                "-fPIC",
                "-o",
                str(library_path),
                *(str(folder / f) for f in ("driver.c", "smc_floor_step.c", "recorder.c")),
                *link_flags(),
                "-lm",
            ]
        )
        if built.returncode != 0:
            raise ToolchainError("the libm floor's step does not compile", built.stderr)
        library = ctypes.CDLL(str(library_path))
    run = library.smc_floor_run
    pointer = ctypes.POINTER(ctypes.c_double)
    run.restype = ctypes.c_int
    run.argtypes = [ctypes.c_long] * 3 + [ctypes.c_double] + [pointer] * 4

    def address(array: np.ndarray | None) -> Any:
        return None if array is None else array.ctypes.data_as(pointer)

    code = run(
        samples,
        start.size,
        0 if rows is None else rows.shape[1],
        dt,
        address(start),
        address(parameters),
        address(rows),
        address(flags),
    )
    if code:
        raise RuntimeError("the libm floor's run failed" + (" (memory)" if code == 1 else ""))
    try:
        return replay(library, samples)
    finally:
        library.smc_libm_forget()
