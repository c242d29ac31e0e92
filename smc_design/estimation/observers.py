"""Observers and differentiators: the estimates a law uses for the states it does not measure.

Each kind is a row of `OBSERVER_KINDS`: its fields and their defaults, how many states it has,
its continuous rates and the gain conditions its guarantee needs. An observer's states are
controller states of origin ``"observer"`` (`smc_design.synthesis.states.ORIGINS`): the loop
and the generated C advance them at the controller's sample time like any other state.

The rates are written with the measured signals (the symbols of ``[measurements] outputs``),
the design's states (which `smc_design.synthesis.output_feedback` replaces by their
estimates), the inputs, the parameters and `SAMPLE_PERIOD` where the discrete update keeps
extra terms (Levant's differentiator with Taylor terms). The sampled update of every state is
``z(k+1) = z(k) + T_s * rate``; at T_s = 0 each rate is the continuous one.

Sources: Levant, "Higher-order sliding modes, differentiation and output-feedback control",
Int. J. Control 76 (2003), recursive form; Livne and Levant, "Proper discretization of
homogeneous differentiators", Automatica 50 (2014); Davila, Fridman and Levant, "Second-order
sliding-mode observer for mechanical systems", IEEE TAC 50 (2005); Gao, "Scaling and bandwidth
parameterization based controller tuning", ACC 2003; Khalil and Praly, "High-gain observers in
nonlinear feedback control", Int. J. Robust Nonlinear Control 24 (2014).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy

from ..core.errors import DesignError
from ..core.expressions import sig
from ..core.names import symbol
from ..models import ErrorModel
from ..synthesis.law import SAMPLE_PERIOD

__all__ = [
    "DISCRETIZATIONS",
    "LEVANT_ACCURACY",
    "LEVANT_LAMBDAS",
    "OBSERVER_KINDS",
    "GainCheck",
    "Observer",
    "ObserverKind",
    "ObserverSpec",
    "build_observer",
    "kind_gains",
    "levant_rates",
]

LEVANT_LAMBDAS = (1.1, 1.5, 2.0, 3.0, 5.0, 8.0)
"""lambda_0 .. lambda_5 of Levant's recursive differentiator (2003), valid for orders <= 5."""

LEVANT_ACCURACY: Mapping[int, tuple[tuple[float, ...], tuple[float, ...]]] = {
    1: ((5.74, 3.59), (1.04, 1.40)),
    2: ((9.1, 6.92, 4.29), (1.14, 1.91, 1.93)),
    3: ((15.9, 16.3, 13.2, 5.83), (1.2, 3.1, 3.9, 2.8)),
    4: ((62.0, 82.0, 72.0, 33.0, 8.3), (1.25, 5.0, 9.2, 8.3, 4.0)),
    5: ((2.4e3, 3.1e3, 2.6e3, 1.05e3, 202.0, 20.7), (1.4, 8.5, 25.5, 32.0, 19.0, 6.2)),
}
"""Order n -> (mu_i sampled, mu_i with noise), i = 0..n: the accuracy constants of the
standard gains with Taylor terms, measured by `smc-design bounds --differentiator` (its test
signal, uniform noise): |z_i - f^(i)| <= mu_i L T^(n+1-i) sampled without noise, and
mu_i L^(i/(n+1)) eps^((n+1-i)/(n+1)) with noise |eta| <= eps. Measured, not proven: they
hold where |f^(n+1)| <= L, for signals like the test signal."""

DISCRETIZATIONS = ("taylor", "euler")
"""How a Levant differentiator advances at a sample: ``taylor`` adds the terms
T^s/s! z_(j+s) of Livne and Levant (2014), which keep the continuous accuracy orders; ``euler``
is z + T v."""


@dataclass(frozen=True)
class GainCheck:
    """A condition the observer's guarantee needs, checked at the design's values.

    Attributes
    ----------
    text
        The condition, in words and symbols (``k2 > L``).
    holds
        Whether it holds at the design's parameter values.
    source
        Where it comes from.
    """

    text: str
    holds: bool
    source: str


