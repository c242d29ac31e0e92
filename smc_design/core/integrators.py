"""Integration methods of the closed loop, as rows of one table (`METHODS`).

An explicit Runge-Kutta method is only its Butcher tableau and its stability limit on the
negative real axis (used to tell the user which dt a blow-up calls for); one pure
`ExplicitRungeKutta.step` serves every row. An error-controlled method (`Adaptive`) runs the
continuous closed loop through CasADi's integrator (SUNDIALS CVODES, variable-order BDF: it
gets through stiff transients where a fixed-step method blows up) and reports on the dt grid.

Adding a method is adding a row: an `ExplicitRungeKutta(...)` with its tableau, or an
`Adaptive(...)` with another CasADi plugin. Each row says whether the compiled batch runners
(`simulate_batch`, `tune`) can fold it; those refuse a method that cannot be folded by name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["METHODS", "Adaptive", "ExplicitRungeKutta", "Method"]

Rates = Callable[[Any, Any], Any]  # (z, t) -> dz/dt


@dataclass(frozen=True)
class ExplicitRungeKutta:
    """An explicit Runge-Kutta method given by its tableau.

    Attributes
    ----------
    name
        The ``[scenario] integrator`` name.
    order
        Order of accuracy.
    a, b, c
        The Butcher tableau: stage coefficients (lower triangular, one row per stage after
        the first), weights and nodes.
    stability
        dt |lambda| up to which the method is stable on the negative real axis.

    Examples
    --------
    >>> METHODS["euler"].step(lambda z, t: -z, 1.0, 0.0, 0.1)
    0.9
    >>> round(METHODS["rk4"].step(lambda z, t: -z, 1.0, 0.0, 0.1), 8)
    0.9048375
    """

    name: str
    order: int
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    stability: float
    foldable: bool = True
    adaptive: bool = False

    def step(self, rates: Rates, z: Any, t: Any, dt: float) -> Any:
        """z(t + dt) from z(t): the stages of the tableau, one evaluation of ``rates`` each."""
        stages = [rates(z, t)]
        for row, node in zip(self.a, self.c[1:]):
            shifted = z
            for coefficient, k in zip(row, stages):
                if coefficient:
                    shifted = shifted + dt * coefficient * k
            stages.append(rates(shifted, t + node * dt))
        total = None
        for weight, k in zip(self.b, stages):
            if weight:
                total = weight * k if total is None else total + weight * k
        return z + dt * total


@dataclass(frozen=True)
class Adaptive:
    """An error-controlled method: CasADi's integrator plugin ``plugin`` on the continuous
    loop, output on the dt grid, with the scenario's ``rtol`` and ``atol``.

    It cannot be folded into the compiled batch runners (each run is its own integration),
    and it integrates a continuous controller only (no ``sample_time``, no measurement noise).
    """

    name: str
    plugin: str
    description: str
    foldable: bool = False
    adaptive: bool = True
    stability: float = float("inf")


Method = ExplicitRungeKutta | Adaptive

METHODS: Mapping[str, Method] = {
    row.name: row
    for row in (
        ExplicitRungeKutta("euler", 1, (), (1.0,), (0.0,), 2.0),
        ExplicitRungeKutta("heun", 2, ((1.0,),), (0.5, 0.5), (0.0, 1.0), 2.0),
        ExplicitRungeKutta(
            "rk4",
            4,
            ((0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
            (1 / 6, 1 / 3, 1 / 3, 1 / 6),
            (0.0, 0.5, 0.5, 1.0),
            2.785,
        ),
        Adaptive("cvodes", "cvodes", "SUNDIALS CVODES: variable-order BDF with error control"),
    )
}
