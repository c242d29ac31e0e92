"""Names users write (issue 15): a gain may be called beta, gamma, E, I, S, N, Q, O or zeta,
although sympy defines them; a name of an expression-language function is refused."""

from __future__ import annotations

import json
import shutil

import pytest
import sympy

import smc_design
import smc_design.output.toml_writer
from smc_design.cli import main
from smc_design.core.errors import DesignError
from smc_design.core.names import json_locals

GREEK = {
    "name": "greek",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u/(E*I)"]},
    "parameters": {
        "beta": 2.0,
        "gamma": 3.0,
        "zeta": 0.7,
        "E": 1.5,
        "I": 0.4,
        "S": 1.0,
        "N": 2.0,
        "Q": 1.0,
        "O": 1.0,
    },
    "surfaces": [
        {"expr": "beta*e1 + e2 + zeta*S*N*Q*O*e1", "reaching": {"law": "constant", "k": "gamma"}}
    ],
    "smoothing": {"kind": "tanh", "epsilon": 10.0},
    "scenario": {"duration": 3.0, "dt": 0.001, "initial_state": [0.5, 0.0]},
}


def test_names_sympy_defines_are_ordinary_gains():
    law = smc_design.load_design(GREEK).derive()
    u = law.inputs["u"]
    assert {s.name for s in u.free_symbols} >= {"beta", "gamma", "zeta", "E", "I", "N"}
    assert not u.has(sympy.E, sympy.I)  # the symbols, not Euler's number or the imaginary unit
    result = smc_design.simulate(smc_design.load_design(GREEK))
    assert result.metrics["convergence_time"] is not None


def test_their_json_reads_back_with_the_designs_names(tmp_path, capsys):
    path = tmp_path / "greek.toml"
    path.write_text(smc_design.output.toml_writer.toml_document(GREEK))
    assert main(["derive", str(path), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    names = [*payload["states"], *payload["references"], *payload["parameters"]]
    u = sympy.sympify(payload["inputs"]["u"], locals=json_locals(names))
    law = smc_design.load_design(GREEK).derive()
    assert sympy.simplify(u - law.inputs["u"]) == 0


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_their_c_compiles_and_verifies():
    from codegen import verify

    law = smc_design.load_design(GREEK).derive()
    for real in ("double", "float"):
        verify(law, real).raise_if_failed(f"{real} C")


@pytest.mark.parametrize("name", ["sin", "sqrt", "min", "wrap", "sig", "integral"])
def test_a_function_name_is_refused_as_a_gain(name):
    document = {**GREEK, "parameters": {**GREEK["parameters"], name: 1.0}}
    with pytest.raises(DesignError, match=rf"^parameters.{name}: '{name}' is a function of"):
        smc_design.load_design(document)
