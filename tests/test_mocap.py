"""packmj.lab.mocap: the real trials (golden facts from their SOURCE.md) and one synthetic file per lab trap."""

import hashlib
from dataclasses import replace
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from datafiles import gait_file, shared_file

from packmj.errors import PackmjError
from packmj.lab.c3d import read_c3d, write_c3d
from packmj.lab.events import GaitEvent
from packmj.lab.grf import read_grf_mot
from packmj.lab.mocap import ForcePlate, MarkerTrial, usable_window
from packmj.lab.trc import read_trc
from packmj.lab.trial import read_trial

# Paths relative to ../shared/data/gait (datafiles.py): the C3Ds and a 4 s excerpt of the GRF are vendored in
# tests/data; the TRCs and the full 15 s GRF are only in ../shared (tests marked shared).
C3D_DIR = "opensim_core_walking_c3d"
SUBJ = "opensim_gait2354_subject01_walk1"
TRC_15S = f"{SUBJ}/subject01_walk1_15s.trc"
TRC_2P5S = f"{SUBJ}/subject01_walk1_2p5s_current.trc"
GRF_MOT = f"{SUBJ}/subject01_walk1_grf_15s.mot"
GRF_4S = f"{SUBJ}/subject01_walk1_grf_4s.mot"  # tests/data only: the first 4 s of GRF_MOT (tests/data/SOURCE.md)
TRUNK_AND_HEELS = ("C7", "T10", "CLAV", "STRN", "LCAL", "RCAL")
JOINT_CENTRES = ("LAJC", "LHJC", "LKJC", "RAJC", "RHJC", "RKJC")

# SOURCE.md facts: frames, points (markers + 6 joint centres), window of TRUNK_AND_HEELS (s), plate peaks (N).
C3D_GOLDEN = {
    "walking2": dict(frames=1249, points=44, window_s=(1.69, 3.34), peaks_N=(950.95, 746.88)),
    "walking5": dict(frames=1103, points=40, window_s=(1.85, 3.65), peaks_N=(774.86, 910.51)),
    "test_walking": dict(frames=806, points=40, window_s=(1.16, 2.85), peaks_N=(746.98, 927.93)),
}
C3D_RATE_HZ = 250.0
ANALOG_RATE_HZ = 2000.0
TRC_RATE_HZ, TRC_FRAMES, TRC_MARKERS = 60.0, 900, 41
GRF_ROWS, GRF_END_S = 9009, 15.0133
GRF_4S_ROWS = 2401  # 0-4.0 s
RIGHT_HS_S = (0.63, 1.86, 3.09)  # SOURCE.md: vertical GRF > 50 N


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def c3d_trials():
    return {name: read_c3d(gait_file(f"{C3D_DIR}/{name}.c3d")) for name in C3D_GOLDEN}


@pytest.fixture(scope="module")
def trc15():
    return read_trial(shared_file(TRC_15S), grf=shared_file(GRF_MOT))


# ---------------------------------------------------------------------------------------------- synthetic files


def walker_mm(n=200, rate=100.0, k=6, seed=0):
    """(n, k, 3) mm: k markers spread over a person-sized box, walking +x at 1.2 m/s with a vertical bob."""
    rng = np.random.default_rng(seed)
    base = np.column_stack([rng.uniform(-0.15, 0.15, k), rng.uniform(-0.2, 0.2, k), np.linspace(0.05, 1.6, k)])
    t = np.arange(n) / rate
    xyz = base[None] + np.zeros((n, 1, 3))
    xyz[..., 0] += 1.2 * t[:, None]
    xyz[..., 2] += 0.025 * np.sin(2 * np.pi * 1.8 * t[:, None] + np.arange(k))
    return xyz * 1000.0


