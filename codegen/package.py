"""Generate the C package of a law: header, source, test-vector program, CMake file, manifest.

Only validated identifiers (design, state, input, reference and parameter names, all checked
by ``smc_design.core.names.check_identifier``) and numbers reach the C text. The law's expressions
are printed by `codegen.printer` from the sympy tree, never copied from the design file.
"""

from __future__ import annotations

import json
import os
import re
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

import jinja2
import numpy as np
import sympy

import smc_design
from smc_design.core import (
    DesignError,
    check_identifier,
    named_intervals,
    sampling_range,
    tree_size,
    wrap,
)
from smc_design.output import OutputFolder
from smc_design.synthesis import SAMPLE_PERIOD, determinant_scale

from .abi import (
    Refusal,
    c_member,
    c_name,
    check_significant,
    cmake_target,
    finite_or_fail,
    literal,
    macro_prefix,
    nested,
)
from .precision import precision_of
from .printer import (
    HELPERS,
    Precision,
    print_statements,
)

__all__ = [
    "BACKENDS",
    "MAX_C_PARAMETERS",
    "MAX_LAW_NODES",
    "RETURN_CODES",
    "CPackage",
    "check_law_size",
    "check_ranges",
    "cmake_target",
    "codegen_data",
    "determinant_threshold",
    "evaluate_rows",
    "generate",
    "literal",
    "macro_prefix",
    "package_files",
    "template_environment",
    "with_verification",
    "write_package",
]

BACKENDS = ("native", "casadi")
# the return codes of _step (ERR_BAD_DT: stateful laws only, which take a dt)
RETURN_CODES = {
    "OK": 0,
    "ERR_NONFINITE_INPUT": 1,
    "ERR_SINGULAR": 2,
    "ERR_NONFINITE_OUTPUT": 3,
    "ERR_BAD_DT": 4,
}
DEFAULT_VECTORS = 64
TEST_VECTOR_DT = 1e-3  # s: the step a stateful law is advanced by when verified
# The work of a package (printing, compiling, cppcheck, the verification) before any is done:
MAX_LAW_NODES = 100_000  # nodes of the law's formulas: about 20 s here; 370,000 took minutes
MAX_C_PARAMETERS = 256  # cppcheck's analysis of the step's finite test of 500 took over 60 s


@dataclass(frozen=True)
class CPackage:
    """A generated C package: file name -> text, and its manifest."""

    name: str
    real: str
    backend: str
    files: dict[str, str]
    manifest: dict[str, Any]

    @property
    def lengths(self) -> tuple[int, int, int, int]:
        """(n_x, n_r, n_u, n_c): the lengths of x, r, u and the controller's state."""
        m = self.manifest
        return (
            len(m["states"]),
            len(m["references"]),
            len(m["inputs"]),
            len(m["controller_states"]),
        )

    @property
    def singular_threshold(self) -> float:
        """The C's threshold on |det G|, as the C holds it (the manifest's literal)."""
        return float(str(self.manifest["singular_threshold"]).rstrip("Ff"))


def check_law_size(law: smc_design.ControlLaw) -> None:
    """Refuse, before any work, a law whose C package would take minutes to generate and
    verify: more than `MAX_C_PARAMETERS` parameters, or formulas (the inputs, the controller
    states' rates, det G, the estimates) of more than `MAX_LAW_NODES` nodes in all.

    Raises
    ------
    DesignError
        Naming ``parameters``, or ``surfaces`` (a derived law: its size comes from the
        surfaces and the model) or ``law`` (an explicit one).

    Examples
    --------
    >>> check_law_size(smc_design.load_design("paper_nsmc").derive())
    """
    if len(law.parameters) > MAX_C_PARAMETERS:
        raise DesignError(
            "parameters",
            f"{len(law.parameters)} parameters: at most {MAX_C_PARAMETERS} in generated C (each"
            " is a member of the parameter struct the step tests)",
        )
    formulas = [*law.inputs.values(), *law.controller_states.values(), *law.formulas.values()]
    if law.determinant is not None:
        formulas.append(law.determinant)
    nodes = tree_size(formulas, MAX_LAW_NODES)
    if nodes > MAX_LAW_NODES:
        raise DesignError(
            "surfaces" if law.derived else "law",
            f"the law's formulas have more than {MAX_LAW_NODES} nodes: too large to generate"
            " and verify as C (fewer coupled inputs, or simpler surfaces and dynamics)",
        )


