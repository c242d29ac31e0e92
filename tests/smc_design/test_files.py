"""Output folders: nothing of the user's is ever removed or replaced, bad paths are one line."""

from __future__ import annotations

import json
import os
import stat

import pytest

import smc_design
from codegen import generate, write_package
from smc_design.cli import main
from smc_design.output.files import RECORD_NAME, OutputConflictError, OutputFolder, output_file


@pytest.fixture(scope="module")
def package():
    return generate(smc_design.load_design("paper_nsmc").derive())


def test_codegen_into_a_users_folder_keeps_their_files_and_its_mode(tmp_path, package):
    firmware = tmp_path / "firmware"
    firmware.mkdir(mode=0o755)
    (firmware / "notes.txt").write_text("my notes")
    (firmware / "main.c").write_text("int main(void) { return 0; }\n")
    write_package(package, firmware)
    write_package(package, firmware)  # its own files are replaced on the next run
    names = {p.name for p in firmware.iterdir()}
    assert names == {"notes.txt", "main.c", RECORD_NAME, *package.files}
    assert (firmware / "notes.txt").read_text() == "my notes"
    assert stat.S_IMODE(firmware.stat().st_mode) == 0o755
    assert not [p for p in firmware.iterdir() if ".smc-tmp-" in p.name or p.name.endswith(".tmp")]


def test_a_users_file_of_a_package_name_is_refused_unless_forced(tmp_path, package):
    (tmp_path / "paper_nsmc.c").write_text("/* mine */\n")
    with pytest.raises(OutputConflictError, match=r"paper_nsmc\.c exists .* force=True"):
        write_package(package, tmp_path)
    assert (tmp_path / "paper_nsmc.c").read_text() == "/* mine */\n"
    assert not (tmp_path / "paper_nsmc.h").exists()  # refused before the first file
    write_package(package, tmp_path, force=True)
    assert (tmp_path / "paper_nsmc.c").read_text() == package.files["paper_nsmc.c"]


def test_an_edited_generated_file_is_the_users_now(tmp_path, package):
    write_package(package, tmp_path)
    with (tmp_path / "paper_nsmc.h").open("a") as handle:
        handle.write("/* my change */\n")
    with pytest.raises(OutputConflictError):
        write_package(package, tmp_path)
    assert (tmp_path / "paper_nsmc.h").read_text().endswith("/* my change */\n")


def test_another_designs_package_in_the_folder_is_not_replaced(tmp_path, package):
    """Two packages in one firmware folder would share CMakeLists.txt: the second design's
    replaced the first's build silently (and a design named pend_test_vectors replaced
    pend's test program). Refused unless forced; the same design again replaces its own."""
    other = generate(smc_design.load_design("paper_bsmc").derive())
    write_package(package, tmp_path)
    first = (tmp_path / "CMakeLists.txt").read_text()
    with pytest.raises(OutputConflictError, match="written for paper_nsmc, not paper_bsmc"):
        write_package(other, tmp_path)
    assert (tmp_path / "CMakeLists.txt").read_text() == first
    assert not (tmp_path / "paper_bsmc.c").exists()  # refused before the first file
    write_package(package, tmp_path)  # its own: replaced
    record = json.loads((tmp_path / RECORD_NAME).read_text())
    assert record["CMakeLists.txt"]["owner"] == "paper_nsmc"
    write_package(other, tmp_path, force=True)
    assert "smc_paper_bsmc" in (tmp_path / "CMakeLists.txt").read_text()


def test_a_package_file_and_a_commands_report_of_one_name_do_not_replace_each_other(tmp_path):
    """A design named pil has the manifest pil.json, the PIL report's name: `pil --out`
    replaced the package's manifest silently, and `codegen` the report."""
    manifest = json.dumps({"name": "pil"})
    package_first, report_first = tmp_path / "a", tmp_path / "b"
    OutputFolder(package_first, owner="pil").write_text("pil.json", manifest)
    with pytest.raises(OutputConflictError, match="written for pil's C package, not as this"):
        OutputFolder(package_first).write_text("pil.json", "{}")
    assert (package_first / "pil.json").read_text() == manifest
    OutputFolder(report_first).write_text("pil.json", "{}")
    with pytest.raises(OutputConflictError, match="as a command's report, not for pil's C"):
        OutputFolder(report_first, owner="pil").write_text("pil.json", manifest)
    assert (report_first / "pil.json").read_text() == "{}"
    OutputFolder(report_first).write_text("pil.json", "[]")  # a report replaces its own
    OutputFolder(report_first, owner="pil", force=True).write_text("pil.json", manifest)
    assert (report_first / "pil.json").read_text() == manifest


def test_files_an_older_version_recorded_without_an_owner_are_replaced_by_either(tmp_path):
    OutputFolder(tmp_path).write_text("pil.json", "{}")
    record = json.loads((tmp_path / RECORD_NAME).read_text())
    del record["pil.json"]["owner"]  # as the version before owners wrote it
    (tmp_path / RECORD_NAME).write_text(json.dumps(record))
    OutputFolder(tmp_path, owner="pil").write_text("pil.json", "[]")
    assert (tmp_path / "pil.json").read_text() == "[]"


def test_a_design_whose_source_is_another_designs_test_program_is_refused(tmp_path, capsys):
    document = json.loads(json.dumps(smc_design.load_design("pendulum_levant").document))
    (tmp_path / "pend.toml").write_text(_toml({**document, "name": "pend"}))
    (tmp_path / "clash.toml").write_text(_toml({**document, "name": "pend_test_vectors"}))
    out = str(tmp_path / "c")
    assert main(["codegen", str(tmp_path / "pend.toml"), "--out", out]) == 0
    program = (tmp_path / "c" / "pend_test_vectors.c").read_text()
    capsys.readouterr()
    assert main(["codegen", str(tmp_path / "clash.toml"), "--out", out]) == 2
    err = capsys.readouterr().err
    assert "pend_test_vectors.c was written for pend, not pend_test_vectors" in err
    assert "--force replaces it" in err
    assert (tmp_path / "c" / "pend_test_vectors.c").read_text() == program


