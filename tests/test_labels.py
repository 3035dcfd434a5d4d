"""Label matching as gait labs write labels (packmj.lab.labels), the landmark sets and lab axes found from what a file
has (packmj.lab.markermap, packmj.lab.kinematics), and the walking check."""

import numpy as np
import pytest
from datafiles import gait_file
from scipy.spatial.transform import Rotation

import packmj as pm
from packmj.lab.kinematics import STEP_VERTICAL_RMS_M, detect_lab_axes, lab_to_paper, thorax_frame, walking_evidence
from packmj.lab.labels import SYNONYMS, label_index, normalise, subject_of
from packmj.lab.markermap import MarkerMap, marker_map_from_dict, resolve

BTS = ("c7", "r should", "l should", "sacrum", "r asis", "r bar 1", "r knee 1", "RATT", "r heel", "r met", "l asis",
       "l heel", "l met")
VICON = tuple(f"Daphnee:{x}" for x in ("ASISr", "ASISl", "PSISr", "PSISl", "STERr", "STERl", "STER", "XIPH", "T1",
                                        "T10", "CLAV_SC", "ACRO_tip")) + ("boite:gauche_ext", "boite:avant_droit")
PIG_UPPER = ("LFHD", "RFHD", "LSHO", "RSHO", "CLAV", "LELB", "LASI", "ASI", "T10", "RASI", "STRN", "C7")


def test_normalise_ignores_case_prefix_and_separators():
    same = ["r should", "R_Should", "R.SHOULD", "r-should", "Subject 1:r  should", "rshould"]
    assert {normalise(x) for x in same} == {"rshould"}
    assert normalise("V.Sacral") == normalise("VSACRAL") == "vsacral"
    assert normalise("LASI") != normalise("LASIS")  # separators only: spellings are synonyms, not equal
    assert subject_of("Daphnee:STER") == "Daphnee" and subject_of("STER") is None and subject_of(":C7") is None


def test_every_synonym_names_one_role_side():
    """No key is a synonym of both sides (a left label never matches a right role)."""
    for stem in ("heel", "toe", "asis", "psis", "acromion"):
        left = {normalise(x) for r, v in SYNONYMS.items() if r.startswith("left_") and stem in r for x in v}
        right = {normalise(x) for r, v in SYNONYMS.items() if r.startswith("right_") and stem in r for x in v}
        assert left and right and not (left & right), stem


def test_davis_bts_labels_resolve_without_a_map():
    rm = resolve(MarkerMap(), BTS, "BTS.c3d")
    assert rm.trunk_set == "davis"
    assert rm.trunk == {"C7": "c7", "right_acromion": "r should", "left_acromion": "l should", "sacrum": "sacrum"}
    assert rm.feet == {"left_heel": "l heel", "right_heel": "r heel", "left_toe": "l met", "right_toe": "r met"}
    assert rm.pelvis == ("l asis", "r asis", "sacrum")
    assert "right_acromion: using marker 'r should'" in rm.notes and any("set davis" in n for n in rm.notes)


def test_vicon_subject_prefix_and_side_suffixes():
    rm = resolve(MarkerMap(), VICON, "Vicon.c3d")
    assert rm.subject is None and rm.trunk_set == "isb"
    assert rm.trunk == {"C7": "Daphnee:T1", "IJ": "Daphnee:STER", "PX": "Daphnee:XIPH", "T8": "Daphnee:T10"}
    assert rm.pelvis == ("Daphnee:ASISl", "Daphnee:ASISr", "Daphnee:PSISl", "Daphnee:PSISr")
    assert "C7: using marker 'Daphnee:T1' (T1 for C7: one vertebra lower)" in rm.notes  # every fallback is said


