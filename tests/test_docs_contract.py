"""The documented contract against the code, in the style of python-control's kwargs_test.py.

``docs/schema.md`` must list every key the design loader accepts, table by table, and no key
it refuses; ``docs/cli.md`` must list every subcommand and flag of the argument parser, and
no flag it lacks. Both sides are read mechanically:

- the docs by parsing their markdown tables (the rules are in `documented_schema` and
  `documented_cli`);
- the loader by behaviour, through the public `smc_design.load_design` only: a minimal
  valid design with one unknown key added to a table is refused with
  ``<table>.<key>: unknown key (allowed: a, b, ...)``, and that list is the table's keys (an
  unknown value is refused with ``(one of: ...)``, the list of its values);
- the parser by walking the argparse parser that ``smc-design`` itself builds.

`schema_mismatches` and `cli_mismatches` return every difference as a line of text; the
contract tests assert that there are none, and the ``*_detects_*`` tests run the same
functions on doctored copies of the docs (and on a changed parser) to show that a missing or
an extra key, flag or command is reported: the contract cannot pass silently.
"""

from __future__ import annotations

import argparse
import copy
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

import smc_design
import smc_design.cli
import smc_design.estimation

# The one internal name this file uses: the parser builder of the command line (the package's
# module layout may change; only this line would follow it). argparse's own `_actions`,
# `_SubParsersAction` and `_HelpAction` are read below, as python-control's kwargs_test does.
build_parser = smc_design.cli._build_parser

DOCS = Path(__file__).resolve().parents[1] / "docs"
SCHEMA_MD = DOCS / "schema.md"
CLI_MD = DOCS / "cli.md"

# ---------------------------------------------------------------------------------------------
# Markdown: sections, tables, code blocks
# ---------------------------------------------------------------------------------------------

_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_SEPARATOR = re.compile(r"^\|(\s*:?-+:?\s*\|)+\s*$")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")
_CODE_SPAN = re.compile(r"`([^`]+)`")
_FLAG = re.compile(r"(?<![\w-])--[A-Za-z][\w-]*")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass
class Table:
    header: tuple[str, ...]
    rows: list[tuple[str, ...]]

    def column(self, name: str) -> int | None:
        names = [h.strip().lower() for h in self.header]
        return names.index(name) if name in names else None


@dataclass
class Section:
    """The text under one heading, down to the next heading of any level."""

    path: tuple[str, ...]  # the heading titles from level 2 down; () before the first one
    lines: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    code_blocks: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return " > ".join(self.path)


def sections(text: str) -> list[Section]:
    """The document cut at its headings (not at ``#`` lines inside fenced code)."""
    out = [Section(())]
    fence: list[str] | None = None
    table: list[str] = []

    def close_table() -> None:
        if len(table) >= 2 and _SEPARATOR.match(table[1]):
            cells = [_cells(line) for line in table]
            out[-1].tables.append(Table(tuple(cells[0]), [tuple(c) for c in cells[2:]]))
        table.clear()

    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            close_table()
            if fence is None:
                fence = []
            else:
                out[-1].code_blocks.append("\n".join(fence))
                fence = None
            out[-1].lines.append(line)
            continue
        if fence is not None:
            fence.append(line)
            out[-1].lines.append(line)
            continue
        heading = _HEADING.match(line)
        if heading:
            close_table()
            level, title = len(heading.group(1)), heading.group(2)
            parent = out[-1].path
            path = () if level == 1 else (*parent[: level - 2], title)
            out.append(Section(path))
            continue
        if line.startswith("|"):
            table.append(line.strip())
        else:
            close_table()
        out[-1].lines.append(line)
    close_table()
    return out


def _cells(line: str) -> list[str]:
    return [c.strip() for c in _CELL_SPLIT.split(line.strip())[1:-1]]


def _spans(cell: str) -> list[str]:
    return _CODE_SPAN.findall(cell)


