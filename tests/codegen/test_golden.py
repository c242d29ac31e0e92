"""Golden files of the generated C: the header and source of every built-in design, native
backend, double and float, as the printer emits them today. Any change of the emitted C shows
in review as a change of a file under ``tests/codegen/golden/``.

Refresh them after an intended change with ``pytest tests/codegen/test_golden.py
--update-golden`` and review the diff.
"""

from __future__ import annotations

import difflib
from pathlib import Path

import pytest

import smc_design
from codegen import generate

pytestmark = pytest.mark.slow

GOLDEN = Path(__file__).parent / "golden"
PRECISIONS = ("double", "float")


def golden_files(law: smc_design.ControlLaw, real: str) -> dict[str, str]:
    """The files of a package that are compared: what the printer and the templates emit."""
    package = generate(law, real)
    return {
        f: text
        for f, text in package.files.items()
        if f.endswith((".h", ".c")) and "test_vectors" not in f
    }


def compare_or_update(folder: Path, files: dict[str, str], update: bool) -> list[str]:
    """The differences between ``files`` and the golden ``folder`` (none after an update)."""
    if update:
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.iterdir():
            if stale.name not in files:
                stale.unlink()
        for name, text in files.items():
            (folder / name).write_text(text, encoding="utf-8")
        return []
    problems = []
    stored = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    for name in sorted(stored - set(files)):
        problems.append(f"{folder.name}/{name}: golden file no longer generated")
    for name, text in sorted(files.items()):
        path = folder / name
        if not path.is_file():
            problems.append(f"{path}: no golden file (run with --update-golden)")
            continue
        golden = path.read_text(encoding="utf-8")
        if golden != text:
            diff = difflib.unified_diff(
                golden.splitlines(), text.splitlines(), "golden", "generated", lineterm="", n=1
            )
            problems.append(f"{path}:\n" + "\n".join(list(diff)[:40]))
    return problems


@pytest.mark.parametrize("real", PRECISIONS)
@pytest.mark.parametrize("name", smc_design.BUILTIN_DESIGNS)
def test_generated_c_matches_its_golden_files(name, real, request, paper_laws):
    update = request.config.getoption("--update-golden")
    files = golden_files(paper_laws[name], real)  # each built-in derived once per session
    problems = compare_or_update(GOLDEN / f"{name}_{real}", files, update)
    assert not problems, "the emitted C changed (refresh with --update-golden):\n" + "\n".join(
        problems
    )


def test_a_changed_token_is_a_difference(tmp_path):
    files = {"law.c": "double u = pow(s, 0.5);\n"}
    assert compare_or_update(tmp_path / "law", files, update=True) == []
    assert compare_or_update(tmp_path / "law", files, update=False) == []
    changed = {"law.c": "double u = sqrt(s);\n"}
    problems = compare_or_update(tmp_path / "law", changed, update=False)
    assert len(problems) == 1 and "-double u = pow(s, 0.5);" in problems[0]
    assert "+double u = sqrt(s);" in problems[0]
    assert compare_or_update(tmp_path / "law", {}, update=False) == [
        "law/law.c: golden file no longer generated"
    ]