def write_trc(path, labels, xyz_mm, *, rate=100.0, units="mm", num_frames=None, times=None, first_frame=1,
              blank=None):
    """A TRC as OpenSim writes it; blank: (n, k) bool, cells left empty."""
    n, k = xyz_mm.shape[:2]
    times = (first_frame - 1 + np.arange(n)) / rate if times is None else times
    lines = ["PathFileType\t4\t(X/Y/Z)\tsynthetic.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:.2f}\t{rate:.2f}\t{n if num_frames is None else num_frames}\t{k}\t{units}\t{rate:.2f}\t1\t{n}",
             "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
             "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(k) for a in "XYZ"),
             ""]
    for i in range(n):
        cells = [str(first_frame + i), f"{times[i]:.3f}"]
        for j in range(k):
            cells += [""] * 3 if blank is not None and blank[i, j] else [f"{v:.5f}" for v in xyz_mm[i, j]]
        lines.append("\t".join(cells) + "\t")
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def write_c3d_raw(path, labels, xyz_mm, *, rate=100.0, units="mm", residuals=None, first_frame=1, params=()):
    """A C3D written with ezc3d directly; xyz_mm (n, k, 3) with NaN = missing; residuals (n, k); params: extra
    (group, name, value) parameters."""
    n, k = xyz_mm.shape[:2]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["header"]["points"]["first_frame"] = first_frame - 1
    pts = np.ones((4, k, n))
    pts[:3] = np.transpose(xyz_mm, (2, 1, 0))
    res = np.zeros((n, k)) if residuals is None else np.asarray(residuals, dtype=float)
    res = np.where(np.isnan(xyz_mm).any(axis=2), -1.0, res)
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": res.T[None], "camera_masks": np.zeros((7, k, n), dtype=bool)}
    for group, pname, value in params:
        c.add_parameter(group, pname, value)
    c.write(str(path))
    return Path(path)


LABELS6 = ("C7", "T10", "CLAV", "STRN", "LCAL", "RCAL")


# ---------------------------------------------------------------------------------------------- real C3D files


@pytest.mark.parametrize("name", list(C3D_GOLDEN))
def test_walking_c3d_golden_facts(c3d_trials, name):
    g, tr = C3D_GOLDEN[name], c3d_trials[name]
    assert tr.rate_hz == C3D_RATE_HZ and tr.units == "mm" and tr.first_frame == 1
    assert tr.n_frames == g["frames"] and tr.xyz_m.shape == (g["frames"], g["points"] - 6, 3)
    np.testing.assert_allclose(tr.time_s, np.arange(g["frames"]) / C3D_RATE_HZ)
    assert tr.computed_labels == JOINT_CENTRES and not set(JOINT_CENTRES) & set(tr.labels)
    assert any("computed points excluded" in w and "LAJC" in w for w in tr.warnings)
    assert tr.events == ()  # SOURCE.md: no EVENT group content (EVENT:USED 0)
    assert tr.ambiguous == ()
    # Z up, metres: the head is ~1.5-1.9 m above the floor, the heels near it.
    assert 1.5 < np.nanmedian(tr.marker("RFHD" if tr.has("RFHD") else "C7")[:, 2]) < 1.9
    assert 0.0 < np.nanmedian(tr.marker("RCAL")[:, 2]) < 0.2
    # Plates: force on the subject, vertical (+Z) peak as in SOURCE.md, analog time axis = 8 samples per frame.
    assert len(tr.plates) == 2
    for plate, peak in zip(tr.plates, g["peaks_N"]):
        assert isinstance(plate, ForcePlate) and plate.side is None
        assert plate.force_N.shape == (8 * g["frames"], 3) and plate.cop_m.shape == plate.force_N.shape
        assert plate.force_N[:, 2].max() == pytest.approx(peak, abs=0.05)
        assert 740.0 < plate.force_N[:, 2].max() < 960.0 and plate.force_N[:, 2].min() > -50.0
        np.testing.assert_allclose(plate.time_s[::8], tr.time_s)
        assert plate.time_s[1] - plate.time_s[0] == pytest.approx(1 / ANALOG_RATE_HZ)
        stance = plate.force_N[:, 2] > 300.0
        assert np.isfinite(plate.cop_m[stance]).all() and np.isnan(plate.cop_m[plate.force_N[:, 2] < 20.0]).all()
        assert np.all(np.abs(plate.cop_m[stance, :2]) < 2.0) and np.all(plate.cop_m[stance, 2] == 0.0)


