"""Files: atomic all-or-nothing writes, strict JSON, TOML reading, output names that never clobber an input."""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from packmj.errors import PackmjError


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


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_not_inputs(outputs, inputs) -> None:
    """Refuse to write over any input file (the same file under another name included): a PackmjError naming both."""
    ins = {Path(p).resolve(): p for p in inputs if p}
    for o in outputs:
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


def write_atomic(path: str | Path, write) -> None:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file."""
    write_all_atomic({path: write})


def write_all_atomic(writers: dict) -> None:
    """Write several files all-or-nothing: each ``writers[path](tmp_path)`` writes a temporary file beside its
    target; only when every one succeeded are they renamed onto the targets (created with the umask's mode).
    Any failure removes the temporaries and leaves the targets as they were."""
    tmps, path = [], None
    try:
        for path, write in writers.items():
            path = Path(path)
            if path.parent and not path.parent.exists():
                raise PackmjError(f"{path}: output folder {path.parent} does not exist")
            if path.is_dir():
                raise PackmjError(f"{path}: is a folder; expected a file name to write")
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            os.close(fd)
            tmps.append((tmp, path))
            write(tmp)
            os.chmod(tmp, _umask_mode())
        for tmp, path in tmps:
            os.replace(tmp, path)
        tmps = []
    except OSError as e:
        raise PackmjError(f"{path or e.filename or 'output'}: cannot write ({e.strerror or e})") from None
    finally:
        for tmp, _ in tmps:
            Path(tmp).unlink(missing_ok=True)


def read_toml(path: str | Path, what: str) -> dict:
    """The parsed TOML document at path; PackmjError naming the file and ``what`` it should be otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise PackmjError(f"{path}: cannot read {what} ({e.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise PackmjError(f"{path}: not valid TOML ({e})") from None