def _key_name(span: str, where: str) -> str:
    """A documented key: ``name``, or ``[table]`` / ``[[array]]`` for a table of the file."""
    name = span.strip().strip("[]").strip()
    if not _NAME.fullmatch(name):
        raise ValueError(f"{where}: cannot read a key from `{span}`")
    return name


# ---------------------------------------------------------------------------------------------
# docs/schema.md: the documented keys
# ---------------------------------------------------------------------------------------------

BUILTIN_HEADING = re.compile(r'^Built-in: `builtin = "([^"]+)"`$')
CONSTANTS = "constants"
"""Label suffix of a built-in model's table of constants (its design parameters)."""

# Tables that list names but are not headed `key` (label of the section, first header cell)
NAME_TABLES = {
    ("smoothing", "kind"): "smoothing > kind =",
    ("Built-in designs", "name"): "Built-in designs",
}
DISTRIBUTIONS = ("uncertainty", "written")
"""The table of `[uncertainty]` distributions: the keys of `{ uniform = [low, high] }`, ..."""


def documented_schema(text: str) -> dict[str, frozenset[str]]:
    """Label -> the names docs/schema.md documents there.

    The rule, per section (a heading; a section's label is its heading path from level 2
    down, joined by `` > ``):

    - A *key table* is a table whose header's first cell is ``key``. Each of its rows
      documents the keys written in backticks in its first cell (several when a row covers
      several keys, ``rtol``, ``atol``; ``[model]`` and ``[[surfaces]]`` are the keys
      ``model`` and ``surfaces``). The keys of a section are those of all its key tables.
      Every other table (``message | cause`` refusals, ``kind | sm(s)``, ...) is not one:
      its first column holds messages or values.
    - A table whose header's first cell is a key in backticks (```law``) lists that key's
      values, one per row (label ``<section> > law =``); its ``keys`` column, when it has
      one, lists in backticks the other keys that value takes (label
      ``<section> > law = <value>``, with the key itself).
    - A ``### Built-in: `builtin = "<name>"``` heading documents a built-in model (label
      ``model > builtin =``), and a table headed ``name`` in that section its constants.
    - `NAME_TABLES` and `DISTRIBUTIONS` name the few other tables of names.
    """
    documented: dict[str, set[str]] = {}
    for section in sections(text):
        label = section.label
        builtin = BUILTIN_HEADING.match(section.path[-1]) if section.path else None
        if builtin:
            documented.setdefault(" > ".join((*section.path[:-1], "builtin =")), set()).add(
                builtin.group(1)
            )
        for table in section.tables:
            first = table.header[0].strip()
            where = f"docs/schema.md {label or '(preamble)'}"
            if first.lower() == "key":
                keys = documented.setdefault(label, set())
                for row in table.rows:
                    spans = _spans(row[0])
                    if not spans:
                        raise ValueError(f"{where}: a key-table row without a key: {row[0]!r}")
                    keys.update(_key_name(s, where) for s in spans)
            elif re.fullmatch(r"`[^`]+`", first):
                key = _key_name(first.strip("`"), where)
                values = documented.setdefault(f"{label} > {key} =", set())
                keys_column = table.column("keys")
                for row in table.rows:
                    value = _key_name(_spans(row[0])[0], where)
                    values.add(value)
                    if keys_column is not None:
                        documented[f"{label} > {key} = {value}"] = {
                            key,
                            *(_key_name(s, where) for s in _spans(row[keys_column])),
                        }
            elif builtin and first.lower() == "name":
                names = documented.setdefault(f"{label} > {CONSTANTS}", set())
                for row in table.rows:
                    names.update(_key_name(s, where) for s in _spans(row[0]))
            elif (label, first.lower()) in NAME_TABLES:
                names = documented.setdefault(NAME_TABLES[label, first.lower()], set())
                for row in table.rows:
                    names.update(_key_name(s, where) for s in _spans(row[0]))
            elif (label, first.lower()) == DISTRIBUTIONS:
                names = documented.setdefault(f"{label} > distribution", set())
                for row in table.rows:
                    for span in _spans(row[0]):
                        names.update(re.findall(r"(\w+)\s*=", span))
    return {label: frozenset(names) for label, names in documented.items()}


