"""Angles read on the circle: the ``wrap`` function of the expression language.

A heading error is an angle: theta_e and theta_e + 2 pi are the same pose. A surface written
with the raw number (the paper's eq. 10, ``theta_e + atan(v_r*y_e)``) gives those two the
same sign of s only by luck, and from some poses turns the robot the long way round.
``wrap(z)`` is z reduced to [-pi, pi). Its derivative is 1 away from the jump at z = pi
(mod 2 pi), so a law derived with it has the partial derivatives of the unwrapped surface
and differs only in the value of s fed to the reaching law. The jump sits where s = +-pi,
the farthest point from s = 0, and the reaching law pushes s away from it on both sides.

Every back end evaluates it the same way: ``z - 2 pi floor((z + pi) / (2 pi))``, sympy with
the exact pi, CasADi and the generated C with the nearest double or float: they agree except
within rounding of the jump.
"""

from __future__ import annotations

import sympy

__all__ = ["wrap"]


class wrap(sympy.Function):  # noqa: N801 - its str() is the design-file spelling, "wrap(z)"
    """``wrap(z)``: the angle ``z`` reduced to [-pi, pi).

    Examples
    --------
    >>> z = sympy.Symbol("z", real=True)
    >>> wrap(z).diff(z)
    1
    >>> wrap(sympy.Integer(4))
    4 - 2*pi
    >>> float(wrap(sympy.pi))  # the half-open end goes to -pi
    -3.141592653589793
    """

    nargs = 1

    @classmethod
    def eval(cls, z: sympy.Expr) -> sympy.Expr | None:
        if z.is_number and z.is_finite and z.is_extended_real:
            return z - 2 * sympy.pi * sympy.floor((z + sympy.pi) / (2 * sympy.pi))
        return None

    def fdiff(self, argindex: int = 1) -> sympy.Expr:
        return sympy.S.One

    def _eval_is_extended_real(self) -> bool | None:
        return self.args[0].is_extended_real
