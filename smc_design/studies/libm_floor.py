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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from ..simulation.native import _DRIVER, _loaded, _shared_library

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
    per entry of ``flags``; ``noise`` None or (steps, n_noise). The step runs in the native
    batch driver itself, built as it builds it (`smc_design.simulation.PORTABLE_FLAGS`), the
    recorder linked in: its calls are the study's.

    Raises
    ------
    ToolchainError
        Without a C compiler, or when the step does not compile.
    """
    samples = int(np.asarray(flags).size)
    start, parameters, flags = (
        np.ascontiguousarray(a, dtype=float) for a in (start, parameters, flags)
    )
    rows = None if noise is None else np.ascontiguousarray(noise, dtype=float)

    def build(compiler: str, folder: Path) -> Path:
        (folder / "recorder.c").write_text(recorder_source())
        return _shared_library(
            compiler,
            folder,
            [step],
            "smc_step.c",
            _DRIVER,
            [folder / "recorder.c"],
            "the libm floor's step",
            link=link_flags(),
        )

    library = _loaded(build)
    run = library.smc_batch
    pointer = ctypes.POINTER(ctypes.c_double)
    run.restype = ctypes.c_int
    run.argtypes = [ctypes.c_long] * 7 + [ctypes.c_double] + [pointer] * 6

    def address(array: np.ndarray | None) -> Any:
        return None if array is None else array.ctypes.data_as(pointer)

    final = np.empty(start.size)
    library.smc_libm_record(1)
    try:
        code = run(
            1,
            samples,
            start.size,
            step.size1_in(2),  # the noise a step reads (zeros without ``noise``)
            parameters.size,
            1,
            0,
            dt,
            address(start),
            address(parameters),
            address(rows),
            address(flags),
            address(final),
            None,
        )
    finally:
        library.smc_libm_record(0)
    if code:
        raise RuntimeError("the libm floor's run failed" + (" (memory)" if code == 1 else ""))
    try:
        return replay(library, samples)
    finally:
        library.smc_libm_forget()
