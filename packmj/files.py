"""Files: atomic all-or-nothing writes, strict JSON, TOML reading, output names that never clobber an input.

Outputs go only to regular files or new names (a symbolic link is written through to the file it names, and stays
a link); a folder, device, FIFO or socket is refused. An interruption (:func:`interrupt`, which the CLI's SIGINT and
SIGTERM handlers call) never leaves a temporary file or half of an all-or-nothing set of outputs: the steps that
must not be cut in two run in :func:`interrupts_held`.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import tempfile
import threading
import tomllib
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from packmj.errors import PackmjError

#: Floats in packmj's CSV tables: 17 significant digits, which read back exactly.
CSV_FLOAT_FORMAT = "%.17g"


def csv_writer(table):
    """A writer for :func:`write_all_atomic`: the table (a pandas DataFrame) as CSV without its index, floats as
    CSV_FLOAT_FORMAT."""
    return lambda tmp: table.to_csv(tmp, index=False, float_format=CSV_FLOAT_FORMAT)


def write_csv(path: str | Path | None, table) -> None:
    """A table (a pandas DataFrame) as CSV (:func:`csv_writer`): to ``path`` atomically, or with ``path`` None to standard output, whole, after it is formatted (a reader that
    stops reading early is an OSError naming ``-``)."""
    if path is not None:
        write_atomic(path, csv_writer(table))
        return
    text = table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT)
    raise_if_interrupted()
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python exits
        raise PackmjError("-: standard output was closed before the whole table was written") from None


def json_safe(o):
    """A structure json.dumps writes as strict JSON: numpy scalars and arrays to Python, NaN/inf to None."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    return o




def check_not_inputs(outputs, inputs) -> None:
    """Refuse to write over any input file (the same file under another name included): a PackmjError naming both."""
    ins = {Path(p).resolve(): p for p in inputs if p}
    for o in filter(None, outputs):  # None: standard output
        q = Path(o).resolve()
        if q in ins:
            raise PackmjError(f"{o}: would overwrite the input {ins[q]}; choose another output name or folder")


def distinct_names(names) -> list[str]:
    """Output names, one per input, in order: each name as given, a repeat as name_2, name_3, ... (never a name
    already taken), so that two trials never write over each other."""
    out: list[str] = []
    for base in names:
        name, n = base, 1
        while name in out:
            n += 1
            name = f"{base}_{n}"
        out.append(name)
    return out


def read_json_object(p: Path) -> dict:
    """A JSON object from a file; a missing or malformed file is a PackmjError naming it."""

    try:
        d = json.loads(Path(p).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PackmjError(f"{p}: not found") from None
    except (OSError, ValueError) as e:
        raise PackmjError(f"{p}: not readable JSON ({e})") from None
    if not isinstance(d, dict):
        raise PackmjError(f"{p}: expected a JSON object")
    return d


# -- interruption -------------------------------------------------------------------------------------------------


class _Interruption:
    """The run's interruption (main thread only): the first one delivered, the one waiting for the end of the held
    section the run is in, and how deeply held sections are nested."""

    first: BaseException | None = None
    pending: BaseException | None = None
    depth = 0


_RUN = _Interruption()


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def interrupt(exc: BaseException) -> None:
    """Interrupt the run with ``exc`` (a signal handler's call): raised now, or, inside :func:`interrupts_held`, when
    the outermost held section ends. Remembered, so that :func:`raise_if_interrupted` raises it again where a
    library swallowed it."""
    if _RUN.first is None:
        _RUN.first = exc
    if _RUN.depth:
        _RUN.pending = _RUN.pending or exc
        return
    raise exc


def raise_if_interrupted() -> None:
    """Raise the run's interruption again (a new exception of its type) if one was delivered."""
    if _RUN.first is not None and _in_main_thread():
        raise type(_RUN.first)()


def reset_interruption() -> None:
    """Forget the run's interruption (the CLI, at the start and end of a command)."""
    _RUN.first = _RUN.pending = None


@contextmanager
def interrupts_held():
    """A section :func:`interrupt` does not cut: an interruption inside it is raised when it ends (main thread; in
    other threads, where signal handlers never run, nothing is held)."""
    main = _in_main_thread()
    if main:
        _RUN.depth += 1
    try:
        yield
    finally:
        if main:
            _RUN.depth -= 1
            if not _RUN.depth and _RUN.pending is not None:
                pending, _RUN.pending = _RUN.pending, None
                raise pending


# -- output paths ---------------------------------------------------------------------------------------------------

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link"),
          (stat.S_ISREG, "a regular file"))


