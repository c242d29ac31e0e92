"""Generate the C package of a law: header, source, test-vector program, CMake file, manifest.

Only validated identifiers (design, state, input, reference and parameter names, all checked
by ``smc_design.names.check_identifier``) and numbers reach the C text. The law's expressions
are printed by `codegen.printer` from the sympy tree, never copied from the design file.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import textwrap
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import sympy

import smc_design
from smc_design.angles import wrap
from smc_design.errors import DesignError
from smc_design.names import check_identifier

from .printer import PRECISIONS, Precision, print_statements

__all__ = ["BACKENDS", "CPackage", "generate", "literal", "write_package"]

BACKENDS = ("native", "casadi")
DEFAULT_VECTORS = 64
TEST_VECTOR_DT = 1e-3  # s: the step a stateful law is advanced by when verified


@dataclass(frozen=True)
class CPackage:
    """A generated C package: file name -> text, and its manifest."""

    name: str
    real: str
    backend: str
    files: dict[str, str]
    manifest: dict[str, Any]


def _environment() -> jinja2.Environment:
    loader = jinja2.FunctionLoader(
        lambda name: (resources.files("codegen") / "templates" / name).read_text("utf-8")
    )
    return jinja2.Environment(
        loader=loader,
        autoescape=False,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
    )


def literal(value: float, precision: Precision) -> str:
    """A C literal of ``value`` in the precision (``1.5F`` for float), always finite.

    Examples
    --------
    >>> literal(2.0, PRECISIONS["float"]), literal(0.1, PRECISIONS["double"])
    ('2.0F', '0.1')
    """
    if not math.isfinite(value):
        raise DesignError("parameters", f"{value!r} is not a finite number")
    text = repr(float(value))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("F" if precision.name == "float" else "")


_C_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}\Z")


def c_name(name: str, field: str) -> str:
    """``name`` if it is a plain C identifier (defence in depth: the design core has already
    refused anything else), else `DesignError`."""
    if not isinstance(name, str) or not _C_NAME.match(name):
        raise DesignError(field, f"{name!r} cannot appear in generated C")
    return name


def _names(law: smc_design.ControlLaw) -> dict[sympy.Symbol, str]:
    model = law.model
    names = {
        s: f"v_{c_name(s.name, 'states')}"
        for s in (*model.states, *model.references, *model.reference_rates)
    }
    names.update(
        {sympy.Symbol(n, real=True): f"p->{c_name(n, 'parameters')}" for n in law.parameters}
    )
    names.update(
        {
            sympy.Symbol(n, real=True): f"c->{c_name(n, 'controller.states')}"
            for n in law.controller_states
        }
    )
    return names


def _native_body(
    law: smc_design.ControlLaw, precision: Precision, type_name: str, upper: str
) -> tuple[list[str], list[str]]:
    """The statements of ``_step`` up to the outputs, and the state update after them."""
    outputs = list(law.inputs.values())
    rates = list(law.controller_states.values())
    singular = law.determinant is not None and law.derived
    extra = [law.determinant] if singular else []
    names = _names(law)
    declarations, expressions = print_statements(
        outputs + rates + extra, names, precision, type_name
    )
    used = set().union(*(e.free_symbols for e in outputs + rates + extra))
    body = []
    for i, s in enumerate(law.model.states):
        if s in used:
            body.append(f"const {type_name} {names[s]} = x[{i}];")
    for i, s in enumerate((*law.model.references, *law.model.reference_rates)):
        if s in used:
            body.append(f"const {type_name} {names[s]} = r[{i}];")
    body += declarations
    if singular:
        f = "f" if precision.name == "float" else ""
        body.append(f"const {type_name} det_g = {expressions.pop()};")
        body.append(f"if (!(fabs{f}(det_g) > {precision.singular_threshold})) {{")
        body.append(f"    return {law.name}_fail(u, {upper}_ERR_SINGULAR);")
        body.append("}")
    n = len(outputs)
    # rates are computed from the old state before any of it is overwritten
    body += [f"const {type_name} rate_{i} = {e};" for i, e in enumerate(expressions[n:])]
    body += [f"u[{i}] = {e};" for i, e in enumerate(expressions[:n])]
    update = [f"c->{name} += dt * rate_{i};" for i, name in enumerate(law.controller_states)]
    return body, update


def _law_comment(law: smc_design.ControlLaw) -> list[str]:
    """The law as comment lines (s1, s2, ... for the surfaces), wrapped; no '*/' can occur in
    the printed form of a sympy expression of validated names."""
    lines = [f"s{i + 1} = {s}" for i, s in enumerate(law.surfaces)]
    lines += [f"{n} = {e}" for n, e in law.inputs_in_surfaces().items()]
    wrapped = []
    for line in lines:
        wrapped += textwrap.wrap(line.replace("*/", "* /"), 95, subsequent_indent="    ")
    return wrapped


def _vectors(law: smc_design.ControlLaw, count: int, seed: int = 0) -> np.ndarray:
    """Random inputs (x, r) in the range the law is used in: states in [-1.5, 1.5], references
    in +-[0.3, 2.5], reference rates in [-1, 1]. A unicycle law with a wrap() draws its heading
    error over the whole circle [-pi, pi), so that the wrap's jump is crossed."""
    rng = np.random.default_rng(seed)
    nx, nr = len(law.model.states), len(law.model.references)
    x = rng.uniform(-1.5, 1.5, (count, nx))
    if law.model.geometry is not None and any(s.has(wrap) for s in law.surfaces):
        heading = law.state_names.index("theta_e")
        x[:, heading] = rng.uniform(-np.pi, np.pi, count)
    r = rng.uniform(0.3, 2.5, (count, nr)) * rng.choice([-1.0, 1.0], (count, nr))
    rates = rng.uniform(-1.0, 1.0, (count, nr))
    return np.hstack([x, r, rates])


