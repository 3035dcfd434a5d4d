"""The README's Python example runs as printed (from a folder holding the repository's models/, examples/ and
tests/data/, as in a clone), and every page it links to exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_python_example_runs(tmp_path, monkeypatch):
    block = re.search(r"## Python API\s+```python\n(.*?)```", README, flags=re.S).group(1)
    for d in ("models", "examples"):
        (tmp_path / d).symlink_to(ROOT / d)
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(ROOT / "tests" / "data")
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(block, "README.md (Python API)", "exec"), namespace)  # noqa: S102
    assert (tmp_path / "response.csv").stat().st_size > 0
    assert (tmp_path / "out" / "summary.json").is_file()
    assert namespace["res"].mean_sim["Fp_y_N"].shape == (101,)


def test_readme_links_resolve():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    local = [x for x in links if "://" not in x]
    assert local, "the README links to its docs pages"
    missing = [x for x in local if not (ROOT / x).exists()]
    assert not missing, f"README links to missing files: {missing}"
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f"docs/{page.name}" in README, f"docs/{page.name} is not linked from the README"


def test_readme_is_short():
    n = len(README.splitlines())
    assert n <= 200, f"README.md is {n} lines: the details belong in docs/"
