"""Outputs onto special files and interruption (issue 14, parts 1 and 2).

Outputs: only regular files or new names are written; a symbolic link is written through to the file it names
(the link stays a link); a folder, device, FIFO or socket is refused in one line, exit 2, nothing written, no
temporary left; ``-`` is refused too (packmj writes whole files, not streams). Real devices are never touched: a
FIFO, a symlink and a folder in tmp_path, and ``st_mode`` unit tests for devices and sockets.

Signals: SIGINT / SIGTERM end a run with one stderr line ``packmj: interrupted``, exit 130 / 143, no ``*.tmp``
left, earlier outputs as they were (all or nothing). Checked on real processes killed at many points of their run
and of their write phase: a few ``python -m packmj`` runs (the program as users start it: ~3 s of imports each on
this machine) and many forked children of the test process that run ``packmj.cli.main`` with packmj already
imported (the same handlers, real signals, real files; no import cost, so that 30+ cases fit in a modest time).
A run is signalled only once main has installed its handlers (read from /proc: SigCgt), as the program handles
signals from then on; Linux only.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

import pandas as pd
import pytest

import packmj as pm
import packmj.cli as cli
import packmj.cli.simulate as cli_simulate
from packmj.cli import Terminated, main
from packmj.errors import PackmjError
from packmj.files import (
    all_or_nothing,
    file_kind,
    interrupt,
    interrupts_held,
    make_dir,
    output_target,
    reset_interruption,
    write_all_atomic,
    write_atomic,
)

ROOT = Path(__file__).resolve().parents[1]
PACK = ROOT / "models" / "default_pack.toml"
C3D = ROOT / "tests" / "data" / "walking2.c3d"
INTERRUPTED = "packmj: interrupted\n"
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}
LINUX = Path("/proc/self/status").is_file() and hasattr(os, "fork") and hasattr(os, "mkfifo")
needs_linux = pytest.mark.skipif(not LINUX, reason="needs fork, mkfifo and /proc (Linux)")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def refused(capsys, argv, *expect):
    code, out, err = run(capsys, *argv)
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("packmj: error: "), err
    for e in expect:
        assert e in lines[0], lines[0]
    return lines[0]


def tmp_files(folder: Path) -> list[Path]:
    """Temporaries and the backups of an all-or-nothing block."""
    return [p for p in folder.rglob("*") if p.name.endswith((".tmp", ".bak"))]


# ================================================================================ part 1: special output paths


@needs_linux
def test_output_onto_a_fifo_is_refused_and_stays_a_fifo(tmp_path, capsys):
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    line = refused(capsys, ["gait", fifo], f"{fifo}: is a FIFO (named pipe)", "expected a regular file")
    assert "\n" not in line
    trunk = tmp_path / "trunk.csv"
    assert main(["gait", str(trunk), "--cycles", "1"]) == 0
    capsys.readouterr()
    refused(capsys, ["simulate", trunk, "--pack", PACK, "--out", fifo], "is a FIFO")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert not tmp_files(tmp_path) and sorted(p.name for p in tmp_path.iterdir()) == ["f.csv", "trunk.csv"]


@needs_linux
def test_rig_data_onto_a_fifo_is_refused_when_written(tmp_path, capsys):
    """rig simulate names no output up front: the write refuses it, still before anything is written."""
    fifo = tmp_path / "rig.csv"
    os.mkfifo(fifo)
    refused(capsys, ["rig", "simulate", PACK, "--out", fifo, "--runs", "1:10", "--periods", "2"], "is a FIFO")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and not tmp_files(tmp_path)


@needs_linux
def test_output_folder_onto_a_fifo_is_refused(tmp_path, capsys):
    fifo = tmp_path / "out"
    os.mkfifo(fifo)
    refused(capsys, ["replay", C3D, "--pack", PACK, "--out", fifo], f"{fifo}: exists and is a FIFO (named pipe), "
            "not a folder; expected an output folder")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_output_onto_a_folder_is_refused(tmp_path, capsys):
    d = tmp_path / "d.csv"
    d.mkdir()
    refused(capsys, ["gait", d], f"{d}: is a folder; expected a regular file or a new file name")
    refused(capsys, ["report", tmp_path, "--out", d], "is a folder")
    assert d.is_dir() and not any(d.iterdir()) and not tmp_files(tmp_path)


def test_output_through_a_symlink_writes_its_target_and_keeps_the_link(tmp_path, capsys):
    real = tmp_path / "data" / "real.csv"
    real.parent.mkdir()
    real.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(Path("data") / "real.csv")  # relative, as users make them
    code, out, err = run(capsys, "gait", link, "--cycles", "1")
    assert code == 0 and err == "" and f"wrote {link}" in out
    assert link.is_symlink() and os.readlink(link) == str(Path("data") / "real.csv")
    assert real.read_text().startswith("time_s,") and not tmp_files(tmp_path)
    new = tmp_path / "new.csv"  # a link to a file not there yet: the file is made, the link resolves
    dangling = tmp_path / "dangling.csv"
    dangling.symlink_to(new)
    assert run(capsys, "gait", dangling, "--cycles", "1")[0] == 0
    assert dangling.is_symlink() and new.is_file() and not new.is_symlink()


@needs_linux
def test_symlink_to_a_fifo_folder_missing_folder_or_loop_is_refused(tmp_path, capsys):
    fifo, d = tmp_path / "fifo", tmp_path / "dir"
    os.mkfifo(fifo)
    d.mkdir()
    cases = {"to_fifo.csv": (fifo, "links to", "a FIFO (named pipe); expected a link to a regular file"),
             "to_dir.csv": (d, "links to", "a folder; expected a link to a regular file"),
             "to_nowhere.csv": (tmp_path / "no" / "x.csv", "output folder", "does not exist")}
    for name, (target, *expect) in cases.items():
        (tmp_path / name).symlink_to(target)
        refused(capsys, ["gait", tmp_path / name], f"{tmp_path / name}: ", *expect)
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    refused(capsys, ["gait", tmp_path / "a"], "a symbolic link that does not resolve (a loop)")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and not any(d.iterdir()) and not tmp_files(tmp_path)


def test_dash_is_standard_output_for_one_table_and_refused_elsewhere(tmp_path, capsys, monkeypatch):
    """gait and simulate write their one table to standard output (and nothing else there); every other output
    refuses -, and ./- is a file called -."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "gait", "-", "--cycles", "1", "--rate", "100")
    gait = pd.read_csv(io.StringIO(out))
    assert code == 0 and err == "" and list(gait.columns) == list(pm.TRUNK_COLUMNS) and len(gait) > 100
    assert not list(tmp_path.iterdir())
    (tmp_path / "g.csv").write_text(out)
    code, out, err = run(capsys, "simulate", "g.csv", "--pack", PACK, "--out", "-", "--quiet")
    resp = pd.read_csv(io.StringIO(out))
    assert code == 0 and err == "" and list(resp.columns[:len(pm.OUTPUT_COLUMNS)]) == list(pm.OUTPUT_COLUMNS)
    assert len(resp) == len(gait) and sorted(p.name for p in tmp_path.iterdir()) == ["g.csv"]
    refused(capsys, ["rig", "simulate", PACK, "--out", "-"], "-: standard output is not an output of packmj",
            "./- for a file")
    refused(capsys, ["replay", C3D, "--pack", PACK, "--out", "-"], "expected an output folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.csv"]
    assert run(capsys, "gait", "./-", "--cycles", "1", "--rate", "100")[0] == 0
    assert (tmp_path / "-").read_text() == (tmp_path / "g.csv").read_text()  # the same table, byte for byte


