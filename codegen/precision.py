"""The real types a controller can be generated in: one `Precision` row each, carrying every
fact the printer, the package, the verification, the rounding bound and the targets need, so
that nothing else asks which precision it is."""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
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

    def stored(self, value: float) -> float:
        """``value`` as this type stores it when it is below its smallest number: 0 (a
        literal the compiler would call 'truncated to zero' is written as 0)."""
        return 0.0 if value and abs(value) < self.true_min / 2 else value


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
