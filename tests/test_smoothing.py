"""Data-driven smoothing (packmj.lab.smoothing): Winter's residual analysis on signals of known noise, and the
virtual lab's acceptance conditions (issue 15): with the default ``auto`` cut-offs the simulated cycle-mean
F_px, F_pz and M_pack curves follow the truth at r >= 0.95 within 10 % of their range, and u and F_py are no
worse than with the old fixed 15 / 8 Hz.

The truth of each condition is its noise-free markers through the same marker set, unfiltered (the trunk motion
that set reconstructs); errors are RMS over the 101-point mean curve of >= 10 cycles, as % of the truth's range.
"""

from __future__ import annotations

import functools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from datafiles import ROOT, gait_file

import packmj as pm
from packmj.cli import main
from packmj.errors import PackmjError
from packmj.lab.markermap import marker_map_from_dict
from packmj.lab.smoothing import MIN_CUTOFF_HZ, residual_analysis
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

CHANNELS = ("u_m", "Fp_x_N", "Fp_y_N", "Fp_z_N", "Mpack_x_Nm", "Mpack_y_Nm", "Mpack_z_Nm")
#: The channels the issue holds to r >= 0.95 and <= 10 % of their range.
FORCE_CHANNELS = ("Fp_x_N", "Fp_z_N", "Mpack_x_Nm", "Mpack_y_Nm", "Mpack_z_Nm")
#: "No worse than the fixed cut-offs" allows this much more error, % of range (the spread of these error
#: estimates between noise seeds is about 0.2 %).
NO_WORSE_PCT = 0.5
CYCLES = 10


def _walk(t: np.ndarray) -> np.ndarray:
    """A walking-like vertical trunk track, m: step frequency 1.8 Hz and its harmonics, falling off."""
    return sum(0.02 / k ** 2 * np.sin(2 * np.pi * 1.8 * k * t + k) for k in range(1, 6))


@pytest.mark.parametrize("sigma_m", [0.25e-3, 0.5e-3, 1e-3])
@pytest.mark.parametrize("rate_hz", [100.0, 200.0])
def test_residual_analysis_finds_the_noise_and_a_cutoff_inside_the_walking_band(sigma_m, rate_hz):
    """White noise of SD sigma on a smooth walking track: the noise line's intercept is sigma within 15 %, and the
    cut-off lies between the 2nd step harmonic (3.6 Hz: kept) and 15 Hz; more noise, lower cut-off."""
    t = np.arange(0, 30, 1 / rate_hz)
    rng = np.random.default_rng(3)
    x = (_walk(t) + sigma_m * rng.standard_normal(len(t)))[:, None]
    ra = residual_analysis(x, rate_hz)
    assert abs(ra.noise_rms[0] / sigma_m - 1) < 0.15
    assert 3.6 < ra.cutoff_hz[0] < 15.0
    more = residual_analysis(x + 2 * sigma_m * rng.standard_normal((len(t), 1)), rate_hz)
    assert more.cutoff_hz[0] < ra.cutoff_hz[0]


def test_residual_analysis_of_a_noise_free_signal_keeps_it_and_of_pure_noise_cuts_low():
    t = np.arange(0, 20, 0.01)
    clean = residual_analysis(_walk(t)[:, None], 100.0)
    assert clean.noise_rms[0] < 1e-4 and clean.cutoff_hz[0] > 10.0  # the track's range is 45 mm
    noise = residual_analysis(np.random.default_rng(0).standard_normal((len(t), 1)), 100.0)
    assert noise.cutoff_hz[0] == pytest.approx(MIN_CUTOFF_HZ)


def test_residual_analysis_looks_at_a_bounded_stretch_and_refuses_a_too_slow_rate():
    t = np.arange(0, 200, 0.01)  # 200 s: only the middle 60 s are analysed
    x = _walk(t)[:, None] + 1e-3 * np.random.default_rng(1).standard_normal((len(t), 1))
    assert abs(residual_analysis(x, 100.0).noise_rms[0] / 1e-3 - 1) < 0.15
    with pytest.raises(PackmjError, match="too slow a sample rate"):
        residual_analysis(x[:200], 10.0, where="slow.c3d")


