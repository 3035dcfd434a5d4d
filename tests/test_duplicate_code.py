"""No copied code in packmj/: pylint's duplicate-code check (R0801) over six or more similar lines finds none."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "packmj"
ARGS = ["--disable=all", "--enable=duplicate-code", "--min-similarity-lines=6", "--score=n", "--persistent=n"]


def pylint(*paths) -> subprocess.CompletedProcess:
    pytest.importorskip("pylint", reason="pylint is in the [test] extra: pip install -e '.[test]'")
    return subprocess.run([sys.executable, "-m", "pylint", *ARGS, *map(str, paths)], capture_output=True, text=True,
                          timeout=600)


def test_no_duplicate_code_in_the_package():
    res = pylint(PKG)
    assert "R0801" not in res.stdout, res.stdout
    assert res.returncode == 0, res.stdout + res.stderr


def test_the_check_finds_a_copy(tmp_path):
    """The check can fail: two modules sharing eight lines are reported."""
    body = "".join(f"    total = total + {i} * x  # step {i}\n" for i in range(8))
    for name in ("a", "b"):
        (tmp_path / f"{name}.py").write_text(f"def f_{name}(x):\n    total = 0\n{body}    return total\n")
    res = pylint(tmp_path / "a.py", tmp_path / "b.py")
    assert "R0801" in res.stdout