# ---------------------------------------------------------------------------------------------
# The loader: the accepted keys, by behaviour
# ---------------------------------------------------------------------------------------------

PROBE = "zz_not_a_documented_key"
_ALLOWED = re.compile(r"unknown key \(allowed: (.*)\)$")
_ONE_OF = re.compile(r"\((?:one of|built-ins): (.*)\)$")

UNICYCLE: dict[str, Any] = {
    "name": "contract",
    "model": {"builtin": "unicycle"},
    "law": {"v": "v_r", "omega": "omega_r"},
}
CUSTOM: dict[str, Any] = {
    "name": "contract",
    "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["u"]},
    "law": {"u": "-e"},
}
SCENARIO: dict[str, Any] = {"references": {"v_r": "1", "omega_r": "0.5"}}


def _merged(base: Mapping[str, Any], **tables: Any) -> dict[str, Any]:
    document = copy.deepcopy(dict(base))
    document.update(copy.deepcopy(tables))
    return document


def _refusal(document: Mapping[str, Any]) -> smc_design.DesignError:
    try:
        smc_design.load_design(document)
    except smc_design.DesignError as exc:
        return exc
    raise AssertionError(f"the design loaded, a refusal was expected: {document}")


def accepted(document: Mapping[str, Any], where: str) -> frozenset[str]:
    """The keys of the table at ``where`` (``""``: the top level), from the loader's refusal
    of ``document``, which has the key `PROBE` added there."""
    exc = _refusal(document)
    wanted = f"{where}.{PROBE}" if where else PROBE
    found = _ALLOWED.search(exc.reason)
    assert exc.field == wanted and found, f"probe of {where or 'top level'} refused: {exc}"
    return frozenset(found.group(1).split(", "))


def choices(document: Mapping[str, Any], where: str) -> frozenset[str]:
    """The values of the key at ``where``, whose value in ``document`` is `PROBE`."""
    exc = _refusal(document)
    found = _ONE_OF.search(exc.reason)
    assert exc.field == where and found, f"probe of {where} refused: {exc}"
    return frozenset(found.group(1).split(", "))


def loading(document: Mapping[str, Any]) -> smc_design.Design:
    """``document`` loaded, its model's required parameters (1.0) and its explicit law (every
    input 0) filled in from the loader's own refusals."""
    document = _merged(document)
    document.setdefault("parameters", {})
    document["law"] = {PROBE: "0"}
    for _ in range(64):
        try:
            return smc_design.load_design(document)
        except smc_design.DesignError as exc:
            inputs = _ALLOWED.search(exc.reason) if exc.field == f"law.{PROBE}" else None
            if exc.field.startswith("parameters.") and exc.reason.startswith("missing"):
                document["parameters"][exc.field.split(".", 1)[1]] = 1.0
            elif inputs:
                document["law"] = dict.fromkeys(inputs.group(1).split(", "), "0")
            else:
                raise
    raise AssertionError(f"could not complete {document}")


def builtin_models() -> frozenset[str]:
    return choices(_merged(UNICYCLE, model={"builtin": PROBE}), "model.builtin")


def builtin_variants(name: str) -> Iterator[dict[str, Any]]:
    """The ``[model]`` tables of built-in ``name``: plain, and with each value of each of its
    other keys (``actuation = "voltage"``)."""
    yield {"builtin": name}
    keys = accepted(_merged(UNICYCLE, model={"builtin": name, PROBE: 1}), "model")
    for key in sorted(keys - {"builtin"}):
        table = {"builtin": name, key: PROBE}
        for value in sorted(choices(_merged(UNICYCLE, model=table), f"model.{key}")):
            yield {"builtin": name, key: value}


