"""Reaching laws sdot = R(s), as rows of one table behind a small configured object.

A row may declare controller states of its own (one set per surface): then sdot = R(s, c)
and c' = rates(s, c), and the derived law carries c as controller states, which simulation,
bounds and code generation take from the row (named ``<state><surface number>``, e.g. ``z1``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from ..core.backends import SYMPY, Ops
from .lyapunov import sta_certificate
from .smoothing import Smoothing

__all__ = [
    "LAW_DISCRETIZATIONS",
    "REACHING_LAWS",
    "Discretization",
    "GainCondition",
    "KeySpec",
    "ReachingLaw",
    "ReachingLawKind",
    "estimate_state_names",
    "to_backend",
    "with_disturbance_estimate",
]


@dataclass(frozen=True)
class KeySpec:
    """One key of a reaching law in the design file.

    Attributes
    ----------
    role
        ``"gain"`` (a number or parameter name, > 0), ``"power"`` (a number or ``"p/q"``) or
        ``"bound"`` (a number or parameter name, >= 0: a bound the design states about its
        perturbation, checked against the gains, not used by the law).
    count
        ``None`` for a scalar, else the length of the list the key takes.
    ranges
        For powers: the open interval each entry must lie in.
    optional
        The key may be left out.
    """

    role: str
    count: int | None = None
    ranges: tuple[tuple[float, float], ...] = ()
    optional: bool = False


Values = Mapping[str, Sequence[Any]]


@dataclass(frozen=True)
class ReachingLawKind:
    """One row of the reaching-law table.

    Attributes
    ----------
    name
        The design-file name (``reaching.law``).
    keys
        The keys the law takes, in order.
    rate
        ``rate(s, values, sm, ops, *c)``: R(s, c), with ``values[key]`` a list of the key's
        entries, ``sm`` the smoothed sign of ``s``, ``ops`` the backend's operations and ``c``
        the row's controller states (none for a first-order law).
    formula
        The law in words, for documentation.
    states
        Base names of the row's controller states (``("z",)`` gives ``z1`` on surface 1).
    state_rates
        ``state_rates(s, values, sm, ops, *c)``: the tuple of c', one per state.
    conditions
        ``conditions(numbers) -> [GainCondition]``: what the gains must satisfy for the
        law's guarantee, with ``numbers[key]`` the key's entries as floats (optional keys
        absent when not given).
    implicit
        ``implicit(s, values, T, *c) -> (R, c_rates)``: the implicit (backward Euler) update
        of the ideal law over one sample period T, in sympy: the rate R = (s_next - s)/T that
        the sampled command imposes, and the rates (c_next - c)/T of the states. ``None``
        when the row has none.
    """

    name: str
    keys: Mapping[str, KeySpec]
    rate: Callable[..., Any]
    formula: str
    states: tuple[str, ...] = ()
    state_rates: Callable[..., tuple[Any, ...]] | None = None
    conditions: Callable[[Mapping[str, Sequence[float]]], list[GainCondition]] | None = None
    implicit: Callable[..., tuple[Any, tuple[Any, ...]]] | None = None


@dataclass(frozen=True)
class GainCondition:
    """One condition on a law's gains: its formula in words, and whether the gains meet it."""

    text: str
    holds: bool


