"""The tuned design file: the user's text edited in place (tomlkit). Every tuned value is set
however [parameters] is written, comments and layout are kept, strings that look like tables
are left alone, [scenario] becomes the first tuning scenario, a relative [outer] path is
rewritten in any style, and the file is re-read and checked against the reported gains
before it is written. No optimization runs: the results are built by hand."""

from __future__ import annotations

import difflib
import re
from importlib import resources
from pathlib import Path

import pytest
import tomllib

import smc_design
from smc_design.studies.tuning import (
    TuningResult,
    check_tuned_design,
    tuned_design_text,
    tuning_spec,
    write_tuned_design,
)

DESIGNS = resources.files("smc_design") / "designs"
NSMC = (DESIGNS / "paper_nsmc.toml").read_text()
NSMC_PARAMETERS = NSMC[NSMC.index("[parameters]") : NSMC.index("[smoothing]")]
# values whose shortest repr has 16-17 digits: any rounding on the way shows
TUNED = {"k1": 5 + 1 / 3, "k2": 50 / 3, "alpha11": 1 + 2**-52}


def result_for(
    design: smc_design.Design, after: dict[str, float], at_bounds: dict[str, str] | None = None
) -> TuningResult:
    """A tuning result as `tune` reports it, without running one."""
    before = {k: design.parameters[k] for k in after}
    return TuningResult(
        method="differential_evolution",
        objective_before=2.0,
        objective_after=1.0,
        parameters_before=before,
        parameters_after=after,
        evaluations=10,
        wall_s=1.0,
        seed=0,
        at_bounds=at_bounds or {},
    )


def design_file(tmp_path: Path, text: str, name: str = "design.toml") -> smc_design.Design:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return smc_design.load_design(str(path))


def before_model(text: str, block: str) -> str:
    """``text`` with its [parameters] table replaced by ``block`` at the top level (before
    the first table header)."""
    text = text.replace(NSMC_PARAMETERS, "")
    start = text.index("[model]")
    return text[:start] + block + "\n" + text[start:]


FORMS = {
    "table": NSMC,
    "inline": before_model(
        NSMC,
        "parameters = { k1 = 10, k2 = 15, alpha11 = 15, alpha12 = 15, alpha21 = 15,"
        " alpha22 = 15, epsilon = 50 }  # Table 3\n",
    ),
    "dotted": before_model(
        NSMC,
        "parameters.k1 = 10         # Table 3\n"
        "parameters.k2 = 15\n"
        "parameters.alpha11 = 15\n"
        'parameters."alpha12" = 15\n'
        "parameters.alpha21 = 15\n"
        "parameters.alpha22 = 15\n"
        "parameters.epsilon = 50\n",
    ),
    "quoted": NSMC.replace("\nk1 = 10\n", '\n"k1" = 10\n').replace(
        "\nalpha11 = 15\n", "\n'alpha11' = 15\n"
    ),
    "quoted table name": NSMC.replace("[parameters] ", '["parameters"]', 1),
}


@pytest.mark.parametrize("form", list(FORMS))
def test_every_tuned_value_is_written_however_the_parameters_are_written(tmp_path, form):
    """An inline table, dotted or quoted keys: the regular expressions wrote k1 = 10 back
    while `tune` reported the new value."""
    design = design_file(tmp_path, FORMS[form])
    text = tuned_design_text(design, result_for(design, TUNED, {"k2": "upper"}))
    written = tomllib.loads(text)["parameters"]
    for name, value in TUNED.items():
        assert repr(written[name]) == repr(value)  # the same bits
    assert written["epsilon"] == 50  # not tuned: as the user wrote it
    tuned = smc_design.load_design(tomllib.loads(text))
    assert {k: tuned.parameters[k] for k in TUNED} == TUNED
    assert "was 10.0" in text and "at its upper bound" in text
    assert "Table 3" in text  # the user's comment
    if form != "inline":  # a comment on each tuned line; an inline table gets one for its line
        assert re.search(rf"= {TUNED['k1']!r} +# tuned; was 10.0( -- Table 3)?\n", text)


