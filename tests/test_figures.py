"""Paper-style figures (Figs. 6-11 layout): both files per figure written, the panels and the condition caption in
the SVG, the curves' data equal to the replay's mean +- SD, simulate-only and no-cycle cases."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from datafiles import shared_file

import packmj as pm
from packmj.lab.markermap import load_marker_map
from packmj.outputs.figures import paper_figures
from packmj.workflows.replay import condition_text, replay

ROOT = Path(__file__).resolve().parents[1]
#: Every test here replays the 15 s treadmill trial, whose TRC is only in ../shared.
pytestmark = pytest.mark.shared


def w1(name: str) -> Path:
    """A file of the 15 s treadmill trial subject01_walk1 (its TRC is only in ../shared: tests marked shared)."""
    return shared_file(f"opensim_gait2354_subject01_walk1/{name}")


@pytest.fixture(scope="module")
def treadmill():
    return replay([w1("subject01_walk1_15s.trc")], pm.default_pack(),
                  load_marker_map(ROOT / "examples" / "markers_opensim_gait2354.toml"),
                  grf=[w1("subject01_walk1_grf_15s.mot")])


def test_figures_are_written_with_their_panels_and_caption(tmp_path, treadmill):
    import matplotlib.image as mpimg

    paths = paper_figures(treadmill, tmp_path, name="walk1")
    assert set(paths) == {"displacement_png", "displacement_svg", "forces_png", "forces_svg"}
    for key, p in paths.items():
        assert p.exists() and p.stat().st_size > 10_000
        if key.endswith("png"):
            img = mpimg.imread(p)
            assert img.ndim == 3 and img.shape[0] > 500 and img.shape[1] > 500
    text = "".join(ET.parse(paths["forces_svg"]).getroot().itertext())
    for title in ("longitudinal pack force F_py", "normal pack force F_px", "lateral pack force F_pz", "double support"):
        assert title in text
    cap = condition_text(treadmill)
    assert f"{treadmill.n_cycles} left gait cycles" in cap and "11.5 kg" in cap and "stance 0-" in cap


def test_figure_curves_are_the_replay_means(tmp_path, treadmill, monkeypatch):
    """The plotted red solid line of panel (a) is the mean simulated F_py, its dashed lines mean +- SD."""
    import matplotlib.axes

    seen = []
    orig = matplotlib.axes.Axes.plot

    def spy(self, *a, **k):
        seen.append((np.asarray(a[1]).copy(), k.get("color"), k.get("ls")))
        return orig(self, *a, **k)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    paper_figures(treadmill, tmp_path)
    m, s = treadmill.mean_sim["Fp_y_N"], treadmill.sd_sim["Fp_y_N"]
    ys = [y for y, c, ls in seen if c == "#d62728"]
    assert any(np.allclose(y, m) for y in ys) and any(np.allclose(y, m + s) for y in ys) and \
        any(np.allclose(y, m - s) for y in ys)
    assert not any(c == "#1f77b4" and np.allclose(y, m) for y, c, _ in seen)  # simulate-only: no measured curve


def test_no_cycle_is_refused(tmp_path, treadmill):
    from dataclasses import replace

    with pytest.raises(pm.PackmjError, match="no full gait cycle"):
        paper_figures(replace(treadmill, trials=[]), tmp_path)
    assert not list(tmp_path.iterdir())
