"""A native batch driver: the CasADi-generated closed-loop step, looped in plain C.

CasADi's ``fold``/``map`` evaluate the generated step through a general calling machinery
that costs about four times the arithmetic itself. Here the same generated step is compiled
with a fixed C driver loop into a shared library, loaded with ctypes and run on every core
(ctypes releases the GIL). Only numbers cross into C; the driver's text is fixed. The
compiler runs within its time limit (`smc_design.core.tools.TIMEOUTS`).

The driver can also draw each run's measurement noise itself (`NativeBatch.run_drawn`): it
calls numpy's own normal sampler, ``random_standard_normal_fill`` of the static library numpy
ships (``numpy/random/lib/libnpyrandom.a``), on each run's numpy generator, so a study hands
over a seed and the noise levels per run instead of a (runs, samples, n_noise) array, with
the same numbers. Where that library is missing, or does not link, load, or give numpy's
numbers, the driver is built without it (`NativeBatch.draws_noise` false) and the noise
stays an array drawn in Python.

`NativeControllerBatch` is the same loop with a generated C controller in it
(`GeneratedController`: the package ``codegen`` writes for the design, handed over as data):
at each controller update the driver reads the measurement and the reference vector from a
CasADi-generated function, calls the controller's ``_step`` and holds its command; between
updates, and at them, the loop advances by the CasADi step with the held command injected.
Its text is fixed too: the controller's ``_step`` is reached by its address, and the only C
that comes with a study is what the project's code generator wrote.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from ..core.errors import DesignError, ToolchainError
from ..core.names import check_identifier
from ..core.tools import run as run_tool

__all__ = [
    "CONTROLLER_REALS",
    "DRAW_NOISE",
    "PORTABLE_FLAGS",
    "GeneratedController",
    "NativeBatch",
    "NativeControllerBatch",
    "native_available",
    "numpy_random_library",
]

PORTABLE_FLAGS = (
    "-O3",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-fno-semantic-interposition",
)
"""How compiled loops are built: for any x86-64 or ARM CPU (no -march=native) and without
fused multiply-adds, so that a run gives the same bits on every worker of a cluster and the
same as CasADi's own evaluation (a study split over machines must not depend on the CPU).
The other three change no value: sqrt without errno is inlined, and CasADi's small helpers
(fabs, sq) are inlined into the step of a shared library (1.17x per step, measured)."""

_NOISE_SOURCE = r"""
/* The noise of sample k of a run. */
typedef const double *(*smc_noise_at)(long k, void *source);

/* A run's noise given as an array (samples, nw), or zeros. */
struct smc_array_noise { const double *rows; long nw; const double *zeros; };

static const double *smc_array_noise_at(long k, void *source) {
    const struct smc_array_noise *n = source;
    return n->rows ? n->rows + k * n->nw : n->zeros;
}
"""

_DRAWN_NOISE = r"""
/* A run's noise drawn from its generator: (nw, draws) standard normals in numpy's row-major
   order (draws = ceil(samples / hold)), signal i's times sigma[i], each held for hold samples
   (ClosedLoop.noise, operation for operation). */
struct smc_drawn_noise {
    const double *normals, *sigma;
    double *noise;
    long nw, draws, hold;
};

static const double *smc_drawn_noise_at(long k, void *source) {
    struct smc_drawn_noise *n = source;
    long i;
    if (k % n->hold == 0)
        for (i = 0; i < n->nw; ++i)
            n->noise[i] = n->normals[i * n->draws + k / n->hold] * n->sigma[i];
    return n->noise;
}
"""

_DRIVER = (
    r"""
#include <stdlib.h>
#include <string.h>
#include "smc_step.h"

/* The work vectors of step_metrics and the loop state's two buffers, for one caller. */
struct smc_work {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    double *a, *b;
};

static int smc_work_new(struct smc_work *s, long nza) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    step_metrics_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    s->arg = malloc(sizeof(casadi_real *) * (size_t)(sz_arg + 1));
    s->res = malloc(sizeof(casadi_real *) * (size_t)(sz_res + 1));
    s->iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
    s->w = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
    s->a = malloc(sizeof(double) * (size_t)nza);
    s->b = malloc(sizeof(double) * (size_t)nza);
    return s->arg && s->res && s->iw && s->w && s->a && s->b;
}

static void smc_work_free(struct smc_work *s) {
    free(s->arg); free(s->res); free(s->iw); free(s->w); free(s->a); free(s->b);
}

"""
    + _NOISE_SOURCE
    + r"""
/* One run of the step from start, the noise of sample k from noise_at(k, source), the probe
   of every stride-th sample into probes (when not 0), the final state into final; 2 when the
   step failed. */
static int smc_run(struct smc_work *s, long nza, long samples, long stride, double dt,
                   const double *start, const double *p, const double *flags,
                   smc_noise_at noise_at, void *source, double *probes, double *final) {
    double *x = s->a, *y = s->b, *swap, t;
    long k;
    memcpy(x, start, sizeof(double) * (size_t)nza);
    for (k = 0; k < samples; ++k) {
        t = (double)k * dt;
        s->arg[0] = x;
        s->arg[1] = &t;
        s->arg[2] = noise_at(k, source);
        s->arg[3] = flags + k;
        s->arg[4] = p;
        s->res[0] = y;
        s->res[1] = probes && k % stride == 0 ? probes + k / stride : 0;
        if (step_metrics(s->arg, s->res, s->iw, s->w, 0)) return 2;
        swap = x; x = y; y = swap;
    }
    memcpy(final, x, sizeof(double) * (size_t)nza);
    return 0;
}