@dataclass(frozen=True)
class ObserverSpec:
    """A validated ``[[observers]]`` table, as the rows' builders take it.

    Attributes
    ----------
    name
        The observer's name: its states are ``<name>_z0``, ``<name>_z1``, ...
    kind
        A key of `OBSERVER_KINDS`.
    signal
        The measured output it reads (``None`` for ``custom``).
    order
        The kind's order (see the row), ``None`` for ``custom``.
    estimates
        The names its states stand for, first state first; states past the list are internal.
    gains
        Gain name -> a number or a parameter symbol (sympy).
    values
        Gain name -> its value at the design's parameters (for the gain checks).
    options
        Other validated fields (``discretization``, ``input``, ``use_model``, custom rates).
    """

    name: str
    kind: str
    signal: str | None
    order: int | None
    estimates: tuple[str, ...]
    gains: Mapping[str, sympy.Expr]
    values: Mapping[str, float]
    options: Mapping[str, object] = field(default_factory=dict)

    @property
    def signal_symbol(self) -> sympy.Symbol:
        """The measured signal's symbol."""
        return symbol(self.signal or "")

    def state(self, i: int) -> sympy.Symbol:
        """The symbol of the observer's state ``i``."""
        return symbol(f"{self.name}_z{i}")


@dataclass(frozen=True)
class Observer:
    """One observer of a design: its states, their rates, what they estimate.

    Attributes
    ----------
    name, kind, signal
        As in `ObserverSpec`.
    states
        The names of its states (controller states of origin ``"observer"``).
    rates
        d/dt of each state; where ``T_s`` appears the sampled update keeps extra terms and
        T_s = 0 gives the continuous rate.
    estimates
        Estimated name -> the state that holds it.
    disturbance
        The state that holds the estimated total disturbance (``eso``), else ``None``.
    checks
        The gain conditions of its guarantee, checked at the design's values.
    initial
        Each state's value at t = 0.
    starts
        State -> the measured signal it starts from (z_0 of an observer without ``initial``
        starts at the first measurement of its signal).
    """

    name: str
    kind: str
    signal: str | None
    states: tuple[str, ...]
    rates: tuple[sympy.Expr, ...]
    estimates: dict[str, str]
    disturbance: str | None = None
    checks: tuple[GainCheck, ...] = ()
    initial: tuple[float, ...] = ()
    starts: dict[str, str] = field(default_factory=dict)
    order: int | None = None
    values: Mapping[str, float] = field(default_factory=dict)
    discretization: str | None = None

    def accuracy_bound(self, state: str, period: float, eps: float) -> float | None:
        """The documented bound on the estimation error of ``state`` (one of a Taylor-
        discretized Levant differentiator's z_i) at sample period ``period`` and noise bound
        ``eps``: mu_i L T^(n+1-i) + mu_i' L^(i/(n+1)) eps^((n+1-i)/(n+1)) with the measured
        constants of `LEVANT_ACCURACY`; ``None`` for other kinds and for Euler.

        Examples
        --------
        >>> o = Observer("d", "levant", "f", ("d_z0", "d_z1", "d_z2"), (), {}, order=2,
        ...              values={"L": 100.0}, discretization="taylor")
        >>> round(o.accuracy_bound("d_z1", 1e-3, 0.0), 6)
        0.000692
        """
        if self.kind != "levant" or self.discretization != "taylor" or self.order is None:
            return None
        n, i = self.order, self.states.index(state)
        sampled, noisy = LEVANT_ACCURACY[n]
        big_l = self.values["L"]
        return sampled[i] * big_l * period ** (n + 1 - i) + noisy[i] * big_l ** (
            i / (n + 1)
        ) * eps ** ((n + 1 - i) / (n + 1))

    def continuous_rates(self) -> tuple[sympy.Expr, ...]:
        """The rates of the continuous-time observer (T_s = 0)."""
        return tuple(r.xreplace({SAMPLE_PERIOD: sympy.Integer(0)}) for r in self.rates)