def generate(
    law: smc_design.ControlLaw,
    real: str = "double",
    backend: str = "native",
    vectors: np.ndarray | None = None,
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

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> sorted(generate(law, "float").files)[:3]
    ['CMakeLists.txt', 'paper_nsmc.c', 'paper_nsmc.h']
    """
    if real not in PRECISIONS:
        raise DesignError("--real", f"unknown precision {real!r} (one of: double, float)")
    if backend not in BACKENDS:
        raise DesignError(
            "--backend", f"unknown backend {backend!r} (one of: {', '.join(BACKENDS)})"
        )
    precision = PRECISIONS[real]
    name = check_identifier(law.name, "name")
    upper = name.upper()
    type_name = f"{name}_real"
    rows = _vectors(law, DEFAULT_VECTORS) if vectors is None else np.asarray(vectors, float)
    backend_code, update = "", []
    if backend == "native":
        body, update = _native_body(law, precision, type_name, upper)
    else:
        from .casadi_backend import casadi_body

        backend_code, body, update = casadi_body(law, precision, type_name, upper)
    context = {
        "name": name,
        "NAME": upper,
        "version": smc_design.__version__,
        "real": real,
        "c_type": precision.c_type,
        "backend": backend,
        "threshold": precision.singular_threshold,
        "states": law.state_names,
        "references": law.reference_names,
        "inputs": list(law.inputs),
        "parameters": [
            {
                "name": check_identifier(n, "parameters"),
                "default": repr(v),
                "literal": literal(v, precision),
            }
            for n, v in law.parameters.items()
        ],
        "zero": literal(0.0, precision),
        "pad": " " * len(f"int {name}_step("),
        "body": body,
        "update": update,
        "controller_states": [
            {"name": c_name(n, "controller.states"), "rate": str(e)}
            for n, e in law.controller_states.items()
        ],
        "dt": literal(TEST_VECTOR_DT, precision),
        "backend_code": backend_code,
        "law_comment": _law_comment(law),
        "count": len(rows),
        "width": rows.shape[1] if rows.size else len(law.state_names) + len(law.reference_names),
        "vectors": [", ".join(literal(float(v), precision) for v in row) for row in rows],
        "format": precision.format,
        "promote": "(double)" if real == "float" else "",
    }
    environment = _environment()
    manifest = {
        "name": name,
        "real": real,
        "backend": backend,
        "generator": f"smc-design {smc_design.__version__}",
        "states": law.state_names,
        "references": law.reference_names,
        "inputs": list(law.inputs),
        "parameters": dict(law.parameters),
        "controller_states": list(law.controller_states),
        "abi": "stateful: _step(p, c, x, r, dt, u)"
        if law.controller_states
        else "_step(p, x, r, u)",
        "return_codes": {
            "OK": 0,
            "ERR_NONFINITE_INPUT": 1,
            "ERR_SINGULAR": 2,
            "ERR_NONFINITE_OUTPUT": 3,
        },
        "singular_threshold": precision.singular_threshold,
        "law": {n: str(e) for n, e in law.inputs.items()},
    }
    files = {
        f"{name}.h": environment.get_template("header.h.j2").render(context),
        f"{name}.c": environment.get_template("source.c.j2").render(context),
        f"{name}_test_vectors.c": environment.get_template("test_vectors.c.j2").render(context),
        "CMakeLists.txt": environment.get_template("CMakeLists.txt.j2").render(context),
        f"{name}.json": json.dumps(manifest, indent=2) + "\n",
    }
    return CPackage(name, real, backend, files, manifest)


def write_package(package: CPackage, out: str | os.PathLike[str]) -> list[str]:
    """Write the package into ``out`` atomically: built in a temporary directory beside it,
    then moved into place, so a failure leaves no half-written package."""
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    try:
        for file_name, text in package.files.items():
            (staging / file_name).write_text(text, encoding="utf-8")
        if target.exists():
            if not target.is_dir():
                raise DesignError("--out", f"{target} exists and is not a directory")
            backup = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old."))
            backup.rmdir()
            os.replace(target, backup)
            os.replace(staging, target)
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.replace(staging, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [str(target / file_name) for file_name in package.files]