def accepted_schema() -> dict[str, frozenset[str]]:
    """Label (as in `documented_schema`) -> the names the loader accepts there."""
    out: dict[str, frozenset[str]] = {
        "Top level": accepted(_merged(UNICYCLE, **{PROBE: 1}), ""),
        "model > Custom": accepted(_merged(CUSTOM, model={**CUSTOM["model"], PROBE: 1}), "model"),
        "smoothing": accepted(_merged(UNICYCLE, smoothing={PROBE: 1}), "smoothing"),
        "smoothing > kind =": choices(
            _merged(UNICYCLE, smoothing={"kind": PROBE}), "smoothing.kind"
        ),
        "surfaces": accepted(
            _merged(UNICYCLE, surfaces=[{"expr": "x_e", PROBE: 1}, {"expr": "y_e"}]), "surfaces[0]"
        ),
        "controller": accepted(_merged(UNICYCLE, controller={PROBE: 1}), "controller"),
        "scenario": accepted(_merged(UNICYCLE, scenario={**SCENARIO, PROBE: 1}), "scenario"),
        "plant": accepted(_merged(UNICYCLE, plant={PROBE: 1}), "plant"),
        "metrics": accepted(_merged(UNICYCLE, metrics={PROBE: 1}), "metrics"),
        "tuning": accepted(_merged(UNICYCLE, tuning={PROBE: 1}), "tuning"),
        "uncertainty": accepted(
            _merged(UNICYCLE, scenario=SCENARIO, uncertainty={PROBE: 1}), "uncertainty"
        ),
        "uncertainty > distribution": accepted(
            _merged(UNICYCLE, scenario=SCENARIO, uncertainty={"initial": {"x": {PROBE: 1}}}),
            "uncertainty.initial.x",
        ),
        "codegen": accepted(_merged(UNICYCLE, codegen={PROBE: 1}), "codegen"),
        "Built-in designs": frozenset(smc_design.BUILTIN_DESIGNS),
    }

    # the reaching laws: the names of `law`, and the keys of each
    def reaching(table: dict[str, Any]) -> dict[str, Any]:
        return _merged(UNICYCLE, surfaces=[{"expr": "x_e", "reaching": table}, {"expr": "y_e"}])

    laws = choices(reaching({"law": PROBE}), "surfaces[0].reaching.law")
    out["Reaching laws > law ="] = laws
    for law in laws:
        out[f"Reaching laws > law = {law}"] = accepted(
            reaching({"law": law, PROBE: 1}), "surfaces[0].reaching"
        )

    # [measurements] and [[observers]]: the observer kinds and the keys of each (at the
    # highest order, which takes every gain)
    def observed(table: dict[str, Any], **measurements: Any) -> dict[str, Any]:
        return _merged(
            UNICYCLE, measurements={"outputs": ["x_e"], **measurements}, observers=[table]
        )

    out["measurements"] = accepted(observed({"kind": "levant"}, **{PROBE: 1}), "measurements")
    kinds = choices(observed({"kind": PROBE}), "observers[0].kind")
    out["observers > kind ="] = kinds
    for kind in kinds:
        row = smc_design.estimation.OBSERVER_KINDS[kind]
        table = {"kind": kind, "name": "o", PROBE: 1}
        if row.orders:
            table["order"] = max(row.orders)
        out[f"observers > kind = {kind}"] = accepted(observed(table), "observers.o")
    out["observers"] = frozenset().union(*(out[f"observers > kind = {k}"] for k in kinds))

    # the built-in models: their [model] keys and their constants
    models = builtin_models()
    out["model > builtin ="] = models
    for name in models:
        label = f'model > Built-in: `builtin = "{name}"`'
        out[label] = accepted(_merged(UNICYCLE, model={"builtin": name, PROBE: 1}), "model")
        constants: set[str] = set()
        for table in builtin_variants(name):
            constants.update(loading({"name": "contract", "model": table}).model.constraints)
        if constants:
            out[f"{label} > {CONSTANTS}"] = frozenset(constants)

    # [outer]: on a model that takes one (its keys are checked before the outer design is read;
    # the others refuse the table itself: `outer: the unicycle model takes no outer layer`)
    for name in sorted(models):
        document = _merged(loading({"name": "contract", "model": {"builtin": name}}).document)
        document["outer"] = {PROBE: 1}
        if _refusal(document).field == f"outer.{PROBE}":
            out["outer"] = accepted(document, "outer")
            break
    return out