@dataclass(frozen=True)
class ObserverKind:
    """A row of `OBSERVER_KINDS`.

    Attributes
    ----------
    name
        The ``kind`` of the table.
    meaning
        What it is, in words.
    orders
        The accepted ``order`` values (empty: the kind has no order).
    default_order
        The order when none is given (``None``: ``order`` is required).
    gains
        Gain name -> its default as a function of the other gains and the order (``None``:
        the gain is required).
    options
        The other fields the table accepts.
    states
        The number of states for an order.
    build
        `ObserverSpec` and the error model -> the rates and checks.
    source
        Where the equations come from.
    """

    name: str
    meaning: str
    orders: tuple[int, ...]
    default_order: int | None
    gains: Mapping[str, Callable[[Mapping[str, sympy.Expr], int], sympy.Expr] | None]
    options: tuple[str, ...]
    states: Callable[[int], int]
    build: Callable[[ObserverSpec, ErrorModel], tuple[list[sympy.Expr], list[GainCheck]]]
    source: str


# -- Levant's differentiator -----------------------------------------------------------------


def levant_rates(
    f: sympy.Expr,
    z: list[sympy.Symbol],
    big_l: sympy.Expr,
    lambdas: list[sympy.Expr],
    taylor: bool,
) -> list[sympy.Expr]:
    """The rates of Levant's recursive differentiator of order n = len(z) - 1 on signal f.

    ``lambdas[k]`` is lambda_k (lambda_n acts on z_0). In the recursive form the error of
    level i, z_i - v_(i-1), is minus the correction of level i - 1, so every correction is a
    power of e = z_0 - f: with e_i = A_i sig(e, r_i), A_0 = r_0 = 1 and p_i = (n-i)/(n+1-i),
    the correction of level i is -lambda_(n-i) L^(1/(n+1-i)) A_i^(p_i) sig(e, r_i p_i) (sgn
    at the last level) and A_(i+1), r_(i+1) follow from it. This is the same law, written so
    that one |e| and one sgn e serve every level. With ``taylor``, the rate of z_j holds the
    extra terms sum_(s=2..n-j) T_s^(s-1)/s! z_(j+s), so that z + T_s rate is the update of
    Livne and Levant (2014).

    Examples
    --------
    >>> f, z0, z1 = sympy.symbols("f z0 z1", real=True)
    >>> rates = levant_rates(f, [z0, z1], sympy.Integer(4), [sympy.Float(1.1), sympy.Float(1.5)],
    ...                      True)
    >>> [float(r.subs({f: 1.0, z0: 0.75, z1: 2.0})) for r in rates]  # z0 - f = -1/4
    [3.5, 4.4]
    """
    n = len(z) - 1
    e = z[0] - f
    # numbers in 30 digits: an integer L left L^(1/(k+1)) a radical, and the powers of
    # products of radicals over the levels took sympy minutes (L = 50 did not derive; 100
    # did); each gain is then the double nearest its value
    big_l = _precise(big_l)
    lambdas = [_precise(g) for g in lambdas]
    scale: sympy.Expr = sympy.Integer(1)  # A_i
    power: sympy.Expr = sympy.Integer(1)  # r_i
    rates: list[sympy.Expr] = []
    for i in range(n + 1):
        k = n - i  # the gain lambda_k acts at level i
        p = sympy.Rational(k, k + 1)
        gain = lambdas[k] * big_l ** sympy.Rational(1, k + 1) * scale**p
        shown = sympy.Float(gain, 15) if gain.is_number else gain
        correction = -shown * (sig(e, power * p) if k else sympy.sign(e))
        rates.append(correction + (z[i + 1] if i < n else 0))
        scale, power = gain, power * p  # e_(i+1) = -correction
    if taylor:
        t = SAMPLE_PERIOD
        rates = [
            rate
            + sum(
                (t ** (s - 1) / sympy.factorial(s) * z[j + s] for s in range(2, n - j + 1)),
                sympy.Integer(0),
            )
            for j, rate in enumerate(rates)
        ]
    return rates


