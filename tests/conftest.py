"""Shared helpers: an independent numeric check of a law, done in sympy (not CasADi)."""

from __future__ import annotations

import random
from collections.abc import Mapping

import pytest
import sympy

import smc_design
from smc_design.synthesis.derivation import surface_rates


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--update-golden",
        action="store_true",
        help="rewrite the golden files of the generated C (tests/codegen/golden/) instead of"
        " comparing with them",
    )


def sympy_point(law: smc_design.ControlLaw, rng: random.Random) -> dict[sympy.Symbol, sympy.Float]:
    """A random point of states, references, their rates and the design's parameters."""
    point = {s: sympy.Float(rng.uniform(-1.2, 1.2)) for s in law.model.states}
    point.update({s: sympy.Float(rng.uniform(0.4, 2.0)) for s in law.model.references})
    point.update({s: sympy.Float(rng.uniform(-1.0, 1.0)) for s in law.model.reference_rates})
    point.update({sympy.Symbol(n, real=True): sympy.Float(v) for n, v in law.parameters.items()})
    return point


def reaching_residuals(law: smc_design.ControlLaw, points: int = 20, seed: int = 0) -> list[float]:
    """|sdot - R(s)| / scale at random points, with sdot computed from the model in sympy.

    Points where det G is small (within 1e-3 of singular) are skipped.
    """
    rng = random.Random(seed)
    split = surface_rates(law.model, law.surfaces)
    targets = [r.rate(s, law.smoothing) for r, s in zip(law.reaching, law.surfaces)]
    u = dict(zip(law.model.inputs, law.inputs.values()))
    closed = [rate.xreplace(u) for rate in split.rates]
    out = []
    for _ in range(points * 5):
        point = sympy_point(law, rng)
        det = complex(split.determinant.xreplace(point).evalf())
        if abs(det) < 1e-3:
            continue
        for rate, target in zip(closed, targets):
            value = complex(rate.xreplace(point).evalf(30))
            wanted = complex(target.xreplace(point).evalf(30))
            out.append(abs(value - wanted) / (1 + abs(wanted)))
        if len(out) >= points * len(targets):
            break
    return out


def design_from(document: Mapping) -> smc_design.Design:
    """A design from a dict with the TOML structure."""
    return smc_design.load_design(dict(document))


@pytest.fixture(scope="session")
def paper_laws() -> dict[str, smc_design.ControlLaw]:
    """The four built-in paper designs, derived once."""
    return {name: smc_design.load_design(name).derive() for name in smc_design.BUILTIN_DESIGNS}