def _toml(document: dict) -> str:
    import tomlkit

    return tomlkit.dumps(document)


def test_not_a_regular_file_is_never_written_over_even_forced(tmp_path):
    (tmp_path / "data.csv").mkdir()
    os.mkfifo(tmp_path / "pipe.csv")
    (tmp_path / "link.csv").symlink_to(tmp_path / "elsewhere.csv")
    folder = OutputFolder(tmp_path, force=True)
    for name in ("data.csv", "pipe.csv", "link.csv"):
        with pytest.raises(smc_design.DesignError, match="not a regular file"):
            folder.write_text(name, "x")
    assert stat.S_ISFIFO((tmp_path / "pipe.csv").lstat().st_mode)
    assert (tmp_path / "link.csv").is_symlink() and not (tmp_path / "elsewhere.csv").exists()


def test_a_corrupt_record_makes_nothing_the_toolkits(tmp_path):
    folder = OutputFolder(tmp_path)
    folder.write_text("a.txt", "1")
    (tmp_path / RECORD_NAME).write_text("{not json")
    with pytest.raises(OutputConflictError):
        folder.write_text("a.txt", "2")
    assert (tmp_path / "a.txt").read_text() == "1"


@pytest.mark.parametrize("command", ["codegen", "simulate", "run", "bounds"])
@pytest.mark.parametrize("where", [".", "..", "a_file"])
def test_out_the_working_folder_above_it_or_a_file_is_one_line(
    tmp_path, monkeypatch, capsys, command, where
):
    work = tmp_path / "work"
    work.mkdir()
    (work / "a_file").write_text("mine")
    (work / "keep.txt").write_text("mine")
    monkeypatch.chdir(work)
    assert main([command, "paper_nsmc", "--out", where]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("smc-design: error: --out: ") and where in err
    assert len(err.splitlines()) == 1
    assert sorted(p.name for p in work.iterdir()) == ["a_file", "keep.txt"]
    assert (work / "a_file").read_text() == "mine"


def test_cli_refuses_a_users_file_before_any_work_and_force_replaces_it(
    tmp_path, capsys, monkeypatch
):
    import smc_design.simulation.loop as simulation

    (tmp_path / "simulation.csv").write_text("my data\n")
    (tmp_path / "notes.txt").write_text("mine")

    def no_work(*args, **kwargs):
        raise AssertionError("the simulation ran before the output was checked")

    monkeypatch.setattr(simulation, "simulate", no_work)
    assert main(["simulate", "paper_nsmc", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "simulation.csv exists" in err and "--force replaces it" in err
    assert (tmp_path / "simulation.csv").read_text() == "my data\n"
    monkeypatch.undo()
    assert main(["simulate", "paper_nsmc", "--out", str(tmp_path), "--force", "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    assert len(files) == 5 and (tmp_path / "notes.txt").read_text() == "mine"
    assert (tmp_path / "simulation.csv").read_text().startswith("t,")


@pytest.mark.parametrize("kind", ["fifo", "device_link", "folder", "symlink"])
def test_tune_out_that_is_not_a_regular_file_is_refused_before_the_budget(
    tmp_path, capsys, monkeypatch, kind
):
    import smc_design.studies.tuning as tuning

    target = tmp_path / "tuned.toml"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "device_link":
        target.symlink_to("/dev/null")
    elif kind == "folder":
        target.mkdir()
    else:
        (tmp_path / "real.toml").write_text("mine")
        target.symlink_to(tmp_path / "real.toml")

    def no_work(*args, **kwargs):
        raise AssertionError("tuning ran before the output was checked")

    monkeypatch.setattr(tuning, "tune", no_work)
    assert main(["tune", "paper_nsmc", "--out", str(target), "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("smc-design: error: --out: ") and len(err.splitlines()) == 1
    assert os.path.lexists(target)
    if kind == "symlink":
        assert (tmp_path / "real.toml").read_text() == "mine"


def test_tune_out_in_a_missing_folder_is_created_before_the_work(tmp_path):
    folder, name = output_file(tmp_path / "new" / "deeper" / "tuned.toml")
    assert folder.path.is_dir() and name == "tuned.toml"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    assert main(["simulate", "paper_nsmc", "--out", str(locked)]) == 2
    assert "is not writable" in capsys.readouterr().err


def test_out_below_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "plain").write_text("x")
    assert main(["simulate", "paper_nsmc", "--out", str(tmp_path / "plain" / "sub")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("smc-design: error: --out: cannot create") and "\n" not in err


@pytest.mark.parametrize(
    "command",
    [
        ["codegen", "paper_nsmc"],
        ["simulate", "paper_nsmc"],
        ["run", "paper_nsmc"],
        ["tune", "paper_nsmc"],
        ["pil", "paper_nsmc"],
        ["bounds", "paper_nsmc"],
        ["robust", "paper_nsmc"],
        ["paper"],
    ],
)
@pytest.mark.parametrize("out", ["", "  "])
def test_an_empty_out_is_a_usage_error_of_every_command(command, out, capsys):
    """``--out ""`` ended codegen in an internal error; simulate, pil and bounds wrote
    nothing and run took it for the working folder."""
    assert main([*command, "--out", out]) == 2
    assert "--out: empty: name a folder" in capsys.readouterr().err