def test_several_subjects_ask_for_one():
    two = VICON + tuple(x.replace("Daphnee:", "Marc:") for x in VICON if x.startswith("Daphnee:"))
    with pytest.raises(pm.PackmjError, match=r"several subjects' markers \(Daphnee, Marc\); choose one with "
                                             r"--subject NAME"):
        resolve(MarkerMap(), two, "two.c3d")
    rm = resolve(MarkerMap(subject="Marc"), two, "two.c3d")
    assert rm.subject == "Marc" and rm.trunk["IJ"] == "Marc:STER" and rm.pelvis[0] == "Marc:ASISl"
    with pytest.raises(pm.PackmjError, match=r"--subject 'Anne' is not in the file \(subjects: Daphnee, boite, Marc\)"):
        resolve(MarkerMap(subject="Anne"), two, "two.c3d")
    # [lab] subject in a map does the same as --subject
    assert resolve(marker_map_from_dict({"lab": {"subject": "Marc"}}), two, "two.c3d").subject == "Marc"


def test_two_candidates_for_one_landmark_are_never_guessed():
    with pytest.raises(pm.PackmjError, match=r"marker 'C7' matches 2 labels of the trial \('C7', 'c7'\)"):
        resolve(MarkerMap(), PIG_UPPER + ("c7",), "x.c3d")
    rm = resolve(MarkerMap(), PIG_UPPER + ("IJ",), "x.c3d")  # two synonyms: the better one, both named
    assert rm.trunk["IJ"] == "IJ" and "IJ: using marker 'IJ' (also in the trial: 'CLAV')" in rm.notes


def test_a_xiphoid_marker_is_never_taken_for_the_top_of_the_sternum():
    """Plug-in-Gait without CLAV: STRN (xiphoid) is not the shoulders set's IJ; C7, acromions, sacrum: davis."""
    rm = resolve(MarkerMap(), "C7 STRN LSHO RSHO SACR LHEE RHEE".split(), "x.c3d")
    assert rm.trunk_set == "davis" and "IJ" not in rm.trunk
    assert resolve(MarkerMap(), "C7 SXS L_SAE R_SAE SACR".split(), "x").trunk_set == "davis"


def test_other_protocols_feet_and_shoulders():
    rm = resolve(MarkerMap(), "CV7 SJN SXS TV8 L_FCC R_FCC L_FM2 R_FM2 L_IAS R_IAS SACR".split(), "cast.c3d")
    assert rm.feet == {"left_heel": "L_FCC", "right_heel": "R_FCC", "left_toe": "L_FM2", "right_toe": "R_FM2"}
    rm = resolve(MarkerMap(), "C7 CLAV STRN T10 HEEL_l HEEL_r TOE_l TOE_r ASIS_l ASIS_r".split(), "sfx.c3d")
    assert rm.feet == {"left_heel": "HEEL_l", "right_heel": "HEEL_r", "left_toe": "TOE_l", "right_toe": "TOE_r"}
    assert rm.pelvis == ("ASIS_l", "ASIS_r")
    rm = resolve(MarkerMap(), "IJ LAA RAA SACR".split(), "isb_shoulder.c3d")
    assert rm.trunk_set == "shoulders" and rm.trunk["right_acromion"] == "RAA"


def test_a_map_may_switch_the_filter_off():
    assert marker_map_from_dict({"processing": {"cutoff_hz": 0}}).cutoff_hz == 0.0  # docs/formats.md#marker-map: 0 = no filter


def test_plug_in_gait_upper_body_and_pelvis_groups():
    rm = resolve(MarkerMap(), PIG_UPPER, "x.c3d")
    assert rm.trunk_set == "isb" and rm.trunk == {"C7": "C7", "IJ": "CLAV", "PX": "STRN", "T8": "T10"}
    assert rm.pelvis == ("LASI", "RASI") and rm.feet == {}  # an ASIS pair alone is a pelvis
    for sacrum in ("SACR", "VSAC", "V.Sacral", "S2", "sacrum"):
        assert resolve(MarkerMap(), ("C7", "T10", "CLAV", "STRN", sacrum), "x.c3d").pelvis == (sacrum,)
    assert resolve(MarkerMap(), ("C7", "CLAV", "STRN", "L_IAS", "R_IAS", "SACR"), "x").pelvis == ("L_IAS", "R_IAS",
                                                                                                  "SACR")


