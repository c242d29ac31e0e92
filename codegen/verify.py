"""Compile a generated package and prove it equal to the Python law.

- strict compile: ``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic -Wconversion -Wshadow``
  (plus ``-Wdouble-promotion`` for float);
- >= 10,000 random inputs through ctypes against ``ControlLaw.vectorized()``: double to 1e-12,
  float to 1e-4, relative to max(|u|, 1);
- the Python law is evaluated with the C's rule for undefined values (`codegen.strict`):
  where it is undefined (an intermediate value NaN or infinite, atan2 at (0, 0)), the C must
  refuse: a finite command with code 0 there is a failure, as is any mismatch that is NaN;
- bad inputs (NaN, Inf): a nonzero code and zeros; huge finite inputs (|x| up to 1e30): a
  finite command or a refusal with zeros, never a non-finite command with code 0; a stateful
  law's dt that is not finite and > 0: code 4; the largest finite dt: every advanced state
  finite, or a refusal with the state unchanged;
- the test-vector program once more under ``-fsanitize=address,undefined``;
- ``cppcheck`` on the output when installed, and its MISRA C:2012 addon (`codegen.misra`):
  the findings, each a documented deviation or not, are reported, never a failure.

Every tool runs with its time limit (`smc_design.core.tools.TIMEOUTS`).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import smc_design
from smc_design.core import CheckFailedError, DesignError, ToolchainError, run_tool, whole_number

from .misra import check_package, describe
from .package import (
    RETURN_CODES,
    TEST_VECTOR_DT,
    CPackage,
    _vectors,
    check_ranges,
    evaluate_rows,
    generate,
)
from .precision import PRECISIONS, REFERENCE, precision_of
from .rounding import rounding_bound
from .strict import strict_law_function
from .trajectory import RunPoints

__all__ = [
    "STRICT_FLAGS",
    "TOLERANCES",
    "Verification",
    "VerificationError",
    "check_recorded",
    "compile_test_vectors",
    "strict_flags",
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
TOLERANCES = {name: row.tolerance for name, row in PRECISIONS.items()}  # by --real
SAMPLES = 10_000
_SHOWN_FAILURES = 3  # in the one-line message of a failed verification (all in .details)


def _json_safe(value: Any) -> Any:
    """``value`` with every float that is not finite replaced by ``None`` (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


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
    """What `verify` checked and measured.

    ``max_rel_err`` is the largest |C - Python| / |Python| at the well-conditioned points
    (where the predicted rounding error, `codegen.rounding`, is within the tolerance);
    ``ill_conditioned`` points are judged against the predicted error instead, and
    ``bound_ratio`` is the largest measured error over the predicted one anywhere (below 1
    when the prediction held). ``outputs`` gives these figures per command and controller
    state, ``worst`` the input at which the error came closest to what was allowed.
    ``misra`` is the MISRA C:2012 report of the C (`codegen.misra.MisraReport.to_dict`).
    """

    name: str
    real: str
    backend: str
    samples: int = 0
    compared: int = 0
    near_singular: int = 0
    undefined: int = 0
    overflow: int = 0
    ill_conditioned: int = 0
    max_rel_err: float = float("nan")
    tolerance: float = float("nan")
    bound_ratio: float = float("nan")
    outputs: dict[str, dict[str, float]] = field(default_factory=dict)
    worst: dict[str, Any] = field(default_factory=dict)
    ranges: dict[str, list[float]] = field(default_factory=dict)
    bad_inputs_refused: bool = False
    sanitizers: str = "not run"
    cppcheck: str = "not run"
    notes: str = ""
    misra: dict[str, Any] = field(default_factory=dict)
    warnings: str = ""
    run: dict[str, Any] = field(default_factory=dict)
    passed: bool = False
    failures: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (a figure that could not be measured, as the relative error where no
        point is well-conditioned, is ``None``)."""
        return _json_safe(dict(self.__dict__))

    def summary(self) -> str:
        """One line: what was compared and how close it came.

        Examples
        --------
        >>> Verification("demo", "float", "native", compared=10, max_rel_err=2e-6,
        ...              tolerance=1e-4, bound_ratio=0.2, sanitizers="clean",
        ...              cppcheck="clean").summary()  # doctest: +NORMALIZE_WHITESPACE
        '10 random inputs compared: max relative error 2.00e-06 (tolerance 0.0001) where
        well-conditioned, measured/predicted rounding at most 0.2; sanitizers clean; cppcheck
        clean'
        """
        accuracy = (
            f"max relative error {self.max_rel_err:.2e} (tolerance {self.tolerance:g}) where"
            " well-conditioned"
            if math.isfinite(self.max_rel_err)
            else "no point well-conditioned"
        )
        parts = [
            f"{self.compared} random inputs compared: {accuracy}, measured/predicted rounding"
            f" at most {self.bound_ratio:.2g}"
        ]
        if self.ill_conditioned:
            worst_ill = max(
                (o.get("max_rel_err_ill", 0.0) for o in self.outputs.values()), default=0
            )
            parts.append(
                f"{self.ill_conditioned} ill-conditioned points (where the worst-case rounding"
                f" predicted exceeds the tolerance) held to {BOUND_SAFETY:g} x that prediction,"
                f" largest relative error there {worst_ill:.2e}"
            )
        skipped = [
            f"{count} {what}"
            for count, what in (
                (self.near_singular, "near singular"),
                (self.undefined, "where the law is undefined"),
                (self.overflow, f"beyond {self.real}'s range"),
            )
            if count
        ]
        if skipped:
            parts.append("refused as they must be: " + ", ".join(skipped))
        if self.run:
            parts.append(
                f"step by step along the simulated run: {self.run['compared']} of"
                f" {self.run['points']} updates, max relative error"
                f" {self.run['max_rel_err']:.2e}, measured/predicted rounding at most"
                f" {self.run['bound_ratio']:.2g}"
            )
        parts.append(f"sanitizers {self.sanitizers}")
        notes = f" (notes: {self.notes})" if self.notes else ""
        parts.append(f"cppcheck {self.cppcheck}{notes}")
        if self.misra:
            parts.append(describe(self.misra))
        return "; ".join(parts)

    def figures(self) -> dict[str, Any]:
        """The error figures the manifest records: what was compared where, the measured and
        predicted errors per output, and the worst point."""
        keys = (
            "samples",
            "compared",
            "ill_conditioned",
            "near_singular",
            "undefined",
            "overflow",
            "tolerance",
            "max_rel_err",
            "bound_ratio",
            "outputs",
            "worst",
            "ranges",
        )
        figures = {key: getattr(self, key) for key in keys}
        if self.run:
            figures["run"] = self.run
        return _json_safe(figures)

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


def strict_flags(real: str) -> list[str]:
    """`STRICT_FLAGS` and the warnings that keep a build in its precision."""
    return [*STRICT_FLAGS, *precision_of(real).warning_flags]


def _build_library(package: CPackage, folder: Path) -> ctypes.CDLL:
    for file_name, text in package.files.items():
        (folder / file_name).write_text(text, encoding="utf-8")
    library = folder / f"lib{package.name}.so"
    done = run_tool(
        [
            _compiler(),
            *strict_flags(package.real),
            "-fPIC",
            "-shared",
            "-o",
            str(library),
            str(folder / f"{package.name}.c"),
            "-lm",
        ]
    )
    if done.returncode != 0:
        raise ToolchainError("generated C does not compile cleanly", done.stderr)
    return ctypes.CDLL(str(library))


class _Compiled:
    """ctypes view of one compiled package."""

    def __init__(self, library: ctypes.CDLL, package: CPackage) -> None:
        precision = precision_of(package.real)
        self.real = precision.ctypes_type
        self.dtype = precision.numpy_dtype
        self.real_name = package.real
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


def _at(names: Sequence[str], row: np.ndarray) -> str:
    """An input point by name, for a one-line message."""
    return "(" + ", ".join(f"{n}={float(v):.6g}" for n, v in zip(names, row)) + ")"


@dataclass
class _Judged:
    """The compared points' measured and allowed errors, (points, outputs) each."""

    error: np.ndarray
    allowed: np.ndarray
    bound: np.ndarray
    wanted: np.ndarray
    rows: np.ndarray


def _compare(
    compiled: _Compiled,
    law: smc_design.ControlLaw,
    inputs: np.ndarray,
    result: Verification,
    seed: int,
    threshold: float,
    states: np.ndarray | None = None,
    dt: float = TEST_VECTOR_DT,
) -> None:
    """Compare the C with the Python law at ``inputs`` (rows x, r) and controller ``states``
    (random in [-1, 1] when ``None``), each advanced over ``dt``."""
    nx = compiled.n_x
    names = [*law.signal_names, *law.reference_names]
    if states is None:
        states = np.random.default_rng(seed + 1).uniform(-1, 1, (len(inputs), compiled.n_c))
    # a narrower build sees its own type's inputs: compare on those
    inputs = inputs.astype(compiled.dtype).astype(float)
    states = states.astype(compiled.dtype).astype(float)
    expected, expected_next = _python_reference(law, inputs, states, dt)
    wanted_all = np.hstack([expected, expected_next])
    bounds = _predicted_errors(law, compiled.real_name, inputs, states, dt)
    determinants = _determinants(law, inputs)
    tiny = float(np.finfo(compiled.dtype).tiny)
    kept: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for k, row in enumerate(inputs):
        code, u, after = compiled(row[:nx], row[nx:], states[k], dt)
        wanted = wanted_all[k]
        where = _at(names, row)
        if code == 2:  # the C found det G too small: it must be, in the design's units
            if abs(determinants[k]) > 2 * threshold:
                result.failures.append(
                    f"code 2 (singular) where |det G| = {abs(determinants[k]):.3g} is above the"
                    f" threshold {threshold:.3g}, at {where}"
                )
            else:
                result.near_singular += 1
            continue
        if not np.all(np.isfinite(wanted)):
            if code == 0:
                result.failures.append(
                    f"code 0 and the command {u.tolist()} where the law is undefined"
                    f" ({wanted.tolist()}) at {where}"
                )
            else:
                result.undefined += 1
            continue
        if code == 3 and _overflows(wanted, bounds[k], compiled.dtype):
            result.overflow += 1  # the command is beyond the C type's range: refusing is right
            continue
        if code != 0:
            result.failures.append(f"code {code} at a regular point {where}")
            continue
        if not np.all(np.isfinite(u)):
            result.failures.append(f"non-finite output with code 0 at {where}")
            continue
        got = np.concatenate([u, after])
        error = np.abs(got - wanted)
        if not np.all(np.isfinite(error)):  # max() would pass over a NaN
            result.failures.append(f"mismatch {got.tolist()} vs {wanted.tolist()} at {where}")
            continue
        allowed = np.maximum(
            np.maximum(result.tolerance * np.abs(wanted), BOUND_SAFETY * bounds[k]), tiny
        )
        kept.append((error, allowed, bounds[k], wanted, row))
    if kept:
        judged = _Judged(*(np.array(column) for column in zip(*kept)))
        _judge(judged, law, names, result)


BOUND_SAFETY = 4.0  # the measured error may reach this many times the predicted rounding
DISCRIMINATING = 1e-2  # a point tells a wrong C from rounding where it allows < 1 % of |u|


def _judge(
    judged: _Judged, law: smc_design.ControlLaw, names: Sequence[str], result: Verification
) -> None:
    """Fill the error figures of ``result`` and its failures from the compared points."""
    error, allowed, bound, wanted = judged.error, judged.allowed, judged.bound, judged.wanted
    magnitude = np.abs(wanted)
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = np.where(magnitude > 0, error / magnitude, np.where(error > 0, np.inf, 0.0))
        predicted = np.where(magnitude > 0, bound / magnitude, np.where(bound > 0, np.inf, 0.0))
        ratio = np.where(bound > 0, error / bound, np.where(error > 0, np.inf, 0.0))
    conditioned = predicted <= result.tolerance  # (points, outputs)
    well = np.all(conditioned, axis=1)
    result.compared = len(error)
    result.ill_conditioned = int((~well).sum())
    result.max_rel_err = float(relative[well].max()) if well.any() else float("nan")
    result.bound_ratio = float(ratio.max())
    labels = [*law.inputs, *(f"{n} (next)" for n in law.controller_states)]
    for j, label in enumerate(labels):
        column = conditioned[:, j]
        result.outputs[label] = {
            "max_abs_err": float(error[:, j].max()),
            "max_rel_err": float(relative[column, j].max()) if column.any() else float("nan"),
            "predicted_max_rel": float(predicted[column, j].max())
            if column.any()
            else float("nan"),
            "max_rel_err_ill": float(relative[~column, j].max()) if (~column).any() else 0.0,
            "max_predicted_abs": float(bound[:, j].max()),
            "ill_conditioned": int((~column).sum()),
        }
    closeness = error / allowed
    k, j = np.unravel_index(int(np.argmax(closeness)), closeness.shape)
    result.worst = {
        "output": labels[j],
        "error": float(error[k, j]),
        "allowed": float(allowed[k, j]),
        "value": float(wanted[k, j]),
        "point": {n: float(v) for n, v in zip(names, judged.rows[k])},
    }
    if closeness[k, j] > 1:
        result.failures.append(
            f"{labels[j]} differs by {error[k, j]:.3g} from the Python law's {wanted[k, j]:.6g}"
            f" (allowed {allowed[k, j]:.3g}: the tolerance {result.tolerance:g} relative, or"
            f" {BOUND_SAFETY:g} x the predicted rounding) at {_at(names, judged.rows[k])}"
        )
    # an exact zero with nothing allowed but the smallest number tells a wrong C too
    floor = float(np.finfo(precision_of(result.real).numpy_dtype).tiny)
    telling = np.all(allowed <= np.maximum(DISCRIMINATING * magnitude, floor), axis=1)
    if telling.mean() < 0.5:
        result.failures.append(
            f"the law is too ill-conditioned in {result.real} for the check to tell a wrong C"
            f" from rounding at {100 * (1 - telling.mean()):.0f} % of the points: narrow"
            " [codegen] ranges" + (", or use --real double" if result.real != "double" else "")
        )


RUN_GAP = 1e-9  # the Python law at the run's points against the simulation's own values


def _compare_run(
    compiled: _Compiled,
    law: smc_design.ControlLaw,
    run: RunPoints,
    result: Verification,
    threshold: float,
) -> None:
    """The C step by step along a simulated run: each update's (x_k, r_k, c_k, dt) in, the
    run's u_k and c_(k+1) out (within the tolerance or the rounding bound, as at random
    points); and the Python law at those points equal to what the simulation computed."""
    along = Verification(result.name, result.real, result.backend, tolerance=result.tolerance)
    _compare(compiled, law, run.inputs, along, 0, threshold, states=run.states, dt=run.dt)
    u, advanced = _python_reference(law, run.inputs, run.states, run.dt)
    simulated = np.hstack([run.commands, run.advanced])
    ours = np.hstack([u, advanced])
    scale = np.maximum(np.abs(simulated), 1.0)
    with np.errstate(invalid="ignore"):
        gap = float(np.max(np.abs(ours - simulated) / scale)) if ours.size else 0.0
    result.run = {
        "points": len(run.inputs),
        "dt": run.dt,
        "compared": along.compared,
        "max_rel_err": along.max_rel_err,
        "bound_ratio": along.bound_ratio,
        "python_vs_simulation": gap,
    }
    result.failures += [f"along the simulated run: {f}" for f in along.failures]
    if not gap <= RUN_GAP:
        result.failures.append(
            f"along the simulated run: the Python law differs from the simulation by {gap:.3g}"
            f" (relative; at most {RUN_GAP:g})"
        )
    if along.compared < 0.9 * len(run.inputs):
        result.failures.append(
            f"along the simulated run: only {along.compared} of {len(run.inputs)} updates compared"
        )


class _Replay:
    """A C that ran elsewhere (on a board in the loop), replayed: call k answers what the
    k-th recorded step did."""

    def __init__(self, real: str, n_x: int, answers: Sequence[tuple[int, np.ndarray, np.ndarray]]):
        self.dtype = precision_of(real).numpy_dtype
        self.real_name, self.n_x = real, n_x
        self.n_c = len(answers[0][2]) if answers else 0
        self._answers = iter(answers)

    def __call__(
        self, x: np.ndarray, r: np.ndarray, c: np.ndarray | None = None, dt: float = 0.0
    ) -> tuple[int, np.ndarray, np.ndarray]:
        return next(self._answers)


def check_recorded(
    law: smc_design.ControlLaw,
    real: str,
    inputs: np.ndarray,
    states: np.ndarray,
    answers: Sequence[tuple[int, np.ndarray, np.ndarray]],
    dt: float,
    threshold: float,
) -> Verification:
    """Judge what a C computed elsewhere, step by step, as `verify` judges the host's: each
    answer ``(code, u, c_next)`` against the Python law at its inputs (rows x, r, as the C
    received them) and states, within the tolerance or the rounding bound.

    Parameters
    ----------
    threshold
        The C's singular threshold on det G (the manifest's ``singular_threshold``).

    Examples
    --------
    >>> import numpy as np
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> x, r = np.array([[0.1, -0.2, 0.3]]), np.array([[2.0, 1.0, 0.0, 0.0]])
    >>> u = law.vectorized()(x, r)[0]
    >>> done = check_recorded(law, "double", np.hstack([x, r]), np.zeros((1, 0)),
    ...                       [(0, u, np.zeros(0))], 1e-3, 0.0)
    >>> done.compared, done.failures
    (1, [])
    """
    result = Verification(law.name, real, "native", tolerance=precision_of(real).tolerance)
    replay = _Replay(real, len(law.signal_names), answers)
    _compare(replay, law, inputs, result, 0, threshold, states=states, dt=dt)  # type: ignore[arg-type]
    result.samples = len(inputs)
    return result


def _overflows(wanted: np.ndarray, bound: np.ndarray, dtype: type) -> bool:
    """Whether a value at this point may lie beyond the C type's range (code 3 is right)."""
    largest = float(np.finfo(dtype).max)
    return bool(np.any(np.abs(wanted) + bound >= 1e-3 * largest) or not np.all(np.isfinite(bound)))


def _predicted_errors(
    law: smc_design.ControlLaw,
    real: str,
    inputs: np.ndarray,
    states: np.ndarray,
    dt: float = TEST_VECTOR_DT,
) -> np.ndarray:
    """The rounding bound (`codegen.rounding`) of each command and advanced state, per row;
    doubled, since the Python reference rounds too (in double)."""
    nx = len(law.signal_names)
    function = rounding_bound(law, real, dt).map(len(inputs))
    with np.errstate(all="ignore"):
        u_bound, c_bound = function(inputs[:, :nx].T, inputs[:, nx:].T, states.T)
        ours = np.hstack([np.asarray(u_bound).T, np.asarray(c_bound).T])
        if precision_of(real) is REFERENCE:
            total = 2 * ours
        else:
            reference = rounding_bound(law, REFERENCE.name, dt, parameters_rounded=False)
            du, dc = reference.map(len(inputs))(inputs[:, :nx].T, inputs[:, nx:].T, states.T)
            total = ours + np.hstack([np.asarray(du).T, np.asarray(dc).T])
    # a bound that is not a number gives no prediction there: nothing finer than "any" holds
    return np.where(np.isnan(total), np.inf, total)


def _python_reference(
    law: smc_design.ControlLaw, inputs: np.ndarray, states: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """u and the Euler-advanced controller state, from the CasADi form of the law with the
    C's rule for undefined values (`codegen.strict`: NaN where the law is undefined, the
    Python law itself everywhere else); dt is also a sampled law's period."""
    nx = len(law.signal_names)
    function = strict_law_function(law).map(len(inputs))
    p = np.tile(law.parameter_vector()[:, None], (1, len(inputs)))
    with np.errstate(all="ignore"):
        u, _, rates = function(
            inputs[:, :nx].T, inputs[:, nx:].T, p, states.T, np.full((1, len(inputs)), dt)
        )
        return np.asarray(u).T, states + dt * np.asarray(rates).T


def _determinants(law: smc_design.ControlLaw, inputs: np.ndarray) -> np.ndarray:
    """det G at every input row (ones for a law without surfaces)."""
    if law.determinant is None:
        return np.ones(len(inputs))
    with np.errstate(all="ignore"):
        return evaluate_rows(law, [law.determinant], inputs)[:, 0]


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
    if compiled.n_c and not _bad_steps_refused(compiled):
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


def _bad_steps_refused(compiled: _Compiled) -> bool:
    """A stateful law's bad state and dt: a NaN state is code 1, a dt that is not finite and
    > 0 code 4, with zeros and the state unchanged; the largest finite dt (the Euler step
    overflows where a rate is not 0) gives every command and advanced state finite, or a
    refusal with zeros and the state unchanged."""
    nx, nr, n = compiled.n_x, compiled.n_r, compiled.n_c
    largest = float(np.finfo(compiled.dtype).max)
    bad_dt = RETURN_CODES["ERR_BAD_DT"]
    cases = [(np.full(n, np.nan), 1e-3, RETURN_CODES["ERR_NONFINITE_INPUT"])]
    cases += [(np.zeros(n), dt, bad_dt) for dt in (np.inf, -np.inf, np.nan, 0.0, -0.0, -1e-3)]
    cases += [(np.full(n, 0.5), largest, None), (np.full(n, -0.5), largest, None)]
    for state, dt, wanted in cases:
        for x in (np.full(nx, 0.5), np.full(nx, -0.7)):
            code, u, after = compiled(x, np.full(nr, 0.5), state, dt)
            kept = np.array_equal(after, state, equal_nan=True)
            if wanted is not None and code != wanted:
                return False
            if code != 0 and (np.any(u != 0) or not kept):
                return False
            if code == 0 and not (np.all(np.isfinite(u)) and np.all(np.isfinite(after))):
                return False
    return True


def compile_test_vectors(
    package: CPackage, folder: Path, output: Path, extra: Sequence[str] = ()
) -> subprocess.CompletedProcess[str]:
    """Build the package's test-vector program (written in ``folder``) with the strict flags."""
    return run_tool(
        [
            _compiler(),
            *strict_flags(package.real),
            *extra,
            "-o",
            str(output),
            str(folder / f"{package.name}.c"),
            str(folder / f"{package.name}_test_vectors.c"),
            "-lm",
        ]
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
    run = run_tool([str(program)], tool="program")
    if run.returncode != 0 or "runtime error" in run.stderr or "AddressSanitizer" in run.stderr:
        return f"failed: {run.stderr.strip()[:300]}"
    return "clean (address, undefined)"


CPPCHECK_FAILING = ("error", "warning", "portability")  # style, performance: notes only


def _cppcheck(package: CPackage, folder: Path) -> tuple[str, str]:
    """(outcome, notes): "clean", "findings: ..." for an error, warning or portability
    finding, or "not installed"; style and performance remarks on correct code go to the
    notes."""
    tool = shutil.which("cppcheck")
    if tool is None:
        return "not installed", ""
    done = run_tool(
        [
            tool,
            "--std=c99",
            "--enable=warning,style,performance,portability",
            "--quiet",
            "--inline-suppr",
            "--suppress=missingIncludeSystem",
            "--template={severity}|{file}:{line}: {id}: {message}",
            str(folder / f"{package.name}.c"),
            str(folder / f"{package.name}.h"),
        ]
    )
    failing, notes = [], []
    for line in done.stderr.splitlines():
        severity, _, text = line.partition("|")
        if not text:
            continue
        text = text.replace(str(folder) + "/", "")
        (failing if severity in CPPCHECK_FAILING else notes).append(f"{severity}: {text}")
    if done.returncode != 0 and not failing and not notes:
        failing.append(done.stderr.strip()[:400] or f"exit code {done.returncode}")
    outcome = "clean" if not failing else "findings: " + "; ".join(failing)[:400]
    return outcome, "; ".join(notes)[:400]


def _check_arguments(
    law: smc_design.ControlLaw,
    real: str,
    backend: str,
    samples: int,
    seed: int,
    package: CPackage | None,
) -> None:
    """Refuse by name what `verify` cannot check as asked: a package of another law,
    precision or backend (a float package checked as double passed with every point
    'ill-conditioned'), a number of samples or a seed that is not a whole number >= 1
    (>= 0)."""
    precision_of(real)
    whole_number(samples, "samples", 1)
    whole_number(seed, "seed", 0)
    if package is None:
        return
    if not isinstance(package, CPackage):
        raise DesignError("package", f"expected a CPackage, got {type(package).__name__}")
    for name, asked, made in (
        ("name", law.name, package.name),
        ("real", real, package.real),
        ("backend", backend, package.backend),
    ):
        if asked != made:
            raise DesignError(
                "package",
                f"was generated with {name} {made!r}, not the {asked!r} it is checked as:"
                " pass the law, real and backend it was generated from",
            )


def verify(
    law: smc_design.ControlLaw,
    real: str = "double",
    backend: str = "native",
    samples: int = SAMPLES,
    seed: int = 1,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    package: CPackage | None = None,
    run: RunPoints | None = None,
) -> Verification:
    """Generate, compile and compare the C controller of ``law`` with the Python law.

    Parameters
    ----------
    law
        The law to generate and verify.
    real, backend
        As for `codegen.generate`.
    samples
        Random inputs compared.
    seed
        Seed of the random inputs.
    ranges
        Where the inputs are drawn: name -> (low, high) for states, references, reference
        rates and ``t``; by default the law's `operating_ranges` (the design's ``[codegen]
        ranges``), the defaults of `codegen.package` for names not given.
    package
        The package already generated from ``law`` with ``real`` and ``backend`` (the one to
        be shipped), so that it is not generated twice; generated here when ``None``.
    run
        The controller's updates along a simulated run of the design
        (`codegen.trajectory.run_points`): the C is also given each (x_k, r_k, c_k, dt) and
        must return the u_k and c_(k+1) of the run (`Verification.run`).

    Returns
    -------
    Verification
        The figures and failures; `Verification.raise_if_failed` raises `VerificationError`.

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> report = verify(law, "double", samples=200)
    >>> report.passed, report.max_rel_err < 1e-12
    (True, True)
    """
    _check_arguments(law, real, backend, samples, seed, package)
    if ranges is not None:
        law = dataclasses.replace(law, operating_ranges=check_ranges(law, ranges))
    if package is None or ranges is not None:  # new ranges change the threshold it holds
        package = generate(law, real, backend)
    result = Verification(
        package.name, real, backend, samples=int(samples), tolerance=precision_of(real).tolerance
    )
    result.ranges = {n: [float(lo), float(hi)] for n, (lo, hi) in law.operating_ranges.items()}
    threshold = package.singular_threshold  # as the C has it
    with tempfile.TemporaryDirectory(prefix="smc_design_verify_") as name:
        folder = Path(name)
        compiled = _Compiled(_build_library(package, folder), package)
        _compare(compiled, law, _vectors(law, samples, seed), result, seed, threshold)
        if run is not None:
            _compare_run(compiled, law, run, result, threshold)
        result.bad_inputs_refused = _bad_inputs_refused(compiled)
        result.sanitizers = _run_sanitized(package, folder)
        result.cppcheck, result.notes = _cppcheck(package, folder)
        result.misra = check_package(package).to_dict()
    if not result.max_rel_err <= result.tolerance and result.compared > result.ill_conditioned:
        result.failures.append(
            f"max relative error {result.max_rel_err:.3g} > {result.tolerance:g} where the"
            " law is well-conditioned"
        )
    counted = samples - result.undefined - result.overflow
    if result.compared < max(0.8 * counted, 0.25 * samples):
        result.failures.append(
            f"only {result.compared} of {samples} points compared ({result.near_singular} near"
            f" singular, {result.undefined} undefined, {result.overflow} beyond {real}'s range)"
        )
    if not result.bad_inputs_refused:
        result.failures.append("a NaN, Inf or overflowing input was not refused with zeros")
    for what, outcome in (("sanitizers", result.sanitizers), ("cppcheck", result.cppcheck)):
        if outcome.startswith(("failed", "findings")):
            result.failures.append(f"{what}: {outcome}")
    result.passed = not result.failures
    return result
