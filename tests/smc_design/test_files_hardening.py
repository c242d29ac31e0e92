"""Output folders under hostile conditions: symbolic links inside the folder, records that are
not small regular files, full disks, kills, special filesystems, and files the user saves
while the toolkit writes. Nothing of the user's is ever replaced; every failure is one line.

Only names that older versions of `smc_design.output.files` had are imported at module level, so
that each test here fails on its own against an older version (they were all run so).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import smc_design
from smc_design.cli import main
from smc_design.core.errors import OutputWriteError
from smc_design.output import files
from smc_design.output.files import RECORD_NAME, OutputConflictError, OutputFolder, output_file

TEMPORARY = re.compile(r"\..+\.smc-tmp-[0-9a-f]{16}", re.DOTALL)


@contextlib.contextmanager
def deadline(seconds: float):
    """Fail a call that blocks (opening a FIFO, reading /dev/zero) instead of hanging."""

    def expire(signum, frame):
        raise TimeoutError(f"still blocked after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def leftovers(folder: Path) -> list[str]:
    """Hidden names other than the record: temporaries, of any pattern."""
    return sorted(
        p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != RECORD_NAME
    )


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("smc-design: error: --out: "), err
    return err


@pytest.fixture
def hashed_bytes(monkeypatch):
    """Fail as soon as more than 64 MiB are hashed (a huge user file read whole)."""
    real = hashlib.sha256
    total = [0]

    class Counting:
        def __init__(self, data=b""):
            self._digest = real()
            self.update(data)

        def update(self, data):
            total[0] += len(data)
            if total[0] > 64 << 20:
                raise AssertionError("a huge file was hashed")
            self._digest.update(data)

        def hexdigest(self):
            return self._digest.hexdigest()

    monkeypatch.setattr(hashlib, "sha256", Counting)
    return total


# --- 1. symbolic links inside the output folder are never followed ---------------------------


def test_a_subfolder_that_is_a_symlink_is_never_followed_even_forced(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "paper_nsmc.c").write_text("/* mine */\n")
    (tmp_path / "out" / "c").mkdir(parents=True)
    (tmp_path / "out" / "c" / "double").symlink_to(other)
    parent = OutputFolder(tmp_path / "out", force=True).folder("c")
    with pytest.raises(smc_design.DesignError, match=r"c/double is a symbolic link"):
        parent.folder("double").write_text("paper_nsmc.c", "/* generated */\n")
    assert (other / "paper_nsmc.c").read_text() == "/* mine */\n"
    assert sorted(p.name for p in other.iterdir()) == ["paper_nsmc.c"]


def test_run_force_into_a_symlinked_double_is_refused_before_any_work(
    tmp_path, capsys, monkeypatch
):
    import analysis.report

    other = tmp_path / "firmware"
    other.mkdir()
    (other / "paper_nsmc.c").write_text("/* mine */\n")
    (tmp_path / "out" / "c").mkdir(parents=True)
    (tmp_path / "out" / "c" / "double").symlink_to(other)

    def no_work(*args, **kwargs):
        raise AssertionError("the pipeline ran into a symbolic link")

    monkeypatch.setattr(analysis.report, "run_pipeline", no_work)
    assert main(["run", "paper_nsmc", "--out", str(tmp_path / "out"), "--force"]) == 2
    assert "double is a symbolic link" in one_line_error(capsys)
    assert (other / "paper_nsmc.c").read_text() == "/* mine */\n"


def test_the_output_folder_named_by_the_user_may_itself_be_a_link(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    OutputFolder(tmp_path / "link").folder("c").write_text("a.txt", "1")
    assert (tmp_path / "real" / "c" / "a.txt").read_text() == "1"


def test_a_record_that_links_to_another_folders_record_is_ignored(tmp_path):
    theirs, mine = tmp_path / "theirs", tmp_path / "mine"
    OutputFolder(theirs).write_text("a.txt", "generated\n")
    mine.mkdir()
    (mine / "a.txt").write_text("generated\n")  # the user's own copy
    (mine / RECORD_NAME).symlink_to(theirs / RECORD_NAME)
    record_before = (theirs / RECORD_NAME).read_bytes()
    with pytest.warns(UserWarning, match="symbolic link: ignored") as warned:
        folder = OutputFolder(mine)
        with pytest.raises(OutputConflictError, match=r"a\.txt exists"):
            folder.write_text("a.txt", "new\n")
        folder.write_text("b.txt", "new\n")  # its own record, a regular file, takes the name
    assert {w.filename for w in warned} == {__file__}  # the user's line, once
    assert len(warned) == 1
    assert (mine / "a.txt").read_text() == "generated\n"
    assert (theirs / RECORD_NAME).read_bytes() == record_before
    assert stat.S_ISREG((mine / RECORD_NAME).lstat().st_mode)
    assert (mine / "b.txt").read_text() == "new\n"


# --- 2. the record: small regular files only, never blocking, sizes before digests ----------


def make_record(kind: str, folder: Path) -> None:
    record = folder / RECORD_NAME
    record.unlink()
    if kind == "fifo":
        os.mkfifo(record)
    elif kind == "dev_zero_link":
        record.symlink_to("/dev/zero")
    elif kind == "device":
        try:
            os.mknod(record, stat.S_IFCHR | 0o600, os.makedev(1, 5))  # a /dev/zero of its own
        except OSError:
            pytest.skip("cannot make a device node here")
    elif kind == "oversized":  # valid, and it says a.txt is ours: too large to be trusted
        digest = hashlib.sha256(b"precious").hexdigest()
        record.write_text(json.dumps({"a.txt": digest, "pad": "x" * (2 << 20)}))
    else:
        raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["fifo", "dev_zero_link", "device", "oversized"])
def test_a_record_that_is_not_a_small_regular_file_is_ignored_with_a_warning(tmp_path, kind):
    folder = OutputFolder(tmp_path)
    folder.write_text("b.txt", "1")
    (tmp_path / "a.txt").write_text("precious")
    make_record(kind, tmp_path)
    with (
        deadline(5),
        pytest.warns(UserWarning, match="ignored"),
        pytest.raises(OutputConflictError),
    ):
        OutputFolder(tmp_path).write_text("a.txt", "generated")
    assert (tmp_path / "a.txt").read_text() == "precious"


@pytest.mark.parametrize("text", ["{not json", "[" * 200_000, '{"a.txt": [[["x"]]]}', "\xff"])
def test_a_record_that_is_not_a_record_makes_nothing_the_toolkits(tmp_path, text):
    OutputFolder(tmp_path).write_text("a.txt", "1")
    (tmp_path / RECORD_NAME).write_bytes(text.encode("latin-1"))
    with pytest.raises(OutputConflictError):
        OutputFolder(tmp_path).write_text("a.txt", "2")
    assert (tmp_path / "a.txt").read_text() == "1"


def test_a_record_that_is_a_folder_is_refused_before_any_work(tmp_path):
    (tmp_path / RECORD_NAME).mkdir()
    (tmp_path / RECORD_NAME / "keep").write_text("mine")
    with pytest.raises(smc_design.DesignError, match=r"\.smc-design-files\.json is a folder"):
        OutputFolder(tmp_path).check(["a.txt"])
    assert (tmp_path / RECORD_NAME / "keep").read_text() == "mine"


def test_a_huge_user_file_of_a_written_name_is_refused_without_reading_it(tmp_path, hashed_bytes):
    (tmp_path / "paper_nsmc.c").touch()
    os.truncate(tmp_path / "paper_nsmc.c", 64 << 30)  # 64 GiB, sparse
    with deadline(5), pytest.raises(OutputConflictError, match=r"paper_nsmc\.c exists"):
        OutputFolder(tmp_path).check(["paper_nsmc.c"])


def test_a_huge_file_over_a_recorded_one_is_refused_on_its_size(tmp_path, hashed_bytes):
    folder = OutputFolder(tmp_path)
    folder.write_text("paper_nsmc.c", "/* generated */\n")
    os.truncate(tmp_path / "paper_nsmc.c", 64 << 30)  # the user's now
    with deadline(5), pytest.raises(OutputConflictError, match=r"paper_nsmc\.c exists"):
        folder.write_text("paper_nsmc.c", "/* generated again */\n")
    assert (tmp_path / "paper_nsmc.c").stat().st_size == 64 << 30


def test_the_record_keeps_sizes_and_older_records_are_still_read(tmp_path):
    folder = OutputFolder(tmp_path)
    folder.write_text("a.txt", "12345")
    entry = json.loads((tmp_path / RECORD_NAME).read_text())["a.txt"]
    assert entry == {"size": 5, "sha256": hashlib.sha256(b"12345").hexdigest(), "owner": ""}
    old = {"a.txt": hashlib.sha256(b"12345").hexdigest()}  # a record of an older version
    (tmp_path / RECORD_NAME).write_text(json.dumps(old))
    folder.write_text("a.txt", "678")
    assert (tmp_path / "a.txt").read_text() == "678"


# --- 3. full disks and kills ----------------------------------------------------------------


def failing_writer(code: int):
    def write(result, path):
        Path(path).write_text("t,x\n0,")  # half a file, then the disk is full
        raise OSError(code, os.strerror(code))

    return write


@pytest.mark.parametrize(
    ("code", "status", "words"),
    [
        (errno.ENOSPC, 1, "no space left in"),
        (errno.EDQUOT, 1, "no space left in"),
        (errno.EIO, 1, "cannot write"),
        (errno.EROFS, 2, "cannot write"),
        (errno.ENAMETOOLONG, 2, "cannot write"),
    ],
)
def test_a_write_failure_is_one_line_leaves_nothing_and_a_rerun_works(
    tmp_path, capsys, monkeypatch, code, status, words
):
    from smc_design.simulation.loop import SimulationResult

    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    monkeypatch.setattr(SimulationResult, "to_csv", failing_writer(code))
    assert main(["simulate", "paper_nsmc", "--out", str(out)]) == status
    err = one_line_error(capsys)
    assert words in err and f"{out}" in err and "simulation.csv" in err
    assert "internal error" not in err
    assert leftovers(out) == [] and not (out / "simulation.csv").exists()
    monkeypatch.undo()  # space freed
    assert main(["simulate", "paper_nsmc", "--out", str(out)]) == 0
    assert (out / "simulation.csv").read_text().startswith("t,")
    assert (out / "notes.txt").read_text() == "mine" and leftovers(out) == []


@pytest.mark.parametrize("failing_call", range(1, 8))
def test_a_full_disk_at_any_rename_leaves_whole_files_and_the_rerun_is_not_refused(
    tmp_path, monkeypatch, failing_call
):
    names = ["a.c", "b.c", "c.c", "d.c", "e.c"]
    OutputFolder(tmp_path).write_files({n: f"old {n}\n" for n in names})
    calls = [0]
    real_replace = os.replace

    def replace(*args, **kwargs):
        calls[0] += 1
        if calls[0] == failing_call:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_replace(*args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    with contextlib.suppress(OutputWriteError):  # the last call (the record, settled) may pass
        OutputFolder(tmp_path).write_files({n: f"new {n}\n" for n in names})
    monkeypatch.undo()
    assert leftovers(tmp_path) == []
    for n in names:
        assert (tmp_path / n).read_text() in (f"old {n}\n", f"new {n}\n")
    OutputFolder(tmp_path).write_files({n: f"newer {n}\n" for n in names})  # not refused
    assert all((tmp_path / n).read_text() == f"newer {n}\n" for n in names)


def no_space_to_rename(monkeypatch):
    def replace(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize("command", ["codegen", "run"])
def test_codegen_and_run_on_a_full_disk_are_one_line_and_the_rerun_works(
    tmp_path, capsys, monkeypatch, command
):
    out = tmp_path / "out"
    no_space_to_rename(monkeypatch)
    assert main([command, "paper_nsmc", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after run's progress lines
    assert err.startswith(f"smc-design: error: --out: no space left in {out}"), err
    assert [p for p in out.rglob(".*") if p.name != RECORD_NAME] == []
    monkeypatch.undo()  # space freed
    assert main([command, "paper_nsmc", "--out", str(out)]) == 0
    assert [p for p in out.rglob(".*") if p.name != RECORD_NAME] == []


def test_no_space_for_a_package_is_one_line_naming_the_folder(tmp_path, monkeypatch):
    def replace(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(
        OutputWriteError, match="out: no space left in " + re.escape(f"{tmp_path}")
    ) as caught:
        OutputFolder(tmp_path).write_files({"a.c": "1", "b.c": "2"})
    assert caught.value.errno == errno.ENOSPC and len(str(caught.value).splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_any_failure_while_staging_removes_every_temporary(tmp_path):
    with pytest.raises(UnicodeEncodeError):
        OutputFolder(tmp_path).write_files({"a.c": "fine", "b.c": "\ud800 not encodable"})
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_temporaries_are_named_in_one_distinctive_pattern(tmp_path):
    from smc_design.output.files import atomic_path

    seen = []

    def writer(path):
        seen.append(Path(path).name)
        with atomic_path(path) as inner:  # as save_figure does
            seen.append(inner.name)
            inner.write_text("x")

    OutputFolder(tmp_path).save("bounds.png", writer)
    assert [bool(TEMPORARY.fullmatch(n)) for n in seen] == [True, True]
    assert seen[0].startswith(".bounds.png.") and leftovers(tmp_path) == []


KILLED_WRITER = textwrap.dedent(
    """
    import sys
    from smc_design.output.files import OutputFolder, atomic_path

    def writer(path):
        with atomic_path(path) as inner:
            inner.write_bytes(b"half a figure")
            print("writing", flush=True)
            sys.stdin.read()  # until killed

    OutputFolder(sys.argv[1]).save("bounds.png", writer)
    """
)


def test_temporaries_of_a_killed_run_are_removed_when_the_folder_is_opened_next(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    users = [".paper_nsmc.c.8du45kwu", ".bounds.png.6wluiq49.tmp", "notes.smc-tmp-0a1b2c3d"]
    users += [".x.smc-tmp-0a1b2c3d.bak", ".y.smc-tmp-0A1B2C3D"]
    # names of the temporaries' shape that the toolkit did not make (their tag is wrong):
    # every command had removed them when it opened the folder
    users += [".notes.smc-tmp-deadbeef", ".paper_nsmc.c.smc-tmp-0a1b2c3d4e5f6a7b"]
    for name in users:  # the user's, however they look: never removed
        (out / name).write_text("mine")
    child = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=Path(smc_design.__file__).parent.parent,
    )
    try:
        assert child.stdout.readline() == b"writing\n"  # the event: it is inside the write
        child.kill()
    finally:
        child.wait()
        child.stdin.close()
        child.stdout.close()
    stale = [n for n in leftovers(out) if n not in users]
    assert len(stale) == 2 and all(TEMPORARY.fullmatch(n) for n in stale)
    OutputFolder(out)
    assert leftovers(out) == sorted(n for n in users if n.startswith("."))
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [users[2]]


def test_a_temporary_being_written_is_kept_when_the_folder_is_opened_meanwhile(tmp_path):
    def writer(path):
        Path(path).write_text("mine, in progress")
        OutputFolder(tmp_path)  # another run opens the folder: the temporary is locked
        assert Path(path).read_text() == "mine, in progress"

    OutputFolder(tmp_path).save("a.txt", writer)
    assert (tmp_path / "a.txt").read_text() == "mine, in progress"


# --- 4. special filesystems and names too long ------------------------------------------------


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="no /proc")
@pytest.mark.parametrize("where", ["/proc", "/proc/self/net"])
def test_out_in_proc_is_one_line_before_any_work(tmp_path, capsys, monkeypatch, where):
    import analysis.bounds

    def no_work(*args, **kwargs):
        raise AssertionError("the bounds were computed before the folder was checked")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(analysis.bounds, "compute_bounds", no_work)
    assert main(["bounds", "paper_nsmc", "--out", where]) == 2
    err = one_line_error(capsys)
    assert f"cannot write in {where}" in err or f"{where} is not writable" in err


def test_an_out_longer_than_the_system_allows_is_one_line(tmp_path, capsys):
    assert main(["simulate", "paper_nsmc", "--out", str(tmp_path / ("a" * 300))]) == 2
    assert "File name too long" in one_line_error(capsys)
    with pytest.raises(smc_design.DesignError, match=r"out: .*File name too long"):
        output_file(tmp_path / ("a" * 300) / "tuned.toml")
    with pytest.raises(smc_design.DesignError, match=r"out: .*File name too long"):
        output_file(tmp_path / ("t" * 300))


def test_a_long_name_the_system_allows_is_written(tmp_path):
    name = "n" * 250 + ".c"  # its temporary would be too long: it is cut short
    OutputFolder(tmp_path).write_files({name: "1"})
    OutputFolder(tmp_path).write_text(name, "2")
    assert (tmp_path / name).read_text() == "2" and leftovers(tmp_path) == []


# --- 5. a file the user saves while the toolkit writes ------------------------------------------


def no_renameat2(monkeypatch):
    monkeypatch.setattr(files, "_renameat2_noreplace", lambda *a: False, raising=False)


def no_hard_links(monkeypatch):
    no_renameat2(monkeypatch)

    def link(*args, **kwargs):
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))

    monkeypatch.setattr(os, "link", link)


RENAMES = {"renameat2": lambda m: None, "link": no_renameat2, "check_then_rename": no_hard_links}


@pytest.mark.parametrize("rename", RENAMES)
def test_a_file_the_user_saves_while_the_toolkit_writes_is_kept(tmp_path, monkeypatch, rename):
    RENAMES[rename](monkeypatch)
    folder = OutputFolder(tmp_path)

    def draw(path):
        Path(path).write_bytes(b"our figure")
        (tmp_path / "trajectory.png").write_bytes(b"the user's figure")  # saved meanwhile

    with pytest.raises(OutputConflictError, match=r"trajectory\.png appeared while"):
        folder.save("trajectory.png", draw)
    assert (tmp_path / "trajectory.png").read_bytes() == b"the user's figure"
    assert leftovers(tmp_path) == []
    with pytest.raises(OutputConflictError, match=r"trajectory\.png exists"):
        folder.write_text("trajectory.png", "again")  # the record did not take it as ours
    folder.write_text("other.png", "fine")  # a plain new file still goes in this way
    assert (tmp_path / "other.png").read_text() == "fine"


@pytest.mark.parametrize("force", [False, True])
def test_a_file_edited_while_the_toolkit_replaces_it_is_kept(tmp_path, force):
    if force:
        (tmp_path / "a.txt").write_text("the user's")
    else:
        OutputFolder(tmp_path).write_text("a.txt", "ours")

    def write(path):
        Path(path).write_text("new")
        (tmp_path / "a.txt").write_text("the user's, edited meanwhile")

    with pytest.raises(OutputConflictError, match=r"a\.txt changed while"):
        OutputFolder(tmp_path, force=force).save("a.txt", write)
    assert (tmp_path / "a.txt").read_text() == "the user's, edited meanwhile"
    assert leftovers(tmp_path) == []


def test_a_link_put_where_a_forced_file_stood_is_kept(tmp_path):
    (tmp_path / "a.txt").write_text("the user's")

    def write(path):
        Path(path).write_text("new")
        (tmp_path / "a.txt").unlink()
        (tmp_path / "a.txt").symlink_to(tmp_path / "elsewhere")

    with pytest.raises(smc_design.DesignError, match=r"a\.txt exists and is not a regular file"):
        OutputFolder(tmp_path, force=True).save("a.txt", write)
    assert (tmp_path / "a.txt").is_symlink()


def test_simulate_keeps_a_figure_the_user_saves_while_it_draws(tmp_path, capsys, monkeypatch):
    import smc_design.figures.trajectories as plotting

    out = tmp_path / "out"
    real_save = plotting.save_figure

    def save_figure(figure, path, *args, **kwargs):
        if Path(path).name.startswith(".trajectory.png."):
            (out / "trajectory.png").write_bytes(b"the user's figure")
        return real_save(figure, path, *args, **kwargs)

    monkeypatch.setattr(plotting, "save_figure", save_figure)
    assert main(["simulate", "paper_nsmc", "--out", str(out)]) == 2
    assert "trajectory.png appeared while smc-design was writing" in one_line_error(capsys)
    assert (out / "trajectory.png").read_bytes() == b"the user's figure"
    assert leftovers(out) == []


@pytest.mark.parametrize("what", ["write", "open"])
def test_ctrl_c_as_a_temporary_is_made_leaves_none(tmp_path, monkeypatch, what):
    """A Ctrl-C between a temporary's creation and the block that removes it left a 0-byte
    .<name>.smc-tmp-* behind (1 interrupted codegen in 10): held until that block runs."""
    import signal

    from smc_design.output import files

    made = files._create_temporary

    def interrupted(folder, name):
        made_now = made(folder, name)
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the temporary is being made
        return made_now

    folder = files.OutputFolder(tmp_path) if what == "write" else None
    monkeypatch.setattr(files, "_create_temporary", interrupted)
    with pytest.raises(KeyboardInterrupt):
        if folder is not None:
            folder.write_text("law.txt", "u = -k*s")
        else:
            files.OutputFolder(tmp_path)  # its write check makes a temporary too
    assert not [p.name for p in tmp_path.iterdir() if files.is_temporary_name(p.name)]
    assert not (tmp_path / "law.txt").exists()


@pytest.mark.parametrize("number", ["SIGINT", "SIGTERM"])
@pytest.mark.slow
def test_a_signal_between_a_packages_renames_leaves_it_whole_and_recorded(
    tmp_path, monkeypatch, capsys, number
):
    """A Ctrl-C or a kill (SIGTERM) between two renames of a package left it half old, half
    new, and the file renamed before it out of the record: every later run was refused.
    Held until the record is settled: the package is the new one, whole, and the next run
    writes into it."""
    import signal

    from smc_design.output import files

    out = tmp_path / "firmware"
    assert main(["codegen", "paper_nsmc", "--out", str(out)]) == 0
    old = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    real_replace, renamed = files.os.replace, []

    def replace(source, target, **kwargs):
        real_replace(source, target, **kwargs)
        if target == RECORD_NAME:
            return
        renamed.append(target)
        if len(renamed) == 1:
            os.kill(os.getpid(), getattr(signal, number))  # between the first and second

    monkeypatch.setattr(files.os, "replace", replace)
    text = (Path(smc_design.__file__).parent / "designs" / "paper_nsmc.toml").read_text()
    design = tmp_path / "paper_nsmc.toml"  # the same package, other numbers
    design.write_text(text.replace("k1 = 10", "k1 = 12", 1))
    assert main(["codegen", str(design), "--out", str(out)]) == (130 if number == "SIGINT" else 143)
    assert len(renamed) > 1  # the signal waited for the other renames
    monkeypatch.setattr(files.os, "replace", real_replace)
    new = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    changed = [name for name in old if new[name] != old[name]]
    assert "paper_nsmc.c" in changed and "paper_nsmc.json" in changed  # new, both of them
    capsys.readouterr()
    assert main(["codegen", "paper_nsmc", "--out", str(out)]) == 0  # not refused
    assert not [p.name for p in out.iterdir() if files.is_temporary_name(p.name)]


@pytest.mark.slow
def test_a_kill_after_the_package_waits_for_the_fmu_built_from_it(tmp_path, monkeypatch):
    """A SIGTERM after the package was in place and before its FMU was written left the new
    package beside the old FMU: the two are written with the signals held."""
    import signal

    pytest.importorskip("fmpy")
    out = tmp_path / "firmware"
    assert main(["codegen", "paper_nsmc", "--target", "fmu", "--out", str(out)]) == 0
    old_fmu = (out / "paper_nsmc.fmu").read_bytes()
    real_replace = files.os.replace

    def replace(source, target, **kwargs):
        real_replace(source, target, **kwargs)
        if target == "paper_nsmc.json":  # the package's last file
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(files.os, "replace", replace)
    text = (Path(smc_design.__file__).parent / "designs" / "paper_nsmc.toml").read_text()
    design = tmp_path / "paper_nsmc.toml"
    design.write_text(text.replace("k1 = 10", "k1 = 12", 1))
    assert main(["codegen", str(design), "--target", "fmu", "--out", str(out)]) == 143
    assert (out / "paper_nsmc.fmu").read_bytes() != old_fmu  # the new one, with the package
    assert '"k1": 12' in (out / "paper_nsmc.json").read_text()


@pytest.mark.parametrize("what", ["link", "file"])
def test_run_refuses_what_stands_at_its_c_folders_before_any_step(tmp_path, capsys, what):
    """A link at c/ or a file at c/double was found only by the codegen step, after every
    other step had run: exit 1 and a report saying codegen FAILED."""
    out = tmp_path / "out"
    if what == "link":
        (tmp_path / "elsewhere").mkdir()
        out.mkdir()
        (out / "c").symlink_to(tmp_path / "elsewhere")
    else:
        (out / "c").mkdir(parents=True)
        (out / "c" / "double").write_text("mine")
    assert main(["run", "paper_nsmc", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "symbolic link" in err or "exists and is not a folder" in err
    assert not (out / "report.md").exists()
    if what == "link":
        assert not list((tmp_path / "elsewhere").iterdir())


RECORD_RACER = textwrap.dedent(
    """
    import sys
    from smc_design.output.files import OutputFolder

    folder = OutputFolder(sys.argv[1])
    for i in range(150):
        folder.write_text(sys.argv[2] + ".txt", sys.argv[2] + " " + str(i) + "\\n")
    """
)


def test_two_writers_into_one_folder_keep_each_others_record(tmp_path):
    """The record was read, changed and written without a lock: one writer's entries were
    written over by the other's, and the next write of a file the toolkit had written was
    refused as the user's."""
    out = tmp_path / "out"
    out.mkdir()
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", RECORD_RACER, str(out), tag],
            cwd=Path(smc_design.__file__).parent.parent,
            stderr=subprocess.PIPE,
        )
        for tag in ("a", "b")
    ]
    errors = [w.communicate()[1].decode() for w in writers]
    assert [w.returncode for w in writers] == [0, 0], errors
    OutputFolder(out).write_text("a.txt", "again")  # still the toolkit's own: not refused
    OutputFolder(out).write_text("b.txt", "again")


def test_a_sub_folder_removes_nothing_of_its_parent(tmp_path):
    root = OutputFolder(tmp_path / "made" / "out")
    root.folder("c").remove_if_unused()  # had no `created`: AttributeError
    assert (tmp_path / "made" / "out" / "c").is_dir()
    (tmp_path / "made" / "out" / "c").rmdir()
    root.remove_if_unused()
    assert not (tmp_path / "made").exists()