def schema_mismatches(
    documented: Mapping[str, frozenset[str]], code: Mapping[str, frozenset[str]]
) -> list[str]:
    """Every difference between the documented and the accepted names, one line each."""
    problems = []
    for label in sorted(set(documented) | set(code)):
        if label not in code:
            problems.append(f"{label}: documented, but the loader has no such table")
        elif label not in documented:
            problems.append(
                f"{label}: the loader accepts {', '.join(sorted(code[label]))}; not documented"
            )
        else:
            if extra := documented[label] - code[label]:
                problems.append(
                    f"{label}: documented but refused by the loader: {', '.join(sorted(extra))}"
                )
            if missing := code[label] - documented[label]:
                problems.append(
                    f"{label}: accepted by the loader but not documented:"
                    f" {', '.join(sorted(missing))}"
                )
    return problems


# ---------------------------------------------------------------------------------------------
# docs/cli.md and the parser
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CommandDoc:
    section: str  # the heading it is documented under
    synopsis: str  # the usage block, whitespace normalized
    synopsis_flags: frozenset[str]
    table_flags: frozenset[str] | None  # None: the section has no flag table


_OWNER = re.compile(r"^[\s$`]*(?:smc-design\s+)?([a-z][a-z0-9-]*)\b")


def _pieces(section: Section) -> Iterator[tuple[str, bool]]:
    """The section's text in pieces, each with whether it is code: every line of fenced code,
    every code span of the prose, and the prose around the spans."""
    fenced = False
    for line in section.lines:
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif fenced:
            yield line, True
        else:
            for span in _spans(line):
                yield span, True
            yield _CODE_SPAN.sub(" ", line), False


def documented_cli(text: str) -> tuple[dict[str, CommandDoc], set[tuple[str | None, str]]]:
    """``command -> CommandDoc`` (``""`` for ``smc-design`` itself), and every ``--flag``
    written anywhere in docs/cli.md with the command it belongs to (``None``: not said).

    The rule: a section documents a command when its first fenced code block is a usage line,
    ``smc-design <command> [-h] ...`` (``smc-design [-h] ...`` before the first section: the
    top-level parser). Its flags are the ``--flag`` tokens of that usage block, and, when the
    section has a table whose header's first cell is ``flag``, the ``--flag`` tokens of that
    table's first column (each must be complete: the table lists every flag).

    Any other ``--flag`` (prose, examples, messages) must be a flag of the command it belongs
    to: the command whose name starts the code span or the line of code it is in
    (```run --tune```, ``$ smc-design robust paper_nsmc --samples 1000``), else the command
    of its section; outside the commands' sections, without such a name, it must be a flag
    of some command.
    """
    commands: dict[str, CommandDoc] = {}
    owners: list[tuple[Section, str | None]] = []
    for section in sections(text):
        synopsis = " ".join(section.code_blocks[0].split()) if section.code_blocks else ""
        words = synopsis.split()
        if not words or words[0] != "smc-design":
            owners.append((section, None))
            continue
        command = "" if len(words) < 2 or words[1].startswith(("[", "-")) else words[1]
        flag_tables = [t for t in section.tables if t.header[0].strip().lower() == "flag"]
        table_flags = None
        if flag_tables:
            table_flags = frozenset(
                f for t in flag_tables for row in t.rows for f in _FLAG.findall(row[0])
            )
        if command in commands:
            raise ValueError(f"docs/cli.md: {command or 'smc-design'} documented twice")
        commands[command] = CommandDoc(
            section.label, synopsis, frozenset(_FLAG.findall(synopsis)), table_flags
        )
        owners.append((section, command))
    mentions: set[tuple[str | None, str]] = set()
    for section, command in owners:
        for piece, code in _pieces(section):
            flags = _FLAG.findall(piece)
            if not flags:
                continue
            named = _OWNER.match(piece) if code else None
            owner = named.group(1) if named and named.group(1) in commands else command
            mentions.update((owner, flag) for flag in flags)
    return commands, mentions


