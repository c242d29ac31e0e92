"""A native batch driver: the CasADi-generated closed-loop step, looped in plain C.

CasADi's ``fold``/``map`` evaluate the generated step through a general calling machinery
that costs about four times the arithmetic itself. Here the same generated step is compiled
with a fixed C driver loop into a shared library, loaded with ctypes and run on every core
(ctypes releases the GIL). Only numbers cross into C; the driver's text is fixed. The
compiler runs within its time limit (`smc_design.core.tools.TIMEOUTS`).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi
import numpy as np

from ..core.errors import ToolchainError
from ..core.tools import run as run_tool

__all__ = ["PORTABLE_FLAGS", "NativeBatch", "native_available"]

PORTABLE_FLAGS = ("-O2", "-ffp-contract=off")
"""How compiled loops are built: for any x86-64 or ARM CPU (no -march=native) and without
fused multiply-adds, so that a run gives the same bits on every worker of a cluster and the
same as CasADi's own evaluation (a study split over machines must not depend on the CPU)."""

_DRIVER = r"""
#include <stdlib.h>
#include <string.h>
#include "smc_step.h"

int smc_batch(long runs, long samples, long nza, long nw, long npar, long stride,
              long nprobe, double dt, const double *starts, const double *params,
              const double *noise, const double *flags, double *finals, double *probes) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    long r, k;
    step_metrics_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = malloc(sizeof(casadi_real *) * (size_t)(sz_arg + 1));
    casadi_real **res = malloc(sizeof(casadi_real *) * (size_t)(sz_res + 1));
    casadi_int *iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
    casadi_real *w = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
    double *a = malloc(sizeof(double) * (size_t)nza);
    double *b = malloc(sizeof(double) * (size_t)nza);
    double *zeros = calloc((size_t)(nw + 1), sizeof(double));
    if (!arg || !res || !iw || !w || !a || !b || !zeros) return 1;
    for (r = 0; r < runs; ++r) {
        double *x = a, *y = b, *swap, t;
        memcpy(x, starts + r * nza, sizeof(double) * (size_t)nza);
        for (k = 0; k < samples; ++k) {
            t = (double)k * dt;
            arg[0] = x;
            arg[1] = &t;
            arg[2] = noise ? noise + (r * samples + k) * nw : zeros;
            arg[3] = flags + k;
            arg[4] = params + r * npar;
            res[0] = y;
            res[1] = probes && k % stride == 0 ? probes + r * nprobe + k / stride : 0;
            if (step_metrics(arg, res, iw, w, 0)) return 2;
            swap = x; x = y; y = swap;
        }
        memcpy(finals + r * nza, x, sizeof(double) * (size_t)nza);
    }
    free(arg); free(res); free(iw); free(w); free(a); free(b); free(zeros);
    return 0;
}
"""

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def native_available() -> bool:
    """Whether a C compiler is on the PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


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
    """

    def __init__(self, step: casadi.Function, samples: int, dt: float) -> None:
        compiler = shutil.which("gcc") or shutil.which("cc")
        if compiler is None:
            raise ToolchainError("no C compiler (gcc or cc) on the PATH")
        self.samples, self.dt = samples, dt
        self.n_state = step.size1_in(0)
        self.n_noise = step.size1_in(2)
        self.n_parameters = step.size1_in(4)
        folder = Path(tempfile.mkdtemp(prefix="smc_design_native_"))
        try:
            self._library = self._compile(compiler, step, folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)  # a loaded library outlives its file
        self._run = self._library.smc_batch
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_long] * 7 + [ctypes.c_double] + [_DOUBLE_P] * 6

    @staticmethod
    def _compile(compiler: str, step: casadi.Function, folder: Path) -> ctypes.CDLL:
        generator = casadi.CodeGenerator("smc_step.c", {"with_header": True})
        generator.add(step)
        generator.generate(f"{folder}/")
        (folder / "driver.c").write_text(_DRIVER)
        library = folder / "libsmcbatch.so"
        built = run_tool(
            [
                compiler,
                *PORTABLE_FLAGS,
                "-shared",
                "-fPIC",
                "-o",
                str(library),
                str(folder / "driver.c"),
                str(folder / "smc_step.c"),
                "-lm",
            ]
        )
        if built.returncode != 0:
            raise ToolchainError(
                f"the native batch driver does not compile ({compiler})", built.stderr
            )
        return ctypes.CDLL(str(library))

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
        starts = np.ascontiguousarray(starts, dtype=float)
        parameters = np.ascontiguousarray(parameters, dtype=float)
        flags = np.ascontiguousarray(flags, dtype=float)
        if noise is not None:
            noise = np.ascontiguousarray(noise, dtype=float)
        runs = starts.shape[0]
        finals = np.empty_like(starts)
        count = -(-self.samples // stride) if stride > 0 else 0
        probes = np.full((runs, count), np.nan) if count else None
        workers = max(1, min(threads or os.cpu_count() or 1, runs))
        bounds = np.linspace(0, runs, workers + 1).astype(int)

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

        with ThreadPoolExecutor(workers) as pool:
            codes = list(pool.map(part, bounds[:-1], bounds[1:]))
        if any(codes):
            raise ToolchainError(f"native batch failed with code {max(codes)}")
        return finals, probes


def _pointer(array: np.ndarray) -> ctypes._Pointer:
    return array.ctypes.data_as(_DOUBLE_P)