def file_kind(mode: int) -> str:
    """What a file of this ``st_mode`` is, in words ("a regular file", "a folder", "a FIFO (named pipe)", ...)."""
    return next((name for test, name in _KINDS if test(mode)), "a special file")


def output_target(path: str | Path) -> Path:
    """The file an output path writes: the path itself (a regular file or a new name), or, for a symbolic link,
    the file it names (written through; the link stays a link). Anything else — a folder, a device, a FIFO, a
    socket, a link to one of them or a link that never resolves — is a PackmjError naming it."""
    p = Path(path)
    expected = "expected a regular file or a new file name"
    try:
        mode = os.lstat(p).st_mode
    except FileNotFoundError:
        return p
    except OSError as e:
        raise PackmjError(f"{p}: cannot check the output path ({e.strerror or e}); {expected}") from None
    if stat.S_ISREG(mode):
        return p
    if not stat.S_ISLNK(mode):
        raise PackmjError(f"{p}: is {file_kind(mode)}; {expected}")
    target = Path(os.path.realpath(p))
    try:
        mode = os.lstat(target).st_mode
    except FileNotFoundError:
        return target  # a link to a new file: the file is created, the link resolves from then on
    except OSError as e:
        raise PackmjError(f"{p}: links to {target}, which cannot be checked ({e.strerror or e}); {expected}") from None
    if stat.S_ISLNK(mode):
        raise PackmjError(f"{p}: is a symbolic link that does not resolve (a loop); {expected}")
    if not stat.S_ISREG(mode):
        raise PackmjError(f"{p}: links to {target}, {file_kind(mode)}; expected a link to a regular file")
    return target


def writable_target(path: str | Path) -> Path:
    """:func:`output_target`, whose folder must exist."""
    target = output_target(path)
    if not target.parent.exists():
        raise PackmjError(f"{path}: output folder {target.parent} does not exist")
    return target


def _still_writable(path: Path, target: Path) -> None:
    """Right before the rename: the target is still a regular file or absent (not swapped for a special file)."""
    try:
        mode = os.lstat(target).st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISREG(mode):
        raise PackmjError(f"{path}: became {file_kind(mode)} while the outputs were written; expected a regular "
                          "file or a new file name (nothing written)")


def _umask_mode() -> int:
    with interrupts_held():  # the umask is set back before an interruption can leave it at 0
        mask = os.umask(0)
        os.umask(mask)
    return 0o666 & ~mask


# -- atomic writes --------------------------------------------------------------------------------------------------