def codegen_data(folder: str, name: str) -> str:
    """The text of ``codegen/<folder>/<name>`` (templates and fixed sources ship there)."""
    return (resources.files("codegen") / folder / name).read_text("utf-8")


def template_environment(folder: str = "templates") -> jinja2.Environment:
    """The jinja2 environment of the templates in ``codegen/<folder>``: no escaping (the text
    is C, XML is written by ElementTree), trailing newlines kept, an undefined name an error."""
    loader = jinja2.FunctionLoader(lambda name: codegen_data(folder, name))
    return jinja2.Environment(
        loader=loader,
        autoescape=False,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
    )


def _names(law: smc_design.ControlLaw) -> dict[sympy.Symbol, str]:
    # the trailing _ keeps a signal's local apart from the file's functions <name>_fmin, ...
    # (a design named v with a state fmin), as no design name ends in _
    signals = (*law.signal_symbols, *law.reference_symbols)
    names = {s: f"v_{c_name(s.name, 'states')}_" for s in signals}
    names.update(
        {sympy.Symbol(n, real=True): f"p->{c_member(n, 'parameters')}" for n in law.parameters}
    )
    names.update(
        {
            sympy.Symbol(n, real=True): f"c->{c_member(n, 'controller.states')}"
            for n in law.controller_states
        }
    )
    names[SAMPLE_PERIOD] = "dt"  # an implicit law's period: the stateful _step's argument
    names.update({sympy.Symbol(n, real=True): f"v_{c_name(n, 'states')}_" for n in law.formulas})
    return names


def _native_body(
    law: smc_design.ControlLaw, precision: Precision, type_name: str, threshold: str
) -> tuple[list[str | Refusal], list[str]]:
    """The statements of ``_step`` up to the outputs, and the state update after them."""
    outputs = list(law.inputs.values())
    rates = list(law.controller_states.values())
    singular = law.determinant is not None and law.derived
    extra = [law.determinant] if singular else []
    names = _names(law)
    formulas = list(law.formulas.values())
    declarations, expressions = print_statements(
        outputs + rates + extra, names, precision, type_name, helper_prefix=f"{law.name}_"
    )
    used = set().union(*(e.free_symbols for e in outputs + rates + extra + formulas))
    body: list[str | Refusal] = []
    for i, s in enumerate(law.signal_symbols):
        if s in used:
            body.append(f"const {type_name} {names[s]} = x[{i}];")
    for i, s in enumerate(law.reference_symbols):
        if s in used:
            body.append(f"const {type_name} {names[s]} = r[{i}];")
    body += _formula_locals(law, names, precision, type_name)
    body += declarations
    if singular:
        f = precision.function_suffix
        body.append(f"const {type_name} det_g = {expressions.pop()};")
        body.append(Refusal(f"!(fabs{f}(det_g) > {threshold})", "ERR_SINGULAR"))
    n = len(outputs)
    # rates are computed from the old state before any of it is overwritten
    body += [f"const {type_name} rate_{i} = {e};" for i, e in enumerate(expressions[n:])]
    states = [c_member(name, "controller.states") for name in law.controller_states]
    body += [
        f"const {type_name} next_{i} = c->{member} + (dt * rate_{i});"
        for i, member in enumerate(states)
    ]
    body += finite_or_fail([f"next_{i}" for i in range(len(rates))])
    body += [f"u[{i}] = {e};" for i, e in enumerate(expressions[:n])]
    update = [f"c->{member} = next_{i};" for i, member in enumerate(states)]
    return body, update


def _formula_locals(
    law: smc_design.ControlLaw,
    names: Mapping[sympy.Symbol, str],
    precision: Precision,
    type_name: str,
) -> list[str | Refusal]:
    """The locals of the law's estimate formulas (``x_e_hat``), each checked finite: the law
    reads them as values the step has checked, like its inputs."""
    if not law.formulas:
        return []
    declarations, expressions = print_statements(
        list(law.formulas.values()),
        names,
        precision,
        type_name,
        temporary_prefix="f_",
        helper_prefix=f"{law.name}_",
    )
    locals_ = [names[sympy.Symbol(n, real=True)] for n in law.formulas]
    lines: list[str | Refusal] = [*declarations]
    lines += [f"const {type_name} {local} = {e};" for local, e in zip(locals_, expressions)]
    return lines + finite_or_fail(locals_)


