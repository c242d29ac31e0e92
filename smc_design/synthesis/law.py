"""`ControlLaw`: a derived (or explicit) sliding mode control law and what is known about it."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi
import numpy as np
import sympy

from ..core.backends import sympy_to_casadi
from ..core.errors import DesignError
from ..core.numbers import finite_number, is_real
from ..models import ErrorModel
from .reaching import ReachingLaw
from .smoothing import Smoothing
from .states import ControllerState

__all__ = ["SAMPLE_PERIOD", "ControlLaw", "VectorizedLaw", "Verification"]


SAMPLE_PERIOD = sympy.Symbol("T_s", real=True)  # the period of an implicitly discretized law
TIME_SYMBOL = sympy.Symbol("t", real=True)  # the time, in a time-varying surface


@dataclass(frozen=True)
class Verification:
    """How a derived law was checked: substituted back at random points, sdot versus R(s).

    Attributes
    ----------
    points
        Random points at which the check was made (non-finite or near-singular ones skipped).
    max_relative_error
        Largest |sdot - R(s)| / (|a| + |G u| + |R(s)|) over those points.
    tolerance
        The tolerance the check had to meet.
    """

    points: int
    max_relative_error: float
    tolerance: float


@dataclass(frozen=True, eq=False, kw_only=True)
class ControlLaw:
    """A control law u(x, r, rdot; p) with its surfaces, partials and decoupling matrix.

    Obtain one from ``Design.derive()``. Expressions are sympy; parameters stay symbolic and
    take their values from `parameters` (the design's) unless overridden.

    Attributes
    ----------
    name
        The design name.
    model
        The error model the law controls.
    inputs
        Input name -> law expression, in input order.
    parameters
        Parameter name -> default value, in declaration order.
    surfaces
        The sliding surfaces s_i(x, r), one per input (empty for a law with none).
    reaching
        The reaching law of each surface.
    smoothing
        The function that replaces sign(s) in the law.
    partials
        ``"ds<i>/d<name>"`` -> the nonzero partial derivative of surface i the law uses.
    decoupling_matrix
        G = ds/dx * B, the matrix multiplying u in sdot = a + G u (``None`` without surfaces).
    determinant
        det G (``None`` without surfaces).
    singular_when
        The factors of det G that can vanish: the law is singular where one of them is 0.
    drift
        a = sdot at u = 0.
    derived
        True for a law derived exactly from the surfaces, False for an explicit ``[law]``.
    verification
        The numerical check a derived law passed (``None`` for explicit laws).
    controller_states
        Internal states of an explicit law (a PID's integrals): name -> d/dt, starting at 0.
    commands
        A cascade's outer commands (`smc_design.schema.cascade`): ``"v_c"`` -> the outer law's
        expression that the surfaces contain; empty for other laws.
    operating_ranges
        Where the controller is used (the design's ``[codegen] ranges``): a state, reference,
        reference rate or ``t`` -> (low, high). Generated C is verified and
        its singularity threshold sized over these; names not listed keep the defaults of
        `codegen.verify`.
    measured
        An output-feedback law's ``x`` vector: the measured outputs (``[measurements]``);
        empty for a state-feedback law, whose ``x`` is the whole error state.
    estimates
        Unmeasured state -> what stands for it in this law: an observer state, or an
        expression of the measurements and observer states (``[measurements] estimates``).
    initial_states
        Controller states that do not start at 0 (an observer's ``initial``): name -> value.
    measured_starts
        Controller states that start at the first measurement of a signal (z_0 of an
        observer without ``initial``): name -> the measured output.
    formulas
        Named estimates the law reads as symbols (``x_e_hat``, from ``[measurements]
        estimates``): name -> its expression of the measurements, controller states,
        references and parameters; computed once before the law (in CasADi by
        `casadi_symbols`, in the C as checked locals).
    sensing
        The design's sensors and observers (`smc_design.schema.measurements.Sensing`), or
        ``None``.
    state_feedback
        The law before its unmeasured states were replaced by estimates (``None`` for a
        state-feedback law): its surfaces, evaluated on the true states, are what the
        analysis and the simulation's record use.

    Examples
    --------
    >>> import smc_design
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> list(law.inputs)
    ['v', 'omega']
    >>> law.determinant
    -k1
    >>> u = law.evaluate({"x_e": 0.1, "y_e": 0.0, "theta_e": 0.0, "v_r": 2.0, "omega_r": 1.0})
    >>> round(u["omega"], 12)
    1.0
    """

    name: str
    model: ErrorModel
    inputs: dict[str, sympy.Expr]
    parameters: dict[str, float]
    surfaces: tuple[sympy.Expr, ...]
    reaching: tuple[ReachingLaw, ...]
    smoothing: Smoothing
    partials: dict[str, sympy.Expr]
    decoupling_matrix: sympy.Matrix | None
    determinant: sympy.Expr | None
    singular_when: tuple[sympy.Expr, ...]
    drift: sympy.Matrix | None
    derived: bool
    verification: Verification | None = None
    controller_states: dict[str, sympy.Expr] = field(default_factory=dict)
    states: tuple[ControllerState, ...] = ()
    commands: dict[str, sympy.Expr] = field(default_factory=dict)
    operating_ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    measured: tuple[sympy.Symbol, ...] = ()
    estimates: dict[str, sympy.Expr] = field(default_factory=dict)
    initial_states: dict[str, float] = field(default_factory=dict)
    measured_starts: dict[str, str] = field(default_factory=dict)
    formulas: dict[str, sympy.Expr] = field(default_factory=dict)
    sensing: Any = None
    state_feedback: ControlLaw | None = None
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, init=False)

    # -- the signal layout shared by evaluate, CasADi and generated C ------------------------

    @property
    def state_names(self) -> list[str]:
        """The ``x`` vector, in order."""
        return self.model.state_names

    @property
    def signal_symbols(self) -> list[sympy.Symbol]:
        """The symbols of the ``x`` vector the controller reads: the measured outputs of an
        output-feedback law, else the error states."""
        return list(self.measured) if self.measured else list(self.model.states)

    @property
    def signal_names(self) -> list[str]:
        """The ``x`` vector the controller reads (the C ``x``), in order."""
        return [s.name for s in self.signal_symbols]

    @property
    def output_feedback(self) -> bool:
        """Whether the law reads measurements and estimates rather than the whole state."""
        return bool(self.measured)

    @property
    def on_true_state(self) -> ControlLaw:
        """The law on the whole true state: `state_feedback` for an output-feedback law
        (its surfaces are what the analysis and the simulation's record use), else itself."""
        return self.state_feedback or self

    @property
    def requires_sample_time(self) -> bool:
        """Whether the law only exists sampled (an implicit reaching-law update): a law whose
        period appears only in an observer's Taylor terms also runs continuously (T_s = 0)."""
        observers = {s.name for s in self.states if s.origin == "observer"}
        return any(
            SAMPLE_PERIOD in e.free_symbols
            for e in (
                *self.inputs.values(),
                *(r for n, r in self.controller_states.items() if n not in observers),
            )
        )

    def initial_controller_states(self) -> list[float]:
        """Each controller state's value at t = 0 (0 unless an observer gives it)."""
        return [self.initial_states.get(n, 0.0) for n in self.controller_states]

    @property
    def uses_time(self) -> bool:
        """Whether the law depends on the time t (a time-varying surface): t is then the last
        entry of ``r``."""
        return any(
            TIME_SYMBOL in e.free_symbols
            for e in (*self.inputs.values(), *self.surfaces, *self.controller_states.values())
        )

    @property
    def reference_names(self) -> list[str]:
        """The ``r`` vector: references followed by their ``_dot`` derivatives (then the
        ``_ddot`` ones for a model that has them, then ``t`` for a law that uses the time)."""
        return [s.name for s in self.reference_symbols]

    @property
    def reference_symbols(self) -> list[sympy.Symbol]:
        """The symbols of `reference_names`, in that order."""
        model = self.model
        references = [*model.references, *model.reference_rates, *model.reference_accelerations]
        if self.uses_time:
            references.append(TIME_SYMBOL)
        return references

    @property
    def parameter_symbols(self) -> list[sympy.Symbol]:
        """The ``p`` vector's symbols, in parameter order."""
        return [sympy.Symbol(n, real=True) for n in self.parameters]

    # -- numeric forms ------------------------------------------------------------------------

    def to_casadi(self) -> casadi.Function:
        """The law as a ``casadi.Function`` with named inputs ``x``, ``r``, ``p``.

        Outputs are ``u`` (the inputs, in order) and ``s`` (the surfaces).

        Examples
        --------
        >>> import smc_design
        >>> f = smc_design.load_design("paper_nsmc").derive().to_casadi()
        >>> f.name_in(), f.name_out()
        (['x', 'r', 'p'], ['u', 's'])
        """
        if "casadi" not in self._cache:
            self._cache["casadi"] = self._build_casadi()
        return self._cache["casadi"]

    @property
    def sampled(self) -> bool:
        """Whether the law depends on its sample period T_s (an implicit discretization)."""
        return any(
            SAMPLE_PERIOD in e.free_symbols
            for e in (*self.inputs.values(), *self.controller_states.values())
        )

    def _build_casadi(self) -> casadi.Function:
        x = casadi.SX.sym("x", len(self.signal_symbols))
        r = casadi.SX.sym("r", len(self.reference_names))
        p = casadi.SX.sym("p", len(self.parameters))
        c = casadi.SX.sym("c", len(self.controller_states))
        if self.sampled:  # the period is an input too
            dt = casadi.SX.sym("dt")
            u, s, c_rate = self.casadi_expressions(x, r, p, c, dt=dt)
            return casadi.Function(
                self.name,
                [x, r, p, c, dt],
                [u, s, c_rate],
                ["x", "r", "p", "c", "dt"],
                ["u", "s", "c_dot"],
            )
        u, s, c_rate = self.casadi_expressions(x, r, p, c)
        if self.controller_states:
            return casadi.Function(
                self.name, [x, r, p, c], [u, s, c_rate], ["x", "r", "p", "c"], ["u", "s", "c_dot"]
            )
        return casadi.Function(self.name, [x, r, p], [u, s], ["x", "r", "p"], ["u", "s"])

    def casadi_expressions(
        self, x: Any, r: Any, p: Any, c: Any = None, dt: Any = None
    ) -> tuple[Any, Any, Any]:
        """The law, the surfaces and the controller-state rates on CasADi vectors.

        Parameters
        ----------
        x, r, p
            CasADi vectors (SX or MX) of the states, references (with rates) and parameters.
        c
            The controller states, for a law that has them.
        dt
            The sample period, for a `sampled` law.

        Returns
        -------
        tuple
            (u, s, c_dot) as CasADi column vectors (``s``, ``c_dot`` possibly empty).
        """
        mapping = self.casadi_symbols(x, r, p, c=c, dt=dt)
        kind = type(x)
        empty = kind(0, 1)
        u = casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in self.inputs.values()))
        surfaces = [sympy_to_casadi(e, mapping) for e in self.surfaces]
        rates = [sympy_to_casadi(e, mapping) for e in self.controller_states.values()]
        return (
            u,
            casadi.vertcat(*surfaces) if surfaces else empty,
            casadi.vertcat(*rates) if rates else empty,
        )

    def casadi_symbols(
        self, x: Any, r: Any, p: Any, u: Any = None, c: Any = None, dt: Any = None
    ) -> dict[sympy.Symbol, Any]:
        """What each sympy symbol of the law and its model stands for in CasADi.

        ``x`` states, ``r`` references then their rates, ``p`` parameters (a CasADi vector or
        numbers in parameter order), ``u`` the inputs and ``c`` the controller states, each
        optional where not needed. The one place that lays the signals out for CasADi (``x`` is
        `signal_symbols`: the measurements of an output-feedback law).
        """
        states, references = self.signal_symbols, self.reference_symbols
        mapping: dict[sympy.Symbol, Any] = {s: x[i] for i, s in enumerate(states)}
        mapping.update({s: r[i] for i, s in enumerate(references)})
        mapping.update({s: p[i] for i, s in enumerate(self.parameter_symbols)})
        if u is not None:
            mapping.update({s: u[i] for i, s in enumerate(self.model.inputs)})
        if c is not None:
            for i, name in enumerate(self.controller_states):
                mapping[sympy.Symbol(name, real=True)] = c[i]
        if dt is not None:
            mapping[SAMPLE_PERIOD] = dt
        if c is not None:
            for name, formula in self.formulas.items():  # in order: each may use the earlier
                mapping[sympy.Symbol(name, real=True)] = sympy_to_casadi(formula, mapping)
        return mapping

    def parameter_vector(self, overrides: Mapping[str, float] | None = None) -> np.ndarray:
        """The ``p`` vector: the design's parameter values with ``overrides`` applied."""
        values = dict(self.parameters)
        if overrides is not None and not isinstance(overrides, Mapping):
            raise DesignError(
                "parameters", f"expected name -> value, got {type(overrides).__name__}"
            )
        for name, value in (overrides or {}).items():
            if name not in values:
                raise DesignError("parameters", f"unknown parameter {name!r}")
            values[name] = finite_number(value, f"parameters.{name}")
        return np.array(list(values.values()), dtype=float)

    def evaluate(self, values: Mapping[str, float]) -> dict[str, float]:
        """Evaluate the law at one point.

        Parameters
        ----------
        values
            Every state and reference by name; ``<ref>_dot`` entries default to 0 and
            parameters to the design's values.

        Returns
        -------
        dict
            Input name -> value.

        Examples
        --------
        >>> import smc_design
        >>> law = smc_design.load_design("paper_bsmc").derive()
        >>> u = law.evaluate({"x_e": 0, "y_e": 0, "theta_e": 0, "v_r": 2, "omega_r": 1})
        >>> {k: round(v, 9) for k, v in u.items()}
        {'v': 2.0, 'omega': 1.0}
        """
        self._check_stateless("evaluate")
        x, r, p = self._vectors(values)
        u = np.asarray(self.to_casadi()(x, r, p)[0]).ravel()
        return dict(zip(self.inputs, (float(v) for v in u)))

    def _check_stateless(self, method: str) -> None:
        """`evaluate` and `vectorized` take the law's x, r and p only: refuse, by name, a law
        whose command also depends on its controller states or its sample period."""
        if self.controller_states:
            raise DesignError(
                "law",
                f"{method}() is for a law without controller states; this one has"
                f" {', '.join(self.controller_states)}: use to_casadi(), whose inputs are x, r,"
                " p and c",
            )
        if self.sampled:
            raise DesignError(
                "law",
                f"{method}() is for a continuous law; this one is implicit (it depends on its"
                " sample period T_s): use to_casadi(), whose inputs are x, r, p and dt",
            )

    def _vectors(self, values: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not isinstance(values, Mapping):
            raise DesignError("values", f"expected name -> value, got {type(values).__name__}")
        for name, value in values.items():
            if not is_real(value):
                raise DesignError(f"values.{name}", f"expected a number, got {value!r}")
            try:
                float(value)
            except OverflowError:
                raise DesignError(
                    f"values.{name}",
                    f"an integer of about {int(abs(value).bit_length() * math.log10(2)) + 1}"
                    " digits is beyond a double's range",
                ) from None
        signals = self.signal_names
        known = set(signals) | set(self.reference_names) | set(self.parameters)
        for name in values:
            if name not in known:
                raise DesignError("values", f"unknown name {name!r}")
        missing = [n for n in signals + self.model.reference_names if n not in values]
        if missing:
            raise DesignError("values", f"missing {', '.join(missing)}")
        x = np.array([float(values[n]) for n in signals])
        r = np.array([float(values.get(n, 0.0)) for n in self.reference_names])
        overrides = {n: values[n] for n in self.parameters if n in values}
        return x, r, self.parameter_vector(overrides)

    def vectorized(self) -> VectorizedLaw:
        """A numpy callable evaluating the law at many points at once.

        Examples
        --------
        >>> import numpy as np, smc_design
        >>> f = smc_design.load_design("paper_nsmc").derive().vectorized()
        >>> x = np.zeros((5, 3)); r = np.tile([2.0, 1.0, 0.0, 0.0], (5, 1))
        >>> np.round(f(x, r), 9)[0]
        array([2., 1.])
        """
        return VectorizedLaw(self)

    def to_iosystem(self, parameters: Mapping[str, float] | None = None) -> Any:
        """The law as a ``control.NonlinearIOSystem``; see `smc_design.synthesis.law_iosystem`."""
        from .interop import law_iosystem  # python-control only when asked for

        return law_iosystem(self, dict(parameters or {}))

    # -- presentation -------------------------------------------------------------------------

    def inputs_in_surfaces(self) -> dict[str, sympy.Expr]:
        """The law with each compound surface written as ``s1, s2, ...``: the form to read.

        A surface that is a single state (``s1 = x_e``) keeps the state's name.

        Examples
        --------
        >>> import smc_design
        >>> smc_design.load_design("paper_nsmc").derive().inputs_in_surfaces()["v"].has(
        ...     sympy.Symbol("s2", real=True))
        True
        """
        names: dict[sympy.Expr, sympy.Expr] = {}
        for i, e in enumerate(self.surfaces):
            if not e.is_Atom:
                s = sympy.Symbol(f"s{i + 1}", real=True)
                # abs() stores whichever sign sympy prefers: Abs(x_e - y) may hold y - x_e
                names.update({e: s, -e: -s})
        return {n: e.xreplace(names) for n, e in self.inputs.items()}

    def latex(self) -> str:
        r"""The surfaces, and the law written with them, as LaTeX (one ``aligned`` environment).

        Examples
        --------
        >>> import smc_design
        >>> print(smc_design.load_design("paper_nsmc").derive().latex().splitlines()[1])
        s_{1} &= \theta_{e} \\
        """
        lines = [rf"s_{{{i + 1}}} &= {_latex(s)} \\" for i, s in enumerate(self.surfaces)]
        lines += [
            rf"{_latex(sympy.Symbol(n))} &= {_latex(e)} \\"
            for n, e in self.inputs_in_surfaces().items()
        ]
        return "\\begin{aligned}\n" + "\n".join(lines) + "\n\\end{aligned}"

    def in_commands(self, expression: sympy.Expr) -> sympy.Expr:
        """``expression`` with a cascade's outer commands written as ``v_c``, ``omega_c``
        (for display: the surfaces and partials as the designer wrote them).

        Examples
        --------
        >>> import smc_design
        >>> law = smc_design.load_design("turtlebot3_nsmc").derive()
        >>> [str(law.in_commands(s)) for s in law.surfaces]
        ['-v + v_c', '-omega + omega_c']
        """
        names = {e: sympy.Symbol(n, real=True) for n, e in self.commands.items()}
        return expression.xreplace(names) if names else expression

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``smc-design derive --json`` (docs/cli.md)."""
        matrix = self.decoupling_matrix
        return {
            "name": self.name,
            "states": self.state_names,
            "inputs": {n: str(e) for n, e in self.inputs.items()},
            "inputs_in_surfaces": {n: str(e) for n, e in self.inputs_in_surfaces().items()},
            "references": self.reference_names,
            "parameters": dict(self.parameters),
            "surfaces": [str(s) for s in self.surfaces],
            "reaching": [None if r is None else r.to_dict() for r in self.reaching],
            "smoothing": {
                "kind": self.smoothing.kind.name,
                "epsilon": None
                if self.smoothing.constant is None
                else str(self.smoothing.constant),
                "epsilon_is": self.smoothing.kind.meaning,
            },
            "controller_states": {n: str(e) for n, e in self.controller_states.items()},
            "commands": {n: str(e) for n, e in self.commands.items()},
            "partials": {n: str(e) for n, e in self.partials.items()},
            "decoupling_matrix": [[str(e) for e in row] for row in matrix.tolist()]
            if matrix is not None
            else None,
            "determinant": None if self.determinant is None else str(self.determinant),
            "singular_when": [str(e) for e in self.singular_when],
            "derived": self.derived,
            "measurements": None if self.sensing is None else self.sensing.to_dict(),
            "estimates": {n: str(e) for n, e in self.estimates.items()},
            "verification": None
            if self.verification is None
            else {
                "points": self.verification.points,
                "max_relative_error": self.verification.max_relative_error,
                "tolerance": self.verification.tolerance,
            },
        }


def _real_array(value: Any, field: str) -> np.ndarray:
    """``value`` as an array of doubles, or `DesignError` naming ``field`` (strings, None,
    numbers beyond a double)."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise DesignError(field, f"expected an array of numbers ({exc})") from None


class VectorizedLaw:
    """The law evaluated on arrays: ``f(x, r, p=None)`` with rows as points.

    ``x`` is (N, n_states), ``r`` is (N, n_references) with the ``_dot`` columns, ``p`` a
    parameter vector (one for all points) or (N, n_parameters); the result is (N, n_inputs).
    """

    def __init__(self, law: ControlLaw) -> None:
        law._check_stateless("vectorized")
        self._law = law
        self._function = law.to_casadi()
        self._mapped: dict[int, casadi.Function] = {}

    def __call__(self, x: Any, r: Any = None, p: Any = None) -> np.ndarray:
        law = self._law
        x = np.atleast_2d(_real_array(x, "x"))
        n = x.shape[0]
        widths = {"x": len(law.signal_names), "r": len(law.reference_names)}
        r = np.zeros((n, widths["r"])) if r is None else np.atleast_2d(_real_array(r, "r"))
        p = law.parameter_vector() if p is None else _real_array(p, "p")
        for name, array in (("x", x), ("r", r)):
            if array.ndim != 2 or array.shape[1] != widths[name] or array.shape[0] != n or not n:
                raise DesignError(
                    name,
                    f"expected (N >= 1, {widths[name]}) with x's N = {n} rows, got an array"
                    f" of shape {array.shape}",
                )
        if (
            p.shape[-1] != len(law.parameters)
            or p.ndim > 2
            or (p.ndim == 2 and len(p) not in (1, n))
        ):
            raise DesignError(
                "p", f"expected {len(law.parameters)} parameters (or N rows of them), got {p.shape}"
            )
        p = np.broadcast_to(np.atleast_2d(p), (n, p.shape[-1]))
        if n not in self._mapped:
            self._mapped[n] = self._function.map(n)
        u = self._mapped[n](x.T, r.T, p.T)[0]
        return np.asarray(u).T.reshape(n, -1)


def _latex(expr: sympy.Expr) -> str:
    names = {
        s: _latex_symbol(s.name)
        for s in sympy.sympify(expr).free_symbols
        if isinstance(s, sympy.Symbol)
    }
    return sympy.latex(expr, symbol_names=names)


def _latex_symbol(name: str) -> str:
    """A symbol's LaTeX, with the rates of a reference as accents (``w_ddot``: \\ddot{w}).

    Examples
    --------
    >>> print(*(_latex_symbol(n) for n in ("w_dot", "w_ddot", "v_r_dot")))
    \\dot{w} \\ddot{w} \\dot{v_{r}}
    """
    if name.endswith("_ddot"):
        return r"\ddot{" + _latex_symbol(name[:-5]) + "}"
    if name.endswith("_dot"):
        return r"\dot{" + _latex_symbol(name[:-4]) + "}"
    return sympy.latex(sympy.Symbol(name))