int smc_batch(long runs, long samples, long nza, long nw, long npar, long stride,
              long nprobe, double dt, const double *starts, const double *params,
              const double *noise, const double *flags, double *finals, double *probes) {
    struct smc_work s;
    long r;
    double *zeros = calloc((size_t)(nw + 1), sizeof(double));
    if (!smc_work_new(&s, nza) || !zeros) return 1;
    for (r = 0; r < runs; ++r) {
        struct smc_array_noise source = {noise ? noise + r * samples * nw : 0, nw, zeros};
        if (smc_run(&s, nza, samples, stride, dt, starts + r * nza, params + r * npar, flags,
                    smc_array_noise_at, &source, probes ? probes + r * nprobe : 0,
                    finals + r * nza))
            return 2;
    }
    smc_work_free(&s);
    free(zeros);
    return 0;
}
"""
)

_SAMPLER = r"""
#include <stdint.h>

/* numpy's normal sampler (numpy/random/distributions.h, in numpy's libnpyrandom.a): n
   standard normals from a bit generator into out, as Generator.standard_normal fills an
   array (npy_intp is intptr_t) */
struct bitgen;
void random_standard_normal_fill(struct bitgen *bitgen_state, intptr_t n, double *out);
"""

_SAMPLER_CHECK = r"""
void smc_normal_fill(void *generator, intptr_t n, double *out) {
    random_standard_normal_fill((struct bitgen *)generator, n, out);
}
"""

_DRAWN_DRIVER = (
    _DRAWN_NOISE
    + r"""
/* smc_batch with each run's noise drawn here (smc_drawn_noise): run r's from its generator
   generators[r], times sigmas[r * nw + i]. Each caller (one per thread) takes the next run
   from *next_run until none is left: a run is computed the same whichever thread takes it. */
int smc_batch_drawn(long runs, long samples, long nza, long nw, long npar, long stride,
                    long nprobe, long hold, double dt, const double *starts,
                    const double *params, void *const *generators, const double *sigmas,
                    const double *flags, double *finals, double *probes, long *next_run) {
    struct smc_work s;
    long r, draws = (samples + hold - 1) / hold;
    int code = 0;
    double *normals = malloc(sizeof(double) * (size_t)(nw * draws + 1));
    double *noise = calloc((size_t)(nw + 1), sizeof(double));
    if (!smc_work_new(&s, nza) || !normals || !noise) code = 1;
    while (!code && (r = __atomic_fetch_add(next_run, 1, __ATOMIC_RELAXED)) < runs) {
        struct smc_drawn_noise source = {normals, sigmas + r * nw, noise, nw, draws, hold};
        random_standard_normal_fill((struct bitgen *)generators[r], (intptr_t)(nw * draws),
                                    normals);
        code = smc_run(&s, nza, samples, stride, dt, starts + r * nza, params + r * npar,
                       flags, smc_drawn_noise_at, &source, probes ? probes + r * nprobe : 0,
                       finals + r * nza);
    }
    smc_work_free(&s);
    free(normals);
    free(noise);
    return code;
}
"""
)

DRAW_NOISE = True
"""Whether a study's noise is drawn in the native driver where it can be (`NativeBatch.run_drawn`);
False: always drawn in Python and handed over as an array (the same numbers, slower)."""

_CHECK_DRAWS = 1 << 16  # normals compared with numpy's before a driver draws any noise
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)
_VOID_PP = ctypes.POINTER(ctypes.c_void_p)
_LONG_P = ctypes.POINTER(ctypes.c_long)


def native_available() -> bool:
    """Whether a C compiler is on the PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


def numpy_random_library() -> Path | None:
    """numpy's static library of its samplers (``numpy/random/lib/libnpyrandom.a``, shipped
    for code that calls them from C), or ``None`` where this numpy has none."""
    path = Path(np.__file__).parent / "random" / "lib" / "libnpyrandom.a"
    return path if path.is_file() else None


class _SamplerLinkError(Exception):
    """numpy's sampler does not link here."""


@functools.cache
def _sampler_works(archive: Path) -> bool:
    """Whether numpy's normal sampler in ``archive`` links into a shared library, loads and
    gives numpy's normals bit for bit (`_draws_like_numpy`): checked once per process, with
    the flags of every compiled loop. A compiler that is missing or hangs is the
    `ToolchainError` any native build meets."""

    def build(compiler: str, folder: Path) -> Path:
        (folder / "sampler.c").write_text(_SAMPLER + _SAMPLER_CHECK)
        library = folder / "libsmcsampler.so"
        sources = [str(folder / "sampler.c"), str(archive)]
        command = [compiler, *PORTABLE_FLAGS, "-shared", "-fPIC", "-o", str(library)]
        if run_tool([*command, *sources, "-lm"]).returncode != 0:
            raise _SamplerLinkError
        return library

    try:
        library = _loaded(build)
    except (_SamplerLinkError, OSError):  # no such archive here, or it lacks the sampler
        return False
    return _draws_like_numpy(library)