def _helpers(name: str, type_name: str, precision: Precision, code: str) -> list[str]:
    """The definitions of the printer's NaN-keeping helpers (`codegen.printer.HELPERS`) that
    ``code`` calls."""
    f = precision.function_suffix
    one, zero = literal(1.0, precision), literal(0.0, precision)

    def defined(qualifier: str, suffix: str, body: str) -> str:
        return f"{qualifier} {type_name} {name}_{suffix}" + body.format(
            R=type_name, f=f, one=one, zero=zero
        )

    lines = []
    for suffix, body in HELPERS.items():
        if not re.search(rf"\b{name}_{suffix}\(", code):
            continue
        own = precision.helpers.get(suffix)
        if own is None:
            lines.append(defined("static inline", suffix, body))
            continue
        # a type's own body (a dozen lines) is not asked to be inlined: at each of a law's
        # calls it would grow a microcontroller's code by 200 bytes
        mine = defined("static", suffix, own)
        if precision.library_when:
            library = defined("static inline", suffix, body)
            lines += [f"#if {precision.library_when}", library, "#else", mine, "#endif"]
        else:
            lines.append(mine)
    return lines


def _law_comment(law: smc_design.ControlLaw) -> list[str]:
    """The law as comment lines (s1, s2, ... for the surfaces), wrapped; no '*/' can occur in
    the printed form of a sympy expression of validated names."""
    lines = [f"s{i + 1} = {s}" for i, s in enumerate(law.surfaces)]
    lines += [f"{n} = {e}" for n, e in law.inputs_in_surfaces().items()]
    wrapped = []
    for line in lines:
        wrapped += textwrap.wrap(line.replace("*/", "* /"), 95, subsequent_indent="    ")
    return wrapped


def _vectors(
    law: smc_design.ControlLaw,
    count: int,
    seed: int = 0,
    ranges: Mapping[str, tuple[float, float]] | None = None,
) -> np.ndarray:
    """Random inputs (x, r) in the range the law is used in.

    Each state, reference, reference rate (or second derivative) and ``t`` named in
    ``ranges`` (by default the law's `operating_ranges`, the design's ``[codegen] ranges``) is
    uniform over its (low, high). The others: states in [-1.5, 1.5], references of magnitude
    in [0.3, 2.5] with a random sign, reference rates (and second derivatives) in [-1, 1], t
    in [0, 10]. A law with a wrap() draws the plant's angle errors (the unicycle's heading
    error) over the whole circle [-pi, pi), so that the wrap's jump is crossed."""
    rng = np.random.default_rng(seed)
    ranges = law.operating_ranges if ranges is None else ranges
    nx, nr = len(law.signal_symbols), len(law.model.references)
    x = rng.uniform(-1.5, 1.5, (count, nx))
    if any(s.has(wrap) for s in law.surfaces):
        for angle in law.model.plant.angles:
            if angle in law.signal_names:
                x[:, law.signal_names.index(angle)] = rng.uniform(-np.pi, np.pi, count)
    r = rng.uniform(0.3, 2.5, (count, nr)) * rng.choice([-1.0, 1.0], (count, nr))
    rates = rng.uniform(-1.0, 1.0, (count, nr))
    second = rng.uniform(-1.0, 1.0, (count, len(law.model.reference_accelerations)))
    time = [rng.uniform(0.0, 10.0, (count, 1))] if law.uses_time else []
    rows = np.hstack([x, r, rates, second, *time])
    for column, name in enumerate([*law.signal_names, *law.reference_names]):
        if name in ranges:
            low, high = ranges[name]
            rows[:, column] = rng.uniform(low, high, count)
    return rows


MAX_VECTORS = 10_000  # rows of a test-vector program: its C array is compiled in