@pytest.mark.parametrize(
    "description",
    [
        # the line editor rewrote k1 = 10 and the [scenario] lines inside the string
        "Tuned on the bench.\n[parameters]\nk1 = 10\n[scenario]\nduration = 1.0\n[model]\n",
        # ... and here it dropped the string's closing quotes with the old [scenario]
        "Tuned on the bench.\n[parameters]\nk1 = 10\n[scenario]\nduration = 1.0\n",
    ],
)
def test_table_headers_inside_a_multiline_description_are_left_alone(tmp_path, description):
    """A description holding "[parameters]" and "[scenario]" lines: the line editor took them
    for tables, rewrote the string or wrote a file TOML could not read."""
    text = NSMC.replace(
        NSMC.splitlines()[1], f'description = """\n{description}"""\n# after the description'
    )
    design = design_file(tmp_path, text)
    assert design.document["description"] == description
    tuned_text = tuned_design_text(design, result_for(design, TUNED))
    document = tomllib.loads(tuned_text)
    assert document["description"] == description
    assert document["parameters"]["k1"] == TUNED["k1"]
    assert "# after the description" in tuned_text
    assert smc_design.load_design(document).scenario.duration == 10.0


def changed_lines(before: str, after: str) -> tuple[list[str], list[str]]:
    """The lines of ``before`` that ``after`` removed and the lines it added."""
    diff = list(difflib.ndiff(before.splitlines(), after.splitlines()))
    return (
        [line[2:] for line in diff if line.startswith("- ")],
        [line[2:] for line in diff if line.startswith("+ ")],
    )


def test_comments_order_and_layout_are_kept(tmp_path):
    """Only the tuned lines change: every other line (comments, blank lines, [scenario] with
    its comments) is as the user wrote it; a tuned line keeps its comment after the note."""
    source = (DESIGNS / "turtlebot3_nsmc.toml").read_text()
    design = design_file(tmp_path, source)
    after = {"k2": 12.5, "lambda_v": 23.25, "alpha11": 0.7000000000000001}
    text = tuned_design_text(design, result_for(design, after, {"lambda_v": "upper"}))
    removed, added = changed_lines(source, text)
    assert sorted(line.split(" ")[0] for line in removed) == sorted(after)
    assert added[:2] == text.splitlines()[:2]  # the header note
    assert added[2:] == [
        "k2 = 12.5  # tuned; was 10.0",
        "alpha11 = 0.7000000000000001  # tuned; was 0.3",
        "lambda_v = 23.25                    # tuned; was 20.0; at its upper bound -- 1/s",
    ]
    assert tomllib.loads(text)["scenario"] == tomllib.loads(source)["scenario"]


def test_scenario_becomes_the_first_tuning_scenario_in_place(tmp_path):
    """[scenario] with a [scenario.references] sub-table and the tuning scenarios as
    [[tuning.scenarios]]: changed keys are set where they are, new ones added, the rest
    (and the comments) kept; the file's scenario is the one the tuning ran."""
    text = NSMC.replace(
        'references = { v_r = "2", omega_r = "1" }\n',
        '\n[scenario.references]             # constant speeds\nv_r = "2"\nomega_r = "1"\n',
    )
    start = text.index("scenarios = [")
    end = text.index("]\n", text.index("disturbance", start)) + 2
    text = (
        text[:start]
        + "\n[[tuning.scenarios]]\nduration = 2.0\nlimits = { v = [-4, 4] }\n"
        + 'references = { v_r = "3", omega_r = "1" }\n\n[[tuning.scenarios]]\ndt = 0.002\n'
        + text[end:]
    )
    design = design_file(tmp_path, text)
    tuned_text = tuned_design_text(design, result_for(design, {"k1": 7.5}))
    tuned = smc_design.load_design(tomllib.loads(tuned_text))
    assert tuned.scenario == tuning_spec(design).scenarios[0]
    # the second scenario runs what it ran: it had taken duration, limits, references from
    # [scenario], which the first one's are now
    assert tuning_spec(tuned).scenarios == tuning_spec(design).scenarios
    kept = "duration = 10.0  # as this scenario ran: [scenario] is the first one's now"
    assert kept in tuned_text
    assert "duration = 2.0  # the first [tuning] scenario" in tuned_text
    assert "# the first [tuning] scenario -- constant speeds" in tuned_text
    assert "# the paper scenario of its section 5" in tuned_text  # the header's comment
    assert tuned_text.count("robot_pose = [1, 1, -1]") == 1


def with_tuning_scenarios(*scenarios: str) -> str:
    start = NSMC.index("scenarios = [")
    end = NSMC.index("]\n", NSMC.index("disturbance", start)) + 2
    return NSMC[:start] + "scenarios = [" + ", ".join(scenarios) + "]\n" + NSMC[end:]