def _draws_like_numpy(library: ctypes.CDLL) -> bool:
    """Whether the library's sampler gives numpy's normals, bit for bit (`_CHECK_DRAWS` of
    one seed: the ziggurat's wedges and tails, which call exp and log, included)."""
    fill = library.smc_normal_fill
    fill.restype = None
    fill.argtypes = [ctypes.c_void_p, ctypes.c_ssize_t, _DOUBLE_P]
    generator = np.random.default_rng(20260)
    out = np.empty(_CHECK_DRAWS)
    fill(generator.bit_generator.ctypes.bit_generator, out.size, _pointer(out))
    expected = np.random.default_rng(20260).standard_normal(out.size)
    return bool(np.array_equal(out.view(np.uint64), expected.view(np.uint64)))


class NativeBatch:
    """The step ``step_metrics(z_acc, t, w, update, p) -> (z_acc, probe)`` compiled with a C
    loop.

    Parameters
    ----------
    step
        The CasADi function (an SX function named ``step_metrics``; its second output, a
        scalar, is recorded every ``stride`` samples when asked).
    samples, dt
        Samples per run and the step.

    Attributes
    ----------
    draws_noise
        Whether `run_drawn` can draw the noise in C: numpy's ``libnpyrandom.a``
        (`numpy_random_library`) linked, its sampler checked to give numpy's normals.
    """

    def __init__(self, step: casadi.Function, samples: int, dt: float) -> None:
        self.samples, self.dt = samples, dt
        self.n_state = step.size1_in(0)
        self.n_noise = step.size1_in(2)
        self.n_parameters = step.size1_in(4)

        def build(driver: str, objects: Sequence[Path]) -> ctypes.CDLL:
            return _loaded(
                lambda compiler, folder: _shared_library(
                    compiler,
                    folder,
                    [step],
                    "smc_step.c",
                    driver,
                    objects,
                    "the native batch driver",
                )
            )

        self._library, self._drawn = _with_numpy_draws(
            build, _DRIVER, _DRAWN_DRIVER, "smc_batch_drawn"
        )
        if self._drawn is not None:
            self._drawn.argtypes = (
                [ctypes.c_long] * 8
                + [ctypes.c_double]
                + [_DOUBLE_P] * 2
                + [_VOID_PP]
                + [_DOUBLE_P] * 4
                + [_LONG_P]
            )
        self.draws_noise = self._drawn is not None
        self._run = self._library.smc_batch
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_long] * 7 + [ctypes.c_double] + [_DOUBLE_P] * 6

    def run(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        flags: np.ndarray,
        noise: np.ndarray | None = None,
        threads: int | None = None,
        stride: int = 0,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(final ``z_acc`` of each run, probes): ``starts`` (runs, n_state), ``parameters``
        (runs, n_p), ``flags`` (samples,), ``noise`` None or (runs, samples, n_noise). The
        probes are ``None``, or with ``stride`` > 0 the step's second output at samples 0,
        stride, 2 stride, ... of each run (runs, count)."""
        starts, parameters, flags, noise = _contiguous(starts, parameters, flags, noise)
        runs = starts.shape[0]
        finals, count, probes = _outputs(starts, self.samples, stride)

        def part(lo: int, hi: int) -> int:
            if hi <= lo:
                return 0
            chunk_noise = None if noise is None else noise[lo:hi]
            return self._run(
                hi - lo,
                self.samples,
                self.n_state,
                self.n_noise,
                self.n_parameters,
                max(stride, 1),
                count,
                self.dt,
                _pointer(starts[lo:hi]),
                _pointer(parameters[lo:hi]),
                None if chunk_noise is None else _pointer(chunk_noise),
                _pointer(flags),
                _pointer(finals[lo:hi]),
                None if probes is None else _pointer(probes[lo:hi]),
            )

        _over_threads(runs, threads, part, "native batch")
        return finals, probes

    def run_drawn(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        flags: np.ndarray,
        seeds: Sequence[int] | np.ndarray,
        sigmas: np.ndarray,
        hold: int,
        threads: int | None = None,
        stride: int = 0,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """As `run`, with each run's noise drawn in C (only where `draws_noise`): run r's is
        ``numpy.random.default_rng(seeds[r]).standard_normal((n_noise, ceil(samples /
        hold)))`` times ``sigmas[r]`` (n_noise standard deviations), each draw held for
        ``hold`` samples: `smc_design.simulation.loop.held_noise`, the same numbers. The
        threads take the runs one at a time, the next run to whichever is free."""
        starts, parameters, flags, sigmas = _contiguous(starts, parameters, flags, sigmas)
        runs = _checked_draws(self._drawn, self.n_noise, starts, seeds, sigmas, hold)
        finals, count, probes = _outputs(starts, self.samples, stride)
        drawn = self._drawn

        def part(pointers: Any, next_run: Any) -> int:
            return drawn(
                runs,
                self.samples,
                self.n_state,
                self.n_noise,
                self.n_parameters,
                max(stride, 1),
                count,
                hold,
                self.dt,
                _pointer(starts),
                _pointer(parameters),
                pointers,
                _pointer(sigmas),
                _pointer(flags),
                _pointer(finals),
                None if probes is None else _pointer(probes),
                next_run,
            )

        _drawn_over_threads(seeds, threads, part, "native batch")
        return finals, probes


def _outputs(
    starts: np.ndarray, samples: int, stride: int
) -> tuple[np.ndarray, int, np.ndarray | None]:
    """A batch's final states (shaped as ``starts``), the probes per run every ``stride``
    samples (0: none) and their array (runs, count), NaN until written, or None."""
    count = -(-samples // stride) if stride > 0 else 0
    probes = np.full((starts.shape[0], count), np.nan) if count else None
    return np.empty_like(starts), count, probes


def _checked_draws(
    drawn: Any,
    n_noise: int,
    starts: np.ndarray,
    seeds: Sequence[int] | np.ndarray,
    sigmas: np.ndarray,
    hold: int,
) -> int:
    """The number of runs (rows of ``starts``); refuses to draw without a drawing driver, or
    with seeds, sigmas or hold that do not fit the runs."""
    runs = starts.shape[0]
    if drawn is None:
        raise ToolchainError("this native driver draws no noise (numpy's libnpyrandom.a)")
    if sigmas.shape != (runs, n_noise) or len(seeds) != runs or hold < 1:
        raise ValueError(
            f"{runs} runs need {runs} seeds, sigmas ({runs}, {n_noise}) and a hold"
            f" >= 1: got {len(seeds)}, {sigmas.shape}, {hold}"
        )
    return runs


def _drawn_over_threads(
    seeds: Sequence[int] | np.ndarray,
    threads: int | None,
    part: Callable[[Any, Any], int],
    what: str,
) -> None:
    """``part(generators, next_run)`` once per thread: the C array of the runs' numpy bit
    generators (seeded ``seeds``) and the counter from which each thread takes its next run;
    a nonzero code of any is a `ToolchainError`."""
    runs = len(seeds)
    if not runs:
        return
    # the generators the C draws from: alive (in this list) until every thread is done
    generators = [np.random.default_rng(int(seed)).bit_generator for seed in seeds]
    pointers = (ctypes.c_void_p * runs)(*(g.ctypes.bit_generator.value for g in generators))
    next_run = ctypes.c_long(0)
    workers = max(1, min(threads or os.cpu_count() or 1, runs))
    with ThreadPoolExecutor(workers) as pool:
        codes = list(pool.map(lambda _: part(pointers, ctypes.byref(next_run)), range(workers)))
    del generators
    if any(codes):
        raise ToolchainError(f"{what} failed with code {max(codes)}")


def _with_numpy_draws(
    build: Callable[[str, Sequence[Path]], ctypes.CDLL], plain: str, drawing: str, name: str
) -> tuple[ctypes.CDLL, Any]:
    """(library, its function ``name`` or ``None``): ``build(driver, objects)`` with the
    ``plain`` driver, ``drawing`` (which defines ``name``) and numpy's ``libnpyrandom.a``
    where its sampler works here (`_sampler_works`), else with the plain driver alone. The
    caller gives the function its argument types."""
    archive = numpy_random_library()
    if archive is None or not _sampler_works(archive):
        return build(plain, []), None
    library = build(plain + _SAMPLER + drawing, [archive])
    drawn = getattr(library, name)
    drawn.restype = ctypes.c_int
    return library, drawn


def _pointer(array: np.ndarray) -> ctypes._Pointer:
    return array.ctypes.data_as(_DOUBLE_P)


def _contiguous(
    starts: np.ndarray, parameters: np.ndarray, flags: np.ndarray, noise: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The driver's inputs as contiguous doubles (what crosses into C)."""
    convert = partial(np.ascontiguousarray, dtype=float)
    return (
        convert(starts),
        convert(parameters),
        convert(flags),
        None if noise is None else convert(noise),
    )


_SLICES_PER_THREAD = 32
"""Slices of the runs per thread in `_over_threads`: the threads take them one at a time."""


def _over_threads(
    runs: int, threads: int | None, part: Callable[[int, int], int], what: str
) -> None:
    """``part(lo, hi)`` over runs cut into `_SLICES_PER_THREAD` slices per thread, each taken
    by whichever thread is free (ctypes releases the GIL); a nonzero code of any is a
    `ToolchainError`.

    Runs differ in cost (a run that blew up steps through NaN quickly), so one slice per
    thread left a thread idle for most of a robust tuning block; a run is computed the same
    in whichever slice and thread it falls.
    """
    workers = max(1, min(threads or os.cpu_count() or 1, runs))
    size = max(1, -(-runs // (workers * _SLICES_PER_THREAD))) if workers > 1 else max(runs, 1)
    bounds = [*range(0, runs, size), runs]
    with ThreadPoolExecutor(workers) as pool:
        codes = list(pool.map(part, bounds[:-1], bounds[1:]))
    if any(codes):
        raise ToolchainError(f"{what} failed with code {max(codes)}")


# -- a generated C controller in the loop ----------------------------------------------------

CONTROLLER_REALS = ("double", "float")
"""The real types of a generated controller the driver can call."""

_CONTROLLER_DRIVER = (
    r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "smc_loop_functions.h"

typedef int (*any_step)(void);
typedef int (*step_d)(const double *, const double *, const double *, double *);
typedef int (*step_dc)(const double *, double *, const double *, const double *, double,
                       double *);
typedef int (*step_f)(const float *, const float *, const float *, float *);
typedef int (*step_fc)(const float *, float *, const float *, const float *, float, float *);

static int all_finite(const double *v, long n) {
    long i;
    for (i = 0; i < n; ++i) if (!isfinite(v[i])) return 0;
    return 1;
}

/* One update of the generated controller: u from (x, r, c), c advanced in place (left as it
   was, and u all zeros, on a nonzero code: the controller's own rule). A float controller
   reads its inputs rounded to float; its outputs are exact in double. */
static int update(any_step step, long single, long nx, long nr, long nu, long nc,
                  const double *pd, const float *pf, const double *x, const double *r,
                  double *c, double period, double *u, float *work) {
    float *xf = work, *rf = work + nx, *cf = work + nx + nr, *uf = work + nx + nr + nc;
    long i;
    int code;
    if (!single) {
        if (nc) return ((step_dc)step)(pd, c, x, r, period, u);
        return ((step_d)step)(pd, x, r, u);
    }
    for (i = 0; i < nx; ++i) xf[i] = (float)x[i];
    for (i = 0; i < nr; ++i) rf[i] = (float)r[i];
    for (i = 0; i < nc; ++i) cf[i] = (float)c[i];
    if (nc) code = ((step_fc)step)(pf, cf, xf, rf, (float)period, uf);
    else code = ((step_f)step)(pf, xf, rf, uf);
    for (i = 0; i < nu; ++i) u[i] = (double)uf[i];
    for (i = 0; i < nc; ++i) c[i] = (double)cf[i];
    return code;
}

"""
    + _NOISE_SOURCE
    + r"""
/* What every run of a batch shares: the controller, the loop's sizes, its update flags. */
struct smc_controller_loop {
    any_step step;
    long single, samples, nza, nw, npar, nlaw, stride, nprobe, nx, nr, nu, nc, c_at, held_at;
    double dt, period;
    const double *flags;
};

/* One caller's work: the CasADi functions' work vectors, the loop state's two buffers and
   the controller's arrays. */
struct smc_controller_work {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    double *a, *b, *zeros, *x, *r, *u, *c;
    float *pf, *work;
};

static int controller_work_new(struct smc_controller_work *s,
                               const struct smc_controller_loop *L) {
    casadi_int n_arg, n_res, n_iw, n_w, m_arg, m_res, m_iw, m_w;
    smc_loop_read_work(&n_arg, &n_res, &n_iw, &n_w);
    smc_loop_held_work(&m_arg, &m_res, &m_iw, &m_w);
    if (m_arg > n_arg) n_arg = m_arg;
    if (m_res > n_res) n_res = m_res;
    if (m_iw > n_iw) n_iw = m_iw;
    if (m_w > n_w) n_w = m_w;
    s->arg = malloc(sizeof(casadi_real *) * (size_t)(n_arg + 1));
    s->res = malloc(sizeof(casadi_real *) * (size_t)(n_res + 1));
    s->iw = malloc(sizeof(casadi_int) * (size_t)(n_iw + 1));
    s->w = malloc(sizeof(casadi_real) * (size_t)(n_w + 1));
    s->a = malloc(sizeof(double) * (size_t)L->nza);
    s->b = malloc(sizeof(double) * (size_t)L->nza);
    s->zeros = calloc((size_t)(L->nw + L->nlaw + 1), sizeof(double));
    s->x = malloc(sizeof(double) * (size_t)(L->nx + 1));
    s->r = malloc(sizeof(double) * (size_t)(L->nr + 1));
    s->u = malloc(sizeof(double) * (size_t)(L->nu + 1));
    s->c = malloc(sizeof(double) * (size_t)(L->nc + 1));
    s->pf = calloc((size_t)(L->nlaw + 1), sizeof(float));
    s->work = malloc(sizeof(float) * (size_t)(L->nx + L->nr + L->nc + L->nu + 1));
    return s->arg && s->res && s->iw && s->w && s->a && s->b && s->zeros && s->x && s->r
           && s->u && s->c && s->pf && s->work;
}

static void controller_work_free(struct smc_controller_work *s) {
    free(s->arg); free(s->res); free(s->iw); free(s->w); free(s->a); free(s->b);
    free(s->zeros); free(s->x); free(s->r); free(s->u); free(s->c); free(s->pf);
    free(s->work);
}

/* One run from start with parameters p, the noise of sample k from noise_at(k, source): the
   final state into final, the probe of every stride-th sample into probes (when not 0), the
   updates the C refused on finite inputs into *refused; 2 when a loop function failed. */
static int controller_run(const struct smc_controller_loop *L, struct smc_controller_work *s,
                          const double *start, const double *p, smc_noise_at noise_at,
                          void *source, double *probes, double *final, long *refused) {
    double *z = s->a, *next = s->b, *swap, t;
    const double *pd = L->nlaw ? p : s->zeros;
    long k, i;
    memcpy(z, start, sizeof(double) * (size_t)L->nza);
    for (i = 0; i < L->nlaw; ++i) s->pf[i] = (float)p[i];
    *refused = 0;
    for (k = 0; k < L->samples; ++k) {
        const double *wk = noise_at(k, source);
        const int updating = L->flags[k] != 0.0;
        t = (double)k * L->dt;
        if (updating) {
            s->arg[0] = z; s->arg[1] = &t; s->arg[2] = wk; s->arg[3] = p;
            s->res[0] = s->x; s->res[1] = s->r;
            if (smc_loop_read(s->arg, s->res, s->iw, s->w, 0)) return 2;
            memcpy(s->c, z + L->c_at, sizeof(double) * (size_t)L->nc);
            if (update(L->step, L->single, L->nx, L->nr, L->nu, L->nc, pd, s->pf, s->x, s->r,
                       s->c, L->period, s->u, s->work)
                && all_finite(s->x, L->nx) && all_finite(s->r, L->nr))
                ++*refused;
            for (i = 0; i < L->nu; ++i) z[L->held_at + i] = s->u[i];
        }
        s->arg[0] = z; s->arg[1] = &t; s->arg[2] = wk; s->arg[3] = p;
        s->res[0] = next;
        s->res[1] = probes && k % L->stride == 0 ? probes + k / L->stride : 0;
        if (smc_loop_held(s->arg, s->res, s->iw, s->w, 0)) return 2;
        if (updating) memcpy(next + L->c_at, s->c, sizeof(double) * (size_t)L->nc);
        swap = z; z = next; next = swap;
    }
    memcpy(final, z, sizeof(double) * (size_t)L->nza);
    return 0;
}

int smc_batch_controller(any_step step, long single, long runs, long samples, long nza,
                         long nw, long npar, long nlaw, long stride, long nprobe, long nx,
                         long nr, long nu, long nc, long c_at, long held_at, double dt,
                         double period, const double *starts, const double *params,
                         const double *noise, const double *flags, double *finals,
                         double *probes, long *refused) {
    const struct smc_controller_loop L = {step, single, samples, nza, nw, npar, nlaw, stride,
                                          nprobe, nx, nr, nu, nc, c_at, held_at, dt, period,
                                          flags};
    struct smc_controller_work s;
    long run;
    int code = controller_work_new(&s, &L) ? 0 : 1;
    for (run = 0; !code && run < runs; ++run) {
        struct smc_array_noise source = {noise ? noise + run * samples * nw : 0, nw, s.zeros};
        code = controller_run(&L, &s, starts + run * nza, params + run * npar,
                              smc_array_noise_at, &source, probes ? probes + run * nprobe : 0,
                              finals + run * nza, refused + run);
    }
    controller_work_free(&s);
    return code;
}
"""
)


_CONTROLLER_DRAWN_DRIVER = (
    _DRAWN_NOISE
    + r"""
/* smc_batch_controller with each run's noise drawn here (smc_drawn_noise), as
   smc_batch_drawn: each caller (one per thread) takes the next run from *next_run. */
int smc_batch_controller_drawn(any_step step, long single, long runs, long samples, long nza,
                               long nw, long npar, long nlaw, long stride, long nprobe,
                               long nx, long nr, long nu, long nc, long c_at, long held_at,
                               long hold, double dt, double period, const double *starts,
                               const double *params, void *const *generators,
                               const double *sigmas, const double *flags, double *finals,
                               double *probes, long *refused, long *next_run) {
    const struct smc_controller_loop L = {step, single, samples, nza, nw, npar, nlaw, stride,
                                          nprobe, nx, nr, nu, nc, c_at, held_at, dt, period,
                                          flags};
    struct smc_controller_work s;
    long run, draws = (samples + hold - 1) / hold;
    double *normals = malloc(sizeof(double) * (size_t)(nw * draws + 1));
    double *noise = calloc((size_t)(nw + 1), sizeof(double));
    int code = controller_work_new(&s, &L) && normals && noise ? 0 : 1;
    while (!code && (run = __atomic_fetch_add(next_run, 1, __ATOMIC_RELAXED)) < runs) {
        struct smc_drawn_noise source = {normals, sigmas + run * nw, noise, nw, draws, hold};
        random_standard_normal_fill((struct bitgen *)generators[run], (intptr_t)(nw * draws),
                                    normals);
        code = controller_run(&L, &s, starts + run * nza, params + run * npar,
                              smc_drawn_noise_at, &source, probes ? probes + run * nprobe : 0,
                              finals + run * nza, refused + run);
    }
    controller_work_free(&s);
    free(normals);
    free(noise);
    return code;
}
"""
)


@dataclass(frozen=True)
class GeneratedController:
    """A generated C controller as the native driver links it (plain data: it travels to a
    study's workers).

    Attributes
    ----------
    name
        The design name: the controller's functions are ``<name>_step``, ...
    real
        Its real type, one of `CONTROLLER_REALS`.
    files
        ``<name>.h`` and ``<name>.c``: the package's header and source, as generated.
    states, references, inputs
        The order of its ``x``, ``r`` and ``u`` arrays.
    parameters
        Its ``_params`` struct, in order (the law's parameters).
    controller_states
        Its ``_state`` struct, in order (empty: the stateless ABI ``_step(p, x, r, u)``).

    Examples
    --------
    >>> c = GeneratedController("demo", "float", {}, ("x",), (), ("u",), ("k",), ())
    >>> c.stateful, c.label
    (False, 'C float')
    """

    name: str
    real: str
    files: Mapping[str, str]
    states: tuple[str, ...]
    references: tuple[str, ...]
    inputs: tuple[str, ...]
    parameters: tuple[str, ...]
    controller_states: tuple[str, ...]

    def __post_init__(self) -> None:
        check_identifier(self.name, "controller.name")
        if self.real not in CONTROLLER_REALS:
            raise DesignError(
                "real", f"expected one of {', '.join(CONTROLLER_REALS)}, got {self.real!r}"
            )

    @classmethod
    def of_package(cls, package: Any) -> GeneratedController:
        """The controller of a generated package (``codegen.CPackage``: its ``name``,
        ``real``, ``files`` and ``manifest``)."""
        manifest, name = package.manifest, package.name
        return cls(
            name=name,
            real=package.real,
            files={
                f"{name}.h": package.files[f"{name}.h"],
                f"{name}.c": package.files[f"{name}.c"],
            },
            states=tuple(manifest["states"]),
            references=tuple(manifest["references"]),
            inputs=tuple(manifest["inputs"]),
            parameters=tuple(manifest["parameters"]),
            controller_states=tuple(manifest["controller_states"]),
        )

    @property
    def stateful(self) -> bool:
        """Whether it has the stateful ABI ``_step(p, c, x, r, dt, u)``."""
        return bool(self.controller_states)

    @property
    def label(self) -> str:
        """``"C double"`` or ``"C float"``: what a study's results call it."""
        return f"C {self.real}"

    def key(self) -> str:
        """A content key (its name, real type and files)."""
        text = json.dumps([self.name, self.real, sorted(self.files.items())], sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def check_signals(self, signals: Mapping[str, Any]) -> None:
        """Refuse a controller whose arrays are not in the loop's order: ``signals`` maps
        ``states``, ``references``, ``inputs``, ``parameters``, ``controller_states`` to the
        loop's names (a `DesignError` naming the array)."""
        for what, names in signals.items():
            if tuple(names) != tuple(getattr(self, what)):
                raise DesignError(
                    f"controller.{what}",
                    f"the C has {', '.join(getattr(self, what)) or 'none'}, the loop"
                    f" {', '.join(names) or 'none'}: generate the C from this design",
                )


class NativeControllerBatch:
    """The closed loop run by a generated C controller, in one shared library.

    Parameters
    ----------
    read
        ``smc_loop_read(z_acc, t, w, p) -> (y, r)``: what the controller reads at an update
        (the measurement, noise and quantization included, and the reference vector).
    held
        ``smc_loop_held(z_acc, t, w, p) -> (z_acc, probe)``: the metric step with the
        command held in ``z_acc`` (no update of the Python law).
    controller
        The generated C.
    samples, dt
        Samples per run and the step.
    period
        The controller's sample period: its ``dt`` argument.
    offsets
        Where the controller state and the held command start in ``z_acc``:
        ``{"controller": i, "held": j}``.
    """

    def __init__(
        self,
        read: casadi.Function,
        held: casadi.Function,
        controller: GeneratedController,
        samples: int,
        dt: float,
        period: float,
        offsets: Mapping[str, int],
    ) -> None:
        self.controller = controller
        self.samples, self.dt, self.period = samples, dt, period
        self.n_state = held.size1_in(0)
        self.n_noise = held.size1_in(2)
        self.n_parameters = held.size1_in(3)
        self.n_x, self.n_r = read.size1_out(0), read.size1_out(1)
        self.c_at, self.held_at = int(offsets["controller"]), int(offsets["held"])

        def build(driver: str, objects: Sequence[Path]) -> ctypes.CDLL:
            return _loaded(
                lambda compiler, folder: _compile_controller_loop(
                    compiler, read, held, controller, folder, driver, objects
                )
            )

        self._library, self._drawn = _with_numpy_draws(
            build, _CONTROLLER_DRIVER, _CONTROLLER_DRAWN_DRIVER, "smc_batch_controller_drawn"
        )
        if self._drawn is not None:
            self._drawn.argtypes = (
                [ctypes.c_void_p]
                + [ctypes.c_long] * 16
                + [ctypes.c_double] * 2
                + [_DOUBLE_P] * 2
                + [_VOID_PP]
                + [_DOUBLE_P] * 4
                + [_LONG_P] * 2
            )
        self.draws_noise = self._drawn is not None
        self._step = ctypes.cast(getattr(self._library, f"{controller.name}_step"), ctypes.c_void_p)
        self._run = self._library.smc_batch_controller
        self._run.restype = ctypes.c_int
        self._run.argtypes = (
            [ctypes.c_void_p]
            + [ctypes.c_long] * 15
            + [ctypes.c_double] * 2
            + [_DOUBLE_P] * 6
            + [_LONG_P]
        )

    def run(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        flags: np.ndarray,
        noise: np.ndarray | None = None,
        threads: int | None = None,
        stride: int = 0,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(final ``z_acc`` of each run, probes, refusals): as `NativeBatch.run`, and per run
        the controller updates at which the C returned a nonzero code on finite inputs (its
        command all zeros there). The first ``len(controller.parameters)`` entries of each
        parameter row fill the C's ``_params``."""
        starts, parameters, flags, noise = _contiguous(starts, parameters, flags, noise)
        runs = starts.shape[0]
        finals, count, probes = _outputs(starts, self.samples, stride)
        refused = np.zeros(runs, dtype=ctypes.c_long)

        def part(lo: int, hi: int) -> int:
            if hi <= lo:
                return 0
            chunk_noise = None if noise is None else noise[lo:hi]
            return self._run(
                *self._sizes(hi - lo, stride, count),
                self.dt,
                self.period,
                _pointer(starts[lo:hi]),
                _pointer(parameters[lo:hi]),
                None if chunk_noise is None else _pointer(chunk_noise),
                _pointer(flags),
                _pointer(finals[lo:hi]),
                None if probes is None else _pointer(probes[lo:hi]),
                refused[lo:hi].ctypes.data_as(_LONG_P),
            )

        _over_threads(runs, threads, part, "native batch with the C controller")
        return finals, probes, refused.astype(int)

    def run_drawn(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        flags: np.ndarray,
        seeds: Sequence[int] | np.ndarray,
        sigmas: np.ndarray,
        hold: int,
        threads: int | None = None,
        stride: int = 0,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """As `run`, with each run's noise drawn in C (only where `draws_noise`) as
        `NativeBatch.run_drawn` draws it: the same numbers as `run` given
        `smc_design.simulation.loop.held_noise` of each seed, without the (runs, samples,
        n_noise) array."""
        starts, parameters, flags, sigmas = _contiguous(starts, parameters, flags, sigmas)
        runs = _checked_draws(self._drawn, self.n_noise, starts, seeds, sigmas, hold)
        finals, count, probes = _outputs(starts, self.samples, stride)
        refused = np.zeros(runs, dtype=ctypes.c_long)
        drawn = self._drawn

        def part(generators: Any, next_run: Any) -> int:
            return drawn(
                *self._sizes(runs, stride, count),
                hold,
                self.dt,
                self.period,
                _pointer(starts),
                _pointer(parameters),
                generators,
                _pointer(sigmas),
                _pointer(flags),
                _pointer(finals),
                None if probes is None else _pointer(probes),
                refused.ctypes.data_as(_LONG_P),
                next_run,
            )

        _drawn_over_threads(seeds, threads, part, "native batch with the C controller")
        return finals, probes, refused.astype(int)

    def _sizes(self, runs: int, stride: int, count: int) -> tuple[Any, ...]:
        """The drivers' leading arguments: the C's step, whether it is float, and the sizes."""
        c = self.controller
        return (
            self._step,
            int(c.real == "float"),
            runs,
            self.samples,
            self.n_state,
            self.n_noise,
            self.n_parameters,
            len(c.parameters),
            max(stride, 1),
            count,
            self.n_x,
            self.n_r,
            len(c.inputs),
            len(c.controller_states),
            self.c_at,
            self.held_at,
        )


def _compile_controller_loop(
    compiler: str,
    read: casadi.Function,
    held: casadi.Function,
    controller: GeneratedController,
    folder: Path,
    driver: str,
    objects: Sequence[Path],
) -> Path:
    """One shared library: the ``driver``, the CasADi functions ``read`` and ``held``, the
    controller's C compiled as C99, as it ships, and ``objects`` (each with
    `PORTABLE_FLAGS`)."""
    own = folder / "controller"  # its own folder: its file names cannot meet the driver's
    own.mkdir()
    for file_name, text in controller.files.items():
        (own / file_name).write_text(text, encoding="utf-8")
    obj = folder / "controller.o"
    source = own / f"{controller.name}.c"
    what = "the native driver with the C controller"
    command = [compiler, "-std=c99", *PORTABLE_FLAGS, "-fPIC", "-c", "-o", str(obj), str(source)]
    built = run_tool(command)
    if built.returncode != 0:
        raise ToolchainError(f"{what} does not compile ({compiler})", built.stderr)
    return _shared_library(
        compiler,
        folder,
        [read, held],
        "smc_loop_functions.c",
        driver,
        [obj, *objects],
        what,
    )


def _compiler() -> str:
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        raise ToolchainError("no C compiler (gcc or cc) on the PATH")
    return compiler


def _loaded(build: Callable[[str, Path], Path]) -> ctypes.CDLL:
    """The shared library ``build(compiler, folder)`` makes in a private folder, loaded; the
    folder is removed (a loaded library outlives its file)."""
    compiler = _compiler()
    folder = Path(tempfile.mkdtemp(prefix="smc_design_native_"))
    try:
        return ctypes.CDLL(str(build(compiler, folder)))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _shared_library(
    compiler: str,
    folder: Path,
    functions: Sequence[casadi.Function],
    module: str,
    driver: str,
    objects: Sequence[Path],
    what: str,
    link: Sequence[str] = (),
) -> Path:
    """``functions`` generated by CasADi into ``module`` (with its header), compiled with the
    fixed ``driver`` and ``objects`` (sources, object files or static libraries) into one
    shared library with `PORTABLE_FLAGS`, and the linker options ``link`` (the libm floor's
    ``--wrap``)."""
    generator = casadi.CodeGenerator(module, {"with_header": True})
    for function in functions:
        generator.add(function)
    generator.generate(f"{folder}/")
    (folder / "driver.c").write_text(driver)
    library = folder / "libsmcnative.so"
    built = run_tool(
        [
            compiler,
            *PORTABLE_FLAGS,
            "-shared",
            "-fPIC",
            "-o",
            str(library),
            str(folder / "driver.c"),
            str(folder / module),
            *(str(o) for o in objects),
            *link,
            "-lm",
        ]
    )
    if built.returncode != 0:
        raise ToolchainError(f"{what} does not compile ({compiler})", built.stderr)
    return library