def parser_commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """``command -> its parser`` (``""``: the top-level parser), walked through the
    subparsers' actions."""
    out = {"": parser}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
    return out


def parser_flags(parser: argparse.ArgumentParser) -> frozenset[str]:
    """The long and short option strings of ``parser``, argparse's own ``-h`` aside."""
    return frozenset(
        option
        for action in parser._actions
        if not isinstance(action, argparse._HelpAction)
        for option in action.option_strings
    )


def _long(flags: frozenset[str]) -> frozenset[str]:
    return frozenset(f for f in flags if f.startswith("--"))


def cli_mismatches(text: str, parser: argparse.ArgumentParser) -> list[str]:
    """Every difference between docs/cli.md (``text``) and ``parser``, one line each."""
    documented, mentions = documented_cli(text)
    actual = parser_commands(parser)
    problems = []
    for command in sorted(set(documented) | set(actual)):
        name = f"smc-design {command}".strip()
        if command not in documented:
            problems.append(f"{name}: a command of the parser, not documented")
            continue
        if command not in actual:
            problems.append(f"{name}: documented, but the parser has no such command")
            continue
        doc, flags = documented[command], _long(parser_flags(actual[command]))
        if command and doc.section != command:
            problems.append(f"{name}: documented under the heading {doc.section!r}")
        listed = [("usage", doc.synopsis_flags)]
        if doc.table_flags is not None:
            listed.append(("flag table", doc.table_flags))
        for where, found in listed:
            if missing := flags - found:
                problems.append(f"{name}: {where} lacks {', '.join(sorted(missing))}")
            if extra := found - flags:
                problems.append(f"{name}: {where} has {', '.join(sorted(extra))}: no such flag")
    every = frozenset().union(*(_long(parser_flags(p)) for p in actual.values()))
    for owner, flag in sorted(mentions, key=lambda m: (m[0] or "", m[1])):
        if owner is None or owner not in actual:
            if flag not in every:
                problems.append(f"docs/cli.md mentions {flag}: no command has it")
        elif flag not in parser_flags(actual[owner]):
            doc = documented[owner]
            if flag not in doc.synopsis_flags | (doc.table_flags or frozenset()):
                problems.append(
                    f"smc-design {owner}".strip() + f": docs/cli.md mentions {flag}: not its flag"
                )
    return problems


def usage(parser: argparse.ArgumentParser) -> str:
    return " ".join(parser.format_usage().split()).removeprefix("usage: ")


# ---------------------------------------------------------------------------------------------
# The contract
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def schema_text() -> str:
    return SCHEMA_MD.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def cli_text() -> str:
    return CLI_MD.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def loader_keys() -> dict[str, frozenset[str]]:
    return accepted_schema()


def test_schema_documents_exactly_the_accepted_keys(
    schema_text: str, loader_keys: dict[str, frozenset[str]]
) -> None:
    """Per table: every documented key is accepted, every accepted key is documented."""
    assert schema_mismatches(documented_schema(schema_text), loader_keys) == []


def test_schema_tables_are_read(schema_text: str, loader_keys: dict[str, frozenset[str]]) -> None:
    """The parse finds the tables it should (a guard against a parser that reads nothing)."""
    documented = documented_schema(schema_text)
    assert {"Top level", "model > Custom", "scenario", "outer", "Reaching laws > law ="} <= set(
        documented
    )
    assert {"model", "surfaces", "scenario"} <= documented["Top level"]
    assert {"rtol", "atol"} <= documented["scenario"]  # two keys in one row
    assert documented["Reaching laws > law = super_twisting"] == {"law", "k1", "k2", "L"}
    assert {"Top level", "model > Custom", "scenario", "outer"} <= set(loader_keys)


