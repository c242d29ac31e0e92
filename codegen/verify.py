"""Compile a generated package and prove it equal to the Python law.

- strict compile: ``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic -Wconversion -Wshadow``
  (plus ``-Wdouble-promotion`` for float);
- >= 10,000 random inputs through ctypes against ``ControlLaw.vectorized()``: double to 1e-12,
  float to 1e-4, relative to max(|u|, 1);
- where the Python law is undefined (NaN, or infinite), the C must refuse: a finite command
  with code 0 there is a failure, as is any mismatch that is NaN;
- bad inputs (NaN, Inf): a nonzero code and zeros; huge finite inputs (|x| up to 1e30): a
  finite command or a refusal with zeros, never a non-finite command with code 0;
- the test-vector program once more under ``-fsanitize=address,undefined``;
- ``cppcheck`` on the output when installed.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import smc_design
from smc_design.errors import CheckFailedError, ToolchainError

from .package import TEST_VECTOR_DT, CPackage, _vectors, generate

__all__ = [
    "STRICT_FLAGS",
    "TOLERANCES",
    "Verification",
    "VerificationError",
    "compile_test_vectors",
    "verify",
]

STRICT_FLAGS = [
    "-std=c99",
    "-O2",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-Wconversion",
    "-Wshadow",
]
TOLERANCES = {"double": 1e-12, "float": 1e-4}
SAMPLES = 10_000
NEAR_SINGULAR = 0.05  # |det G| below this: compared for code and finiteness only
_SHOWN_FAILURES = 3  # in the one-line message of a failed verification (all in .details)


class VerificationError(CheckFailedError):
    """Generated C that compiled but is not equal to the Python law (or mishandles bad inputs).

    Raised by `Verification.raise_if_failed`; the tools worked, the C must not be shipped.
    The message is one line; `details` lists every failure, one a line.

    Parameters
    ----------
    message
        One line: what failed.
    verification
        The `Verification` that failed.

    Examples
    --------
    >>> report = Verification("demo", "double", "native", failures=["code 1 at a regular point"])
    >>> str(VerificationError("generated C failed verification", report))
    'generated C failed verification'
    """

    def __init__(self, message: str, verification: Verification) -> None:
        super().__init__(message)
        self.verification = verification
        self.details = "\n".join(verification.failures)


@dataclass
class Verification:
    """What `verify` checked and measured."""

    name: str
    real: str
    backend: str
    samples: int = 0
    compared: int = 0
    near_singular: int = 0
    undefined: int = 0
    max_rel_err: float = float("nan")
    tolerance: float = float("nan")
    bad_inputs_refused: bool = False
    sanitizers: str = "not run"
    cppcheck: str = "not run"
    warnings: str = ""
    passed: bool = False
    failures: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return dict(self.__dict__)

    def raise_if_failed(self, what: str = "generated C") -> None:
        """Raise `VerificationError` unless the verification passed.

        Parameters
        ----------
        what
            What was verified, the start of the message.

        Examples
        --------
        >>> Verification("demo", "double", "native", passed=True).raise_if_failed()
        >>> report = Verification("demo", "float", "native", failures=["cppcheck: findings: x"])
        >>> report.raise_if_failed("float C")
        Traceback (most recent call last):
        ...
        codegen.verify.VerificationError: float C failed verification: cppcheck: findings: x
        """
        if self.passed:
            return
        shown = [" ".join(failure.split()) for failure in self.failures[:_SHOWN_FAILURES]]
        more = len(self.failures) - len(shown)
        summary = "; ".join(shown) or "no failure recorded"
        if more > 0:
            summary += f"; and {more} more"
        raise VerificationError(f"{what} failed verification: {summary}", self)


def _compiler() -> str:
    compiler = shutil.which("gcc")
    if compiler is None:
        raise ToolchainError("gcc is needed to verify generated C (install gcc)")
    return compiler


def _flags(real: str) -> list[str]:
    return STRICT_FLAGS + (["-Wdouble-promotion"] if real == "float" else [])


def _build_library(package: CPackage, folder: Path) -> ctypes.CDLL:
    for file_name, text in package.files.items():
        (folder / file_name).write_text(text, encoding="utf-8")
    library = folder / f"lib{package.name}.so"
    done = subprocess.run(
        [
            _compiler(),
            *_flags(package.real),
            "-fPIC",
            "-shared",
            "-o",
            str(library),
            str(folder / f"{package.name}.c"),
            "-lm",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise ToolchainError("generated C does not compile cleanly", done.stderr)
    return ctypes.CDLL(str(library))


class _Compiled:
    """ctypes view of one compiled package."""

    def __init__(self, library: ctypes.CDLL, package: CPackage) -> None:
        self.real = ctypes.c_double if package.real == "double" else ctypes.c_float
        self.dtype = np.float64 if package.real == "double" else np.float32
        manifest = package.manifest
        self.n_x, self.n_r = len(manifest["states"]), len(manifest["references"])
        self.n_u, self.n_p = len(manifest["inputs"]), max(len(manifest["parameters"]), 1)
        self.n_c = len(manifest["controller_states"])
        self.params = (self.real * self.n_p)()
        getattr(library, f"{package.name}_default_params")(self.params)
        self.step = getattr(library, f"{package.name}_step")
        self.step.restype = ctypes.c_int

    def __call__(
        self, x: np.ndarray, r: np.ndarray, c: np.ndarray | None = None, dt: float = 1e-3
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """(code, u, the state after the call) for one input."""
        xs = np.ascontiguousarray(x, dtype=self.dtype)
        rs = np.ascontiguousarray(r, dtype=self.dtype)
        u = np.zeros(self.n_u, dtype=self.dtype)
        pointer = ctypes.POINTER(self.real)
        if not self.n_c:
            code = self.step(
                self.params,
                xs.ctypes.data_as(pointer),
                rs.ctypes.data_as(pointer),
                u.ctypes.data_as(pointer),
            )
            return int(code), u.astype(float), np.zeros(0)
        state = np.ascontiguousarray(np.zeros(self.n_c) if c is None else c, dtype=self.dtype)
        code = self.step(
            self.params,
            state.ctypes.data_as(pointer),
            xs.ctypes.data_as(pointer),
            rs.ctypes.data_as(pointer),
            self.real(dt),
            u.ctypes.data_as(pointer),
        )
        return int(code), u.astype(float), state.astype(float)


def _compare(
    compiled: _Compiled,
    law: smc_design.ControlLaw,
    inputs: np.ndarray,
    result: Verification,
    seed: int,
) -> None:
    nx = compiled.n_x
    states = np.random.default_rng(seed + 1).uniform(-1, 1, (len(inputs), compiled.n_c))
    if compiled.dtype == np.float32:  # the float build sees float inputs: compare on those
        inputs = inputs.astype(np.float32).astype(float)
        states = states.astype(np.float32).astype(float)
    expected, expected_next = _python_reference(law, inputs, states, TEST_VECTOR_DT)
    conditioning = _determinants(law, inputs)
    worst = 0.0
    compared = 0
    for k, (row, det) in enumerate(zip(inputs, conditioning)):
        code, u, after = compiled(row[:nx], row[nx:], states[k], TEST_VECTOR_DT)
        wanted = np.concatenate([expected[k], expected_next[k]])
        if code == 2:  # singular point: the C refuses, the Python law is unbounded there
            continue
        if not np.all(np.isfinite(wanted)):
            if code == 0:
                result.failures.append(
                    f"code 0 and the command {u.tolist()} where the law is undefined"
                    f" ({wanted.tolist()}) at {row.tolist()}"
                )
            else:
                result.undefined += 1
            continue
        if code != 0:
            result.failures.append(f"code {code} at a regular point {row.tolist()}")
            continue
        if not np.all(np.isfinite(u)):
            result.failures.append(f"non-finite output with code 0 at {row.tolist()}")
            continue
        if abs(det) < NEAR_SINGULAR:  # 1/det G amplifies rounding: checked above, not compared
            result.near_singular += 1
            continue
        compared += 1
        got = np.concatenate([u, after])
        error = float(np.max(np.abs(got - wanted) / np.maximum(np.abs(wanted), 1.0)))
        if not np.isfinite(error):  # max() would pass over a NaN
            result.failures.append(
                f"mismatch {got.tolist()} vs {wanted.tolist()} at {row.tolist()}"
            )
            continue
        worst = max(worst, error)
    result.compared, result.max_rel_err = compared, worst


def _python_reference(
    law: smc_design.ControlLaw, inputs: np.ndarray, states: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """u and the Euler-advanced controller state, from the CasADi form of the law."""
    nx = len(law.state_names)
    if not law.controller_states and not law.sampled:
        return law.vectorized()(inputs[:, :nx], inputs[:, nx:]), np.zeros((len(inputs), 0))
    function = law.to_casadi().map(len(inputs))
    p = np.tile(law.parameter_vector()[:, None], (1, len(inputs)))
    arguments = [inputs[:, :nx].T, inputs[:, nx:].T, p, states.T]
    if law.sampled:  # the C step's dt is the law's sample period
        arguments.append(np.full((1, len(inputs)), dt))
    u, _, rates = function(*arguments)
    return np.asarray(u).T, states + dt * np.asarray(rates).T


def _determinants(law: smc_design.ControlLaw, inputs: np.ndarray) -> np.ndarray:
    """det G at every input row (ones for a law without surfaces)."""
    if law.determinant is None:
        return np.ones(len(inputs))
    import casadi

    from smc_design.backends import sympy_to_casadi

    nx = len(law.state_names)
    x = casadi.SX.sym("x", nx)
    r = casadi.SX.sym("r", inputs.shape[1] - nx)
    mapping = law.casadi_symbols(x, r, law.parameter_vector())
    det = casadi.Function("det", [x, r], [sympy_to_casadi(law.determinant, mapping)])
    return np.asarray(det.map(len(inputs))(inputs[:, :nx].T, inputs[:, nx:].T)).ravel()


def _bad_inputs_refused(compiled: _Compiled) -> bool:
    nx, nr = compiled.n_x, compiled.n_r
    cases = []
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(nx + nr):
            row = np.full(nx + nr, 0.5)
            row[i] = bad
            cases.append(row)
    for big in (1e10, 1e20, 1e30, -1e30):
        cases.append(np.concatenate([np.full(nx, big), np.full(nr, 1.0)]))
    refused = True
    bad_states = []
    if compiled.n_c:
        bad_states = [(np.full(compiled.n_c, np.nan), 1e-3), (np.zeros(compiled.n_c), np.inf)]
    for state, dt in bad_states:
        code, u, _ = compiled(np.full(nx, 0.5), np.full(nr, 0.5), state, dt)
        if code == 0 or np.any(u != 0):
            refused = False
    for row in cases:
        code, u, _ = compiled(row[:nx], row[nx:])
        finite = bool(np.all(np.isfinite(u)))
        if code == 0 and not finite:
            refused = False  # a NaN passed as success
        if code != 0 and np.any(u != 0):
            refused = False
        if not np.all(np.isfinite(row)) and code == 0:
            refused = False
    return refused


def compile_test_vectors(
    package: CPackage, folder: Path, output: Path, extra: Sequence[str] = ()
) -> subprocess.CompletedProcess[str]:
    """Build the package's test-vector program (written in ``folder``) with the strict flags."""
    return subprocess.run(
        [
            _compiler(),
            *_flags(package.real),
            *extra,
            "-o",
            str(output),
            str(folder / f"{package.name}.c"),
            str(folder / f"{package.name}_test_vectors.c"),
            "-lm",
        ],
        capture_output=True,
        text=True,
        check=False,
    )