def _precise(value: sympy.Expr) -> sympy.Expr:
    """A number as a sympy Float of 30 digits (a gain named by a parameter stays its
    symbol)."""
    return sympy.Float(value, 30) if value.is_number else value


def _levant(spec: ObserverSpec, model: ErrorModel) -> tuple[list[sympy.Expr], list[GainCheck]]:
    n = spec.order or 1
    z = [spec.state(i) for i in range(n + 1)]
    lambdas = [spec.gains[f"lambda{k}"] for k in range(n + 1)]
    taylor = spec.options.get("discretization", "taylor") == "taylor"
    rates = levant_rates(spec.signal_symbol, z, spec.gains["L"], lambdas, taylor)
    source = "Levant 2003: the standard gains are proven for n <= 5 with lambda_0 > 1"
    checks = [GainCheck("lambda_0 > 1", spec.values["lambda0"] > 1, source)]
    return rates, checks


def _levant_lambda(k: int) -> Callable[[Mapping[str, sympy.Expr], int], sympy.Expr]:
    return lambda gains, order: sympy.Float(LEVANT_LAMBDAS[k])


# -- the super-twisting observer of a mechanical system --------------------------------------


def _chain_rate(model: ErrorModel, position: str, velocity: str, field: str) -> sympy.Expr:
    """The model's rate of ``velocity``, after checking position' = velocity in the model."""
    names = model.state_names
    for name in (position, velocity):
        if name not in names:
            raise DesignError(field, f"{name!r} is not a state of the model")
    p, v = names.index(position), names.index(velocity)
    if sympy.simplify(model.dynamics[p] - model.states[v]) != 0:
        raise DesignError(
            field,
            f"the model does not have {position}' = {velocity} (it has {position}' ="
            f" {model.dynamics[p]}): this observer is for a mechanical pair (position, velocity)",
        )
    return model.dynamics[v]


def _sta_observer(
    spec: ObserverSpec, model: ErrorModel
) -> tuple[list[sympy.Expr], list[GainCheck]]:
    position, velocity = spec.estimates[0], spec.estimates[1]
    field = f"observers.{spec.name}.estimates"
    if position != spec.signal:
        raise DesignError(field, f"the first estimate is the measured position {spec.signal!r}")
    acceleration = _chain_rate(model, position, velocity, field)
    z0, z1 = spec.state(0), spec.state(1)
    error = spec.signal_symbol - z0
    k1, k2 = spec.gains["k1"], spec.gains["k2"]
    rates = [
        z1 + k1 * sig(error, sympy.Rational(1, 2)),
        acceleration.xreplace({symbol(velocity): z1}) + k2 * sympy.sign(error),
    ]
    values = spec.values
    big_l, a, lam = values["L"], values["k2"], values["k1"]
    # with p -> 0 in lambda > sqrt(2/(alpha - f+)) (alpha + f+) (1 + p)/(1 - p)
    needed = math.sqrt(2 / (a - big_l)) * (a + big_l) if a > big_l else math.inf
    source = "Davila, Fridman and Levant 2005, Theorem 1 (L is their f+)"
    checks = [
        GainCheck(f"k2 > L ({a:.4g} > {big_l:.4g})", a > big_l, source),
        GainCheck(
            f"k1 > sqrt(2/(k2 - L)) (k2 + L) ({lam:.4g} > {needed:.4g})", lam > needed, source
        ),
    ]
    return rates, checks


# -- the extended state observer -------------------------------------------------------------


def _eso(spec: ObserverSpec, model: ErrorModel) -> tuple[list[sympy.Expr], list[GainCheck]]:
    n = spec.order or 2
    z = [spec.state(i) for i in range(n + 1)]
    omega, b0 = spec.gains["omega"], spec.gains["b0"]
    u = symbol(str(spec.options["input"]))
    error = spec.signal_symbol - z[0]
    rates = []
    for i in range(n + 1):
        beta = sympy.binomial(n + 1, i + 1) * omega ** (i + 1)
        rate = beta * error + (z[i + 1] if i < n else 0)
        if i == n - 1:
            rate = rate + b0 * u
        rates.append(rate)
    source = "Gao 2003: the gains C(n+1, i) omega^i place every pole at -omega"
    checks = [GainCheck("omega > 0", spec.values["omega"] > 0, source)]
    return rates, checks