def _given_vectors(law: smc_design.ControlLaw, vectors: Any) -> np.ndarray:
    """The caller's test-vector inputs as an (N, n_x + n_r) array of finite numbers, N in
    [1, `MAX_VECTORS`] (a row too short made the program read past it; an empty array, a C
    array of length 0)."""
    width = len(law.signal_names) + len(law.reference_names)
    try:
        rows = np.array(vectors, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(
            "vectors", f"expected rows of {width} numbers (x, then r), got {type(vectors).__name__}"
        ) from None
    if rows.ndim != 2 or rows.shape[1] != width or not 1 <= rows.shape[0] <= MAX_VECTORS:
        raise DesignError(
            "vectors",
            f"expected 1 to {MAX_VECTORS} rows of {width} numbers ({', '.join(law.signal_names)}"
            f"{', ' if law.reference_names else ''}{', '.join(law.reference_names)}), got an"
            f" array of shape {rows.shape}",
        )
    if not np.all(np.isfinite(rows)):
        raise DesignError("vectors", "every entry must be a finite number")
    return rows


def check_ranges(
    law: smc_design.ControlLaw, ranges: Mapping[str, Any], field: str = "ranges"
) -> dict[str, tuple[float, float]]:
    """``ranges`` validated against the law's signals: name -> (low, high), finite, low <= high
    (``t`` is accepted, and has no effect, for a law that does not use the time).

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> check_ranges(law, {"theta_e": [-3, 3]})
    {'theta_e': (-3.0, 3.0)}
    >>> check_ranges(law, {"speed": [0, 1]})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: ranges.speed: not a state or reference of the law (...)
    """
    known = [*law.signal_names, *law.reference_names, *(["t"] if not law.uses_time else [])]
    return named_intervals(ranges, known, field, "a state or reference of the law", sampling_range)


def evaluate_rows(
    law: smc_design.ControlLaw, expressions: Sequence[sympy.Expr], rows: np.ndarray
) -> np.ndarray:
    """Each expression of the law's signals at every row (x, r), at the design's parameters:
    an array (rows, expressions)."""
    import casadi

    from smc_design.core import sympy_to_casadi

    nx = len(law.signal_names)
    x = casadi.SX.sym("x", nx)
    r = casadi.SX.sym("r", rows.shape[1] - nx)
    mapping = law.casadi_symbols(x, r, law.parameter_vector())
    outputs = casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in expressions))
    function = casadi.Function("rows", [x, r], [outputs]).map(len(rows))
    return np.asarray(function(rows[:, :nx].T, rows[:, nx:].T)).T.reshape(len(rows), -1)


SCALE_POINTS = 2000


def determinant_threshold(law: smc_design.ControlLaw, precision: Precision) -> tuple[float, float]:
    """(threshold, scale): the C refuses where |det G| <= threshold, the precision's
    ``singular_ratio`` times det G's typical size over the law's operating range
    (`smc_design.synthesis.conditioning.determinant_scale`, at the default parameters), so that the
    test does not depend on the units of the surfaces and inputs."""
    matrix = law.decoupling_matrix
    if law.determinant is None or matrix is None:
        return precision.singular_ratio, 1.0
    rows = _vectors(law, SCALE_POINTS, seed=7)
    m = matrix.rows
    with np.errstate(all="ignore"):
        gain = evaluate_rows(law, list(matrix), rows).T.reshape(m, m, -1)
    scale = determinant_scale(gain)
    if not (np.isfinite(scale) and scale > 0):
        scale = 1.0
    threshold = float(f"{precision.singular_ratio * scale:.3g}")
    threshold = min(max(threshold, precision.true_min), precision.largest)
    return threshold, scale


