"""The layout's rules, checked on the source: no import cycles between modules (other than a
result's lazy ``.plot()`` into its figures module), and ``analysis`` and ``codegen`` reach
``smc_design`` only through its public faces (the package and its subpackages)."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("smc_design", "analysis", "codegen")
# a result type's .plot() imports its figures module when a figure is asked for
ALLOWED_LAZY = {
    ("smc_design.simulation.result", "smc_design.figures.trajectories"),
    ("smc_design.studies.robustness", "smc_design.figures.robustness"),
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {
        module_name(path): path for package in PACKAGES for path in (ROOT / package).rglob("*.py")
    }


def face_names(package: str) -> set[str]:
    """The names a package's ``__init__`` lists in ``__all__`` (empty for a module)."""
    path = ROOT.joinpath(*package.split("."), "__init__.py")
    if not path.is_file():
        return set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return {e.value for e in node.value.elts if isinstance(e, ast.Constant)}
    return set()


def _type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def imports(name: str, path: Path, known: set[str]) -> Iterator[tuple[str, bool]]:
    """(imported module, whether the import is inside a function) for every import of a
    module of ours that runs (``if TYPE_CHECKING:`` blocks do not)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def walk(node: ast.AST, lazy: bool) -> Iterator[tuple[str, bool]]:
        for child in ast.iter_child_nodes(node):
            if _type_checking(child):
                continue
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield from _ours(alias.name, known, inner)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parent = package.split(".")
                    parent = parent[: len(parent) - child.level + 1]
                    base = ".".join([*parent, base] if base else parent)
                exported = face_names(base)
                for alias in child.names:
                    full = f"{base}.{alias.name}"
                    # a face that re-exports a name of the same name as one of its modules
                    # (smc_design.models.unicycle) gives the name, not the module
                    module = full in known and alias.name not in exported
                    yield from _ours(full if module else base, known, inner)
            yield from walk(child, inner)

    yield from walk(tree, False)


def _ours(name: str, known: set[str], lazy: bool) -> Iterator[tuple[str, bool]]:
    while name and name not in known:
        name = name.rpartition(".")[0]
    if name:
        yield name, lazy


def import_graph() -> dict[str, set[str]]:
    found = modules()
    known = set(found)
    graph: dict[str, set[str]] = {}
    for name, path in found.items():
        edges = set()
        for target, lazy in imports(name, path, known):
            if target == name or (lazy and (name, target) in ALLOWED_LAZY):
                continue
            # a package's __init__ is reached through any import of its modules: the edge
            # that matters is to the module itself
            edges.add(target)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return out


def _without_package_faces(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph between modules: an edge into a package's ``__init__`` that only re-exports
    is replaced by edges into the modules it re-exports from."""
    faces = {name for name, path in modules().items() if path.name == "__init__.py"}
    resolved: dict[str, set[str]] = {}
    for name, targets in graph.items():
        if name in faces:
            continue
        edges = set()
        for target in targets:
            edges |= _expand(target, graph, faces, set())
        resolved[name] = edges - {name}
    return resolved


def _expand(target: str, graph: dict[str, set[str]], faces: set[str], seen: set[str]) -> set[str]:
    if target not in faces:
        return {target}
    if target in seen:
        return set()
    seen.add(target)
    out: set[str] = set()
    for inner in graph.get(target, ()):
        out |= _expand(inner, graph, faces, seen)
    return out


def test_no_module_imports_itself_through_others():
    found = cycles(_without_package_faces(import_graph()))
    assert found == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_cycle_check_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


@pytest.mark.parametrize("package", ["analysis", "codegen"])
def test_analysis_and_codegen_use_the_public_faces_of_smc_design(package):
    faces = {
        name
        for name, path in modules().items()
        if name.startswith("smc_design") and path.name == "__init__.py"
    }
    known = set(modules())
    private = sorted(
        f"{name} imports {target}"
        for name, path in modules().items()
        if name.split(".")[0] == package
        for target, _ in imports(name, path, known)
        if target.startswith("smc_design") and target not in faces
    )
    assert private == []


def test_subpackages_hold_two_to_eight_modules():
    sizes = {}
    for path in (ROOT / "smc_design").iterdir():
        if path.is_dir() and path.name != "designs" and (path / "__init__.py").exists():
            sizes[path.name] = len([p for p in path.glob("*.py") if p.name != "__init__.py"])
    assert sizes and all(2 <= n <= 8 for n in sizes.values()), sizes


def test_the_flat_layouts_module_paths_still_import_as_the_same_modules():
    import importlib
    import sys

    from smc_design._moved import MOVED_MODULES

    for old, new in MOVED_MODULES.items():
        sys.modules.pop(f"smc_design.{old}", None)  # imported before: ask the finder again
        with pytest.warns(DeprecationWarning, match=f"smc_design.{old} is now smc_design.{new}"):
            module = importlib.import_module(f"smc_design.{old}")
        assert module is importlib.import_module(f"smc_design.{new}")
        assert module.__spec__.name == f"smc_design.{new}"  # the module keeps its own
        assert not (ROOT / "smc_design" / f"{old}.py").exists()


def test_the_package_faces_are_what_the_old_paths_gave():
    import smc_design.models
    import smc_design.simulation

    assert smc_design.simulation.ClosedLoop is smc_design.ClosedLoop
    assert smc_design.models.unicycle is smc_design.unicycle
