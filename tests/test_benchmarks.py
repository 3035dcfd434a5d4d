"""The benchmarks run: each scripts/bench_*.py --quick finishes and prints its figures and ratios (a smoke test of
the scripts, not a timing assertion: speed targets are met in the full benchmarks, docs/benchmarks.md)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Lines each benchmark must print (its figures and ratios).
EXPECT = {
    "bench_core.py": ("packmj drive, compiled callback", "ratio drive / bare = ", "Newton shooting 3"),
    "bench_replay.py": ("virtual-lab C3D, 4 cycles", "total/target = ", "visual outputs: recording"),
    "bench_identify.py": ("harmonic balance, noise-free", "/target = ", "joint rig + gait fit"),
    "bench_discover.py": ("answer tissue_compliance", "ratio "),
    "bench_huge_input.py": ("CSV trunk table, 3,000,000 rows", "time/target = ", "RSS/target = "),
    "bench_uncertainty.py": ("virtual-lab C3D", "ratio with / without = ", "ratio/target = "),
}


def test_every_benchmark_is_covered():
    assert {p.name for p in (ROOT / "scripts").glob("bench_*.py")} == set(EXPECT)


@pytest.mark.parametrize("script", sorted(EXPECT))
def test_benchmark_runs_quick_and_prints_its_figures(script):
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--quick"], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    for line in EXPECT[script]:
        assert line in r.stdout, (line, r.stdout)
