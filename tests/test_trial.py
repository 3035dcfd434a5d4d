"""Trial preparation: marker map resolution, event sources on real files, plate traps, lab-axis overrides."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from datafiles import gait_file

import packmj as pm
from packmj.lab.markermap import MarkerMap, load_marker_map, marker_map_from_dict, resolve
from packmj.lab.trial import SAME_EVENT_S, load_trial, unloaded_offset_N

ROOT = Path(__file__).resolve().parents[1]
MAP_PIG = ROOT / "examples" / "markers_plugin_gait.toml"
#: Zeni heel strikes precede plate contact by ~25-40 ms and its toe-offs follow by ~20 ms (measured on these files).
HS_AGREE_S, TO_AGREE_S = 0.045, 0.03


def c3d(name: str) -> Path:
    """A real walking C3D of opensim-core (vendored in tests/data)."""
    return gait_file(f"opensim_core_walking_c3d/{name}")


def test_default_map_resolves_fallbacks_and_sets():
    labels = {"C7", "T10", "CLAV", "STRN", "LCAL", "RCAL", "LMT2", "RMT2", "LASI", "RASI", "LPSI", "RPSI"}
    rm = resolve(MarkerMap(), labels, "x.c3d")
    assert rm.trunk_set == "isb" and rm.trunk == {"C7": "C7", "IJ": "CLAV", "PX": "STRN", "T8": "T10"}
    assert rm.pelvis == ("LASI", "RASI", "LPSI", "RPSI") and rm.feet["left_heel"] == "LCAL"
    assert "T8: using marker 'T10' (T10 for T8: two vertebrae lower, the Plug-in-Gait thorax)" in rm.notes
    rm = resolve(MarkerMap(), (labels - {"T10"}), "x.c3d")
    assert rm.trunk_set == "isb_no_t8" and "T8" not in rm.trunk
    rm = resolve(MarkerMap(trunk_set="isb_no_t8"), labels, "x.c3d")  # forced, although T10 exists
    assert rm.trunk_set == "isb_no_t8" and set(rm.trunk) == {"C7", "IJ", "PX"}
    os_labels = {"Sternum", "R.Acromium", "L.Acromium", "V.Sacral", "L.Heel", "R.Heel"}
    rm = resolve(MarkerMap(), os_labels, "x.trc")
    assert rm.trunk_set == "shoulders" and rm.trunk["IJ"] == "Sternum" and rm.trunk["sacrum"] == "V.Sacral"


def test_map_errors_name_the_key_and_value(tmp_path):
    with pytest.raises(pm.PackmjError, match=r"unknown section \[thorx\]"):
        marker_map_from_dict({"thorx": {}}, "m.toml")
    with pytest.raises(pm.PackmjError, match=r"\[lab\] up = 'Z'"):
        marker_map_from_dict({"lab": {"up": "Z"}}, "m.toml")
    with pytest.raises(pm.PackmjError, match="same axis"):
        marker_map_from_dict({"lab": {"up": "+Z", "forward": "-Z"}}, "m.toml")
    with pytest.raises(pm.PackmjError, match=r"com_offset_m"):
        marker_map_from_dict({"thorax": {"com_offset_m": [0, 0]}}, "m.toml")
    with pytest.raises(pm.PackmjError, match=r"marker 'XX' \(C7 in m.toml\) is not in the trial"):
        resolve(marker_map_from_dict({"thorax": {"C7": "XX"}}, "m.toml"), {"C7"}, "t.c3d")
    with pytest.raises(pm.PackmjError, match="no trunk landmark set found"):
        resolve(MarkerMap(), {"C7"}, "t.c3d")
    (tmp_path / "bad.toml").write_text("[lab\n")
    with pytest.raises(pm.PackmjError, match="not valid TOML"):
        load_marker_map(tmp_path / "bad.toml")


def test_unloaded_offset():
    f = np.concatenate([np.full(700, -14.0), np.linspace(0, 800, 300)])
    assert unloaded_offset_N(f + np.random.default_rng(0).normal(0, 0.5, f.size)) == pytest.approx(-14.0, abs=0.2)
    assert unloaded_offset_N(np.linspace(100, 800, 1000)) == 0.0  # loaded throughout: no flat unloaded part


@pytest.mark.parametrize("name", ["walking2.c3d", "walking5.c3d", "test_walking.c3d"])
def test_plate_events_agree_with_kinematic_events(name):
    """Real plates: the unzeroed offset (-14 to -21 N) is removed; a heel strike whose heel marker is off the plate
    (the foot landed partly off it, the plate's contact starts ~0.1 s late) is dropped; the rest agree with Zeni."""
    mm = load_marker_map(MAP_PIG)
    kin = load_trial(c3d(name), replace(mm, event_source="kinematic"))
    pl = load_trial(c3d(name), replace(mm, event_source="forces"))
    assert pl.event_source == "forceplate" and kin.event_source == "kinematic"
    assert sum("not zeroed" in w for w in pl.warnings) == 2
    assert sum("heel is off the plate" in w for w in pl.warnings) == 1
    matched = 0
    for e in pl.events:
        near = [k for k in kin.events if (k.side, k.kind) == (e.side, e.kind) and abs(k.time_s - e.time_s) < 0.3]
        if not near:
            continue  # outside the span where the foot markers allow Zeni (no same event within a step)
        matched += 1
        dt = abs(near[0].time_s - e.time_s)
        assert dt < (HS_AGREE_S if e.kind == "heel_strike" else TO_AGREE_S), (e, dt)
    assert matched >= 2


def test_auto_events_combine_plates_and_kinematics_when_plates_give_no_cycle():
    """walking2's two plates give one left heel strike: every plate event is kept, Zeni's events fill in where no
    plate saw the foot, shifted by the median plate-minus-Zeni time of the matched pairs of their kind."""
    mm = load_marker_map(MAP_PIG)
    t = load_trial(c3d("walking2.c3d"), mm)
    assert t.event_source == "forceplate+kinematic"
    assert any("from the force plates" in w and "foot kinematics (Zeni)" in w for w in t.warnings)
    plates = load_trial(c3d("walking2.c3d"), replace(mm, event_source="forces")).events
    zeni = load_trial(c3d("walking2.c3d"), replace(mm, event_source="kinematic")).events
    assert [e for e in t.events if e.source == "forceplate"] == list(plates)

    def matched(k):
        return [p for p in plates if (p.side, p.kind) == (k.side, k.kind) and abs(p.time_s - k.time_s) < SAME_EVENT_S]

    shift = {kind: np.median([matched(k)[0].time_s - k.time_s for k in zeni if k.kind == kind and matched(k)])
             for kind in ("heel_strike", "toe_off")}
    expect = sorted((round(k.time_s + shift[k.kind], 9), k.side, k.kind) for k in zeni if not matched(k))
    got = sorted((round(e.time_s, 9), e.side, e.kind) for e in t.events if e.source == "kinematic")
    assert got == expect and len(got) >= 2
    assert 0.0 < shift["heel_strike"] < HS_AGREE_S  # Zeni's heel strikes come early (docstring above)
    hs = [e for e in t.events if e.kind == "heel_strike" and e.side == "left"]
    assert len(hs) == 2  # one full left cycle, as with Zeni alone


def test_lab_axes_from_the_map_override_detection_and_are_checked():
    mm = load_marker_map(MAP_PIG)
    t = load_trial(c3d("walking5.c3d"), mm)
    assert (t.lab_up, t.lab_forward) == ("+Z", "-X")
    with pytest.raises(pm.PackmjError, match="travels -X but faces"):
        load_trial(c3d("walking5.c3d"), replace(mm, forward="auto", labels={**mm.labels, "left_toe": "LCAL",
                                                                                "right_toe": "RCAL",
                                                                                "left_heel": "LMT2",
                                                                                "right_heel": "RMT2"}))
    # trunk frame: y_t close to vertical in the paper frame (a few degrees of forward lean)
    R = t.trunk.samples.R_trunk_to_world
    tilt = np.degrees(np.arccos(R[:, 1, 1]))
    assert 0 < tilt.mean() < 15 and np.mean(R[:, 0, 0]) > 0.95  # x_t points forward


def test_units_override_is_applied(tmp_path):
    """A C3D whose header says mm but holds metres is refused; [lab] units = "m" replays it unchanged."""
    from packmj.lab.c3d import read_c3d, write_c3d

    mt = read_c3d(c3d("walking2.c3d"))
    bad = tmp_path / "wrong_units.c3d"
    write_c3d(bad, replace(mt, xyz_m=mt.xyz_m / 1000.0))  # metre numbers under POINT:UNITS 'mm'
    with pytest.raises(pm.PackmjError, match="look"):
        load_trial(bad, load_marker_map(MAP_PIG))
    good = load_trial(c3d("walking2.c3d"), load_marker_map(MAP_PIG))
    fixed = load_trial(bad, replace(load_marker_map(MAP_PIG), units="m"))
    np.testing.assert_allclose(fixed.trunk.samples.pos_m, good.trunk.samples.pos_m, atol=1e-6)
    assert any("units" in w for w in fixed.warnings)