def test_a_map_label_is_exact_first_then_matched():
    mm = marker_map_from_dict({"thorax": {"C7": "C7", "IJ": "CLAV", "PX": "STRN"}}, "m.toml")
    rm = resolve(mm, tuple(f"S:{x}" for x in PIG_UPPER), "x.c3d")
    assert rm.trunk["C7"] == "S:C7" and "C7: marker 'C7' of m.toml is 'S:C7' in the trial" in rm.notes
    with pytest.raises(pm.PackmjError, match=r"marker 'XX' \(C7 in m.toml\) is not in the trial"):
        resolve(marker_map_from_dict({"thorax": {"C7": "XX"}}, "m.toml"), PIG_UPPER, "x.c3d")


def test_label_index_is_restricted_to_the_subject():
    idx = label_index(("A:C7", "B:XX", "T10"), "A")
    assert idx.labels == ("A:C7", "T10") and idx.find("c7") == "A:C7" and idx.find("XX") is None


def _thorax(n=400, rate=100.0, up="+Z", fwd="-Y"):
    """ISB landmarks of an upright thorax (5 deg forward lean, small sway) in a lab frame, and the lab->paper R."""
    t = np.arange(n) / rate
    R = Rotation.from_rotvec(np.column_stack([0.03 * np.sin(2 * np.pi * t), 0.02 * np.sin(4 * np.pi * t),
                                              np.full(n, -np.radians(5))])).as_matrix()
    local = {"IJ": (0.0, 0.0, 0.0), "C7": (-0.14, 0.04, 0.0), "PX": (0.02, -0.18, 0.0), "T8": (-0.13, -0.15, 0.0)}
    com = np.column_stack([0.0 * t, 1.3 + 0.02 * np.sin(4 * np.pi * t), 0.0 * t])
    P = lab_to_paper(up, fwd)
    return t, {k: (com + R @ np.array(v)) @ P for k, v in local.items()}


@pytest.mark.parametrize("up,fwd", [("+Z", "-Y"), ("+Y", "+X"), ("-Y", "+Z")])
def test_lab_axes_from_the_thorax_alone(up, fwd):
    """No feet, no pelvis, no travel (treadmill): up from the thorax long axis, forward from its anterior axis."""
    t, lm = _thorax(up=up, fwd=fwd)
    R_lab = thorax_frame("isb", lm)
    got = detect_lab_axes(time_s=t, top_m=lm["IJ"], bottom_m=None, travel_m=lm["IJ"], front_m=None, back_m=None,
                          thorax_R=R_lab)
    assert got[:2] == (up, fwd) and "thorax long axis" in got[2] and "thorax facing" in got[2]
    # tilted 45 deg about a lab axis: no lab axis is up (the one-line refusal, not a guess)
    lying = {k: v @ Rotation.from_euler("x", 45, degrees=True).as_matrix().T for k, v in lm.items()}
    with pytest.raises(pm.PackmjError, match="cannot tell the lab's up axis"):
        detect_lab_axes(time_s=t, top_m=lying["IJ"], bottom_m=None, travel_m=lying["IJ"], front_m=None,
                        back_m=None, thorax_R=thorax_frame("isb", lying))


