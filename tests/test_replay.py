"""Replay acceptance: both real datasets, and the virtual-lab round trip (truth -> C3D -> replay)."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from datafiles import gait_file, shared_file

import packmj as pm
from packmj.cli import main
from packmj.lab.markermap import load_marker_map
from packmj.model.response import CHANNELS
from packmj.workflows.replay import cycles_frame, replay, summary_dict, timeseries_frame
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]
MAP_PIG = ROOT / "examples" / "markers_plugin_gait.toml"
MAP_OS = ROOT / "examples" / "markers_opensim_gait2354.toml"


def c3d(name: str) -> Path:
    """A real walking C3D of opensim-core (vendored in tests/data)."""
    return gait_file(f"opensim_core_walking_c3d/{name}")


def w1(name: str) -> Path:
    """A file of the 15 s treadmill trial subject01_walk1 (its TRC is only in ../shared: tests marked shared)."""
    return shared_file(f"opensim_gait2354_subject01_walk1/{name}")


# SOURCE.md golden values: the one full stride with the full trunk set, and its vertical peak-to-peak per marker.
C3D_STRIDES = {
    "walking2.c3d": {"side": "left", "start_s": 2.15, "end_s": 3.12,
                     "p2p_mm": {"C7": 60.2, "T10": 58.9, "CLAV": 63.2, "STRN": 64.1}, "forward": "+X"},
    "walking5.c3d": {"side": "right", "start_s": 2.35, "end_s": 3.34,
                     "p2p_mm": {"C7": 56.8, "T10": 58.6, "CLAV": 58.9, "STRN": 59.6}, "forward": "-X"},
    "test_walking.c3d": {"side": "right", "start_s": 1.63, "end_s": 2.61,
                         "p2p_mm": {"C7": 58.0, "T10": 58.4, "CLAV": 65.4, "STRN": 68.8}, "forward": "-X"},
}
W1_P2P_MM = {"Sternum": 45.1, "R.Acromium": 54.5, "L.Acromium": 52.1, "V.Sacral": 38.2}
W1_RIGHT_HS_S = (0.63, 1.86, 3.09)
EXCURSION_TOL_MM = 3.0   # the acceptance tolerance
EVENT_TOL_S = 0.02       # SOURCE.md gives event times to 10 ms


@pytest.fixture(scope="module")
def c3d_replay():
    # SOURCE.md's strides and excursions are over Zeni's strides: events from foot kinematics alone (by default the
    # plates' own events replace Zeni's where a plate saw the foot: tests/test_trial.py)
    return replay([c3d(n) for n in C3D_STRIDES], pm.default_pack(),
                  replace(load_marker_map(MAP_PIG), event_source="kinematic"))


@pytest.fixture(scope="module")
def w1_replay():
    return replay([w1("subject01_walk1_15s.trc")], pm.default_pack(), load_marker_map(MAP_OS),
                  grf=[w1("subject01_walk1_grf_15s.mot")])


def test_c3d_trials_strides_axes_and_excursion_match_source(c3d_replay):
    sm = summary_dict(c3d_replay)
    for t in sm["trials"]:
        gold = C3D_STRIDES[Path(t["file"]).name]
        assert t["lab"]["up"] == "+Z" and t["lab"]["forward"] == gold["forward"]
        assert t["trunk_set"] == "isb" and t["mode"] == "simulate-only"
        assert len(t["strides"]) == 1
        s = t["strides"][0]
        assert s["side"] == gold["side"]
        assert t["event_source"] == "kinematic"
        assert s["start_s"] == pytest.approx(gold["start_s"], abs=EVENT_TOL_S)
        assert s["end_s"] == pytest.approx(gold["end_s"], abs=EVENT_TOL_S)
        for lab, v in gold["p2p_mm"].items():
            assert s["vertical_p2p_mm"][lab] == pytest.approx(v, abs=EXCURSION_TOL_MM), lab
    assert sm["cycles_total"] == 1  # only walking2 has a full left stride


def test_c3d_results_are_plausible(c3d_replay):
    """Mean F_py over the trial ~ m g cos(tilt) (the trial is not a whole number of strides: 10 %); the pack
    slides tens of mm, not metres."""
    for t in summary_dict(c3d_replay)["trials"]:
        assert t["sim_Fp_y_mean_N"] == pytest.approx(t["mg_cos_tilt_N"], rel=0.1)
        lo, hi = t["sim_u_range_mm"]
        assert 5.0 < hi - lo < 80.0 and -100 < lo < 0


@pytest.mark.shared
def test_treadmill_trc_strides_and_excursion_match_source(w1_replay):
    sm = summary_dict(w1_replay)
    t = sm["trials"][0]
    assert (t["lab"]["up"], t["lab"]["forward"], t["trunk_set"], t["event_source"]) == ("+Y", "+X", "shoulders", "grf")
    strides = t["strides"]
    right = [s for s in strides if s["side"] == "right"]
    left = [s for s in strides if s["side"] == "left"]
    assert (len(right), len(left)) == (11, 12)  # SOURCE.md: 11 full right strides, 12 full left
    np.testing.assert_allclose([s["start_s"] for s in right[:3]], W1_RIGHT_HS_S, atol=EVENT_TOL_S)
    assert np.mean([s["duration_s"] for s in strides]) == pytest.approx(1.23, abs=0.01)
    for lab, v in W1_P2P_MM.items():
        assert np.mean([s["vertical_p2p_mm"][lab] for s in strides]) == pytest.approx(v, abs=EXCURSION_TOL_MM), lab
    assert sm["cycles_total"] == 11  # the first left stride starts 5 ms after the first sample: edge, not used
    assert "trial's start or end" in t["rejected_cycles"][0]["reason"]
    # mean over whole cycles: the cycle mean of the vertical acceleration is ~0, so F_py ~ m g cos(tilt)
    assert np.mean(w1_replay.mean_sim["Fp_y_N"]) == pytest.approx(t["mg_cos_tilt_N"], rel=0.02)
    assert 5.0 < np.ptp(w1_replay.mean_sim["u_m"]) * 1e3 < 40.0


@pytest.mark.shared
def test_treadmill_phases_are_reported_caption_style(w1_replay):
    ph = w1_replay.phases
    assert 58 < ph["stance_pct"][1] < 66 and ph["double_support_pct"][0][0] == 0
    text = summary_dict(w1_replay)["phases_text"]
    assert text.startswith("stance 0–") and "double support 0–" in text


@pytest.mark.shared
def test_simulate_only_outputs_have_no_measured_columns(w1_replay):
    ts, cy = timeseries_frame(w1_replay), cycles_frame(w1_replay)
    assert not any(c.startswith("meas_") for c in ts.columns)
    assert {"trial", "time_s", "gait_pct", "sim_u_m", "sim_Fp_y_N", "sim_Mpack_z_Nm"} <= set(ts.columns)
    assert list(cy["gait_pct"]) == list(range(101))
    assert {f"sim_{ch}_{s}" for ch in CHANNELS for s in ("mean", "sd")} <= set(cy.columns)


# ------------------------------------------------------------------------------------------ virtual lab
def _truth_pack():
    return pm.default_pack()


def _round_trip(tmp_path, *, noise_m, gaps, sim_mode="steady", seed=4):
    trunk, events, start = gait_source(n_cycles=8)
    st = synthesize(trunk, events, CoreTruth(_truth_pack()), SynthOptions(noise_m=noise_m, gaps=gaps, seed=seed,
                                                                           lab_up="+Y", lab_forward="-Z"),
                    record_from_s=start)
    paths = write_synth(st, tmp_path)
    res = replay([paths["c3d"]], pm.load_pack(paths["pack"]), load_marker_map(paths["markers"]), sim_mode=sim_mode)
    truth = pd.read_csv(paths["truth"])
    return res, truth, st


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def test_round_trip_noise_free_recovers_truth(tmp_path):
    """No noise: the replay's measured and simulated pack equal the truth except for the 15 Hz filter and the
    spline end effects (the first 0.5 s, where the simulation's initial state comes from the filtered edge,
    and the last 0.2 s excluded): u within 0.01 mm, F_py within 0.2 N RMS."""
    res, truth, _ = _round_trip(tmp_path, noise_m=0.0, gaps=0, sim_mode="continuous")
    r = res.trials[0]
    i = slice(50, -20)
    assert _rms((r.meas.u_m - truth["u_m"])[i]) < 1e-5
    assert _rms((r.meas.Fp_N[:, 1] - truth["Fp_y_N"])[i]) < 0.2
    assert _rms((r.sim.u_m - truth["u_m"])[i]) < 1e-5
    assert _rms((r.sim.Fp_N[:, 1] - truth["Fp_y_N"])[i]) < 0.2
    assert res.n_cycles == 8 and r.trial.event_source == "c3d"
    assert r.trial.lab_up == "+Y" and r.trial.lab_forward == "-Z"


def test_round_trip_with_noise_and_gaps(tmp_path):
    """0.5 mm marker noise, short gaps: measured u within 1 mm RMS of truth per sample; measured F_py within 12 N
    RMS per sample (twice-differentiated noise, 100 Hz, 15 Hz cut-off) and within 4 N on the cycle-mean curve;
    simulated u within 1 mm RMS of truth, and the simulated cycle-mean F_py within 4 N RMS of the truth's
    (measured with this seed: 0.57 mm, 7.9 N, 3.3 N, 0.63 mm, 2.3 N)."""
    res, truth, st = _round_trip(tmp_path, noise_m=0.5e-3, gaps=6)
    r = res.trials[0]
    assert np.isnan(st.markers.xyz_m).any()  # the gaps are really there
    i = slice(20, -20)
    assert _rms((r.meas.u_m - truth["u_m"])[i]) < 1e-3
    assert _rms((r.meas.Fp_N[:, 1] - truth["Fp_y_N"])[i]) < 12.0
    assert _rms((r.sim.u_m - truth["u_m"])[i]) < 1e-3
    # truth cycle means, from the truth table on the same cycles
    from packmj.lab import cycles as cyc

    curves = np.array([cyc.normalise(truth["time_s"].to_numpy(), truth["Fp_y_N"].to_numpy(), c) for c in r.cycles])
    meas = np.array([cyc.normalise(r.trial.time_s, r.meas.Fp_N[:, 1], c) for c in r.cycles])
    assert _rms(meas.mean(axis=0) - curves.mean(axis=0)) < 4.0
    assert _rms(r.curves_sim["Fp_y_N"].mean(axis=0) - curves.mean(axis=0)) < 4.0
    assert res.metrics["u_m"]["r"] > 0.99 and res.metrics["Fp_y_N"]["nrmse"] < 0.05
    # the other channels on the cycle means (truth ranges: F_px 27 N, F_pz 30 N, M_px 0.9 N m); the simulated
    # ones carry the trunk landmarks' noise through the lever arm (8 Hz orientation filter; 15 Hz alone: F_pz 19 N)
    for ch, tol_sim, tol_meas in (("Fp_x_N", 6.0, 4.0), ("Fp_z_N", 7.0, 4.0), ("Mp_x_Nm", 0.45, 0.4)):
        tc = np.array([cyc.normalise(truth["time_s"].to_numpy(), truth[ch].to_numpy(), c) for c in r.cycles]).mean(0)
        mc = np.array([cyc.normalise(r.trial.time_s, r.meas.columns()[ch], c) for c in r.cycles]).mean(0)
        assert _rms(r.curves_sim[ch].mean(axis=0) - tc) < tol_sim, ch
        assert _rms(mc - tc) < tol_meas, ch
    assert any("filled by cubic spline" in w for w in r.trial.warnings)
    # the model is the truth: no channel differs beyond cycle-to-cycle variability in u and F_py
    assert not res.gaps["u_m"].significant and not res.gaps["Fp_y_N"].significant


def test_cli_replay_writes_the_three_outputs(tmp_path, capsys):
    trunk, events, start = gait_source(n_cycles=3)
    st = synthesize(trunk, events, CoreTruth(_truth_pack()), SynthOptions(), record_from_s=start)
    p = write_synth(st, tmp_path)
    out = tmp_path / "rep"
    assert main(["replay", str(p["c3d"]), "--pack", str(p["pack"]), "--markers", str(p["markers"]),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 left gait cycle(s), compare" in text and "Fp_y_N" in text
    ts = pd.read_csv(out / "timeseries.csv")
    assert {f"sim_{c}" for c in CHANNELS} <= set(ts.columns) and {f"meas_{c}" for c in CHANNELS} <= set(ts.columns)
    cy = pd.read_csv(out / "cycles.csv")
    assert len(cy) == 101 and "meas_Fp_y_N_mean" in cy and "sim_u_m_sd" in cy
    sm = json.loads((out / "summary.json").read_text())
    assert sm["cycles_total"] == 3 and set(sm["metrics"]) == set(CHANNELS)
    assert {"rmse", "nrmse", "r", "harmonics"} <= set(sm["metrics"]["Fp_y_N"])
    assert sm["trials"][0]["mode"] == "compare" and sm["trials"][0]["pack_markers"][0] == "PK1"
    assert sm["discrepancy"] == {}  # 3 cycles: too few for the test against cycle-to-cycle variability
    assert any("no discrepancy analysis" in w for w in sm["warnings"])


@pytest.mark.shared
def test_cli_synth_from_a_real_trial(tmp_path, capsys):
    """The virtual lab on a real trunk motion: the treadmill trial's trunk and GRF events, into C3D, starting at
    the first left heel strike with the truth in its steady state; replayed, measured u is within 1 mm RMS of
    the truth."""
    out = tmp_path / "lab"
    assert main(["synth", "--pack", str(ROOT / "models" / "default_pack.toml"), "--out", str(out),
                 "--trunk", str(w1("subject01_walk1_15s.trc")), "--grf", str(w1("subject01_walk1_grf_15s.mot")),
                 "--markers", str(MAP_OS), "--seed", "3"]) == 0
    assert "truth in steady state" in capsys.readouterr().out
    info = json.loads((out / "synth.json").read_text())
    assert info["labels"][:4] == ["C7", "T8", "IJ", "PX"] and len(info["labels"]) == 12
    assert info["rate_hz"] == 100.0 and info["events"]
    res = replay([out / "trial.c3d"], pm.load_pack(out / "pack.toml"), load_marker_map(out / "markers.toml"))
    r = res.trials[0]
    assert r.meas is not None and r.trial.event_source == "c3d" and res.n_cycles >= 10
    truth = pd.read_csv(out / "truth.csv")
    assert _rms((r.meas.u_m - truth["u_m"])[20:-20]) < 1e-3
    # the truth starts at the periodic steady state of the source's first left stride, at its heel strike
    from packmj.lab.trial import load_trial
    from packmj.workflows.synth import steady_start

    src = load_trial(w1("subject01_walk1_15s.trc"), load_marker_map(MAP_OS), grf=w1("subject01_walk1_grf_15s.mot"))
    start, x0 = steady_start(pm.default_pack(), src.trunk, list(src.events))
    assert start == pytest.approx(0.005, abs=0.01)  # SOURCE.md's first left heel strike
    assert (truth["u_m"][0], truth["u_dot_mps"][0]) == pytest.approx(x0, abs=1e-12)


@pytest.mark.parametrize("case", ["no_trial", "bad_map_key", "too_many_grf", "two_pack_markers", "no_out_parent",
                                  "nan_cutoff", "twice", "events_c3d_missing", "wrong_up", "summary_is_folder",
                                  "empty_pack_markers"])
def test_cli_replay_bad_input(tmp_path, capsys, case):
    trunk, events, start = gait_source(n_cycles=2)
    st = synthesize(trunk, events, CoreTruth(_truth_pack()), SynthOptions(), record_from_s=start)
    p = write_synth(st, tmp_path)
    pack, mmap, trial, out = p["pack"], p["markers"], str(p["c3d"]), tmp_path / "rep"
    args = ["replay", trial, "--pack", str(pack), "--markers", str(mmap), "--out", str(out)]
    expect = ""
    if case == "no_trial":
        args[1] = str(tmp_path / "missing.c3d")
        expect = "missing.c3d"
    elif case == "bad_map_key":
        mmap.write_text(mmap.read_text() + "\n[processing]\ncut_off = 6\n")
        expect = "unknown key [processing] 'cut_off'"
    elif case == "too_many_grf":
        args += ["--grf", "a.mot", "--grf", "b.mot"]
        expect = "2 GRF files for 0 TRC trials"
    elif case == "two_pack_markers":
        text = pack.read_text().replace("PK3 = ", "XK3 = ").replace("PK4 = ", "XK4 = ").replace("PK5 = ", "XK5 = ")
        text = text.replace("PK6 = ", "XK6 = ").replace("PK7 = ", "XK7 = ").replace("PK8 = ", "XK8 = ")
        pack.write_text(text)
        expect = "only 2 of the pack's 8 markers"
    elif case == "no_out_parent":
        out = tmp_path / "a" / "b"
        args[-1] = str(out)
        expect = "does not exist"
    elif case == "nan_cutoff":
        args += ["--cutoff", "nan"]
        expect = "--cutoff nan"
    elif case == "twice":
        args.insert(2, trial)
        expect = "given twice"
    elif case == "events_c3d_missing":
        args[1] = str(c3d("walking2.c3d"))
        args[5] = str(tmp_path / "m.toml")
        (tmp_path / "m.toml").write_text('[events]\nsource = "c3d"\n')
        expect = 'source = "c3d" but the file has no events'
    elif case == "wrong_up":
        args[1] = str(c3d("walking2.c3d"))
        args[5] = str(tmp_path / "m.toml")
        (tmp_path / "m.toml").write_text('[lab]\nup = "+Y"\n')
        expect = "says [lab] up = '+Y' but the trunk sits above the feet along +Z"
    elif case == "summary_is_folder":
        out.mkdir()
        (out / "summary.json").mkdir()
        expect = "summary.json: is a folder"
    elif case == "empty_pack_markers":
        text = pack.read_text()
        pack.write_text(text[: text.index("\n[pack.markers]")] + "\n[pack.markers]\n")
        expect = "[pack.markers]: is empty"
    before = {f: f.read_bytes() for f in tmp_path.iterdir() if f.is_file()}
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("packmj: error:") and expect in err and "\n" not in err
    if case == "summary_is_folder":  # nothing partial: the other two files were not written either
        assert sorted(x.name for x in out.iterdir()) == ["summary.json"]
    else:
        assert not out.exists()
    assert {f: f.read_bytes() for f in tmp_path.iterdir() if f.is_file()} == before  # inputs untouched


def test_long_gap_in_a_real_trial_is_refused_with_its_frame_range(tmp_path, capsys):
    """A trunk marker blanked for 0.2 s inside the analysed span: refused, naming marker and frames."""
    from packmj.lab.c3d import read_c3d, write_c3d

    mt = read_c3d(c3d("walking2.c3d"))
    xyz = mt.xyz_m.copy()
    k = mt.labels.index("STRN")
    i = np.flatnonzero((mt.time_s > 2.5) & (mt.time_s < 2.7))
    xyz[i, k] = np.nan
    from dataclasses import replace

    bad = tmp_path / "gappy.c3d"
    write_c3d(bad, replace(mt, xyz_m=xyz))
    assert main(["replay", str(bad), "--pack", str(ROOT / "models" / "default_pack.toml"), "--markers", str(MAP_PIG),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "STRN" in err and f"frames {mt.first_frame + i[0]}-{mt.first_frame + i[-1]}" in err


def test_a_pack_marker_hidden_for_a_while_leaves_the_pose_to_the_others(tmp_path):
    """One pack marker occluded for 0.3 s (longer than a fillable gap): the pose there comes from the other 7
    markers, u stays within 1 mm of the truth, and the trial is not cut short."""
    from dataclasses import replace

    from packmj.lab.c3d import read_c3d, write_c3d

    trunk, events, start = gait_source(n_cycles=4)
    st = synthesize(trunk, events, CoreTruth(_truth_pack()), SynthOptions(seed=2), record_from_s=start)
    p = write_synth(st, tmp_path)
    mt = read_c3d(p["c3d"])
    xyz = mt.xyz_m.copy()
    xyz[150:180, mt.labels.index("PK1")] = np.nan
    write_c3d(p["c3d"], replace(mt, xyz_m=xyz))
    res = replay([p["c3d"]], pm.load_pack(p["pack"]), load_marker_map(p["markers"]))
    r = res.trials[0]
    assert len(r.trial.time_s) == len(mt.time_s) and "PK1" in r.trial.pack_labels
    assert any("PK1: not seen in 30 frame(s)" in w for w in r.trial.warnings)
    truth = pd.read_csv(p["truth"])
    assert _rms((r.meas.u_m - truth["u_m"])[20:-20]) < 1e-3
    assert _rms((r.meas.u_m - truth["u_m"])[150:180]) < 1.5e-3


def test_steady_cycle_of_a_real_stride_has_no_closure_artefact(c3d_replay):
    """A measured stride is not periodic; closing it must not put a spike at heel strike: at 0 % and 100 % every
    simulated force and moment differs from its neighbour by no more than the largest step inside the cycle
    (before the smooth closure, walking2's F_pz read -593 N there against ~15 N)."""
    for ch in ("Fp_x_N", "Fp_y_N", "Fp_z_N", "Mp_x_Nm", "Mp_y_Nm", "Mp_z_Nm"):
        x = c3d_replay.mean_sim[ch]
        inner = np.max(np.abs(np.diff(x[1:-1])))
        assert abs(x[1] - x[0]) <= 1.5 * inner and abs(x[-1] - x[-2]) <= 1.5 * inner, ch