def test_the_marker_map_takes_auto_or_a_number():
    assert pm.load_marker_map(None).cutoff_hz == "auto" and pm.load_marker_map(None).orientation_cutoff_hz == "auto"
    mm = marker_map_from_dict({"processing": {"cutoff_hz": 6, "orientation_cutoff_hz": "auto"}})
    assert mm.cutoff_hz == 6.0 and mm.orientation_cutoff_hz == "auto"
    for bad in ("fast", -1, True, "AUTO"):
        with pytest.raises(PackmjError, match=r'\[processing\] cutoff_hz = .*expected "auto" or a number'):
            marker_map_from_dict({"processing": {"cutoff_hz": bad}}, source="m.toml")


# ------------------------------------------------------------------------------------------- the virtual lab
@functools.lru_cache(maxsize=None)
def _trial(tmp: str, rate_hz: float, noise_m: float, seed: int = 1):
    """A virtual-lab trial (generator gait, ISB landmarks, 8 pack markers): its files."""
    pack = pm.default_pack()
    trunk, events, start = gait_source(pm.WalkingGait(), n_cycles=CYCLES)
    st = synthesize(trunk, events, CoreTruth(pack), SynthOptions(noise_m=noise_m, rate_hz=rate_hz, seed=seed),
                    record_from_s=start)
    d = Path(tmp) / f"{rate_hz:g}_{noise_m:g}_{seed}"
    d.mkdir()
    return write_synth(st, d, name="walk")


def _curves(files, trunk_set: str, cutoff, orientation_cutoff):
    mm = replace(pm.load_marker_map(files["markers"]), trunk_set=trunk_set, cutoff_hz=cutoff,
                 orientation_cutoff_hz=orientation_cutoff)
    res = pm.replay([files["c3d"]], pm.load_pack(files["pack"]), mm)
    r = res.trials[0]
    assert res.n_cycles >= CYCLES - 1
    return {ch: r.curves_sim[ch].mean(axis=0) for ch in CHANNELS}, r.trial.smoothing


def _errors(curves, truth) -> dict:
    """Per channel: (RMS error as % of the truth's range, r)."""
    return {ch: (100 * float(np.sqrt(np.mean((curves[ch] - truth[ch]) ** 2)) / np.ptp(truth[ch])),
                 float(np.corrcoef(curves[ch], truth[ch])[0, 1])) for ch in CHANNELS}


@functools.lru_cache(maxsize=None)
def _truth(tmp: str, rate_hz: float, trunk_set: str):
    return _curves(_trial(tmp, rate_hz, 0.0), trunk_set, 0.0, 0.0)[0]


@pytest.fixture(scope="module")
def lab_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("smoothing_lab"))


@pytest.mark.parametrize("trunk_set", ["isb", "isb_no_t8"])
@pytest.mark.parametrize("noise_m", [0.5e-3, 1e-3])
@pytest.mark.parametrize("rate_hz", [100.0, 200.0])
def test_automatic_smoothing_meets_the_virtual_lab_targets(lab_dir, rate_hz, noise_m, trunk_set):
    """Measured (seed 1): F_px, F_pz, M_pack within 1-4 % of their range at r >= 0.99 in every condition (the
    fixed 15 / 8 Hz: F_px 11-38 %, F_pz 11-41 %); the marker noise estimated within 10 % of the lab's."""
    truth = _truth(lab_dir, rate_hz, trunk_set)
    files = _trial(lab_dir, rate_hz, noise_m)
    auto, sm = _curves(files, trunk_set, "auto", "auto")
    fixed, _ = _curves(files, trunk_set, 15.0, 8.0)
    e_auto, e_fixed = _errors(auto, truth), _errors(fixed, truth)
    bad = [f"{ch}: {e_auto[ch][0]:.1f} % r {e_auto[ch][1]:.3f}" for ch in FORCE_CHANNELS
           if not (e_auto[ch][0] <= 10.0 and e_auto[ch][1] >= 0.95)]
    bad += [f"{ch}: {e_auto[ch][0]:.2f} % against {e_fixed[ch][0]:.2f} % with 15 / 8 Hz" for ch in ("u_m", "Fp_y_N")
            if e_auto[ch][0] > e_fixed[ch][0] + NO_WORSE_PCT]
    assert not bad, bad
    assert abs(sm.noise_m / noise_m - 1) < 0.10 and sm.position_how.startswith("auto")
    assert MIN_CUTOFF_HZ < sm.orientation_cutoff_hz < sm.position_cutoff_hz < 10.0
    assert e_fixed["Fp_z_N"][0] > 2 * e_auto["Fp_z_N"][0]  # the comparison can tell the two apart