def test_davis_frame_y_axis_against_the_plug_in_gait_thorax():
    """The stated expected error of the davis set (markermap docstring): on the opensim-core C3Ds the sacrum (mid-
    PSIS) -> C7 axis leans 2-3 deg forward of the Plug-in-Gait thorax's y axis; the sternum axis 15 deg back."""
    from packmj.lab.c3d import read_c3d

    for name, lo, hi in (("walking2", 1.5, 2.7), ("walking5", 2.0, 3.4), ("test_walking", 2.2, 3.8)):
        raw = read_c3d(gait_file(f"opensim_core_walking_c3d/{name}.c3d"))
        m = {k: raw.marker(k) for k in ("C7", "T10", "CLAV", "STRN", "LPSI", "RPSI")}
        ok = np.all([np.isfinite(v).all(axis=1) for v in m.values()], axis=0)
        m = {k: v[ok] for k, v in m.items()}
        lm = {"C7": m["C7"], "T8": m["T10"], "IJ": m["CLAV"], "PX": m["STRN"]}
        R = thorax_frame("isb", lm)
        sac = 0.5 * (m["LPSI"] + m["RPSI"])
        # the davis y axis, made normal to the thorax's z (no acromions in these files)
        y = m["C7"] - sac
        y -= np.sum(y * R[:, :, 2], axis=1, keepdims=True) * R[:, :, 2]
        lean = np.degrees(np.arctan2(np.sum(y * R[:, :, 0], axis=1), np.sum(y * R[:, :, 1], axis=1)))
        assert lo < lean.mean() < hi and lean.std() < 1.0, (name, lean.mean())
        back = np.degrees(np.arccos(np.sum(thorax_frame("isb_no_t8", lm)[:, :, 1] * R[:, :, 1], axis=1)))
        assert 13 < back.mean() < 17


def test_davis_frame_is_the_acromion_line_and_sacrum_to_c7():
    rng = np.random.default_rng(3)
    R0 = Rotation.random(50, random_state=4).as_matrix()
    local = {"C7": (-0.1, 0.05, 0.0), "right_acromion": (-0.02, 0.0, 0.19), "left_acromion": (-0.02, 0.0, -0.19),
             "sacrum": (-0.12, -0.5, 0.0)}
    off = rng.normal(size=(50, 3))
    lm = {k: off + R0 @ np.array(v) for k, v in local.items()}
    R = thorax_frame("davis", lm)
    np.testing.assert_allclose(R[:, :, 2], R0[:, :, 2], atol=1e-12)
    y_local = np.array([0.02, 0.55, 0.0]) / np.hypot(0.02, 0.55)  # sacrum -> C7 in these axes
    np.testing.assert_allclose(np.einsum("nji,nj->ni", R0, R[:, :, 1]), np.tile(y_local, (50, 1)), atol=1e-12)


def test_walking_evidence_tells_walking_from_standing_and_swaying():
    rate = 100.0
    t = np.arange(int(8 * rate)) / rate
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.0005, (len(t), 3))
    walk = np.column_stack([0 * t, 1.3 + 0.022 * np.cos(2 * np.pi * 1.9 * t), 0.017 * np.sin(np.pi * 1.9 * t)])
    ev = walking_evidence(t, walk + noise)  # treadmill: no travel, 44 mm bounce at the step frequency
    assert not ev.overground and ev.periodic and ev.walking and abs(ev.step_period_s - 1 / 1.9) < 0.02
    over = walk + np.column_stack([1.4 * t, 0 * t, 0 * t])
    assert walking_evidence(t, over).overground
    stand = np.column_stack([0 * t, 1.3 + 0.001 * np.sin(2 * np.pi * 0.3 * t), 0 * t]) + noise
    ev = walking_evidence(t, stand)
    assert not ev.walking and ev.refusal().startswith(f"no walking: trunk travel {ev.travel_m:.2f} m in 8.0 s")
    # a large slow sway (bending to pick up a box every 3 s) is not stride-periodic
    sway = np.column_stack([0 * t, 1.3 + 0.1 * np.sin(2 * np.pi * t / 3.0), 0 * t]) + noise
    assert not walking_evidence(t, sway).walking
    # slow pathological gait: 0.2 m/s overground, or on a treadmill 8 mm of bounce at 55 steps/min
    slow = np.column_stack([0.2 * t, 1.3 + 0.011 * np.cos(2 * np.pi * (55 / 60) * t), 0 * t]) + noise
    assert walking_evidence(t, slow).overground
    slow[:, 0] = 0.0
    ev = walking_evidence(t, slow)
    assert ev.periodic and abs(ev.step_period_s - 60 / 55) < 0.03
    # a tiny periodic tremor below the amplitude floor is not walking either
    tremor = np.column_stack([0 * t, 1.3 + 0.5 * STEP_VERTICAL_RMS_M * np.cos(2 * np.pi * 2 * t), 0 * t])
    assert not walking_evidence(t, tremor).walking