def write_atomic(path: str | Path, write) -> None:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file."""
    write_all_atomic({path: write})


def write_all_atomic(writers: dict) -> None:
    """Write several files all-or-nothing: each ``writers[path](tmp_path)`` writes a temporary file beside its
    target; only when every one succeeded are they renamed onto the targets (created with the umask's mode).
    Every path is checked first (:func:`output_target`: a symbolic link writes the file it names; a folder,
    device, FIFO or socket is refused) and again right before the renames. Any failure or interruption removes
    the temporaries and leaves the targets as they were; the renames are never cut by an interruption."""
    raise_if_interrupted()
    targets = {path: writable_target(path) for path in writers}  # every path refused before anything is made
    tmps, path = [], None
    _Journal.writing += 1  # a write_all_atomic inside a writer writes onto one of these temporaries
    try:
        for path, write in writers.items():
            target = targets[path]
            with interrupts_held():  # a temporary exists only once it is listed for removal
                fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
                tmps.append((tmp, target))
                os.close(fd)
            write(tmp)
            os.chmod(tmp, _umask_mode())
        raise_if_interrupted()  # an interruption a writer's library swallowed still stops the run here
        with interrupts_held():  # every rename, or none
            for (_, target), path in zip(tmps, writers):
                _still_writable(Path(path), target)
            for tmp, target in tmps:
                _replace(tmp, target)
            tmps = []
    except OSError as e:
        raise PackmjError(f"{path or e.filename or 'output'}: cannot write ({e.strerror or e})") from None
    finally:
        _Journal.writing -= 1
        with interrupts_held():
            for tmp, _ in tmps:
                Path(tmp).unlink(missing_ok=True)


# -- several writes as one -----------------------------------------------------------------------------------------


class _Journal:
    """What an :func:`all_or_nothing` block changed, to undo: files renamed into place (with the backup of the file
    each replaced, or None) and folders made, in order."""

    #: How deeply write_all_atomic calls are nested: only the outermost renames onto real outputs.
    writing = 0

    def __init__(self):
        self.steps: list[tuple[Path, str | None]] = []  # (file, its backup) or (folder, "dir")

    def undo(self) -> None:
        for path, backup in reversed(self.steps):
            try:
                if backup == "dir":
                    path.rmdir()  # only if empty: a file someone else put there stays
                elif backup is None:
                    path.unlink(missing_ok=True)
                else:
                    os.replace(backup, path)
            except OSError:
                pass
        self.steps = []

    def commit(self) -> None:
        if _JOURNALS:  # nested: the outer block decides
            _JOURNALS[-1].steps += self.steps
            return
        for _, backup in self.steps:
            if backup not in (None, "dir"):
                Path(backup).unlink(missing_ok=True)


#: The open all_or_nothing blocks (main thread), innermost last.
_JOURNALS: list[_Journal] = []


def _replace(tmp: str, target: Path) -> None:
    """Rename a finished temporary onto its target; inside :func:`all_or_nothing`, a file it replaces is kept aside
    (``.NAME.*.bak``) until the block ends."""
    if _JOURNALS and _in_main_thread() and _Journal.writing == 1:
        backup = None
        if os.path.lexists(target):
            fd, backup = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".bak", dir=target.parent)
            os.close(fd)
            os.replace(target, backup)
        _JOURNALS[-1].steps.append((target, backup))
    os.replace(tmp, target)


def make_dir(path: str | Path) -> Path:
    """An output folder, made with its missing parents; inside :func:`all_or_nothing`, removed again (if still
    empty) when the block fails."""
    path = Path(path)
    missing = [p for p in (path, *path.parents) if not p.exists()][::-1]
    with interrupts_held():
        for p in missing:
            try:
                p.mkdir()
            except FileExistsError:
                continue
            except OSError as e:
                raise PackmjError(f"{p}: cannot make the output folder ({e.strerror or e})") from None
            if _JOURNALS and _in_main_thread():
                _JOURNALS[-1].steps.append((p, "dir"))
    return path


@contextmanager
def all_or_nothing():
    """Every output written inside the block (by :func:`write_all_atomic` and :func:`make_dir`), or none: when the
    block fails or is interrupted, the files it wrote are removed, the files they replaced are back and the
    folders it made are removed; when it succeeds, the replaced files are deleted. For commands that write in
    steps (one step reading what the one before wrote). In the main thread; nested blocks are one."""
    journal = _Journal()
    _JOURNALS.append(journal)
    try:
        yield
    except BaseException:
        _JOURNALS.remove(journal)
        with interrupts_held():
            journal.undo()
        raise
    _JOURNALS.remove(journal)
    with interrupts_held():
        journal.commit()


def read_toml(path: str | Path, what: str) -> dict:
    """The parsed TOML document at path; PackmjError naming the file and ``what`` it should be otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise PackmjError(f"{path}: cannot read {what} ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise PackmjError(f"{path}: not a text file (byte {e.start} is not UTF-8); expected a {what} in TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise PackmjError(f"{path}: not valid TOML ({e})") from None
