"""`packmj demo` end to end."""

import json

from packmj.cli import main


def test_demo_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cycles to steady state" in text and str(out.resolve()) in text
    for f in ("trunk_motion.csv", "pack.toml", "response.csv", "steady_state.csv", "summary.json"):
        assert (out / f).stat().st_size > 0
    s = json.loads((out / "summary.json").read_text())
    assert 0.015 < s["steady_state"]["u_fluctuation_m"] < 0.025  # the paper's ~20 mm
    assert s["steady_state"]["cycles_shooting"] <= 3
    assert s["mujoco_vs_analytic_max_relative_difference"] < 1e-6
