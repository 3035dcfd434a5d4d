"""`packmj demo` end to end: the simulation outputs, then the virtual-lab replay with its report and recording,
whose paths it prints last."""

import json
from pathlib import Path

from packmj.cli import main
from packmj.outputs.recording import read_summary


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
    # the demo ends with the paths of its report and recording
    last = text.strip().splitlines()[-2:]
    assert last[0].startswith("report:") and last[1].startswith("recording:")
    report, rrd = Path(last[0].split()[1]), Path(last[1].split()[1])
    assert report == (out / "replay" / "report.html").resolve() and rrd == (out / "replay" / "demo_walk.rrd").resolve()
    html = report.read_text()
    assert s["virtual_lab"]["differs"] == [] and "The model agrees with the measurement" in html
    rows = read_summary(rrd)
    assert "/demo_walk/world/trunk/pack" in rows and rows["/cycles/u_m/meas_ensemble"] == 101