@pytest.mark.parametrize("kind,mode", [("a character device", stat.S_IFCHR | 0o666),
                                       ("a block device", stat.S_IFBLK | 0o660),
                                       ("a socket", stat.S_IFSOCK | 0o777),
                                       ("a FIFO (named pipe)", stat.S_IFIFO | 0o644)])
def test_a_device_or_socket_is_refused_by_its_stat_mode(tmp_path, monkeypatch, kind, mode):
    """/dev/null-style outputs: what lstat says decides (no real device is touched)."""
    assert file_kind(mode) == kind
    path = tmp_path / "null"
    real_lstat = os.lstat
    monkeypatch.setattr(os, "lstat", lambda p, *a, **k: os.stat_result((mode, *real_lstat(tmp_path)[1:]))
                        if Path(p) == path else real_lstat(p, *a, **k))
    with pytest.raises(PackmjError, match=re.escape(f"null: is {kind}; expected a regular file or a new file name")):
        output_target(path)
    with pytest.raises(PackmjError, match=re.escape(f"is {kind}")):
        write_atomic(path, lambda tmp: Path(tmp).write_text("x"))
    assert not list(tmp_path.iterdir())


@needs_linux
def test_a_special_file_among_the_outputs_is_refused_before_anything_is_written(tmp_path):
    good, fifo = tmp_path / "good.csv", tmp_path / "fifo.csv"
    good.write_text("before")
    os.mkfifo(fifo)
    called = []
    with pytest.raises(PackmjError, match="fifo.csv: is a FIFO"):
        write_all_atomic({good: lambda tmp: called.append(tmp), fifo: lambda tmp: called.append(tmp)})
    assert not called and good.read_text() == "before" and not tmp_files(tmp_path)