def test_a_filter_difference_between_trunk_and_pack_does_not_look_like_an_effect(lab_dir):
    """The model is the truth: with automatic smoothing no channel differs beyond the cycle-to-cycle variability.
    The measured pack is expressed in the trunk frame with the markers' low-pass only; in the simulation's frame
    (the orientation's second, lower low-pass) its slide would be biased (u: 0.3 mm RMS, a significant gap)."""
    files = _trial(lab_dir, 100.0, 0.5e-3)
    res = pm.replay([files["c3d"]], pm.load_pack(files["pack"]), pm.load_marker_map(files["markers"]))
    assert not [ch for ch, g in res.gaps.items() if g.p_value < 0.05 / len(res.gaps)], \
        {ch: g.p_value for ch, g in res.gaps.items()}
    tr = res.trials[0].trial
    assert tr.measuring_trunk is not tr.trunk and tr.smoothing.orientation_filtered


def test_the_cutoff_options_and_the_summary(lab_dir, tmp_path, capsys):
    files = _trial(lab_dir, 100.0, 0.5e-3)
    out = tmp_path / "r"
    args = ["replay", str(files["c3d"]), "--pack", str(files["pack"]), "--markers", str(files["markers"]), "--quiet"]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "low-pass: markers" in text and "(auto)" in text and "mm RMS, orientation noise" in text

    sm = json.loads((out / "summary.json").read_text())["trials"][0]["smoothing"]
    assert sm["position_how"].startswith("auto") and abs(sm["marker_noise_m"] / 0.5e-3 - 1) < 0.1
    ra = sm["residual_analysis"]["position"]
    assert len(ra["grid_hz"]) == len(ra["residual_rms"][0]) and ra["axes"] == ["x", "y", "z"]
    assert main([*args, "--out", str(tmp_path / "n"), "--cutoff", "6", "--orientation-cutoff", "0"]) == 0
    sm = json.loads((tmp_path / "n" / "summary.json").read_text())["trials"][0]["smoothing"]
    assert sm["position_cutoff_hz"] == 6.0 and sm["orientation_cutoff_hz"] is None
    assert abs(sm["marker_noise_m"] / 0.5e-3 - 1) < 0.1  # estimated with numbers too (for the noise bands)
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "x"), "--cutoff", "fast"]) == 2
    assert capsys.readouterr().err.strip() == 'packmj: error: --cutoff fast: expected "auto" or a number of Hz'


@pytest.mark.shared
@pytest.mark.parametrize("noise_mm", ["0.5", "1"])
def test_a_virtual_lab_driven_by_a_real_treadmill_trunk(tmp_path, noise_mm):
    """OpenSim's subject01 walk1 (15 s treadmill) drives the virtual lab: every channel within 10 % of its range
    (measured: at 0.5 mm 2.5-4.6 %, at 1 mm 4.0-6.7 %; the fixed 15 / 8 Hz: up to 10.3 % and 20.5 %)."""
    trc = gait_file("opensim_gait2354_subject01_walk1/subject01_walk1_15s.trc")
    grf = gait_file("opensim_gait2354_subject01_walk1/subject01_walk1_grf_15s.mot")
    made = {}
    for n in ("0", noise_mm):
        d = tmp_path / n
        assert main(["synth", "--out", str(d), "--pack", str(ROOT / "models" / "default_pack.toml"), "--trunk",
                     str(trc), "--grf", str(grf), "--noise-mm", n, "--quiet", "--seed", "2"]) == 0
        made[n] = {"c3d": next(d.glob("*.c3d")), "pack": d / "pack.toml", "markers": d / "markers.toml"}
    truth = _curves(made["0"], "auto", 0.0, 0.0)[0]
    e = _errors(_curves(made[noise_mm], "auto", "auto", "auto")[0], truth)
    assert all(v[0] <= 10.0 for v in e.values()), e

