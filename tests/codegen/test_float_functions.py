"""The functions a float build defines itself (`Precision.helpers`) are as accurate as the
rounding bound assumes of libm, on every kind of float, and keep the rule for undefined values."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from codegen.precision import PRECISIONS
from codegen.rounding import FUNCTION_ULPS

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

_SWEEP = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>

static inline float demo_tanh%(body)s

static double relative_error(float x) {
    const double want = tanh((double)x);
    return (want == 0.0) ? fabs((double)demo_tanh(x)) : fabs(((double)demo_tanh(x) - want) / want);
}

int main(void) {
    const float special[] = {0.0F, 1e-45F, 1e-38F, 2.44140625e-4F, 0.55F, 9.01F, 9.1F, 20.0F,
                             88.0F, 3.4e38F};
    double worst = 0.0;
    float at = 0.0F;
    unsigned int bits;
    int odd = 1;
    size_t k;
    /* every 13th positive finite float, and the branch edges one float either side */
    for (bits = 0U; bits < 0x7f800000U; bits += 13U) {
        float x;
        memcpy(&x, &bits, sizeof x);
        if (relative_error(x) > worst) { worst = relative_error(x); at = x; }
        if (demo_tanh(-x) != -demo_tanh(x)) { odd = 0; }
    }
    for (k = 0; k < sizeof special / sizeof special[0]; ++k) {
        const float edges[3] = {nextafterf(special[k], 0.0F), special[k],
                                nextafterf(special[k], INFINITY)};
        int j;
        for (j = 0; j < 3; ++j) {
            if (relative_error(edges[j]) > worst) {
                worst = relative_error(edges[j]);
                at = edges[j];
            }
        }
    }
    printf("%%.9g %%.9g %%d %%d %%d %%d %%d\n", worst / ldexp(1.0, -24), (double)at, odd,
           signbit(demo_tanh(-0.0F)) != 0, demo_tanh(INFINITY) == INFINITY,
           demo_tanh(-INFINITY) == -INFINITY, isnan(demo_tanh(NAN)) != 0);
    return 0;
}
"""


@needs_gcc
def test_float_tanh_is_within_the_rounding_bounds_libm_allowance(tmp_path):
    precision = PRECISIONS["float"]
    body = precision.helpers["tanh"].format(R="float", f="f", one="1.0F", zero="0.0F")
    (tmp_path / "sweep.c").write_text(_SWEEP % {"body": body})
    subprocess.run(
        ["gcc", "-O2", "-std=c99", "-o", str(tmp_path / "sweep"), str(tmp_path / "sweep.c"), "-lm"],
        check=True,
    )
    out = subprocess.run([str(tmp_path / "sweep")], capture_output=True, text=True, check=True)
    worst_u, at, odd, minus_zero, plus_inf, minus_inf, nan = out.stdout.split()
    # in units of u = 2^-24 of |tanh x|, as codegen.rounding counts a libm call
    assert float(worst_u) <= FUNCTION_ULPS, f"{worst_u} u at x = {at}"
    assert odd == "1" and minus_zero == "1"
    assert (plus_inf, minus_inf, nan) == ("1", "1", "1")  # non-finite: returned as it is


def test_only_float_defines_its_own_tanh():
    assert set(PRECISIONS["float"].helpers) == {"tanh"}
    assert not PRECISIONS["double"].helpers
