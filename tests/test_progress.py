"""Progress: a bar on a terminal, nothing in CI / pipes / with --quiet, the line cleared at the end."""

import io
from pathlib import Path

import pytest

from packmj.progress import Progress

ROOT = Path(__file__).resolve().parents[1]


class Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def not_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)


def test_bar_on_a_terminal_is_drawn_and_cleared():
    s = Tty()
    with Progress(3, "replay", stream=s) as p:
        for k in range(3):
            p(f"trial {k}")
    out = s.getvalue()
    assert "\r" in out and "replay [" in out and "3/3" in out and "trial 2" in out
    assert out.endswith("\r") and out.split("\r")[-2].strip() == ""  # the last write clears the line


def test_silent_off_a_terminal_and_when_quiet(monkeypatch):
    for stream, quiet in ((io.StringIO(), False), (Tty(), True)):
        with Progress(2, "discover", stream=stream, quiet=quiet) as p:
            p("a")
            p("b")
        assert stream.getvalue() == "" and p.done == 2
    monkeypatch.setenv("CI", "true")  # a CI service's terminal
    tty = Tty()
    with Progress(2, "discover", stream=tty) as p:
        p("a")
    assert tty.getvalue() == ""


def test_status_redraws_without_counting():
    s = Tty()
    with Progress(2, "replay", stream=s) as p:
        p.status("walk.c3d: simulating")
        assert p.done == 0 and "0/2" in s.getvalue() and "walk.c3d: simulating" in s.getvalue()
        p("walk.c3d: 10 cycle(s)")
    assert p.done == 1 and "1/2" in s.getvalue()


def test_steady_state_search_reports_every_cycle():
    """The steady-state search calls progress once per cycle map evaluation (shooting) or cycle (paper), with the
    residual it reached; the last one is below the tolerance."""
    import packmj as pm
    from packmj.engines.simulate import steady_state
    from packmj.engines.steady import STEADY_TOL
    from packmj.model.gait import WalkingGait, walking_trunk_motion

    cycle = walking_trunk_motion(WalkingGait(), n_cycles=1, periodic=True)
    for method in ("shooting", "paper"):
        seen = []
        ss = steady_state(pm.default_pack(), cycle, method=method, progress=seen.append)
        assert len(seen) == len(ss.history)
        assert float(seen[-1].split("residual ")[1].split()[0]) < STEADY_TOL


def test_cli_simulate_steady_state_draws_its_bar(tmp_path, monkeypatch, capsys):
    import sys

    from packmj.cli import main

    table = tmp_path / "cycle.csv"
    assert main(["gait", str(table), "--cycles", "1"]) == 0
    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["simulate", str(table), "--pack", str(ROOT / "models" / "default_pack.toml"), "--out", str(tmp_path / "o.csv"),
                 "--steady-state"]) == 0
    assert "steady state 1" in tty.getvalue() and "Newton iterate 1" in tty.getvalue()
    tty2 = Tty()
    monkeypatch.setattr(sys, "stderr", tty2)
    assert main(["simulate", str(table), "--pack", str(ROOT / "models" / "default_pack.toml"), "--out", str(tmp_path / "o.csv"),
                 "--steady-state", "--quiet"]) == 0
    assert tty2.getvalue() == ""