def generate(
    law: smc_design.ControlLaw,
    real: str = "double",
    backend: str = "native",
    vectors: np.ndarray | None = None,
    dt: float = TEST_VECTOR_DT,
) -> CPackage:
    """The C package of ``law``.

    Parameters
    ----------
    law
        A derived or explicit law; one with controller states gets the stateful ABI.
    real
        ``"double"`` or ``"float"``.
    backend
        ``"native"`` (this printer) or ``"casadi"`` (CasADi's ``Function.generate`` behind the
        same ABI).
    vectors
        Inputs for the test-vector program, rows (x, r); 64 random ones when ``None``.
    dt
        The period the test-vector program advances a stateful law's state by.

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> sorted(generate(law, "float").files)[:3]
    ['CMakeLists.txt', 'paper_nsmc.c', 'paper_nsmc.h']
    """
    if not isinstance(law, smc_design.ControlLaw):
        raise DesignError(
            "law", f"expected a ControlLaw (design.derive()), got {type(law).__name__}"
        )
    if backend not in BACKENDS:
        raise DesignError("backend", f"unknown backend {backend!r} (one of: {', '.join(BACKENDS)})")
    check_law_size(law)
    precision = precision_of(real)
    name = check_identifier(law.name, "name")
    upper = macro_prefix(name)
    type_name = f"{name}_real"
    rows = _vectors(law, DEFAULT_VECTORS) if vectors is None else _given_vectors(law, vectors)
    for signal, bounds in law.operating_ranges.items():  # what the type cannot hold
        for bound in bounds:
            precision.check_range(bound, f"codegen.ranges.{signal}", "the bound")
    threshold, scale = determinant_threshold(law, precision)
    threshold_literal = literal(threshold, precision, "singular threshold")
    if backend == "native":
        backend_code = ""
        body, update = _native_body(law, precision, type_name, threshold_literal)
    else:
        from .casadi_backend import casadi_body

        backend_code, body, update = casadi_body(law, precision, type_name, threshold_literal)
    # one exit: every refusal, the outputs' last, sets the code (zeros are written after)
    outputs = finite_or_fail([f"u[{i}]" for i in range(len(law.inputs))])
    statements = nested([*body, *outputs, *update], upper)
    if backend == "native":
        helpers = _helpers(name, type_name, precision, "\n".join(statements))
        backend_code = "".join(f"{line}\n" for line in helpers)
    context = {
        "name": name,
        "PREFIX": upper,
        "target": cmake_target(name),
        "version": smc_design.__version__,
        "real": real,
        "c_type": precision.c_type,
        "backend": backend,
        "threshold": threshold_literal,
        "singular_ratio": f"{precision.singular_ratio:g}",
        "determinant_scale": f"{scale:.6g}",
        "states": law.signal_names,
        "measured": law.output_feedback,
        "sampled": law.sampled,
        "estimates": [
            {
                "state": n,
                "member": f"c.{c_member(e.name, 'controller.states')}"
                if isinstance(e, sympy.Symbol) and e.name in law.controller_states
                else f"{e} = {law.formulas.get(str(e), e)}",
            }
            for n, e in law.estimates.items()
        ],
        "starts": [
            {"member": c_member(c, "controller.states"), "index": law.signal_names.index(y)}
            for c, y in law.measured_starts.items()
        ],
        "references": law.reference_names,
        "inputs": list(law.inputs),
        "parameters": [
            {
                "name": c_member(check_identifier(n, "parameters"), "parameters"),
                "design_name": n,
                "default": repr(v),
                "literal": literal(v, precision, f"parameters.{n}", nonzero=True),
            }
            for n, v in law.parameters.items()
        ],
        "zero": literal(0.0, precision),
        "pad": " " * len(f"int {name}_step("),
        "body": statements,
        "controller_states": [
            {
                "name": c_member(n, "controller.states"),
                "design_name": n,
                "rate": str(e),
                "initial": literal(law.initial_states.get(n, 0.0), precision, "initial"),
                # _start_state: the first reading, or the value _init_state gives
                "start": f"x[{law.signal_names.index(law.measured_starts[n])}]"
                if n in law.measured_starts
                else literal(law.initial_states.get(n, 0.0), precision, "initial"),
            }
            for n, e in law.controller_states.items()
        ],
        "dt": literal(dt, precision, "dt"),
        "backend_code": backend_code,
        "law_comment": _law_comment(law),
        "count": len(rows),
        "width": rows.shape[1] if rows.size else len(law.signal_names) + len(law.reference_names),
        "vectors": [
            ", ".join(literal(float(v), precision, "vectors") for v in row) for row in rows
        ],
        "format": precision.format,
        "promote": precision.promote,
    }
    environment = template_environment()
    manifest = {
        "name": name,
        "real": real,
        "backend": backend,
        "generator": f"smc-design {smc_design.__version__}",
        "states": law.signal_names,
        "measured": law.output_feedback,
        "estimates": {n: str(e) for n, e in law.estimates.items()},
        "formulas": {n: str(e) for n, e in law.formulas.items()},
        "references": law.reference_names,
        "inputs": list(law.inputs),
        "parameters": dict(law.parameters),
        "controller_states": list(law.controller_states),
        "initial_states": law.initial_controller_states(),
        "measured_starts": dict(law.measured_starts),
        "c_members": {n: c_member(n, "members") for n in (*law.parameters, *law.controller_states)},
        "abi": "stateful: _step(p, c, x, r, dt, u)"
        if law.controller_states
        else "_step(p, x, r, u)",
        "macro_prefix": upper,
        "cmake_target": cmake_target(name),
        "return_codes": {
            code: value
            for code, value in RETURN_CODES.items()
            if code != "ERR_BAD_DT" or law.controller_states
        },
        "singular_threshold": threshold_literal,
        "determinant_scale": scale,
        "law": {n: str(e) for n, e in law.inputs.items()},
    }
    header, source, vectors_program, cmake, manifest_file = package_files(name)
    header_text = environment.get_template("header.h.j2").render(context)
    source_text = environment.get_template("source.c.j2").render(context)
    check_significant([header_text, source_text], _name_fields(law))
    files = {
        header: header_text,
        source: source_text,
        vectors_program: environment.get_template("test_vectors.c.j2").render(context),
        cmake: environment.get_template("CMakeLists.txt.j2").render(context),
        manifest_file: json.dumps(manifest, indent=2) + "\n",
    }
    return CPackage(name, real, backend, files, manifest)