@pytest.mark.parametrize("name", list(C3D_GOLDEN))
def test_walking_c3d_common_window_of_trunk_and_heels(c3d_trials, name):
    g, tr = C3D_GOLDEN[name], c3d_trials[name]
    before = tr.xyz_m.copy()
    win = usable_window(tr, TRUNK_AND_HEELS)
    assert win.labels == TRUNK_AND_HEELS and not np.isnan(win.xyz_m).any()
    assert win.time_s[0] == pytest.approx(g["window_s"][0], abs=2 / C3D_RATE_HZ + 0.005)
    assert win.time_s[-1] == pytest.approx(g["window_s"][1], abs=2 / C3D_RATE_HZ + 0.005)
    assert win.first_frame == round(win.time_s[0] * C3D_RATE_HZ) + 1
    np.testing.assert_array_equal(win.xyz_m[:, 0], tr.marker("C7")[win.first_frame - 1:][:win.n_frames])
    assert win.plates == tr.plates and win.events == tr.events
    trimmed = [w for w in win.warnings if "all present in frames" in w]
    assert len(trimmed) == 1 and f"frames {win.first_frame}-{win.first_frame + win.n_frames - 1}" in trimmed[0]
    np.testing.assert_array_equal(tr.xyz_m, before)  # the input trial is not modified


def test_walking2_window_limits_named(c3d_trials):
    win = usable_window(c3d_trials["walking2"], TRUNK_AND_HEELS)
    assert (win.first_frame, win.first_frame + win.n_frames - 1) == (424, 837)
    assert ("walking2.c3d: markers C7+T10+CLAV+STRN+LCAL+RCAL are all present in frames 424-837 (1.692-3.344 s) of "
            "1-1249: start limited by LCAL (first present at frame 424), end by C7 (last present at frame 837)"
            ) in win.warnings


def test_computed_joint_centre_explained(c3d_trials):
    tr = c3d_trials["walking2"]
    with pytest.raises(PackmjError, match=r"^walking2\.c3d: LAJC is a computed point") as exc:
        tr.marker("LAJC")
    assert "\n" not in str(exc.value)
    assert not tr.has("LAJC") and tr.has("C7")
    with pytest.raises(PackmjError, match=r"walking2\.c3d: no marker 'C8'.*did you mean C7"):
        tr.marker("C8")


def test_trap1_long_gap_in_real_trial_refused_with_frames(c3d_trials):
    tr = c3d_trials["walking2"]
    xyz = tr.xyz_m.copy()
    xyz[522:561, tr.labels.index("C7")] = np.nan  # file frames 523-561
    with pytest.raises(PackmjError) as exc:
        usable_window(replace(tr, xyz_m=xyz), TRUNK_AND_HEELS)
    assert str(exc.value) == ("walking2.c3d: marker C7 is missing in frames 523-561 (2.088-2.240 s), a 39-frame "
                              "gap; gaps up to 0.1 s (25 frames) are filled")