def _double_power(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    (a1, a2), (r1, r2) = v["alpha"], v["power"]
    magnitude = ops.abs(s)
    return -a1 * magnitude**r1 * sm - a2 * magnitude**r2 * sm


def _half(ops: Ops) -> Any:
    return sympy.Rational(1, 2) if ops is SYMPY else 0.5


def _super_twisting(s: Any, v: Values, sm: Any, ops: Ops, z: Any) -> Any:
    return -v["k1"][0] * ops.abs(s) ** _half(ops) * sm + z


def _generalized_phi1(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    return ops.abs(s) ** _half(ops) * sm + v["k3"][0] * s


def _generalized_phi2(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    """phi1 * dphi1/ds = sm/2 + 3/2 k3 |s|^(1/2) sm + k3^2 s (sm in place of sgn)."""
    k3 = v["k3"][0]
    return sm / 2 + 3 * k3 / 2 * ops.abs(s) ** _half(ops) * sm + k3**2 * s


def _twisting_conditions(numbers: Mapping[str, Sequence[float]]) -> list[GainCondition]:
    """With |d/dt of the matched perturbation| <= L: k2 > L is necessary (z moves at most at
    k2); sufficient is a quadratic Lyapunov function V = zeta'P zeta whose rate stays negative
    for every such perturbation (the S-procedure, `smc_design.synthesis.lyapunov`). Both
    are free of the unit of s: scaling s by c scales k1 by c^(1/2), k2 and L by c, and neither
    verdict moves. (The k1 (5 L k1 + 4 L^2)/(2 k1^2 - 8 L) of earlier versions added terms of
    different units and flipped with the unit.)"""
    k1, k2 = numbers["k1"][0], numbers["k2"][0]
    if "L" not in numbers:
        return []
    bound = numbers["L"][0]
    out = [GainCondition(f"k2 > L ({k2:g} > {bound:g})", k2 > bound)]
    # past a few sqrt(k2) a larger k1 does not lower the certificate's rate (measured: 1 - L/k2
    # from k1 = 3 sqrt(k2) to 1e6 sqrt(k2)), while the search loses double precision near
    # k1^2/k2 = 1e12: the verdict is taken at k1 = min(k1, 1e3 sqrt(k2))
    certificate = sta_certificate(min(k1, 1e3 * math.sqrt(k2)), k2, bound)
    out.append(
        GainCondition(
            "a quadratic Lyapunov certificate against L (V = zeta'P zeta, S-procedure: best"
            f" rate found {certificate.rate:.3g}, needs > 0)",
            certificate.holds,
        )
    )
    return out


def _implicit_super_twisting(s: Any, v: Values, period: Any, z: Any) -> tuple[Any, tuple[Any, ...]]:
    """Backward Euler of the STA with the set-valued sign (Brogliato, Polyakov and Efimov
    2020): s_next = w - T k1 |s_next|^(1/2) g - T^2 k2 g, z_next = z - T k2 g, with
    w = s + T z and g in Sgn(s_next). If |w| <= T^2 k2: s_next = 0, g = w/(T^2 k2), and the
    rate is -s/T. Else g = sgn(w), |s_next|^(1/2) = (-T k1 + sqrt(T^2 k1^2 + 4 (|w| -
    T^2 k2)))/2, and the rate (s_next - s)/T is written z - k1 |s_next|^(1/2) g - T k2 g,
    which the implicit equation makes equal and which has no cancellation in float."""
    k1, k2 = v["k1"][0], v["k2"][0]
    w = s + period * z
    inside = sympy.Abs(w) <= period**2 * k2
    root = (-period * k1 + sympy.sqrt(period**2 * k1**2 + 4 * (sympy.Abs(w) - period**2 * k2))) / 2
    g = sympy.Piecewise((w / (period**2 * k2), inside), (sympy.sign(w), True))
    rate = sympy.Piecewise(
        (-s / period, inside), (z - k1 * root * sympy.sign(w) - period * k2 * sympy.sign(w), True)
    )
    return rate, (-k2 * g,)


def with_disturbance_estimate(
    s: Any,
    update: tuple[Any, tuple[Any, ...]],
    period: Any,
    prediction: Any,
    primed: Any,
) -> tuple[Any, tuple[Any, ...]]:
    """An implicit update with the one-step estimate of the perturbation of s (sympy).

    The implicit super-twisting update settles at s ~ T d for a perturbation d of sdot: its
    integral state cancels d one sample late. The estimate removes that lag. The update
    predicts the next sample of s, p = s + T v from the commanded rate v; at the next sample
    d_hat = (s - p)/T is the perturbation over the last period, and the command is
    v = R - d_hat with (R, z_rate) the implicit update. The loop is then the implicit update
    perturbed by T (d_k - d_{k-1}) = O(L T^2) instead of T d_k: the band of s is O(L T^2)
    again while the command stays that of the implicit law (no numerical chattering).
    ``primed`` is 0 before the first sample (no prediction yet: d_hat = 0) and 1 after; both
    extra states advance by explicit Euler over T to their next values, as every controller
    state of a sampled law does. Our own derivation of the idea of Seeber and Andritsch
    (Automatica 173, 2025): it assumes the command is applied (a saturated actuator's deficit
    enters d_hat).

    Parameters
    ----------
    s
        The surface.
    update
        (R, state rates) of the row's implicit update.
    period
        The sample period T.
    prediction, primed
        The two states the estimate adds (`estimate_state_names`).

    Returns
    -------
    tuple
        The commanded rate v and the rates of the row's states followed by those of
        ``prediction`` and ``primed``.

    Examples
    --------
    >>> import sympy
    >>> s, r, T, p, q = sympy.symbols("s R T p q", real=True)
    >>> v, rates = with_disturbance_estimate(s, (r, ()), T, p, q)
    >>> v
    R - q*(-p + s)/T
    >>> sympy.simplify(p + T * rates[0] - (s + T * v))
    0
    """
    rate, state_rates = update
    commanded = rate - primed * (s - prediction) / period
    return commanded, (
        *state_rates,
        (s + period * commanded - prediction) / period,
        (1 - primed) / period,
    )


def estimate_state_names(surface: int) -> tuple[str, str]:
    """The two controller states the disturbance estimate adds on surface ``surface``
    (0-based): the prediction of s and the flag that it exists.

    Examples
    --------
    >>> estimate_state_names(0)
    ('s1_pred', 's1_primed')
    """
    return f"s{surface + 1}_pred", f"s{surface + 1}_primed"


@dataclass(frozen=True)
class Discretization:
    """One row of ``[controller] discretization``: how the sampled law updates its reaching
    laws.

    Attributes
    ----------
    name
        The design file's value.
    implicit
        The reaching laws' implicit (backward Euler) update replaces R(s) (the law then
        depends on the sample period T_s).
    estimate
        The update subtracts the one-step estimate of the perturbation of s
        (`with_disturbance_estimate`).
    summary
        One line for the docs and errors.
    """

    name: str
    implicit: bool
    estimate: bool
    summary: str


LAW_DISCRETIZATIONS: Mapping[str, Discretization] = {
    row.name: row
    for row in (
        Discretization(
            "explicit", False, False, "the continuous law at each sample, its states by Euler"
        ),
        Discretization(
            "implicit", True, False, "the reaching laws' backward Euler update (band O(T))"
        ),
        Discretization(
            "implicit_estimate",
            True,
            True,
            "the implicit update with the one-step perturbation estimate (band O(T^2))",
        ),
    )
}


def _generalized_conditions(numbers: Mapping[str, Sequence[float]]) -> list[GainCondition]:
    """The generalized law's z moves at phi2 = sgn(s)/2 + ... near s = 0: at most k2/2, so the
    super-twisting conditions apply to (k1, k2/2), its limit as k3 -> 0."""
    halved = {**numbers, "k2": [numbers["k2"][0] / 2]}
    return [
        GainCondition(
            c.text.replace("k2", "k2/2", 1) if c.text.startswith("k2") else c.text, c.holds
        )
        for c in _twisting_conditions(halved)
    ]


# the rates are named functions, not lambdas, so that a design (which holds its row) pickles
def _constant(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    return -v["k"][0] * sm


def _exponential(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    return -v["k"][0] * sm - v["q"][0] * s


def _power_rate(s: Any, v: Values, sm: Any, ops: Ops) -> Any:
    return -v["k"][0] * ops.abs(s) ** v["power"][0] * sm


def _twisting_state_rate(s: Any, v: Values, sm: Any, ops: Ops, z: Any) -> tuple[Any]:
    return (-v["k2"][0] * sm,)


def _generalized_rate(s: Any, v: Values, sm: Any, ops: Ops, z: Any) -> Any:
    return -v["k1"][0] * _generalized_phi1(s, v, sm, ops) + z


def _generalized_state_rate(s: Any, v: Values, sm: Any, ops: Ops, z: Any) -> tuple[Any]:
    return (-v["k2"][0] * _generalized_phi2(s, v, sm, ops),)


REACHING_LAWS: Mapping[str, ReachingLawKind] = {
    row.name: row
    for row in (
        ReachingLawKind(
            "constant",
            {"k": KeySpec("gain")},
            _constant,
            "-k sm(s)",
        ),
        ReachingLawKind(
            "exponential",
            {"k": KeySpec("gain"), "q": KeySpec("gain")},
            _exponential,
            "-k sm(s) - q s",
        ),
        ReachingLawKind(
            "power_rate",
            {"k": KeySpec("gain"), "power": KeySpec("power", None, ((0.0, 1.0),))},
            _power_rate,
            "-k |s|^r sm(s), 0 < r < 1",
        ),
        ReachingLawKind(
            "double_power",
            {
                "alpha": KeySpec("gain", 2),
                "power": KeySpec("power", 2, ((0.0, 1.0), (1.0, math.inf))),
            },
            _double_power,
            "-a1 |s|^r1 sm(s) - a2 |s|^r2 sm(s), 0 < r1 < 1 < r2",
        ),
        ReachingLawKind(
            "super_twisting",
            {"k1": KeySpec("gain"), "k2": KeySpec("gain"), "L": KeySpec("bound", optional=True)},
            _super_twisting,
            "-k1 |s|^(1/2) sm(s) + z, z' = -k2 sm(s)",
            states=("z",),
            state_rates=_twisting_state_rate,
            conditions=_twisting_conditions,
            implicit=_implicit_super_twisting,
        ),
        ReachingLawKind(
            "generalized_super_twisting",
            {
                "k1": KeySpec("gain"),
                "k2": KeySpec("gain"),
                "k3": KeySpec("gain"),
                "L": KeySpec("bound", optional=True),
            },
            _generalized_rate,
            "-k1 phi1(s) + z, z' = -k2 phi2(s); phi1 = |s|^(1/2) sm(s) + k3 s,"
            " phi2 = phi1 dphi1/ds",
            states=("z",),
            state_rates=_generalized_state_rate,
            conditions=_generalized_conditions,
        ),
    )
}


def to_backend(value: Any, symbols: Mapping[sympy.Symbol, Any] | None = None) -> Any:
    """A gain, exponent or constant for a numeric backend: a float, or the symbol's stand-in."""
    if not isinstance(value, sympy.Basic):
        return value
    if value.is_number:
        return float(value)
    if symbols is not None and value in symbols:
        return symbols[value]
    raise ValueError(f"no value given for the symbolic entry {value}")


@dataclass(frozen=True)
class ReachingLaw:
    """A reaching law of the table with its gains and exponents.

    Parameters
    ----------
    kind
        The table row.
    values
        For every key of the row, its entries: gains as sympy symbols or numbers, powers as
        sympy numbers.

    Examples
    --------
    >>> import sympy
    >>> s, a1, a2 = sympy.symbols("s a1 a2", real=True)
    >>> law = ReachingLaw(REACHING_LAWS["double_power"],
    ...                   {"alpha": (a1, a2), "power": (sympy.Rational(1, 2), 2)})
    >>> law.rate(s)
    -a1*sqrt(Abs(s))*sign(s) - a2*s**2*sign(s)
    """

    kind: ReachingLawKind
    values: Mapping[str, tuple[Any, ...]]

    @property
    def name(self) -> str:
        """The law's table name."""
        return self.kind.name

    def rate(
        self,
        s: Any,
        smoothing: Smoothing | None = None,
        ops: Ops = SYMPY,
        symbols: Mapping[sympy.Symbol, Any] | None = None,
        states: Sequence[Any] = (),
    ) -> Any:
        """R(s, c) with ``smoothing`` in place of sign (the ideal sign when ``None``).

        With a backend other than sympy, numeric entries become floats and parameter symbols
        are looked up in ``symbols`` (e.g. CasADi variables for the gains). ``states`` are the
        row's controller states (`state_names`), in the same backend.
        """
        return self.kind.rate(*self._arguments(s, smoothing, ops, symbols), *states)

    def state_rates(
        self,
        s: Any,
        states: Sequence[Any],
        smoothing: Smoothing | None = None,
        ops: Ops = SYMPY,
        symbols: Mapping[sympy.Symbol, Any] | None = None,
    ) -> tuple[Any, ...]:
        """d/dt of the row's controller states (empty for a first-order law)."""
        if self.kind.state_rates is None:
            return ()
        return tuple(self.kind.state_rates(*self._arguments(s, smoothing, ops, symbols), *states))

    def implicit_update(self, s: Any, period: Any, states: Sequence[Any] = ()) -> tuple[Any, ...]:
        """(R, c_rates) of the row's implicit update over the period (sympy)."""
        if self.kind.implicit is None:
            raise ValueError(f"{self.name} has no implicit discretization")
        return self.kind.implicit(s, self.values, period, *states)

    def state_names(self, surface: int) -> tuple[str, ...]:
        """The names of the row's controller states on surface ``surface`` (0-based).

        Examples
        --------
        >>> ReachingLaw(REACHING_LAWS["constant"], {"k": (1,)}).state_names(0)
        ()
        """
        return tuple(f"{base}{surface + 1}" for base in self.kind.states)

    def _arguments(
        self,
        s: Any,
        smoothing: Smoothing | None,
        ops: Ops,
        symbols: Mapping[sympy.Symbol, Any] | None,
    ) -> tuple[Any, Values, Any, Ops]:
        smoothing = smoothing or Smoothing.ideal()
        if ops is SYMPY:
            return s, self.values, smoothing(s, ops), ops
        values = {k: tuple(to_backend(v, symbols) for v in vs) for k, vs in self.values.items()}
        constant = None if smoothing.constant is None else to_backend(smoothing.constant, symbols)
        return s, values, smoothing(s, ops, constant), ops

    def numbers(self, parameters: Mapping[str, float]) -> dict[str, list[float]]:
        """Every entry as a float, parameters replaced by their values."""
        values = {sympy.Symbol(n, real=True): v for n, v in parameters.items()}
        return {k: [float(to_backend(v, values)) for v in vs] for k, vs in self.values.items()}

    def conditions(self, parameters: Mapping[str, float]) -> list[GainCondition]:
        """The row's gain conditions at these parameter values (none when the row has none).

        Examples
        --------
        >>> sta = ReachingLaw(REACHING_LAWS["super_twisting"], {"k1": (1,), "k2": (2,), "L": (3,)})
        >>> [c.holds for c in sta.conditions({})]
        [False, False]
        """
        if self.kind.conditions is None:
            return []
        return self.kind.conditions(self.numbers(parameters))

    def gains(self) -> dict[str, tuple[Any, ...]]:
        """The gain entries by key."""
        return {k: self.values[k] for k, spec in self.kind.keys.items() if spec.role == "gain"}

    def powers(self) -> tuple[sympy.Expr, ...]:
        """Every exponent of the law, in key order."""
        return tuple(
            p for k, spec in self.kind.keys.items() if spec.role == "power" for p in self.values[k]
        )

    def to_dict(self) -> dict[str, Any]:
        """The design-file form: ``{"law": ..., key: value-or-list}`` with numbers as strings."""
        out: dict[str, Any] = {"law": self.name}
        for key, spec in self.kind.keys.items():
            if key not in self.values:  # an optional key left out
                continue
            entries = [str(v) for v in self.values[key]]
            out[key] = entries if spec.count is not None else entries[0]
        return out