def _name_fields(law: smc_design.ControlLaw) -> dict[str, str]:
    """Each name of the law that reaches the C, and the field it comes from (longer names
    first where one is another's part does not matter: `check_significant` takes the
    longest)."""
    fields = {n: "model.states" for n in law.signal_names}
    fields.update({n: "model.references" for n in law.reference_names})
    fields.update({n: "model.inputs" for n in law.inputs})
    fields.update({n: "parameters" for n in law.parameters})
    fields.update({n: "controller.states" for n in law.controller_states})
    fields[law.name] = "name"
    return fields


def with_verification(
    package: CPackage, figures: Mapping[str, Any], misra: Mapping[str, Any] | None = None
) -> CPackage:
    """The package with its manifest's ``verification`` entry set to ``figures`` (the error
    figures of `codegen.verify.Verification.figures`) and, when given, its ``misra`` entry
    (`codegen.verify.Verification.misra`, the MISRA C:2012 report).

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> checked = with_verification(generate(law), {"samples": 10}, {"status": "not installed"})
    >>> checked.manifest["verification"], checked.manifest["misra"]["status"]
    ({'samples': 10}, 'not installed')
    """
    manifest = {**package.manifest, "verification": dict(figures)}
    if misra is not None:
        manifest["misra"] = dict(misra)
    files = dict(package.files)
    files[package_files(package.name)[4]] = json.dumps(manifest, indent=2) + "\n"
    return CPackage(package.name, package.real, package.backend, files, manifest)


def package_files(name: str) -> tuple[str, str, str, str, str]:
    """The file names of the package of design ``name``: header, source, test-vector
    program, CMake file, manifest.

    Examples
    --------
    >>> package_files("pendulum")[:2]
    ('pendulum.h', 'pendulum.c')
    """
    return f"{name}.h", f"{name}.c", f"{name}_test_vectors.c", "CMakeLists.txt", f"{name}.json"


def write_package(
    package: CPackage, out: str | os.PathLike[str] | OutputFolder, force: bool = False
) -> list[str]:
    """Write the package's files into the folder ``out``, leaving every other file there alone.

    Every file is staged before the first is renamed into place (no half-written package); a
    file of the same name that the toolkit did not write is not replaced unless ``force``
    (`smc_design.output.files.OutputFolder`). ``out`` may be the user's own firmware tree.
    """
    if not isinstance(package, CPackage):
        raise DesignError(
            "package", f"expected a CPackage (generate), got {type(package).__name__}"
        )
    if not isinstance(out, (OutputFolder, str, os.PathLike)):
        raise DesignError("out", f"expected a folder (a path), got {type(out).__name__}")
    folder = (
        out if isinstance(out, OutputFolder) else OutputFolder(out, force=force, owner=package.name)
    )
    return [str(path) for path in folder.write_files(package.files)]
