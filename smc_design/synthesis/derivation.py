"""Exact derivation of the equivalent-control law u = G^-1 (R(s) - a).

Along the error dynamics, sdot = ds/dx f(x, r, u) + ds/dr rdot is affine in u:
sdot = a(x, r, rdot) + G(x, r) u. Imposing the reaching law sdot = R(s) gives the linear system
G u = R(s) - a, solved here by Gaussian elimination on the symbolic matrix with the pivots
chosen numerically (no ``sympy.solve``, no ``simplify``: those took minutes on the paper's
BSMC). The result is substituted back at random points before it is returned.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np
import sympy
from sympy.matrices.utilities import dotprodsimp

from ..core.backends import sympy_to_casadi
from ..core.errors import DesignError
from ..core.expressions import tree_size
from ..core.names import symbol
from ..models import ErrorModel
from .conditioning import relative_determinant
from .law import SAMPLE_PERIOD, TIME_SYMBOL, ControlLaw, Verification
from .reaching import (
    LAW_DISCRETIZATIONS,
    ReachingLaw,
    estimate_state_names,
    with_disturbance_estimate,
)
from .smoothing import Smoothing
from .states import ControllerState, rates_of, states_of

__all__ = [
    "SurfaceRates",
    "derive_law",
    "law_singularities",
    "piecewise_derivative",
    "singular_factors",
    "surface_rates",
]

VERIFY_POINTS = 64
VERIFY_TOLERANCE = 1e-9
# |det G| over its typical size (smc_design.synthesis.conditioning): below CONDITIONED_RATIO a
# point is too close to singular to check the law at; nowhere above AUTHORITY_RATIO, G is singular.
CONDITIONED_RATIO = 1e-6
AUTHORITY_RATIO = 1e-12
_SEED = 1458  # the paper's article number: any fixed seed makes the check reproducible


class SurfaceRates:
    """sdot = a + G u for a set of surfaces on a model (and the rates of the controller states,
    ``internal``, that the surfaces contain).

    Attributes
    ----------
    drift
        a (column matrix).
    decoupling_matrix
        G.
    determinant
        det G.
    """

    def __init__(
        self,
        model: ErrorModel,
        surfaces: Sequence[sympy.Expr],
        internal: Mapping[str, sympy.Expr] | None = None,
    ) -> None:
        s = sympy.Matrix(list(surfaces))
        rates = piecewise_derivative(s.jacobian(sympy.Matrix(model.states))) * model.dynamics
        if model.references:
            rates += piecewise_derivative(
                s.jacobian(sympy.Matrix(model.references))
            ) * sympy.Matrix(model.reference_rates)
        if model.reference_accelerations:  # a cascade's outer law reads the reference rates
            rates += piecewise_derivative(
                s.jacobian(sympy.Matrix(model.reference_rates))
            ) * sympy.Matrix(model.reference_accelerations)
        # controller states inside the surfaces (integral(...)): the chain rule through them
        used = [
            (symbol(n), e)
            for n, e in (internal or {}).items()
            if any(symbol(n) in x.free_symbols for x in s)
        ]
        if used:
            states = sympy.Matrix([c for c, _ in used])
            rates += piecewise_derivative(s.jacobian(states)) * sympy.Matrix([e for _, e in used])
        if any(TIME_SYMBOL in x.free_symbols for x in s):  # a time-varying surface: ds/dt
            rates += piecewise_derivative(s.diff(TIME_SYMBOL))
        zero_input = {u: 0 for u in model.inputs}
        self.rates = rates
        self.drift = rates.xreplace(zero_input)
        self.decoupling_matrix = rates.jacobian(sympy.Matrix(model.inputs))
        # no simplification of the products: sympy's default expands them, exponentially in
        # a surface's factors (30 factors took 2.6 s, 100 did not end)
        with dotprodsimp(False):
            self.determinant = self.decoupling_matrix.det(method="berkowitz")


def piecewise_derivative(expression: Any) -> Any:
    """A derivative read away from the jumps of sign(), min() and max(): sympy writes
    d sign(x)/dx as 2 DiracDelta(x), which is 0 wherever it is defined (the jump itself is
    where a terminal surface is singular, and `law_singularities` finds it), and the
    derivative of max(a, b) with Heaviside steps, read here as 1 where their argument is
    positive, 0 where it is negative and 1/2 at a tie (the mean of the one-sided derivatives,
    as sympy's H(0) = 1/2).

    Examples
    --------
    >>> x = sympy.Symbol("x", real=True)
    >>> piecewise_derivative(sympy.diff(sympy.Abs(x) ** sympy.Rational(5, 7) * sympy.sign(x), x))
    5*sign(x)**2/(7*Abs(x)**(2/7))
    """
    expression = _read_as_real(expression)
    # d max(a, b) = a' H(a - b) + b' H(b - a): the step read as 1 where its argument is > 0
    steps = expression.atoms(sympy.DiracDelta, sympy.Heaviside)
    if steps:
        expression = expression.xreplace(
            {
                a: sympy.S.Zero
                if isinstance(a, sympy.DiracDelta)
                else sympy.Piecewise((1, a.args[0] > 0), (0, a.args[0] < 0), (sympy.S.Half, True))
                for a in steps
            }
        )
    return guard_removable(expression)


def _read_as_real(expression: Any) -> Any:
    """The derivative of a real expression: sympy differentiates |f| and sign(f) of an f it
    cannot prove real (``(x + 2)**1.01``, complex for x < -2) as if f were complex, with
    re(f), im(f) and an unevaluated d sign(f)/dx. Every signal is real, and the law is only
    defined where f is, so re(f) = f, im(f) = 0 and d sign(f)/dx = 0 away from its jump."""
    if expression.has(sympy.re, sympy.im, sympy.conjugate):  # replace(): nested ones too
        expression = (
            expression.replace(sympy.re, lambda a: a)
            .replace(sympy.conjugate, lambda a: a)
            .replace(sympy.im, lambda a: sympy.S.Zero)
        )
    jumps = [d for d in expression.atoms(sympy.Derivative) if isinstance(d.expr, sympy.sign)]
    if jumps:
        expression = expression.xreplace({d: sympy.S.Zero for d in jumps})
    return expression


def guard_removable(expression: Any) -> Any:
    """Give the terms |a|^q F (-1 < q < 0) whose other factors include a smooth F with
    F = 0 where a = 0 their limit there, 0: the derivative of |s|^r tanh(eps s) (a smoothed
    power reaching law, differentiated by a cascade's inner surfaces) is bounded, but
    evaluated as written it is inf * 0 = NaN at s = 0 exactly. Terms without such a factor
    (|s|^(-1/2) of a super-twisting law) are singular there and are left alone.

    Examples
    --------
    >>> s = sympy.Symbol("s", real=True)
    >>> guard_removable(sympy.tanh(s) / sympy.Abs(s) ** sympy.Rational(4, 9))
    Piecewise((tanh(s)/Abs(s)**(4/9), Abs(s) > 0), (0, True))
    >>> guard_removable(sympy.sign(s) / sympy.Abs(s) ** sympy.Rational(1, 2))
    sign(s)/sqrt(Abs(s))
    """
    if not hasattr(expression, "atoms") or not expression.atoms(sympy.Abs):
        return expression
    if isinstance(expression, sympy.MatrixBase):
        return expression.applyfunc(guard_removable)
    found: dict[sympy.Expr, sympy.Expr] = {}  # term -> the a of its removable |a|^q

    def removable(term: sympy.Expr) -> bool:
        argument = _removable_argument(term)
        if argument is not None:
            found[term] = argument
        return argument is not None

    return expression.replace(
        removable, lambda term: sympy.Piecewise((term, sympy.Abs(found[term]) > 0), (0, True))
    )


def _removable_argument(term: sympy.Expr) -> sympy.Expr | None:
    """The a of a factor |a|^q (-1 < q < 0) of the product ``term`` whose other factors
    include one vanishing smoothly where a = 0; ``None`` when there is none."""
    if not isinstance(term, sympy.Mul):
        return None
    for magnitude in term.args:
        if not (
            magnitude.is_Pow
            and isinstance(magnitude.base, sympy.Abs)
            and magnitude.exp.is_Rational
            and -1 < magnitude.exp < 0
        ):
            continue
        argument = magnitude.base.args[0]
        if any(_vanishes_smoothly(f, argument) for f in term.args if f is not magnitude):
            return argument
    return None


def _guarded_magnitude(node: sympy.Expr) -> sympy.Expr | None:
    """|a| of a `guard_removable` term, Piecewise((term, |a| > 0), (0, True)); else None."""
    if not isinstance(node, sympy.Piecewise) or len(node.args) != 2:
        return None
    (_, condition), (otherwise, last) = node.args
    if otherwise != 0 or last != sympy.true or not isinstance(condition, sympy.StrictGreaterThan):
        return None
    return condition.lhs if isinstance(condition.lhs, sympy.Abs) and condition.rhs == 0 else None


def _vanishes_smoothly(factor: sympy.Expr, argument: sympy.Expr) -> bool:
    """True when ``factor`` is Lipschitz (no sign, |.|, fractional power of a base that can
    vanish: sqrt(x**2 + 1) is smooth) and numerically 0 at three random points where
    ``argument`` = 0 (on the manifold, solved for a symbol in which ``argument`` is linear)."""
    if not factor.free_symbols or factor.has(sympy.sign, sympy.Abs, sympy.Piecewise):
        return False
    if any(
        p.exp.is_Rational and not p.exp.is_Integer and not _cannot_vanish(p.base)
        for p in factor.atoms(sympy.Pow)
    ):
        return False
    for x in sorted(argument.free_symbols, key=lambda s: s.name):
        slope = argument.diff(x)
        if slope == 0 or x in slope.free_symbols:
            continue
        rng = np.random.default_rng(_SEED)
        symbols = sorted(factor.free_symbols | argument.free_symbols, key=lambda s: s.name)
        for _ in range(3):
            point = {s: sympy.Float(rng.uniform(0.5, 1.5)) for s in symbols}
            point[x] = point[x] - (argument / slope).evalf(subs=point)
            value = factor.evalf(subs=point)
            if not (value.is_number and abs(complex(value)) < 1e-9):
                return False
        return True
    return False


def law_singularities(
    expressions: Sequence[sympy.Expr],
    signals: set[sympy.Symbol],
    known: Sequence[sympy.Expr] = (),
    divisors: Sequence[sympy.Expr] = (),
) -> tuple[sympy.Expr, ...]:
    """Where the law itself is unbounded, apart from the ``known`` zeros of det G (and of the
    ``divisors``, det G and the elimination's pivots, whose zeros those are): the bases
    of negative powers and the arguments of log that can vanish (|e1|^(-2/7) of a terminal
    surface, a 1/rho of the model), each ``f`` read as ``f = 0``. A candidate not already
    known is kept only if it survives cancellation (a removable sin(a)/sin(a) is not one);
    in an expression past `MAX_FACTORED_SIZE` nodes every candidate is kept.

    Examples
    --------
    >>> x, y = sympy.symbols("x y", real=True)
    >>> law_singularities([sympy.Abs(x) ** sympy.Rational(-2, 7) + sympy.log(y**2 + 1)], {x, y})
    (x,)
    >>> law_singularities([x * sympy.sin(y) / sympy.sin(y)], {x, y})
    ()
    """
    found: list[sympy.Expr] = []
    factors_of: dict[sympy.Expr, tuple[sympy.Expr, ...]] = {}
    inside = set(divisors)  # a pivot vanishes only where det G does (their product)

    def new_factors(base: sympy.Expr) -> list[sympy.Expr]:
        if base in inside or -base in inside:
            return []
        if base not in factors_of:
            numerator, _ = sympy.together(base).as_numer_denom()
            numerator = zero_set(numerator)
            if _cannot_vanish(numerator) or numerator in known or -numerator in known:
                factors_of[base] = ()  # the common case, decided without factoring
            else:
                factors_of[base] = singular_factors(base, signals)
        return [f for f in factors_of[base] if f not in (*known, *found)]

    for expression in expressions:
        candidates = []
        for base in _unbounded_bases(expression):
            if base.free_symbols & signals:
                candidates += new_factors(base)
        if not candidates:
            continue  # the common case: every denominator is det G's or cannot vanish
        if tree_size(expression, MAX_FACTORED_SIZE) > MAX_FACTORED_SIZE:
            # cancelling a law this large takes seconds per input (a cascade's outer law
            # differentiated): its candidates are kept, a removable one at worst reported
            found += [f for f in dict.fromkeys(candidates) if f not in found]
            continue
        _, denominator = sympy.fraction(sympy.cancel(sympy.together(expression)))
        logs = [n.args[0] for n in sympy.preorder_traversal(expression) if isinstance(n, sympy.log)]
        confirmed = {f for base in (denominator, *logs) for f in singular_factors(base, signals)}
        found += [f for f in dict.fromkeys(candidates) if f in confirmed and f not in found]
    return tuple(found)


def _unbounded_bases(
    expression: sympy.Expr, removable: frozenset[sympy.Expr] = frozenset()
) -> Iterator[sympy.Expr]:
    """The bases of negative powers and the arguments of log in ``expression``, except the
    |a|^q that a `guard_removable` term of |a| has already given its limit."""
    guarded = _guarded_magnitude(expression)
    if guarded is not None:
        removable = removable | {guarded}
    if expression.is_Pow and expression.exp.is_number and expression.exp.is_negative:
        if expression.base not in removable:
            yield expression.base
    elif isinstance(expression, sympy.log):
        yield expression.args[0]
    for argument in expression.args:
        yield from _unbounded_bases(argument, removable)


def surface_rates(
    model: ErrorModel,
    surfaces: Sequence[Any],
    internal: Mapping[str, sympy.Expr] | None = None,
) -> SurfaceRates:
    """sdot = a + G u of ``surfaces`` along ``model``: sympy expressions, or a design's
    surface rows (``Design.surfaces``, their ``expr``).

    Raises
    ------
    DesignError
        Naming ``surfaces`` for an entry that is neither.

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> from smc_design.core.names import symbol
    >>> m = unicycle()
    >>> surface_rates(m, [symbol("theta_e"), symbol("x_e")]).decoupling_matrix
    Matrix([
    [ 0,  -1],
    [-1, y_e]])
    """
    expressions = [getattr(s, "expr", s) for s in surfaces]
    for i, expr in enumerate(expressions):
        if not isinstance(expr, sympy.Expr):
            raise DesignError(
                f"surfaces[{i}]", f"expected a sympy expression, got {type(expr).__name__}"
            )
    return SurfaceRates(model, expressions, internal)


MAX_FACTORED_SIZE = 2000  # nodes of det G beyond which its zero set is not factored


def singular_factors(
    determinant: sympy.Expr, signals: Iterable[sympy.Symbol]
) -> tuple[sympy.Expr, ...]:
    """The factors of ``determinant``'s numerator that involve a signal and can vanish.

    Factors of parameters alone are left out (their values are checked numerically), as are
    factors provably nonzero for real arguments (``1 + y**2``, ``2 + cos(x)``).

    Examples
    --------
    >>> import sympy
    >>> a, rho = sympy.symbols("alpha rho", real=True)
    >>> singular_factors(sympy.cos(a) / rho, {a, rho})
    (cos(alpha),)
    >>> singular_factors(rho * (sympy.sin(a)**2 + sympy.cos(a)**2), {a, rho})
    (rho,)
    """
    signals = set(signals)  # any collection of symbols (a model's tuple of states)
    if tree_size(determinant, MAX_FACTORED_SIZE) > MAX_FACTORED_SIZE or _hard_to_factor(
        determinant
    ):
        # factoring a large determinant (a surface of many factors), one of high degree
        # ((e1 + 1)**1000) or of functions nested in functions (atan2 of atan2 ...) takes
        # minutes and would only split the same zero set: keep it whole
        factors = [(determinant, 1)]
    else:
        numerator, _ = sympy.together(determinant).as_numer_denom()
        try:
            _, factors = sympy.factor_list(numerator)
        except sympy.PolynomialError:  # not a polynomial in anything sympy can factor over
            factors = [(numerator, 1)]
    found: list[sympy.Expr] = []
    for factor, _multiplicity in factors:
        factor = zero_set(_simplified(factor))
        if not factor.free_symbols & signals or _cannot_vanish(factor):
            continue
        if factor.could_extract_minus_sign():
            factor = -factor
        if factor not in found:
            found.append(factor)
    return tuple(found)


MAX_FACTORED_POWER = 24
"""The largest integer power in a determinant that is factored (a degree-1000 polynomial took
minutes; 24 factors in well under a second)."""
MAX_FACTORED_NESTING = 3
"""Functions nested in functions that a determinant may hold to be factored (8 nested atan2
took 38 s, 16 did not end)."""


def _hard_to_factor(expr: sympy.Expr) -> bool:
    """Whether factoring ``expr`` could take minutes although its tree is small: a large
    integer power, or functions nested deeper than `MAX_FACTORED_NESTING`."""
    for power in expr.atoms(sympy.Pow):
        if power.exp.is_Integer and abs(int(power.exp)) > MAX_FACTORED_POWER:
            return True
    return _function_nesting(expr) > MAX_FACTORED_NESTING


def _function_nesting(expr: sympy.Basic) -> int:
    """How many applied functions (sin, atan2, Abs, ...) are nested at the deepest point."""
    inner = max((_function_nesting(arg) for arg in expr.args), default=0)
    return inner + isinstance(expr, sympy.Function)


MAX_SIMPLIFIED_SIZE = 60
"""Nodes of a factor past which it is not simplified (its expansion would grow with it)."""
MAX_SIMPLIFIED_POWER = 4
"""The largest integer power a simplified factor may hold (expanding (a + b)^n grows with n)."""


def _simplified(factor: sympy.Expr) -> sympy.Expr:
    """``factor`` with sin(x)^2 written 1 - cos(x)^2 and expanded, where both sin(x) and
    cos(x) occur, when that is shorter (sin(x)^2 + cos(x)^2 is 1, not a singular set). The
    one identity, not sympy's trigsimp: its search grew combinatorially with the sin and cos
    terms (a random factor of four under 60 nodes held the property test for over ten
    minutes); this is one substitution and one bounded expansion."""
    if tree_size(factor, MAX_SIMPLIFIED_SIZE) > MAX_SIMPLIFIED_SIZE or not factor.has(
        sympy.sin, sympy.cos
    ):
        return factor
    angles = {s.args[0] for s in factor.atoms(sympy.sin)} & {
        c.args[0] for c in factor.atoms(sympy.cos)
    }
    powers = [p.exp for p in factor.atoms(sympy.Pow)]
    if not angles or any(not (e.is_Integer and abs(e) <= MAX_SIMPLIFIED_POWER) for e in powers):
        return factor

    def pythagorean(power: sympy.Pow) -> sympy.Expr:
        cos = sympy.cos(power.base.args[0])
        return (1 - cos**2) ** (power.exp // 2) * power.base ** (power.exp % 2)

    simpler = sympy.expand(
        factor.replace(
            lambda e: (
                e.is_Pow
                and isinstance(e.base, sympy.sin)
                and e.base.args[0] in angles
                and e.exp.is_Integer
                and e.exp >= 2
            ),
            pythagorean,
        )
    )
    shorter = tree_size(simpler, MAX_FACTORED_SIZE) < tree_size(factor, MAX_FACTORED_SIZE)
    return simpler if shorter else factor


def zero_set(factor: sympy.Expr) -> sympy.Expr:
    """The simplest expression that vanishes where ``factor`` does: |x|, sign(x) and x^p
    (p > 0) vanish where x does.

    Examples
    --------
    >>> x = sympy.Symbol("x", real=True)
    >>> zero_set(sympy.Abs(x) ** sympy.Rational(2, 5))
    x
    """
    while isinstance(factor, (sympy.Abs, sympy.sign)) or (factor.is_Pow and factor.exp.is_positive):
        factor = factor.args[0]
    return factor


_BOUNDED = {
    sympy.sin: (-1, 1),
    sympy.cos: (-1, 1),
    sympy.tanh: (-1, 1),
    sympy.atan: (-sympy.pi / 2, sympy.pi / 2),
}


def _cannot_vanish(factor: sympy.Expr) -> bool:
    """True when the factor is provably nonzero: by sympy's assumptions, or by interval
    arithmetic after bounding every sin, cos, tanh and atan (2 + cos(x) > 0)."""
    if factor.is_zero is False:
        return True
    bounded = factor.replace(
        lambda e: type(e) in _BOUNDED, lambda e: sympy.AccumBounds(*_BOUNDED[type(e)])
    ).replace(  # a step of min/max: between its smallest and largest numeric branch
        lambda e: isinstance(e, sympy.Piecewise) and all(v.is_number for v, _ in e.args),
        lambda e: sympy.AccumBounds(min(v for v, _ in e.args), max(v for v, _ in e.args)),
    )
    if bounded.free_symbols:
        return False
    if isinstance(bounded, sympy.AccumBounds):
        return bool(bounded.min > 0 or bounded.max < 0)
    return bool(bounded.is_zero is False)


@dataclass(frozen=True, kw_only=True)
class DerivationProblem:
    """What the derivation needs, in one value.

    Attributes
    ----------
    name
        Design name.
    model
        The error model.
    parameters
        Parameter name -> value.
    surfaces
        One surface per input (may be empty only with ``explicit``).
    reaching
        One reaching law per surface (``None`` for a surface of an explicit law: shown and
        simulated, not reached by construction). A law whose row has controller states adds
        them to the law's controller states (origin ``"reaching"``).
    smoothing
        Replaces sign(s) in the reaching laws.
    explicit
        An explicit law (input name -> expression) to use instead of the derived one.
    states
        The controller states the design declares (``[controller]``, ``integral()``, an
        outer law's), in order; the reaching laws' own come from their rows.
    discretization
        A row of `LAW_DISCRETIZATIONS`. ``"implicit"``: the reaching laws' backward Euler
        updates over the sample period `SAMPLE_PERIOD` replace R(s) (the law then depends on
        T_s); ``"implicit_estimate"``: the same with the one-step perturbation estimate
        (`with_disturbance_estimate`, two more states per surface).
    limits
        Input name -> (low, high): the actuator's limits (``[scenario] limits``). With
        ``"implicit_estimate"`` the prediction of s applies them to the command, so a
        saturated command's deficit is not taken for a perturbation (without them the
        estimate winds up while the actuator saturates).
    """

    name: str
    model: ErrorModel
    parameters: Mapping[str, float]
    surfaces: tuple[sympy.Expr, ...]
    reaching: tuple[ReachingLaw | None, ...]
    smoothing: Smoothing
    explicit: Mapping[str, sympy.Expr] | None = None
    states: tuple[ControllerState, ...] = ()
    discretization: str = "explicit"
    limits: Mapping[str, tuple[float, float]] = dataclasses.field(default_factory=dict)


def derive_law(
    name: str,
    model: ErrorModel,
    parameters: Mapping[str, float],
    surfaces: Sequence[sympy.Expr],
    reaching: Sequence[ReachingLaw | None],
    smoothing: Smoothing,
    explicit: Mapping[str, sympy.Expr] | None = None,
    controller_states: Mapping[str, sympy.Expr] | None = None,
    integrals: Mapping[str, sympy.Expr] | None = None,
    discretization: str = "explicit",
) -> ControlLaw:
    """Derive the exact law for ``surfaces`` with their reaching laws (or wrap an explicit
    one): `derive` of the `DerivationProblem` these arguments make, ``controller_states``
    being the explicit law's states and ``integrals`` the states inside the surfaces.

    Examples
    --------
    >>> import smc_design
    >>> d = smc_design.load_design("paper_bsmc")
    >>> law = derive_law(d.name, d.model, d.parameters, [s.expr for s in d.surfaces],
    ...                  [s.reaching for s in d.surfaces], d.smoothing)
    >>> law.decoupling_matrix.shape
    (2, 2)
    """
    states = (
        *states_of(dict(controller_states or {}), "controller"),
        *states_of(dict(integrals or {}), "integral"),
    )
    problem = DerivationProblem(
        name=name,
        model=model,
        parameters=parameters,
        surfaces=tuple(surfaces),
        reaching=tuple(reaching),
        smoothing=smoothing,
        explicit=explicit,
        states=states,
        discretization=discretization,
    )
    return derive(problem)


def derive(problem: DerivationProblem) -> ControlLaw:
    """Derive the exact law of ``problem`` (or wrap its explicit one): sdot = a + G u, then
    G u = R(s, c) - a solved and checked numerically.

    Returns
    -------
    ControlLaw
        Its ``states`` are every controller state, collected once: the problem's, then the
        reaching laws' own.

    Raises
    ------
    DesignError
        When G is singular everywhere (no control authority) or the law cannot be verified.
    """
    name, model, parameters = problem.name, problem.model, problem.parameters
    surfaces, reaching, smoothing = problem.surfaces, problem.reaching, problem.smoothing
    explicit, discretization = problem.explicit, problem.discretization
    integrals = rates_of(s for s in problem.states if s.in_surfaces)
    parameter_values = {sympy.Symbol(n, real=True): float(v) for n, v in parameters.items()}
    partials = _partials(model, surfaces)
    if not surfaces:
        return ControlLaw(
            name=name,
            model=model,
            inputs=dict(explicit or {}),
            parameters=dict(parameters),
            surfaces=(),
            reaching=(),
            smoothing=smoothing,
            partials=partials,
            decoupling_matrix=None,
            determinant=None,
            singular_when=(),
            drift=None,
            derived=False,
            controller_states=rates_of(problem.states),
            states=problem.states,
        )

    split = SurfaceRates(model, surfaces, integrals)
    collected = list(problem.states)
    sample_states: list[sympy.Symbol] = [symbol(n) for n in integrals]
    if any(TIME_SYMBOL in x.free_symbols for x in surfaces):
        sample_states.append(TIME_SYMBOL)
    if explicit is None:
        targets, row_states = _targets(surfaces, reaching, smoothing, discretization)
        collected += states_of(row_states, "reaching")
        sample_states += [symbol(n) for n in row_states]
        if LAW_DISCRETIZATIONS[discretization].implicit:
            sample_states.append(SAMPLE_PERIOD)
    sample = _SamplePoints(model, parameter_values, sample_states)
    _require_authority(split, sample)
    signals = set(model.states) | set(model.references) | set(model.reference_rates)
    signals |= {TIME_SYMBOL, *model.reference_accelerations}
    singular = singular_factors(split.determinant, signals)

    pivots: list[sympy.Expr] = []
    if explicit is not None:
        inputs, verification, derived = dict(explicit), None, False
    else:
        solution, pivots = _solve(split.decoupling_matrix, targets - split.drift, sample)
        inputs = dict(zip(model.input_names, solution))
        verification = _verify(model, inputs, split, targets, sample)
        derived = True
        if problem.limits and LAW_DISCRETIZATIONS[discretization].estimate:
            row_states.update(_saturated_predictions(split, inputs, surfaces, problem.limits))
            collected = [*problem.states, *states_of(row_states, "reaching")]
    states = rates_of(collected)
    singular = (
        *singular,
        *law_singularities(
            [*inputs.values(), *states.values()], signals, singular, [split.determinant, *pivots]
        ),
    )
    return ControlLaw(
        name=name,
        model=model,
        inputs=inputs,
        parameters=dict(parameters),
        surfaces=tuple(surfaces),
        reaching=tuple(reaching),
        smoothing=smoothing,
        partials=partials,
        decoupling_matrix=split.decoupling_matrix,
        determinant=split.determinant,
        singular_when=singular,
        drift=split.drift,
        derived=derived,
        verification=verification,
        controller_states=states,
        states=tuple(collected),
    )


def _targets(
    surfaces: Sequence[sympy.Expr],
    reaching: Sequence[ReachingLaw | None],
    smoothing: Smoothing,
    discretization: str = "explicit",
) -> tuple[sympy.Matrix, dict[str, sympy.Expr]]:
    """R(s, c) per surface, and the rates of the rows' controller states c (on the surfaces'
    expressions), named by `ReachingLaw.state_names`."""
    rates, states = [], {}
    for i, (law, surface) in enumerate(zip(reaching, surfaces)):
        if law is None:  # pragma: no cover - the schema requires a reaching law to derive
            raise DesignError(f"surfaces[{i}].reaching", "missing (needed to derive the law)")
        names = law.state_names(i)
        c = [symbol(n) for n in names]
        row = LAW_DISCRETIZATIONS[discretization]
        if row.estimate:
            extra = estimate_state_names(i)
            rate, state_rates = with_disturbance_estimate(
                surface,
                law.implicit_update(surface, SAMPLE_PERIOD, c),
                SAMPLE_PERIOD,
                *(symbol(n) for n in extra),
            )
            names = (*names, *extra)
        elif row.implicit:
            rate, state_rates = law.implicit_update(surface, SAMPLE_PERIOD, c)
        else:
            rate, state_rates = (
                law.rate(surface, smoothing, states=c),
                law.state_rates(surface, c, smoothing),
            )
        rates.append(rate)
        states.update(zip(names, state_rates))
    return sympy.Matrix(rates), states


def _saturated_predictions(
    split: SurfaceRates,
    inputs: Mapping[str, sympy.Expr],
    surfaces: Sequence[sympy.Expr],
    limits: Mapping[str, tuple[float, float]],
) -> dict[str, sympy.Expr]:
    """The rates of the estimate's predictions with the command the actuator applies:
    p_next = s + T (a + G sat(u)), each input clipped to its limits (the rest as commanded).
    Without limits this is s + T v, since the law makes a + G u = v."""
    applied = sympy.Matrix(
        [_clipped(expr, *limits[name]) if name in limits else expr for name, expr in inputs.items()]
    )
    rates = split.drift + split.decoupling_matrix * applied
    out = {}
    for i, surface in enumerate(surfaces):
        name = estimate_state_names(i)[0]
        prediction = symbol(name)
        out[name] = (surface + SAMPLE_PERIOD * rates[i] - prediction) / SAMPLE_PERIOD
    return out


def _clipped(expr: sympy.Expr, low: float, high: float) -> sympy.Expr:
    """expr held within [low, high], unevaluated (sympy would compare a Piecewise law with
    the bounds, and a relation on a Piecewise becomes an ITE no backend prints)."""
    if math.isfinite(low):
        expr = sympy.Max(expr, sympy.Float(low), evaluate=False)
    if math.isfinite(high):
        expr = sympy.Min(expr, sympy.Float(high), evaluate=False)
    return expr


def _partials(model: ErrorModel, surfaces: Sequence[sympy.Expr]) -> dict[str, sympy.Expr]:
    out = {}
    for i, surface in enumerate(surfaces):
        for variable in (*model.states, *model.references):
            derivative = piecewise_derivative(sympy.diff(surface, variable))
            if derivative != 0:
                out[f"ds{i + 1}/d{variable.name}"] = derivative
    return out


class _SamplePoints:
    """Random points of (x, r, rdot) and of the rows' controller states, at the design's
    parameter values, and their evaluation."""

    def __init__(
        self,
        model: ErrorModel,
        parameters: Mapping[sympy.Symbol, float],
        controller_states: Sequence[sympy.Symbol] = (),
    ) -> None:
        rng = np.random.default_rng(_SEED)
        self.symbols = [
            *model.states,
            *model.references,
            *model.reference_rates,
            *model.reference_accelerations,
            *controller_states,
        ]
        n = VERIFY_POINTS
        columns = [rng.uniform(-1.5, 1.5, n) for _ in model.states]
        columns += [rng.uniform(0.3, 2.0, n) * rng.choice([-1, 1], n) for _ in model.references]
        columns += [rng.uniform(-1.0, 1.0, n) for _ in model.reference_rates]
        columns += [rng.uniform(-1.0, 1.0, n) for _ in model.reference_accelerations]
        columns += [
            rng.uniform(1e-4, 1e-2, n)
            if c == SAMPLE_PERIOD
            else rng.uniform(0.0, 10.0, n)
            if c == TIME_SYMBOL
            else rng.uniform(-1.5, 1.5, n)
            for c in controller_states
        ]
        self.values = np.array(columns).reshape(len(self.symbols), n)
        self.parameters = parameters
        self.count = n
        self._inputs = casadi.SX.sym("z", len(self.symbols))
        self._mapping = {s: self._inputs[i] for i, s in enumerate(self.symbols)}
        self._mapping.update({s: float(v) for s, v in parameters.items()})

    def evaluate(self, expressions: Sequence[sympy.Expr]) -> np.ndarray:
        """Each expression at every point: an array (len(expressions), points)."""
        outputs = casadi.vertcat(*(sympy_to_casadi(e, self._mapping) for e in expressions))
        function = casadi.Function("sample", [self._inputs], [outputs]).map(self.count)
        return np.asarray(function(self.values))

    def point(self, index: int) -> dict[sympy.Symbol, sympy.Float]:
        """One point as a sympy substitution (signals and parameters)."""
        point = {s: sympy.Float(v) for s, v in zip(self.symbols, self.values[:, index])}
        point.update({s: sympy.Float(v) for s, v in self.parameters.items()})
        return point


@np.errstate(all="ignore")  # points where the law overflows are not counted
def _require_authority(split: SurfaceRates, sample: _SamplePoints) -> None:
    m = split.decoupling_matrix.rows
    values = sample.evaluate([split.determinant, *split.decoupling_matrix])
    ratio = relative_determinant(values[0], values[1:].reshape(m, m, -1))
    if split.determinant == 0 or not np.any(ratio[np.isfinite(ratio)] > AUTHORITY_RATIO):
        gains = values[1:].reshape(m, m, -1)
        ranks = [
            int(np.linalg.matrix_rank(gains[:, :, k]))
            for k in range(gains.shape[2])
            if np.all(np.isfinite(gains[:, :, k]))
        ]
        rank = max(ranks, default=0)
        shown = str(split.determinant)
        shown = (
            "0" if split.determinant == 0 else (shown if len(shown) <= 80 else "its determinant")
        )
        _refuse_underflowing_determinant(split.determinant, shown, sample)
        raise DesignError(
            "surfaces",
            f"no control authority: det G = {shown} vanishes everywhere, G (ds/dx B, {m} x {m})"
            f" has rank {rank} at most: the inputs do not act on the surfaces independently"
            " (give one surface per input, each driven by a different combination of the"
            " inputs)",
        )


UNDERFLOW = 1e-290  # |det G| below this at the design's values is lost in a double's range


def _refuse_underflowing_determinant(
    determinant: sympy.Expr, shown: str, sample: _SamplePoints
) -> None:
    """Name the scale, not the structure, when det G is not 0 but below a double's range at
    the design's values (l = 1e200 in 1/(l**2 m)): it read 'vanishes everywhere ... give one
    surface per input'."""
    if determinant == 0:
        return
    exact = sympy.Abs(determinant.xreplace(sample.point(0))).evalf(30)
    if exact.is_positive and exact < UNDERFLOW:
        raise DesignError(
            "surfaces",
            f"no control authority in double precision: det G = {shown} is"
            f" {sympy.Float(exact, 3)} at the design's values, beyond a double's range (its"
            " smallest is 2.2e-308): the parameters' scale, not the surfaces; choose units in"
            " which the model's numbers are nearer 1",
        )


PIVOT_PERCENTILE = 10


def _solve(
    matrix: sympy.Matrix, rhs: sympy.Matrix, sample: _SamplePoints
) -> tuple[list[sympy.Expr], list[sympy.Expr]]:
    """Gaussian elimination with pivots chosen by their values over all sample points.

    A pivot is scored by the 10th percentile of its magnitude across the points, so an entry
    that is small somewhere (x_e**7) loses to one that never is (a constant): the formula is
    then well conditioned wherever G is, not only at one point.
    """
    n = matrix.rows
    numeric = sample.evaluate(list(matrix))
    usable = np.all(np.isfinite(numeric), axis=0)
    values = numeric[:, usable].reshape(n, n, -1) if usable.any() else np.ones((n, n, 1))
    a = matrix.as_mutable()
    b = rhs.as_mutable()
    for k in range(n):
        scores = np.percentile(np.abs(values[k:, k, :]), PIVOT_PERCENTILE, axis=-1)
        pivot = k + int(np.argmax(scores))
        if pivot != k:
            a.row_swap(k, pivot)
            b.row_swap(k, pivot)
            values[[k, pivot]] = values[[pivot, k]]
        for i in range(k + 1, n):
            if a[i, k] == 0:
                continue
            factor = a[i, k] / a[k, k]
            a[i, :] = a[i, :] - factor * a[k, :]
            b[i] = b[i] - factor * b[k]
            with np.errstate(divide="ignore", invalid="ignore"):
                values[i] = values[i] - values[i, k] / values[k, k] * values[k]
    solution: list[sympy.Expr] = [sympy.S.Zero] * n
    for k in reversed(range(n)):
        numerator = b[k] - sum((a[k, j] * solution[j] for j in range(k + 1, n)), sympy.S.Zero)
        denominator = a[k, k]
        if denominator.could_extract_minus_sign():
            numerator, denominator = -numerator, -denominator
        solution[k] = numerator / denominator
    return solution, [a[k, k] for k in range(n)]


@np.errstate(all="ignore")
def _refuse_undefined_model(model: ErrorModel, sample: _SamplePoints) -> None:
    """Name the model's own dynamics when they, not the law, are undefined at most of the
    verification's points (sqrt(e1 - 2) over e1 in [-1, 1]: the refusal named the surfaces)."""
    rows = [*model.drift, *model.input_matrix]  # f(x) and g(x) of f + g u
    values = sample.evaluate(rows)
    width = len(model.drift)
    for k, row in enumerate(values):
        undefined = int(np.sum(~np.isfinite(row)))
        i = k if k < width else (k - width) // len(model.inputs)
        if undefined > VERIFY_POINTS // 2:
            raise DesignError(
                f"model.dynamics[{i}]",
                f"{model.dynamics[i]} is not finite at {undefined} of {VERIFY_POINTS} random"
                " points of the states (a root of a negative, a log of a number <= 0, a division"
                " by 0):"
                " the law cannot be derived and checked where the model is undefined",
            )


@np.errstate(all="ignore")  # points where the law overflows are not counted
def _verify(
    model: ErrorModel,
    inputs: Mapping[str, sympy.Expr],
    split: SurfaceRates,
    targets: sympy.Matrix,
    sample: _SamplePoints,
) -> Verification:
    """Substitute the law back: a + G u must equal R(s) at the sample points."""
    m = len(inputs)
    u = list(inputs.values())
    entries = [*split.drift, *split.decoupling_matrix, *targets, *u, split.determinant]
    values = sample.evaluate(entries)
    drift = values[:m]
    gain = values[m : m + m * m].reshape(m, m, -1)
    target = values[m + m * m : 2 * m + m * m]
    law = values[2 * m + m * m : 3 * m + m * m]
    det = values[-1]
    pushed = np.einsum("ijn,jn->in", gain, law)
    residual = np.abs(drift + pushed - target)
    scale = np.abs(drift) + np.abs(np.einsum("ijn,jn->ijn", gain, law)).sum(axis=1)
    scale = scale + np.abs(target) + 1e-300
    conditioned = relative_determinant(det, gain) > CONDITIONED_RATIO
    finite = np.all(np.isfinite(values), axis=0) & conditioned
    if finite.sum() < 8:
        _refuse_undefined_model(model, sample)
        raise DesignError(
            "surfaces",
            "the derived law could not be verified: it is not finite, or G is near-singular,"
            f" at {VERIFY_POINTS - int(finite.sum())} of {VERIFY_POINTS} random points",
        )
    errors = (residual / scale)[:, finite]
    worst = float(errors.max())
    if not worst <= VERIFY_TOLERANCE:
        raise RuntimeError(  # a bug of the toolkit, not of the design
            f"derived law failed its check: |sdot - R(s)| reached {worst:.3g} relative"
        )
    return Verification(int(finite.sum()), worst, VERIFY_TOLERANCE)