def test_free_key_tables() -> None:
    """[parameters] takes any name and [law] exactly the model's inputs, as schema.md says
    (they have no key table: their keys are the design's own names)."""
    smc_design.load_design(_merged(UNICYCLE, parameters={PROBE: 1.0}))
    for document in (UNICYCLE, CUSTOM):
        inputs = {u.name for u in smc_design.load_design(document).model.inputs}
        law = {**document["law"], PROBE: "0"}
        assert accepted(_merged(document, law=law), "law") == inputs
    for name in builtin_models():
        for table in builtin_variants(name):
            design = loading({"name": "contract", "model": table})
            law = {**design.document["law"], PROBE: "0"}
            assert accepted(_merged(design.document, law=law), "law") == {
                u.name for u in design.model.inputs
            }


def test_cli_documents_exactly_the_parser(cli_text: str) -> None:
    """Every subcommand and flag of the parser is documented in docs/cli.md, and every flag
    documented there exists."""
    assert cli_mismatches(cli_text, build_parser()) == []


def test_cli_usage_blocks_match_the_parser(cli_text: str) -> None:
    """Each documented usage block is argparse's own usage line (metavars, choices, required
    flags and exclusive groups included), up to line breaks."""
    documented, _ = documented_cli(cli_text)
    actual = parser_commands(build_parser())
    assert {c: d.synopsis for c, d in documented.items()} == {
        c: usage(p) for c, p in actual.items()
    }


def test_schema_mentions_only_real_flags(schema_text: str) -> None:
    """The flags schema.md refers to (``--method ipopt``, ``--real float``) exist."""
    every = frozenset().union(*(parser_flags(p) for p in parser_commands(build_parser()).values()))
    assert set(_FLAG.findall(schema_text)) - every == set()


# ---------------------------------------------------------------------------------------------
# The contract can fail
# ---------------------------------------------------------------------------------------------


def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, f"the doctored text expects one {old!r}"
    return text.replace(old, new)


def _without_line(text: str, prefix: str) -> str:
    lines = text.splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if line.startswith(prefix)]
    assert len(hits) == 1, f"the doctored text expects one line starting {prefix!r}"
    del lines[hits[0]]
    return "".join(lines)


def _outer_before_custom(text: str) -> str:
    """The schema as it was: the ``[outer]`` section between the built-ins and ``Custom``."""
    lines = text.splitlines(keepends=True)
    custom, outer, params = (
        lines.index(h) for h in ("### Custom\n", "## outer\n", "## parameters\n")
    )
    assert custom < outer < params
    return "".join(lines[:custom] + lines[outer:params] + lines[custom:outer] + lines[params:])


SCHEMA_DOCTORS = {
    "a key row removed": (
        lambda t: _without_line(t, "| `dt` |"),
        "scenario: accepted by the loader but not documented: dt",
    ),
    "an extra key row": (
        lambda t: _edit(t, "| `run` | no |", "| `zz_extra` | no | x |\n| `run` | no |"),
        "tuning: documented but refused by the loader: zz_extra",
    ),
    "a key of one of two keys in a row removed": (
        lambda t: _edit(t, "| `rtol`, `atol` |", "| `rtol` |"),
        "scenario: accepted by the loader but not documented: atol",
    ),
    "a reaching-law key removed": (
        lambda t: _edit(t, "| `k1`, `k2`, optional `L` |", "| `k1`, `k2` |"),
        "Reaching laws > law = super_twisting: accepted by the loader but not documented: L",
    ),
    "a reaching law removed": (
        lambda t: _without_line(t, "| `generalized_super_twisting` |"),
        "Reaching laws > law =: accepted by the loader but not documented:"
        " generalized_super_twisting",
    ),
    "a built-in model's key table removed": (
        lambda t: _without_line(t, "| `actuation` |"),
        'model > Built-in: `builtin = "diff_drive"`: accepted by the loader but not'
        " documented: actuation",
    ),
    "a model constant removed": (
        lambda t: _without_line(t, "| `d` | centre of mass"),
        'model > Built-in: `builtin = "diff_drive"` > constants: accepted by the loader but'
        " not documented: d",
    ),
    "the custom model's keys under [outer]": (
        _outer_before_custom,
        "outer > Custom: documented, but the loader has no such table",
    ),
}