def test_later_tuning_scenarios_keep_what_they_ran_when_tuned_again(tmp_path):
    """Only the first scenario has limits: the second ran without; [scenario] taking the
    first's limits must not give them to the second (it would, re-tuning the file)."""
    text = with_tuning_scenarios(
        "{ limits = { v = [-4, 4], omega = [-6.3, 6.3] } }", '{ disturbance = { v = "0.2" } }'
    )
    design = design_file(tmp_path, text)
    path = write_tuned_design(design, result_for(design, {"k1": 7.5}), tmp_path / "t.toml")
    tuned = smc_design.load_design(str(path))
    assert tuned.scenario.limits and not tuning_spec(design).scenarios[1].limits
    assert tuning_spec(tuned).scenarios == tuning_spec(design).scenarios
    again = write_tuned_design(tuned, result_for(tuned, {"k1": 8.5}), tmp_path / "t2.toml")
    assert (
        tuning_spec(smc_design.load_design(str(again))).scenarios == tuning_spec(design).scenarios
    )
    assert tomllib.loads(path.read_text())["tuning"]["scenarios"][1]["limits"] == {}


@pytest.mark.parametrize(
    ("first", "reason"),
    [
        ("{ plant = { parameters = { k_v = 0.9 } } }", "plant = { ... } has no place in it"),
        ("{ sample_time = 0.01 }", "tuning scenario 1 would take the first one's sample_time"),
    ],
)
def test_a_first_scenario_that_scenario_cannot_hold_leaves_it_and_says_why(tmp_path, first, reason):
    """A plant change has no [scenario] key, and a later scenario could not be kept from
    inheriting a sample time (no TOML value means 'continuous'): the file keeps its own
    [scenario] (a plant change made tune refuse the design before it started)."""
    design = design_file(tmp_path, with_tuning_scenarios(first, "{}"))
    check_tuned_design(design)
    path = write_tuned_design(design, result_for(design, {"k1": 7.5}), tmp_path / "t.toml")
    tuned = smc_design.load_design(str(path))
    assert tuned.scenario == design.scenario
    assert tuning_spec(tuned).scenarios == tuning_spec(design).scenarios
    header = path.read_text().splitlines()[1]
    assert header.startswith("# [scenario] is the design's own") and reason in header
    again = write_tuned_design(tuned, result_for(tuned, {"k1": 8.5}), tmp_path / "t2.toml")
    assert again.read_text().count("# [scenario] is the design's own") == 1  # one header


def test_an_inline_scenario_is_edited_in_place(tmp_path):
    scenario = NSMC[NSMC.index("[scenario]") : NSMC.index("[tuning]")]
    inline = (
        "scenario = { duration = 10.0, dt = 0.001, robot_pose = [1, 1, -1],"
        ' reference_pose = [2, 1, 2], references = { v_r = "2", omega_r = "1" } }  # mine\n'
    )
    text = NSMC.replace(scenario, "").replace("[model]", inline + "\n[model]")
    design = design_file(tmp_path, text)
    tuned_text = tuned_design_text(design, result_for(design, {"k1": 7.5}))
    tuned = smc_design.load_design(tomllib.loads(tuned_text))
    assert tuned.scenario == tuning_spec(design).scenarios[0]
    line = next(x for x in tuned_text.splitlines() if x.startswith("scenario = {"))
    assert line.endswith("}  # the first [tuning] scenario: limits -- mine")


def test_a_fixed_step_tuning_scenario_of_an_adaptive_design_gives_a_file_that_loads(tmp_path):
    """cvodes with rtol in [scenario], rk4 in the tuning scenario: the tuning drops rtol (a
    fixed step has none); the tuned file kept it, did not load, and `tune` refused the design
    before it started."""
    text = NSMC.replace("[scenario]", '[scenario]\nintegrator = "cvodes"\nrtol = 1e-6', 1)
    start = text.index("scenarios = [")
    end = text.index("]\n", text.index("disturbance", start)) + 2
    text = text[:start] + 'scenarios = [{ integrator = "rk4", duration = 2.0 }]\n' + text[end:]
    design = design_file(tmp_path, text)
    check_tuned_design(design)
    path = write_tuned_design(design, result_for(design, {"k1": 7.5}), tmp_path / "t.toml")
    tuned = smc_design.load_design(str(path))
    assert tuned.scenario == tuning_spec(design).scenarios[0]
    assert "rtol" not in tomllib.loads(path.read_text())["scenario"]