def _run_sanitized(package: CPackage, folder: Path) -> str:
    program = folder / "test_vectors_sanitized"
    done = compile_test_vectors(
        package,
        folder,
        program,
        ["-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"],
    )
    if done.returncode != 0:
        return f"failed to build with sanitizers: {done.stderr.strip()[:300]}"
    run = subprocess.run([str(program)], capture_output=True, text=True, check=False)
    if run.returncode != 0 or "runtime error" in run.stderr or "AddressSanitizer" in run.stderr:
        return f"failed: {run.stderr.strip()[:300]}"
    return "clean (address, undefined)"


def _cppcheck(package: CPackage, folder: Path) -> str:
    tool = shutil.which("cppcheck")
    if tool is None:
        return "not installed"
    done = subprocess.run(
        [
            tool,
            "--std=c99",
            "--enable=warning,style,performance,portability",
            "--error-exitcode=1",
            "--quiet",
            "--inline-suppr",
            "--suppress=missingIncludeSystem",
            str(folder / f"{package.name}.c"),
            str(folder / f"{package.name}.h"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    return "clean" if done.returncode == 0 else f"findings: {done.stderr.strip()[:400]}"


def verify(
    law: smc_design.ControlLaw,
    real: str = "double",
    backend: str = "native",
    samples: int = SAMPLES,
    seed: int = 1,
) -> Verification:
    """Generate, compile and compare the C controller of ``law`` with the Python law.

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> report = verify(law, "double", samples=200)
    >>> report.passed, report.max_rel_err < 1e-12
    (True, True)
    """
    package = generate(law, real, backend)
    result = Verification(package.name, real, backend, samples=samples, tolerance=TOLERANCES[real])
    with tempfile.TemporaryDirectory(prefix="smc_design_verify_") as name:
        folder = Path(name)
        compiled = _Compiled(_build_library(package, folder), package)
        _compare(compiled, law, _vectors(law, samples, seed), result, seed)
        result.bad_inputs_refused = _bad_inputs_refused(compiled)
        result.sanitizers = _run_sanitized(package, folder)
        result.cppcheck = _cppcheck(package, folder)
    if not result.max_rel_err <= result.tolerance:
        result.failures.append(
            f"max relative error {result.max_rel_err:.3g} > {result.tolerance:g}"
        )
    if result.compared < max(0.8 * (samples - result.undefined), 0.25 * samples):
        result.failures.append(f"only {result.compared} of {samples} points compared")
    if not result.bad_inputs_refused:
        result.failures.append("a NaN, Inf or overflowing input was not refused with zeros")
    for what, outcome in (("sanitizers", result.sanitizers), ("cppcheck", result.cppcheck)):
        if outcome.startswith(("failed", "findings")):
            result.failures.append(f"{what}: {outcome}")
    result.passed = not result.failures
    return result