@needs_linux
def test_a_target_swapped_for_a_fifo_while_writing_is_refused_at_the_rename(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("a before")

    def swap(tmp):
        Path(tmp).write_text("new b")
        os.mkfifo(b)  # b was a new name when checked; now it is a FIFO

    with pytest.raises(PackmjError, match="b.csv: became a FIFO"):
        write_all_atomic({a: lambda tmp: Path(tmp).write_text("new a"), b: swap})
    assert a.read_text() == "a before" and stat.S_ISFIFO(os.lstat(b).st_mode) and not tmp_files(tmp_path)


# ================================================================================ part 2: interruption, in-process


def test_an_interrupted_writer_leaves_no_temporary_and_earlier_outputs(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("a before")
    b.write_text("b before")

    def cut(tmp):
        Path(tmp).write_text("half")
        raise Terminated

    with pytest.raises(Terminated):
        write_all_atomic({a: lambda tmp: Path(tmp).write_text("new a"), b: cut})
    assert a.read_text() == "a before" and b.read_text() == "b before" and not tmp_files(tmp_path)


def _steps(tmp_path: Path, stop=None):
    """Three writes in steps, as demo does: a file replaced, a folder made with a new file in it, a file made."""
    (tmp_path / "old.csv").write_text("old before")
    write_atomic(tmp_path / "old.csv", lambda tmp: Path(tmp).write_text("old new"))
    make_dir(tmp_path / "sub" / "deeper")
    write_atomic(tmp_path / "sub" / "deeper" / "a.csv", lambda tmp: Path(tmp).write_text("a"))
    if stop is not None:
        raise stop
    write_atomic(tmp_path / "b.csv", lambda tmp: Path(tmp).write_text("b"))


@pytest.mark.parametrize("stop", [Terminated(), KeyboardInterrupt(), PackmjError("bad")], ids=type)
def test_a_block_of_writes_that_fails_leaves_everything_as_it_was(tmp_path, stop):
    (tmp_path / "old.csv").write_text("old before")
    inode = (tmp_path / "old.csv").stat().st_ino
    with pytest.raises(type(stop)), all_or_nothing():
        _steps(tmp_path, stop)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]
    assert (tmp_path / "old.csv").read_text() == "old before" and (tmp_path / "old.csv").stat().st_ino == inode


def test_a_block_of_writes_that_succeeds_keeps_them_all_and_no_backup(tmp_path):
    with all_or_nothing():
        _steps(tmp_path)
    assert (tmp_path / "old.csv").read_text() == "old new" and (tmp_path / "b.csv").read_text() == "b"
    assert (tmp_path / "sub" / "deeper" / "a.csv").read_text() == "a" and not tmp_files(tmp_path)


def test_a_nested_block_is_undone_with_the_outer_one(tmp_path):
    with pytest.raises(Terminated), all_or_nothing():
        with all_or_nothing():
            _steps(tmp_path)
        assert (tmp_path / "b.csv").exists()
        raise Terminated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"] and (tmp_path / "old.csv").read_text() == \
        "old before"


def test_a_writer_that_writes_atomically_onto_its_temporary_leaves_nothing(tmp_path):
    """write_c3d writes atomically too: called on write_all_atomic's temporary, that is not an output to undo."""
    (tmp_path / "t.c3d").write_text("before")
    with pytest.raises(Terminated), all_or_nothing():
        write_atomic(tmp_path / "t.c3d", lambda tmp: write_atomic(tmp, lambda t2: Path(t2).write_text("new")))
        assert (tmp_path / "t.c3d").read_text() == "new"
        raise Terminated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.c3d"] and (tmp_path / "t.c3d").read_text() == "before"


def test_a_folder_someone_else_filled_is_not_removed(tmp_path):
    with pytest.raises(Terminated), all_or_nothing():
        make_dir(tmp_path / "made")
        (tmp_path / "made" / "theirs.txt").write_text("not ours")
        raise Terminated
    assert (tmp_path / "made" / "theirs.txt").read_text() == "not ours"


def test_an_interruption_a_library_swallows_still_stops_the_writes(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("before")

    def swallowing(tmp):
        Path(tmp).write_text("new")
        try:
            interrupt(KeyboardInterrupt())  # what the SIGINT handler does
        except BaseException:  # noqa: BLE001 - the library that swallows it
            pass

    try:
        with pytest.raises(KeyboardInterrupt):
            write_all_atomic({a: swallowing})
        with pytest.raises(KeyboardInterrupt):  # and every later write, until the run is over
            write_atomic(tmp_path / "later.csv", lambda tmp: Path(tmp).write_text("x"))
    finally:
        reset_interruption()
    assert a.read_text() == "before" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_an_interruption_inside_a_held_section_waits_for_its_end():
    done = []
    try:
        with pytest.raises(Terminated):
            with interrupts_held():
                interrupt(Terminated())
                done.append("renames")  # not cut
        assert done == ["renames"]
    finally:
        reset_interruption()


def _signalling(signum, *, swallow=False):
    """A stand-in for the walking generator that signals its own process (as kill would) and goes on working."""
    real = cli_simulate.walking_trunk_motion

    def gen(*a, **k):
        try:
            os.kill(os.getpid(), signum)
            for _ in range(100):  # the handler runs between these steps
                time.sleep(0.001)
        except BaseException:  # noqa: BLE001
            if not swallow:
                raise
        return real(*a, **k)

    return gen


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("swallow", [False, True], ids=["raised", "swallowed"])
def test_main_says_interrupted_and_restores_the_handlers(tmp_path, capsys, monkeypatch, signum, swallow):
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach Python code in the main thread only")
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    out = tmp_path / "g.csv"
    out.write_text("before")
    monkeypatch.setattr(cli_simulate, "walking_trunk_motion", _signalling(signum, swallow=swallow))
    code, stdout, err = run(capsys, "gait", out, "--cycles", "2")
    assert code == EXIT[signum] and err == INTERRUPTED and "wrote" not in stdout
    assert out.read_text() == "before" and not tmp_files(tmp_path)
    assert {s: signal.getsignal(s) for s in before} == before
    monkeypatch.undo()
    assert run(capsys, "gait", out, "--cycles", "1")[:3:2] == (0, "")  # the next run is not interrupted


def test_a_bad_input_after_no_signal_is_still_one_error_line(tmp_path, capsys):
    refused(capsys, ["gait", tmp_path / "g.csv", "--cycles", "0"], "--cycles 0: expected at least 1 cycle")


# ================================================================================ part 2: real processes, signalled


def _caught(pid: int) -> bool:
    """Has the process installed its SIGTERM handler (main started)? From /proc/PID/status, SigCgt."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    line = next(x for x in text.splitlines() if x.startswith("SigCgt:"))
    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))


class Child:
    """One packmj run in its own process: ``python -m packmj`` (``real``) or a forked child running main."""

    def __init__(self, argv, cwd: Path, *, real: bool):
        self.out, self.err = cwd / ".stdout.log", cwd / ".stderr.log"
        argv = [str(a) for a in argv]
        if real:
            with open(self.out, "w") as o, open(self.err, "w") as e:
                self.proc = subprocess.Popen([sys.executable, "-m", "packmj", *argv], cwd=cwd, stdout=o, stderr=e)
            self.pid, self.code = self.proc.pid, None
            return
        self.proc, self.code = None, None
        term = signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the child starts as a fresh process would
        try:
            self.pid = os.fork()
            if self.pid == 0:  # the child: runs main and exits, never returns into pytest
                self._child(argv, cwd)
        finally:
            signal.signal(signal.SIGTERM, term)

    def _child(self, argv, cwd):
        code = 1
        try:
            os.chdir(cwd)
            signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a fresh process: main installs its own
            for fd, path in ((1, self.out), (2, self.err)):
                os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
            sys.stdout = open(1, "w", closefd=False)
            sys.stderr = open(2, "w", buffering=1, closefd=False)
            sys.argv = ["packmj", *argv]
            code = main()  # as the program calls it: handlers kept for the shutdown
        except BaseException:  # noqa: BLE001 - whatever escapes main is a failure the test reads on stderr
            traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)

    def poll(self):
        if self.code is None:
            if self.proc is not None:
                self.code = self.proc.poll()
            else:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    self.code = os.waitstatus_to_exitcode(status)
        return self.code

    def wait(self, timeout=120.0):
        t_end = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > t_end:
                os.kill(self.pid, signal.SIGKILL)
                raise AssertionError(f"packmj run {self.pid} did not end within {timeout} s")
            time.sleep(0.005)
        return self.code

    def wait_ready(self, timeout=120.0):
        t_end = time.monotonic() + timeout
        while not _caught(self.pid):
            if self.poll() is not None or time.monotonic() > t_end:
                raise AssertionError(f"packmj run ended or hung before main started: {self.stderr()}")
            time.sleep(0.002)

    def stderr(self) -> str:
        return self.err.read_text() if self.err.exists() else ""


def _outputs(folder: Path) -> dict[str, tuple[int, bytes]]:
    """{name: (inode, bytes)} of the outputs in a folder (not the logs)."""
    return {p.relative_to(folder).as_posix(): (p.stat().st_ino, p.read_bytes())
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.endswith(".log")}


#: Outputs that differ from run to run by design (dates in SVG metadata, recording ids).
UNSTABLE = (".svg", ".rrd")


def _signal_when(child: Child, folder: Path, when) -> bool:
    """Signal once main has its handlers: after ``when`` seconds, or ("write", s) s seconds after the first
    temporary output appears in the folder. False if the run had ended before it could be signalled."""
    child.wait_ready()
    if isinstance(when, tuple):
        t_end = time.monotonic() + 120.0
        while not (folder.is_dir() and any(n.endswith(".tmp") for n in os.listdir(folder))):
            if child.poll() is not None or time.monotonic() > t_end:
                return False
            time.sleep(0.001)
        when = when[1]
    time.sleep(when)
    return child.poll() is None


def _run_once(argv, cwd: Path, folder: Path, signum, when, real: bool) -> tuple[bool, int, str]:
    """(signalled, exit code, stderr) of one run signalled at ``when``."""
    child = Child(argv, cwd, real=real)
    try:
        sent = _signal_when(child, folder, when)
        if sent:
            os.kill(child.pid, signum)
        code = child.wait()
    finally:
        if child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait()
    return sent, code, child.stderr()


def _check_outputs(folder: Path, before: dict, reference: dict, made_by_run: bool) -> str:
    """All outputs as they were (inodes and bytes: "before"), none ("absent": the folder too if the run made it),
    or all replaced by complete ones, equal to the reference where runs are reproducible ("replaced")."""
    after = _outputs(folder) if folder.exists() else {}
    if not before and not after:
        assert not (made_by_run and folder.exists()), f"{folder}: the run made it and left it behind"
        return "absent"
    assert set(after) == set(before or reference), (sorted(after), sorted(before or reference))
    if before and all(after[n][0] == before[n][0] for n in before):
        assert all(after[n][1] == before[n][1] for n in before), "an earlier output changed in place"
        return "before"
    assert all(after[n][0] != before[n][0] for n in before), "some outputs replaced, others not"
    assert all(after[n][1] and (n.endswith(UNSTABLE) or reference[n] is None or after[n][1] == reference[n][1])
               for n in after), "a replaced output is not the complete one"
    return "replaced"


def interrupted_run(argv, cwd: Path, folder: Path, signum, when, *, real: bool, reference: dict,
                    made_by_run: bool = False) -> str:
    """Run, signal at ``when``, and check the contract: exit 130/143, stderr exactly ``packmj: interrupted``, no
    temporary file, outputs all or nothing (:func:`_check_outputs`). A run that ended before the signal reached it
    (exit 0, nothing on stderr: the machine was faster than the reference) must have written complete outputs;
    it is repeated with the signal earlier, at most twice."""
    for attempt in range(3):
        before = _outputs(folder) if folder.exists() else {}
        sent, code, err = _run_once(argv, cwd, folder, signum, when, real)
        assert not tmp_files(cwd), tmp_files(cwd)
        if code == 0 and err == "" and attempt < 2:  # finished first: complete outputs, then signal earlier
            _check_outputs(folder, {}, reference, False)
            when = (when[0], when[1] / 4) if isinstance(when, tuple) else when / 4
            continue
        assert sent and code == EXIT[signum] and err == INTERRUPTED, (sent, code, err)
        return _check_outputs(folder, before, reference, made_by_run and not before)
    raise AssertionError("unreachable")


@pytest.fixture(scope="module")
def refs(tmp_path_factory):
    """Reference runs, in-process (warm, so that their durations are a forked child's), with their outputs and
    durations."""
    import ezc3d  # noqa: F401 - imported here once, as every forked child finds it
    import matplotlib.pyplot  # noqa: F401

    base = tmp_path_factory.mktemp("refs")
    trunk = base / "trunk.csv"
    assert main(["gait", str(trunk), "--cycles", "20"]) == 0
    out = {}
    for name, argv in COMMANDS.items():
        folder = base / name
        folder.mkdir()
        argv = [str(a).replace("{trunk}", str(trunk)).replace("{out}", str(folder)) for a in argv]
        if name in ("simulate", "replay"):
            assert main(argv) == 0  # a first run pays for first uses (model compiles, the C3D reader)
        t0 = time.perf_counter()
        assert main(argv) == 0
        outputs = _outputs(folder)
        if name in VARYING:  # the demo's summaries carry wall times: complete, not equal
            outputs = dict.fromkeys(outputs)
        out[name] = (argv, folder, outputs, time.perf_counter() - t0)
    return out


#: The commands interrupted: a long trunk table (its write phase is long), rig data, a simulation and a replay
#: with several outputs written all-or-nothing ({out}: the output folder).
COMMANDS = {
    "gait": ["gait", "{out}/out.csv", "--cycles", "200"],
    "rig": ["rig", "simulate", PACK, "--out", "{out}/rig.csv"],
    "simulate": ["simulate", "{trunk}", "--pack", PACK, "--out", "{out}/response.csv"],
    "replay": ["replay", C3D, "--pack", PACK, "--out", "{out}", "--sim", "continuous", "--opensim"],
    "demo": ["demo", "--out", "{out}"],
}
#: Outputs whose bytes differ from run to run (timings): compared for completeness only.
VARYING = {"demo": None}


def _case_folder(tmp_path: Path, refs, name: str, *, fresh: bool):
    """The output folder of a case, holding a copy of the reference outputs (new inodes, same bytes), or new."""
    argv, ref_folder, reference, duration = refs[name]
    folder = tmp_path / "out"
    if not fresh:
        shutil.copytree(ref_folder, folder)
    elif name not in ("replay", "demo"):  # replay and demo make their folders; the others need one
        folder.mkdir()
    return [a.replace(str(ref_folder), str(folder)) for a in argv], folder, reference, duration


INT, TERM = signal.SIGINT, signal.SIGTERM
#: (command, signal, when, into a new folder): when is a fraction of the command's duration after main started,
#: or ("write", s): s seconds after its first temporary output appeared.
FORKED = [
    *[("gait", (INT, TERM)[i % 2], f, False) for i, f in enumerate((0.0, 0.05, 0.15, 0.3, 0.45, 0.6, 0.75))],
    *[("gait", s, ("write", d), False) for s, d in ((TERM, 0.0), (INT, 0.0), (TERM, 0.05), (INT, 0.15))],
    ("gait", TERM, 0.3, True), ("gait", INT, ("write", 0.0), True),
    *[("rig", s, f, False) for s, f in ((TERM, 0.0), (INT, 0.2), (TERM, 0.5), (INT, 0.7))],
    *[("simulate", s, f, False) for s, f in ((INT, 0.1), (TERM, 0.4), (INT, 0.7))],
    *[("replay", (TERM, INT)[i % 2], f, False) for i, f in enumerate((0.0, 0.15, 0.3, 0.45, 0.6))],
    *[("replay", s, ("write", 0.0), False) for s in (TERM, INT)],
    ("replay", INT, 0.2, True), ("replay", TERM, 0.5, True), ("replay", TERM, ("write", 0.0), True),
    *[("demo", s, f, False) for s, f in ((TERM, 0.2), (INT, 0.6), (TERM, 0.85), (INT, ("write", 0.0)))],
    ("demo", TERM, 0.7, True),
]


def _id(case) -> str:
    name, s, when, *fresh = case
    w = f"write+{when[1]:g}s" if isinstance(when, tuple) else f"at{when:g}"
    return f"{name}-{signal.Signals(s).name}-{w}" + ("-new_folder" if fresh and fresh[0] else "")


@needs_linux
@pytest.mark.parametrize("case", FORKED, ids=_id)
def test_forked_run_interrupted(tmp_path, refs, case):
    name, signum, when, fresh = case
    argv, folder, reference, duration = _case_folder(tmp_path, refs, name, fresh=fresh)
    when = when if isinstance(when, tuple) else when * duration
    interrupted_run(argv, tmp_path, folder, signum, when, real=False, reference=reference,
                    made_by_run=fresh and name in ("replay", "demo"))


#: ``python -m packmj``: the write phase of a long trunk table, a short rig run, and a replay writing every output
#: (--figures, --opensim and --rrd: rerun's writer threads, never started in the test process that forks) into a
#: new folder.
REAL = [("gait", TERM, ("write", 0.0)), ("rig", INT, 0.0), ("replay_all", TERM, ("write", 0.0))]


@needs_linux
@pytest.mark.parametrize("case", REAL, ids=_id)
def test_python_m_packmj_interrupted(tmp_path, refs, case):
    name, signum, when = case
    if name == "replay_all":
        folder = tmp_path / "out"
        argv = [*refs["replay"][0], "--figures", "--rrd", folder / "walk.rrd"]
        argv[argv.index("--out") + 1] = folder
        names = {*refs["replay"][2], "fig_displacement.png", "fig_displacement.svg", "fig_forces.png",
                 "fig_forces.svg", "walk.rrd"}
        reference = {n: refs["replay"][2].get(n) for n in names}  # None: new here, only complete
    else:
        argv, folder, reference, _ = _case_folder(tmp_path, refs, name, fresh=False)
    interrupted_run(argv, tmp_path, folder, signum, when, real=True, reference=reference,
                    made_by_run=name == "replay_all")


@needs_linux
@pytest.mark.parametrize("signum", [INT, TERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_python_shuts_down_still_says_interrupted(tmp_path, signum):
    """main(None), the program's own run, keeps a handler for the interpreter's shutdown after it returned."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.dup2(os.open(tmp_path / "err", os.O_WRONLY | os.O_CREAT, 0o644), 2)
            sys.stderr = open(2, "w", buffering=1, closefd=False)
            sys.stdout = open(os.devnull, "w")
            sys.argv = ["packmj", "gait", str(tmp_path / "g.csv"), "--cycles", "1"]
            code = main()
            os.kill(os.getpid(), signum)  # after main returned: as during Python's shutdown
            time.sleep(5)
            code = 99
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == EXIT[signum]
    assert (tmp_path / "err").read_text() == INTERRUPTED and (tmp_path / "g.csv").is_file()


def test_the_sigterm_exception_is_not_an_exception():
    assert issubclass(Terminated, BaseException) and not issubclass(Terminated, Exception)
    assert cli.INTERRUPT_EXIT == {KeyboardInterrupt: 130, Terminated: 143}