OUTER_FORMS = {
    "table": '[outer]\ndesign = "outer.toml"                 # next to me\n{limits}\n',
    "quoted key": '[outer]\n"design" = "outer.toml"\n{limits}\n',
    "literal string": "[outer]\ndesign = 'outer.toml'\n{limits}\n",
    "inline": 'outer = {{ design = "outer.toml", {limits} }}  # next to me\n',
    "dotted": 'outer.design = "outer.toml"  # next to me\nouter.{limits}\n',
}


@pytest.mark.parametrize("form", list(OUTER_FORMS))
def test_a_relative_outer_path_is_rewritten_in_each_style(tmp_path, monkeypatch, form):
    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    project.mkdir()
    (project / "outer.toml").write_text(NSMC)
    source = (DESIGNS / "turtlebot3_nsmc.toml").read_text()
    lines = source.splitlines(keepends=True)
    start = lines.index("[outer]\n")
    limits = lines[start + 2].split("#")[0].strip()
    table = "".join(lines[start : start + 3])
    outer = OUTER_FORMS[form].format(limits=limits)
    if form in ("inline", "dotted"):  # top-level keys: before the first table
        source = source.replace(table, "").replace("[model]", outer + "\n[model]", 1)
    else:
        source = source.replace(table, outer)
    design = design_file(project, source, "inner.toml")
    path = write_tuned_design(design, result_for(design, {"k2": 12.5}), elsewhere / "t.toml")
    document = tomllib.loads(path.read_text())
    assert document["outer"] == {
        "design": "../project/outer.toml",
        "limits": tomllib.loads(f"x = {limits.split('=', 1)[1]}")["x"],
    }
    assert form in ("quoted key", "literal string") or "# next to me" in path.read_text()
    monkeypatch.chdir(tmp_path)
    tuned = smc_design.load_design(str(path))
    assert tuned.parameters["k2"] == 12.5


def test_an_outer_parameter_the_file_does_not_set_is_added(tmp_path):
    """A cascade that keeps its outer design's k2: a tuned k2 must be written into
    [parameters] (it replaces the outer value there), not dropped."""
    source = (DESIGNS / "turtlebot3_nsmc.toml").read_text().replace("k2 = 10\n", "")
    design = design_file(tmp_path, source)
    assert design.parameters["k2"] == 15.0  # paper_nsmc's
    text = tuned_design_text(design, result_for(design, {"k2": 12.5, "k1": 1.0}))
    assert "k2 = 12.5  # tuned; was 15.0 in the outer design" in text
    assert smc_design.load_design(tomllib.loads(text)).parameters["k2"] == 12.5


def test_a_tuned_file_tuned_again_has_one_header_and_no_stacked_notes(tmp_path):
    source = (DESIGNS / "turtlebot3_nsmc.toml").read_text()
    design = design_file(tmp_path, source)
    first = write_tuned_design(design, result_for(design, {"lambda_v": 23.0}), tmp_path / "a.toml")
    again = smc_design.load_design(str(first))
    text = tuned_design_text(again, result_for(again, {"lambda_v": 24.0}))
    assert text.count("# Tuned by smc-design tune") == 1
    assert "lambda_v = 24.0                     # tuned; was 23.0 -- 1/s" in text


def test_the_file_is_reread_and_a_value_that_does_not_read_back_is_refused(tmp_path, monkeypatch):
    """A writer that gets one tuned value wrong (here: one ulp off) must not write the file:
    the check names the parameter."""
    import math

    import smc_design.studies.tuning as tuning
    from smc_design.output.toml_writer import toml_item

    def off_by_an_ulp(value):
        if value == TUNED["k2"]:
            value = math.nextafter(value, math.inf)
        return toml_item(value)

    monkeypatch.setattr(tuning, "toml_item", off_by_an_ulp)
    design = design_file(tmp_path, NSMC)
    out = tmp_path / "out" / "t.toml"
    with pytest.raises(smc_design.DesignError) as caught:
        write_tuned_design(design, result_for(design, TUNED), out)
    assert str(caught.value).startswith("parameters.k2: the tuned file would read 16.66666666")
    assert not out.exists()