@pytest.mark.parametrize("doctor", SCHEMA_DOCTORS, ids=list(SCHEMA_DOCTORS))
def test_schema_contract_detects_doctored_docs(
    doctor: str, schema_text: str, loader_keys: dict[str, frozenset[str]]
) -> None:
    edit, expected = SCHEMA_DOCTORS[doctor]
    problems = schema_mismatches(documented_schema(edit(schema_text)), loader_keys)
    assert expected in problems, problems


def test_schema_contract_detects_a_changed_loader(
    schema_text: str, loader_keys: dict[str, frozenset[str]]
) -> None:
    """A key the loader gains (or loses), or a new table, is reported as undocumented."""
    documented = documented_schema(schema_text)
    gained = {**loader_keys, "scenario": loader_keys["scenario"] | {"zz_new"}}
    assert schema_mismatches(documented, gained) == [
        "scenario: accepted by the loader but not documented: zz_new"
    ]
    lost = {**loader_keys, "metrics": loader_keys["metrics"] - {"tolerance"}}
    assert schema_mismatches(documented, lost) == [
        "metrics: documented but refused by the loader: tolerance"
    ]
    table = {**loader_keys, "zz_table": frozenset({"a"})}
    assert schema_mismatches(documented, table) == [
        "zz_table: the loader accepts a; not documented"
    ]


CLI_DOCTORS = {
    "a flag removed from a usage block and its table": (
        lambda t: _without_line(
            _edit(t, " [--worst K] [--out DIR]", " [--out DIR]"), "| `--worst K` |"
        ),
        ["smc-design robust: usage lacks --worst", "smc-design robust: flag table lacks --worst"],
    ),
    "a flag row removed": (
        lambda t: _without_line(t, "| `--budget SECONDS` |"),
        ["smc-design tune: flag table lacks --budget"],
    ),
    "an extra flag row": (
        lambda t: _edit(t, "| `--tune` |", "| `--bogus` | x |\n| `--tune` |"),
        ["smc-design run: flag table has --bogus: no such flag"],
    ),
    "a flag mentioned that no command has": (
        lambda t: _edit(t, "Every `--out` follows", "Every `--out` (and `--outdir`) follows"),
        ["docs/cli.md mentions --outdir: no command has it"],
    ),
    "a command's section removed": (
        lambda t: _edit(t, "```\nsmc-design paper [-h]", "```\nsmc-design-paper [-h]"),
        ["smc-design paper: a command of the parser, not documented"],
    ),
}


@pytest.mark.parametrize("doctor", CLI_DOCTORS, ids=list(CLI_DOCTORS))
def test_cli_contract_detects_doctored_docs(doctor: str, cli_text: str) -> None:
    edit, expected = CLI_DOCTORS[doctor]
    problems = cli_mismatches(edit(cli_text), build_parser())
    assert problems == expected


def test_cli_contract_detects_a_changed_parser(cli_text: str) -> None:
    """A flag or a command the parser gains is reported as undocumented."""
    parser = build_parser()
    commands = parser_commands(parser)
    commands["simulate"].add_argument("--zz-new-flag", action="store_true")
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    subparsers.add_parser("zz-new-command")
    assert cli_mismatches(cli_text, parser) == [
        "smc-design simulate: usage lacks --zz-new-flag",
        "smc-design simulate: flag table lacks --zz-new-flag",
        "smc-design zz-new-command: a command of the parser, not documented",
    ]


def test_the_documented_unknown_reaching_law_message_is_the_loaders(schema_text: str) -> None:
    """schema.md quotes the refusal of an unknown reaching law: every law of the table."""
    document = _merged(
        UNICYCLE, surfaces=[{"expr": "x_e", "reaching": {"law": "x"}}, {"expr": "y_e"}]
    )
    message = str(_refusal(document))
    assert f"`{message}`" in schema_text