def test_subject_prefixed_virtual_lab_trial_replays_as_the_plain_one(tmp_path, capsys):
    """A Vicon-style export (every label 'Subj:LABEL', trunk and pack markers alike) loads as the plain file:
    the same trunk motion, the same measured pack markers, no map."""
    from dataclasses import replace

    from packmj.cli import main
    from packmj.lab.c3d import read_c3d, write_c3d
    from packmj.lab.trial import load_trial
    from packmj.model.pack import load_pack

    lab = tmp_path / "lab"
    assert main(["synth", "--pack", "models/default_pack.toml", "--out", str(lab), "--cycles", "3",
                 "--noise-mm", "0.5"]) == 0
    raw = read_c3d(lab / "trial.c3d")
    prefixed = tmp_path / "prefixed.c3d"
    write_c3d(prefixed, replace(raw, labels=tuple(f"Subj:{x}" for x in raw.labels)))
    pack = load_pack(lab / "pack.toml")
    a = load_trial(lab / "trial.c3d", MarkerMap(), pack=pack)
    b = load_trial(prefixed, MarkerMap(), pack=pack)
    assert b.resolved.trunk == {k: f"Subj:{v}" for k, v in a.resolved.trunk.items()}
    assert b.pack_labels == a.pack_labels and len(a.pack_labels) >= 3
    np.testing.assert_array_equal(b.trunk.samples.pos_m, a.trunk.samples.pos_m)
    np.testing.assert_array_equal(b.pack_markers_m(), a.pack_markers_m())
    assert any("pack markers matched by name" in w for w in b.warnings)
    # two subjects in one file: replay asks for one, then replays it (the second subject's markers offset 1 m)
    two = tmp_path / "two.c3d"
    shifted = raw.xyz_m + np.array([0.0, 1.0, 0.0])
    write_c3d(two, replace(raw, labels=tuple(f"A:{x}" for x in raw.labels) + tuple(f"B:{x}" for x in raw.labels),
                           xyz_m=np.concatenate([raw.xyz_m, shifted], axis=1)))
    out = tmp_path / "out"
    args = ["replay", str(two), "--pack", str(lab / "pack.toml"), "--out", str(out), "--quiet"]
    capsys.readouterr()
    assert main(args) == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "several subjects' markers (A, B); choose one with --subject NAME" in err[0]
    assert main(args + ["--subject", "B"]) == 0
    assert main(["inspect", str(two), "--subject", "A"]) == 0
    # Nexus labels a pack as a subject of its own: --subject picks the person, the pack is still found
    pk = set(pack.marker_labels)
    own = tuple(f"Pack:{x}" if x in pk else f"Alice:{x}" for x in raw.labels)
    both = tmp_path / "pack_subject.c3d"
    write_c3d(both, replace(raw, labels=own + tuple(f"Bob:{x}" for x in raw.labels if x not in pk),
                            xyz_m=np.concatenate([raw.xyz_m, shifted[:, [x not in pk for x in raw.labels]]], axis=1)))
    c = load_trial(both, MarkerMap(subject="Alice"), pack=pack)
    assert c.pack_labels == a.pack_labels and c.resolved.trunk["IJ"] == "Alice:IJ"
    np.testing.assert_array_equal(c.pack_markers_m(), a.pack_markers_m())
    capsys.readouterr()
    assert main(["inspect", str(both), "--subject", "Alice", "--pack", str(lab / "pack.toml")]) == 0
    assert f"pack:       {len(pk)} of the pack file's {len(pk)} markers: compare mode" in capsys.readouterr().out
    assert main(["inspect", str(both), "--subject", "Nobody"]) == 2  # a bad option, as for replay
    assert "--subject 'Nobody' is not in the file (subjects: Alice, Pack, Bob)" in capsys.readouterr().err