# -- Khalil's high-gain observer -------------------------------------------------------------


def _high_gain(spec: ObserverSpec, model: ErrorModel) -> tuple[list[sympy.Expr], list[GainCheck]]:
    n = spec.order or 2
    z = [spec.state(i) for i in range(n)]
    epsilon = spec.gains["epsilon"]
    error = spec.signal_symbol - z[0]
    model_rate: sympy.Expr = sympy.Integer(0)
    if spec.options.get("use_model", True) and len(spec.estimates) == n:
        names = model.state_names
        if all(e in names for e in spec.estimates):
            field = f"observers.{spec.name}.estimates"
            for a, b in zip(spec.estimates, spec.estimates[1:]):
                _chain_rate(model, a, b, field)
            model_rate = model.dynamics[names.index(spec.estimates[-1])]
            model_rate = model_rate.xreplace(
                {symbol(e): z[i] for i, e in enumerate(spec.estimates)}
            )
    rates = []
    for i in range(n):
        rate = spec.gains[f"alpha{i + 1}"] / epsilon ** (i + 1) * error
        rates.append(rate + (z[i + 1] if i < n - 1 else model_rate))
    coefficients = [1.0, *(spec.values[f"alpha{i + 1}"] for i in range(n))]
    hurwitz = bool(np.all(np.real(np.roots(coefficients)) < 0))
    source = "Khalil and Praly 2014: s^n + alpha_1 s^(n-1) + ... + alpha_n Hurwitz"
    checks = [GainCheck("s^n + alpha_1 s^(n-1) + ... + alpha_n is Hurwitz", hurwitz, source)]
    return rates, checks


def _binomial_alpha(i: int) -> Callable[[Mapping[str, sympy.Expr], int], sympy.Expr]:
    return lambda gains, order: sympy.binomial(order, i)


# -- custom rates ----------------------------------------------------------------------------


def _custom(spec: ObserverSpec, model: ErrorModel) -> tuple[list[sympy.Expr], list[GainCheck]]:
    rates = spec.options["rates"]
    assert isinstance(rates, tuple)
    return list(rates), []


OBSERVER_KINDS: Mapping[str, ObserverKind] = {
    row.name: row
    for row in (
        ObserverKind(
            name="levant",
            meaning="Levant's robust exact differentiator of order n (z_i -> f^(i))",
            orders=(1, 2, 3, 4, 5),
            default_order=None,
            gains={"L": None, **{f"lambda{k}": _levant_lambda(k) for k in range(6)}},
            options=("discretization",),
            states=lambda n: n + 1,
            build=_levant,
            source="Levant 2003 (recursive form); Livne and Levant 2014 (Taylor terms)",
        ),
        ObserverKind(
            name="sta_observer",
            meaning="the super-twisting observer of a (position, velocity) pair, with the model",
            orders=(),
            default_order=None,
            gains={
                "L": None,
                "k1": lambda g, n: 5 * sympy.sqrt(g["L"]),
                "k2": lambda g, n: 2 * g["L"],
            },
            options=(),
            states=lambda n: 2,
            build=_sta_observer,
            source="Davila, Fridman and Levant 2005",
        ),
        ObserverKind(
            name="eso",
            meaning="the linear extended state observer of y^(n) = f + b0 u (z_n -> f)",
            orders=(1, 2, 3, 4),
            default_order=2,
            gains={"omega": None, "b0": None},
            options=("input",),
            states=lambda n: n + 1,
            build=_eso,
            source="Gao 2003 (bandwidth parametrization)",
        ),
        ObserverKind(
            name="high_gain",
            meaning="Khalil's high-gain observer of a chain of n states (alpha_i / epsilon^i)",
            orders=(1, 2, 3, 4, 5),
            default_order=2,
            gains={"epsilon": None, **{f"alpha{i}": _binomial_alpha(i) for i in range(1, 6)}},
            options=("use_model",),
            states=lambda n: n,
            build=_high_gain,
            source="Khalil and Praly 2014",
        ),
        ObserverKind(
            name="custom",
            meaning="rates written as expressions of its states, measurements, inputs, parameters",
            orders=(),
            default_order=None,
            gains={},
            options=("states",),
            states=lambda n: 0,
            build=_custom,
            source="the design file",
        ),
    )
}
"""Observer kind -> its row. A new kind is a builder and a row here."""