def test_write_c3d_round_trip_of_real_trial_with_events(c3d_trials, tmp_path):
    tr = replace(c3d_trials["walking2"],
                 events=(GaitEvent(2.152, "left", "heel_strike", "c3d"), GaitEvent(2.5, "right", "toe_off", "c3d"),
                         GaitEvent(75.25, "right", "heel_strike", "c3d")))
    out = tmp_path / "copy.c3d"
    write_c3d(out, tr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.c3d"]  # atomic: no temporary left behind
    back = read_c3d(out)
    assert back.labels == tr.labels and back.rate_hz == tr.rate_hz and back.units == "mm"
    assert back.first_frame == tr.first_frame
    np.testing.assert_allclose(back.time_s, tr.time_s)
    np.testing.assert_array_equal(np.isnan(back.xyz_m), np.isnan(tr.xyz_m))
    np.testing.assert_allclose(back.xyz_m, tr.xyz_m, rtol=2e-7, atol=1e-7)
    assert [(e.side, e.kind, e.source) for e in back.events] == [(e.side, e.kind, "c3d") for e in tr.events]
    np.testing.assert_allclose([e.time_s for e in back.events], [e.time_s for e in tr.events], rtol=1e-6)
    raw = ezc3d.c3d(str(out))
    assert raw["parameters"]["EVENT"]["CONTEXTS"]["value"] == ["Left", "Right", "Right"]
    assert raw["parameters"]["EVENT"]["LABELS"]["value"] == ["Foot Strike", "Foot Off", "Foot Strike"]
    np.testing.assert_allclose(raw["parameters"]["EVENT"]["TIMES"]["value"][:, 2], [1.0, 15.25], rtol=1e-6)
    assert raw["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert np.all(raw["data"]["meta_points"]["residuals"][0][np.isnan(raw["data"]["points"][0])] == -1)


@pytest.mark.shared
def test_write_c3d_round_trip_of_trc_window(trc15, tmp_path):
    win = usable_window(trc15, ("Sternum", "R.Acromium", "L.Acromium", "V.Sacral"))
    win = replace(win, time_s=win.time_s[30:], first_frame=win.first_frame + 30, xyz_m=win.xyz_m[30:])
    write_c3d(tmp_path / "w.c3d", win)
    back = read_trial(tmp_path / "w.c3d")
    assert back.first_frame == 31 and back.labels == win.labels and back.rate_hz == TRC_RATE_HZ
    np.testing.assert_allclose(back.time_s, win.time_s, atol=1e-12)
    np.testing.assert_allclose(back.xyz_m, win.xyz_m, rtol=2e-7, atol=1e-7)


# ---------------------------------------------------------------------------------------------- real TRC + GRF


@pytest.mark.shared
def test_trc_15s_golden_facts(trc15):
    tr = trc15
    assert tr.rate_hz == TRC_RATE_HZ and tr.n_frames == TRC_FRAMES and len(tr.labels) == TRC_MARKERS
    assert tr.units == "mm" and tr.first_frame == 1 and tr.computed_labels == () and tr.warnings == ()
    assert tr.time_s[-1] == pytest.approx(14.983, abs=1e-3)
    np.testing.assert_allclose(np.diff(tr.time_s), 1 / TRC_RATE_HZ)  # the 1 ms rounding of Time is removed
    assert not np.isnan(tr.xyz_m).any()  # SOURCE.md: no gaps
    for lab in ("Sternum", "R.Acromium", "L.Acromium", "V.Sacral", "R.ASIS", "L.ASIS", "Top.Head"):
        assert tr.has(lab)
    assert 1.6 < np.median(tr.marker("Top.Head")[:, 1]) < 1.9  # Y up, metres
    sternum_range_mm = np.ptp(tr.marker("Sternum")[:, 1]) * 1000
    assert sternum_range_mm == pytest.approx(51, abs=1.5)  # SOURCE.md: whole-trial range 51 mm
    short = read_trc(shared_file(TRC_2P5S))
    assert short.n_frames == 151 and short.labels == tr.labels and short.warnings == ()
    np.testing.assert_allclose(short.xyz_m, tr.xyz_m[:151])


def test_grf_mot_golden_facts():
    """The vendored 4 s excerpt of the treadmill trial's GRF (no TRC needed)."""
    plates = read_grf_mot(gait_file(GRF_4S))
    assert [(p.name, p.side) for p in plates] == [("ground_force", "right"), ("l_ground_force", "left")]
    for p in plates:
        assert p.time_s.shape == (GRF_4S_ROWS,) and p.time_s[-1] == pytest.approx(4.0)
        assert 780.0 < p.force_N[:, 1].max() < 850.0  # Y up, force on the body
        assert np.isnan(p.cop_m[p.force_N[:, 1] < 20.0]).all() and np.isfinite(p.cop_m[p.force_N[:, 1] > 50]).all()
    right = plates[0]
    loaded = right.force_N[:, 1] > 50.0
    hs = right.time_s[1:][loaded[1:] & ~loaded[:-1]]
    np.testing.assert_allclose(hs[:3], RIGHT_HS_S, atol=0.02)


@pytest.mark.shared
def test_grf_mot_15s_golden_facts(trc15):
    """The full 15 s GRF file, as read alone and with its TRC; the vendored excerpt is its first 4 s."""
    plates = read_grf_mot(shared_file(GRF_MOT))
    assert [(p.name, p.side) for p in trc15.plates] == [(p.name, p.side) for p in plates]
    np.testing.assert_array_equal(trc15.plates[1].force_N, plates[1].force_N)
    for p, q in zip(plates, read_grf_mot(gait_file(GRF_4S)), strict=True):
        assert p.time_s.shape == (GRF_ROWS,) and p.time_s[-1] == pytest.approx(GRF_END_S)
        assert 780.0 < p.force_N[:, 1].max() < 850.0
        np.testing.assert_array_equal(q.time_s, p.time_s[:GRF_4S_ROWS])
        np.testing.assert_array_equal(q.force_N, p.force_N[:GRF_4S_ROWS])
        np.testing.assert_array_equal(q.cop_m, p.cop_m[:GRF_4S_ROWS])


def test_grf_column_naming_variants_and_bad_cells(tmp_path):
    def mot(path, names, rows):
        head = "name x\ndatacolumns {}\ndatarows {}\nendheader\n".format(len(names), len(rows))
        path.write_text(head + "\t".join(names) + "\n" + "\n".join("\t".join(r) for r in rows) + "\n")
        return path

    sets = lambda pre: [f"{pre}ground_force_{q}" for q in ("vx", "vy", "vz", "px", "py", "pz")]  # noqa: E731
    row = ["0.0", "1", "700", "2", "0.5", "0", "0.1"]
    for pres, sides in ((("1_", "2_"), [None, None]), (("r_", "l_"), ["right", "left"]), (("",), [None])):
        names = ["time"] + [c for p in pres for c in sets(p)]
        rows = [[f"{i / 100:.2f}"] + row[1:] * len(pres) for i in range(3)]
        plates = read_grf_mot(mot(tmp_path / "g.mot", names, rows))
        assert [p.side for p in plates] == sides and plates[0].force_N[0, 1] == 700.0
    names = ["time"] + sets("r_")
    bad = [["0.00"] + row[1:], ["0.01", "1", "abc", "2", "0.5", "0", "0.1"]]
    with pytest.raises(PackmjError, match=r"^g\.mot: line 7, column r_ground_force_vy: 'abc' is not a number$"):
        read_grf_mot(mot(tmp_path / "g.mot", names, bad))
    bad[1][2] = "NaN"
    with pytest.raises(PackmjError, match=r"line 7, column r_ground_force_vy: 'NaN' is not a finite number"):
        read_grf_mot(mot(tmp_path / "g.mot", names, bad))


# ---------------------------------------------------------------------------------------------- the traps


def test_trap1_short_gaps_filled_by_spline(tmp_path):
    xyz = walker_mm()
    blank = np.zeros(xyz.shape[:2], dtype=bool)
    blank[50:60, 0] = True  # frames 51-60: 10 frames = 0.1 s at 100 Hz
    blank[120:123, 0] = True
    path = write_trc(tmp_path / "gaps.trc", LABELS6, xyz, blank=blank)
    before = digest(path)
    tr = read_trc(path)
    win = usable_window(tr, ("C7", "T10"))
    assert win.n_frames == 200 and not np.isnan(win.xyz_m).any()
    assert "gaps.trc: marker C7: 2 gap(s) filled by cubic spline, 13 frames (frames 51-60, 121-123)" in win.warnings
    assert np.abs(win.xyz_m[50:60, 0] - xyz[50:60, 0] / 1000).max() < 1e-3  # smooth motion: spline within 1 mm
    assert np.isnan(tr.marker("C7")[50:60]).all() and digest(path) == before  # inputs untouched
    blank[50:61, 0] = True  # 11 frames
    tr = read_trc(write_trc(tmp_path / "gaps.trc", LABELS6, xyz, blank=blank))
    with pytest.raises(PackmjError) as exc:
        usable_window(tr, ("C7", "T10"))
    assert str(exc.value) == ("gaps.trc: marker C7 is missing in frames 51-61 (0.500-0.600 s), a 11-frame gap; "
                              "gaps up to 0.1 s (10 frames) are filled")
    assert usable_window(tr, ("C7", "T10"), max_fill_s=0.2).n_frames == 200


def test_trap2_partial_and_absent_markers(tmp_path):
    xyz = walker_mm(n=300)
    blank = np.zeros(xyz.shape[:2], dtype=bool)
    blank[:40, 1] = True      # T10 enters at frame 41
    blank[250:, 4] = True     # LCAL leaves after frame 250
    tr = read_trc(write_trc(tmp_path / "part.trc", LABELS6, xyz, blank=blank))
    win = usable_window(tr, ("C7", "T10", "LCAL"))
    assert (win.first_frame, win.n_frames) == (41, 210) and win.time_s[0] == pytest.approx(0.4)
    assert ("part.trc: markers C7+T10+LCAL are all present in frames 41-250 (0.400-2.490 s) of 1-300: start "
            "limited by T10 (first present at frame 41), end by LCAL (last present at frame 250)") in win.warnings
    with pytest.raises(PackmjError, match=r"^part\.trc: no marker 'RASI' in the file \(6 markers: C7, T10"):
        usable_window(tr, ("C7", "RASI"))
    blank[:, 2] = True
    blank[200:, 3] = True
    blank[:230, 5] = True
    tr = read_trc(write_trc(tmp_path / "part.trc", LABELS6, xyz, blank=blank))
    with pytest.raises(PackmjError, match=r"^part\.trc: marker CLAV is missing in all 300 frames \(1-300\)$"):
        usable_window(tr, ("C7", "CLAV"))
    with pytest.raises(PackmjError, match=r"never all present together: RCAL first present at frame 231 \(2\.300 s\) "
                                          r"but STRN last present at frame 200 \(1\.990 s\)"):
        usable_window(tr, ("STRN", "RCAL"))
    with pytest.raises(PackmjError, match=r"only in frames 231-250 \(2\.300-2\.490 s, 0\.190 s\); at least 0\.5 s"):
        usable_window(tr, ("LCAL", "RCAL"))


def test_trap3_duplicate_labels_c3d(tmp_path):
    xyz = walker_mm(k=8)
    xyz[100:, 2] = np.nan   # entry 3 'C7' valid in frames 1-100 ...
    xyz[:100, 6] = np.nan   # ... entry 7 'C7' in frames 101-200: merged
    labels = ["T10", "STRN", "C7", "X", "CLAV", "RCAL", "C7", "X"]  # 'X' entries 4 and 8 overlap: ambiguous
    path = write_c3d_raw(tmp_path / "dup.c3d", labels, xyz)
    tr = read_c3d(path)
    assert tr.labels == ("T10", "STRN", "C7", "X", "CLAV", "RCAL")
    assert ("dup.c3d: label C7 appears 2 times (POINT:LABELS entries 3 and 7), never valid in the same frame; "
            "merged into one marker") in tr.warnings
    np.testing.assert_allclose(tr.marker("C7")[:100], xyz[:100, 2] / 1000, rtol=1e-6)
    np.testing.assert_allclose(tr.marker("C7")[100:], xyz[100:, 6] / 1000, rtol=1e-6)
    assert tr.ambiguous == (("X", (4, 8)),) and not tr.has("X")
    with pytest.raises(PackmjError, match=r"^dup\.c3d: marker X is ambiguous: points 4 and 8 are all labelled X"):
        tr.marker("X")
    with pytest.raises(PackmjError, match=r"points 4 and 8"):
        usable_window(tr, ("C7", "X"))
    assert usable_window(tr, ("C7", "T10")).n_frames == 200  # unrelated duplicates do not break loading


def test_trap3_duplicate_labels_trc(tmp_path):
    xyz = walker_mm(k=6)
    blank = np.zeros(xyz.shape[:2], dtype=bool)
    blank[:80, 0] = True
    blank[80:, 5] = True
    tr = read_trc(write_trc(tmp_path / "dup.trc", ("C7", "T10", "CLAV", "STRN", "LCAL", "C7"), xyz, blank=blank))
    assert tr.labels == ("C7", "T10", "CLAV", "STRN", "LCAL") and tr.ambiguous == ()
    assert any("label C7 appears 2 times (marker columns 1 and 6)" in w for w in tr.warnings)
    assert tr.valid("C7").all()


def test_trap4_trc_numframes_differs_from_rows(tmp_path):
    xyz = walker_mm(n=100, rate=60.0)
    path = write_trc(tmp_path / "n.trc", LABELS6, xyz, rate=60.0, num_frames=120)
    tr = read_trc(path)
    assert tr.n_frames == 100
    assert ("n.trc: header NumFrames says 120 but the file has 100 data rows (consistent with DataRate 60 Hz); "
            "using the 100 rows") in tr.warnings
    write_trc(path, LABELS6, xyz, rate=60.0, times=np.arange(100) / 100.0)  # Time column at 100 Hz
    with pytest.raises(PackmjError, match=r"^n\.trc: line \d+: Time 0\.\d+ s contradicts DataRate 60 Hz .*\(100 Hz\)$"):
        read_trc(path)


def test_trap4_c3d_header_frames_differ_from_data(tmp_path):
    n, k = 20, 40
    xyz = walker_mm(n=n, k=k)
    path = write_c3d_raw(tmp_path / "cut.c3d", [f"M{i}" for i in range(k)], xyz)
    whole = path.read_bytes()
    path.write_bytes(whole[:-5 * 512])  # the file ends early: 4 frames (640 bytes each) are lost
    tr = read_c3d(path)
    assert tr.n_frames == 16
    assert ("cut.c3d: the header says frames 1-20 (20 frames) but the file holds 16 frames of point data; using the "
            "16 frames present") in tr.warnings
    np.testing.assert_allclose(tr.xyz_m, xyz[:16] / 1000, rtol=1e-6)


def test_trap5_computed_points_c3d(tmp_path):
    xyz = walker_mm(k=7)
    labels = ["C7", "T10", "LKneeAngles", "RHJC", "VIRT", "STRN", "CLAV"]
    residuals = np.full(xyz.shape[:2], 1.5)
    residuals[:, 4] = 0.0  # VIRT: residual exactly 0 where valid, while the markers have real residuals
    path = write_c3d_raw(tmp_path / "cmp.c3d", labels, xyz, residuals=residuals,
                         params=[("POINT", "ANGLES", ["LKneeAngles"])])
    tr = read_c3d(path)
    assert tr.labels == ("C7", "T10", "STRN", "CLAV")
    assert tr.computed_labels == ("LKneeAngles", "RHJC", "VIRT")
    assert ("cmp.c3d: 3 computed points excluded from the markers: LKneeAngles (listed in POINT:ANGLES); RHJC "
            "(joint-centre/virtual-point name); VIRT (residual 0 in every frame)") in tr.warnings
    with pytest.raises(PackmjError, match=r"^cmp\.c3d: VIRT is a computed point"):
        tr.marker("VIRT")
    # Without real residuals (all 0, as the shared Vicon files) a zero residual says nothing.
    assert "VIRT" in read_c3d(write_c3d_raw(tmp_path / "z.c3d", labels, xyz)).labels


def test_trap6_zero_filled_and_negative_residual(tmp_path):
    xyz = walker_mm(k=6)
    xyz[10:15, 0] = 0.0                 # exporter zero-fill
    residuals = np.zeros(xyz.shape[:2])
    residuals[30:33, 1] = -1.0          # invalid by residual, coordinates left in place
    path = write_c3d_raw(tmp_path / "z.c3d", LABELS6, xyz)
    c = ezc3d.c3d(str(path))
    c["data"]["meta_points"]["residuals"][0] = residuals.T
    c.write(str(path))
    tr = read_c3d(path)
    assert np.flatnonzero(~tr.valid("C7")).tolist() == list(range(10, 15))
    assert np.flatnonzero(~tr.valid("T10")).tolist() == [30, 31, 32]
    assert "z.c3d: 5 samples exactly (0, 0, 0) treated as missing (zero-filled gaps) in 1 marker(s): C7" in tr.warnings
    blank = np.zeros(xyz.shape[:2], dtype=bool)
    blank[40:42, 2] = True
    trc = read_trc(write_trc(tmp_path / "z.trc", LABELS6, xyz, blank=blank))
    assert np.flatnonzero(~trc.valid("C7")).tolist() == list(range(10, 15))
    assert np.flatnonzero(~trc.valid("CLAV")).tolist() == [40, 41]


def test_trap7_units(tmp_path):
    xyz = walker_mm()
    path = write_trc(tmp_path / "u.trc", LABELS6, xyz, units="m")  # values in mm, header says m
    before = digest(path)
    with pytest.raises(PackmjError, match=r"^u\.trc: with Units 'm' the markers spread a median \d+ m in a frame "
                                          r"\(a person: ~0\.1-3 m\); the values look like mm; pass units="):
        read_trc(path)
    tr = read_trc(path, units="mm")
    assert tr.units == "mm" and "u.trc: Units says 'm' but units='mm' was given; using 'mm'" in tr.warnings
    np.testing.assert_allclose(tr.xyz_m, xyz / 1000, atol=1e-8)
    assert digest(path) == before
    cpath = write_c3d_raw(tmp_path / "u.c3d", LABELS6, xyz / 1000)  # values in m, POINT:UNITS 'mm'
    with pytest.raises(PackmjError, match=r"POINT:UNITS 'mm' the markers spread a median 0\.00\d+ m .* look like m;"):
        read_c3d(cpath)
    assert read_c3d(cpath, units="m").units == "m"
    with pytest.raises(PackmjError, match=r"^u\.trc: Units 'in' is not a length unit packmj reads; expected 'mm', "):
        read_trc(write_trc(path, LABELS6, xyz, units="in"))
    assert read_trc(write_trc(path, LABELS6, xyz / 10, units="cm")).xyz_m[0, 0, 2] == pytest.approx(xyz[0, 0, 2] / 1e3)


def test_read_trial_dispatch_and_bad_files(tmp_path):
    xyz = walker_mm()
    up = write_c3d_raw(tmp_path / "up.c3d", LABELS6, xyz).rename(tmp_path / "UP.C3D")
    assert isinstance(read_trial(up), MarkerTrial)
    with pytest.raises(PackmjError, match=r"^x\.csv: unknown marker file type '\.csv'; expected \.c3d or \.trc$"):
        read_trial(tmp_path / "x.csv")
    (tmp_path / "bad.c3d").write_text("not a c3d file" * 20)
    with pytest.raises(PackmjError, match=r"^bad\.c3d: not a readable C3D file"):
        read_trial(tmp_path / "bad.c3d")
    path = write_trc(tmp_path / "t.trc", LABELS6, xyz)
    text = path.read_text().splitlines()
    cells = text[10].split("\t")
    cells[5] = "12,5"
    text[10] = "\t".join(cells)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(PackmjError, match=r"^t\.trc: line 11, column X2 \(T10 x\): '12,5' is not a number$"):
        read_trc(path)


@pytest.mark.shared
def test_trc_truncated_row_is_reported(tmp_path):
    """A data row cut short (a truncated write) is not silently taken as gaps: a warning names the line."""
    lines = shared_file(TRC_2P5S).read_text().split("\n")
    lines[60] = lines[60][: len(lines[60]) // 3]
    bad = tmp_path / "trunc.trc"
    bad.write_text("\n".join(lines))
    t = read_trc(bad)
    assert any("fewer cells" in w and "line 61" in w for w in t.warnings)
