"""The real types a controller can be generated in: one `Precision` row each, carrying every
fact the printer, the package, the verification, the rounding bound and the targets need, so
that nothing else asks which precision it is."""

from __future__ import annotations

import ctypes
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field

import mpmath
import numpy as np
import sympy
from sympy.codegen.ast import float32, float64

from smc_design.core import DesignError

__all__ = ["PRECISIONS", "REFERENCE", "Precision", "precision_of"]


@dataclass(frozen=True)
class Precision:
    """One real type of the generated C.

    Attributes
    ----------
    name
        ``--real`` value and ``CPackage.real``.
    c_type
        The C type (``<name>_real`` is a typedef of it).
    sympy_type
        sympy's codegen type, for the printer's type aliases.
    numpy_dtype, ctypes_type
        The same type in numpy and ctypes (the verification's host harness).
    unit_roundoff
        u: a correctly rounded operation has a relative error of at most u.
    tolerance
        The verification's relative tolerance at a well-conditioned point.
    singular_ratio
        |det G| over its typical size below which the C refuses (``ERR_SINGULAR``).
    format
        printf format that prints a value back exactly.
    function_suffix, literal_suffix
        libm's suffix (``sinf``) and the literal's (``1.5F``).
    largest, true_min
        The largest finite value and the smallest positive (subnormal) one.
    warning_flags
        Compiler warnings that keep a build in this type (no silent promotion to double).
    promote
        The cast that widens a value for printf's ``%g`` (a float is promoted; a double is not).
    helpers
        Bodies of printer helpers (`codegen.printer.HELPERS`, same placeholders) that this
        type defines its own way: float's tanh from one ``expf`` (libm's ``tanhf`` goes through
        ``expm1f`` and costs about three ``expf``).
    library_when
        A preprocessor condition under which those give way to the library's function again
        (``defined(__AVR__)``: avr-libc's tanh is written in assembly and is the faster
        there), empty for none.
    """

    name: str
    c_type: str
    sympy_type: object
    numpy_dtype: type
    ctypes_type: type
    unit_roundoff: float
    tolerance: float
    singular_ratio: float
    format: str
    function_suffix: str
    literal_suffix: str
    largest: float
    true_min: float
    warning_flags: tuple[str, ...] = ()
    promote: str = ""
    helpers: Mapping[str, str] = field(default_factory=dict)
    library_when: str = ""

    def check_range(self, value: float, field: str, what: str) -> None:
        """Refuse (`DesignError` naming ``field``) a number this type cannot hold.

        Examples
        --------
        >>> PRECISIONS["float"].check_range(1e300, "parameters.big", "the value")
        Traceback (most recent call last):
        ...
        smc_design.DesignError: parameters.big: the value 1e+300 is beyond a float's range...
        >>> PRECISIONS["double"].check_range(1e300, "parameters.big", "the value")
        """
        if abs(value) > self.largest:
            raise DesignError(
                field,
                f"{what} {value:g} is beyond a {self.name}'s range (|x| <= {self.largest:.2g}):"
                " generate the controller with --real double",
            )

    def nearest(self, number: sympy.Float) -> float:
        """The value of this type nearest to ``number`` (a sympy Float of any precision),
        rounded once, half to even, from its exact binary value: through a double first, a
        number just below the midpoint of two floats could round up (1 + 2^-24 - 2^-40 to
        the float above 1).

        Examples
        --------
        >>> import sympy
        >>> PRECISIONS["float"].nearest(sympy.Float("1.00000005960464", 30))
        1.0
        >>> PRECISIONS["float"].nearest(sympy.Float("1.0000000596046448", 30)) > 1.0
        True
        """
        value = float(number)
        bits = np.finfo(self.numpy_dtype).nmant + 1
        if not math.isfinite(value) or abs(value) < float(np.finfo(self.numpy_dtype).tiny):
            return float(self.numpy_dtype(value))  # 0, subnormals and beyond: as stored
        with mpmath.workprec(bits):
            return float(+mpmath.mpf(number._mpf_))

    def stored(self, value: float) -> float:
        """``value`` as this type stores it when it is below its smallest number: 0 (a
        literal the compiler would call 'truncated to zero' is written as 0)."""
        return 0.0 if value and abs(value) < self.true_min / 2 else value


# tanh of a float: (1 - e)/(1 + e) with e = expf(-2|z|) from |z| = 0.55 on, e = 0 from 9.1 on
# (tanh rounds to 1 from 9.01 on, and expf would return subnormals beyond, which cost a
# hundred cycles each on x86); below, an odd polynomial (a least-squares fit in relative
# error, 1.2 u), and z itself below 2^-12, where tanh z rounds to z. Measured over every 13th
# positive float against the double tanh (tests/codegen/test_float_functions.py): at most
# 2.7 u (2^-24 |tanh z|), as glibc's tanhf; odd, tanh(-0) = -0.
FLOAT_TANH = (
    "({R} z) {{\n"
    "    {R} t = z;\n"
    "    if (isfinite(z) != 0) {{\n"
    "        const {R} a = fabsf(z);\n"
    "        if (a >= 0.55F) {{\n"
    "            const {R} e = (a < 9.1F) ? expf(-2.0F * a) : 0.0F;\n"
    "            const {R} m = (1.0F - e) / (1.0F + e);\n"
    "            t = (z < 0.0F) ? -m : m;\n"
    "        }} else if (a >= 2.44140625e-4F) {{\n"
    "            const {R} w = z * z;\n"
    "            t = z + ((z * w) * (-0.333333164F + (w * (0.13332586F + (w * (-0.0538523197F"
    " + (w * (0.0210717097F + (w * -0.00627427828F)))))))));\n"
    "        }} else {{\n"
    "            t = z;\n"
    "        }}\n"
    "    }}\n"
    "    return t;\n"
    "}}"
)

PRECISIONS: Mapping[str, Precision] = {
    row.name: row
    for row in (
        Precision(
            name="double",
            c_type="double",
            sympy_type=float64,
            numpy_dtype=np.float64,
            ctypes_type=ctypes.c_double,
            unit_roundoff=2.0**-53,
            tolerance=1e-12,
            singular_ratio=1e-12,
            format="%.17g",
            function_suffix="",
            literal_suffix="",
            largest=sys.float_info.max,
            true_min=5e-324,
        ),
        Precision(
            name="float",
            c_type="float",
            sympy_type=float32,
            numpy_dtype=np.float32,
            ctypes_type=ctypes.c_float,
            unit_roundoff=2.0**-24,
            tolerance=1e-4,
            singular_ratio=1e-6,
            format="%.9g",
            function_suffix="f",
            literal_suffix="F",
            largest=3.4028234663852886e38,
            true_min=1.401298464324817e-45,
            warning_flags=("-Wdouble-promotion",),
            promote="(double)",
            helpers={"tanh": FLOAT_TANH},
            library_when="defined(__AVR__)",
        ),
    )
}
"""Name -> row. A new real type (a 16-bit float, a fixed-point type) is a row here."""

REFERENCE = PRECISIONS["double"]
"""The arithmetic of the Python law the C is compared with."""


def precision_of(real: str) -> Precision:
    """The row of ``real``, or `DesignError` naming ``real``.

    Examples
    --------
    >>> precision_of("float").literal_suffix
    'F'
    """
    try:
        return PRECISIONS[real]
    except (KeyError, TypeError):
        choices = ", ".join(PRECISIONS)
        raise DesignError("real", f"unknown precision {real!r} (one of: {choices})") from None