def kind_gains(kind: ObserverKind, order: int | None) -> list[str]:
    """The gain names a kind uses at an order (``lambda0..lambda_n``, ``alpha1..alpha_n``)."""
    names = []
    for name in kind.gains:
        if name.startswith("lambda") and int(name[6:]) > (order or 0):
            continue
        if name.startswith("alpha") and int(name[5:]) > (order or 0):
            continue
        names.append(name)
    return names


DOUBLE_MAX = float(np.finfo(float).max)


def _refuse_gains_beyond_a_double(spec: ObserverSpec, rates: Sequence[sympy.Expr]) -> None:
    """Refuse by name an observer whose gains, at the design's values, are beyond a double
    (omega = 1e200 makes an ESO's omega^3 = 1e600): the run filled the observer with nan
    and blamed the simulation."""
    values = {
        gain: sympy.Float(spec.values[name])
        for name, gain in spec.gains.items()
        if gain is not None and not gain.is_number and name in spec.values
    }
    for rate in rates:
        numbers = [abs(a) for a in rate.xreplace(values).atoms(sympy.Number) if a.is_finite]
        largest = max(numbers, default=sympy.Integer(0))
        if largest > DOUBLE_MAX:
            shown = ", ".join(f"{k} = {v:.4g}" for k, v in spec.values.items())
            raise DesignError(
                f"observers.{spec.name}",
                f"its gains at the design's values ({shown}) are beyond a double: a"
                f" coefficient of its rates is {sympy.Float(largest, 3)} (at most 1.8e308)",
            )


def build_observer(
    spec: ObserverSpec, model: ErrorModel, initial: tuple[float, ...] | None = None
) -> Observer:
    """The observer of a validated table: its states, rates and checks.

    Examples
    --------
    >>> from smc_design.models import custom_model
    >>> model = custom_model({"states": ["e1", "e2"], "inputs": ["u"],
    ...                       "dynamics": ["e2", "u"]}, {}, {})
    >>> spec = ObserverSpec("d", "levant", "e1", 1, ("e1", "e2"),
    ...                     {"L": sympy.Integer(4), "lambda0": sympy.Float(1.1),
    ...                      "lambda1": sympy.Float(1.5)},
    ...                     {"L": 4.0, "lambda0": 1.1, "lambda1": 1.5})
    >>> build_observer(spec, model).states
    ('d_z0', 'd_z1')
    """
    row = OBSERVER_KINDS[spec.kind]
    rates, checks = row.build(spec, model)
    _refuse_gains_beyond_a_double(spec, rates)
    states = tuple(f"{spec.name}_z{i}" for i in range(len(rates)))
    if spec.kind == "custom":
        states = tuple(str(n) for n in spec.options["names"])  # type: ignore[union-attr]
    estimates = {name: states[i] for i, name in enumerate(spec.estimates) if name}
    disturbance = states[-1] if spec.kind == "eso" else None
    return Observer(
        name=spec.name,
        kind=spec.kind,
        signal=spec.signal,
        states=states,
        rates=tuple(rates),
        estimates=estimates,
        disturbance=disturbance,
        checks=tuple(checks),
        initial=initial if initial is not None else (0.0,) * len(states),
        starts={states[0]: spec.signal} if initial is None and spec.signal else {},
        order=spec.order,
        values=dict(spec.values),
        discretization=str(spec.options["discretization"])
        if "discretization" in spec.options
        else None,
    )
