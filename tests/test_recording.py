"""rerun recording (``replay --rrd``, ``packmj view``): written, then read back with rerun's own reader
(rerun.chunk.RrdReader): entity paths, sample counts, and values against the replay's own outputs; the one
quaternion conversion against scipy; bad input refused with one line and nothing written."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from datafiles import gait_file, shared_file
from scipy.spatial.transform import Rotation

import packmj as pm
from packmj.cli import main
from packmj.model.response import CHANNELS
from packmj.outputs.recording import quat_wxyz_of_matrix, quat_xyzw, read_summary
from packmj.workflows.replay import N_POINTS
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]


def c3d(name: str) -> Path:
    """A real walking C3D of opensim-core (vendored in tests/data)."""
    return gait_file(f"opensim_core_walking_c3d/{name}")


def w1(name: str) -> Path:
    """A file of the 15 s treadmill trial subject01_walk1 (its TRC is only in ../shared: tests marked shared)."""
    return shared_file(f"opensim_gait2354_subject01_walk1/{name}")


def chunks_of(path) -> dict:
    """{entity path: pyarrow table of its temporal rows}, read with rerun's reader."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out = {}
    for c in RrdReader(path).stream().to_chunks():
        if not c.is_static:
            out.setdefault(c.entity_path, []).append(c.to_record_batch())
    return {k: pa.Table.from_batches(v) if len(v) == 1 else pa.concat_tables([pa.Table.from_batches([b]) for b in v])
            for k, v in out.items()}


def column(table, name) -> np.ndarray:
    """A list-of-fixed-size-list column as (rows, instances, n) or a list-of-double column as (rows, instances)."""
    return np.array(table.column(name).to_pylist(), dtype=float)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A virtual-lab C3D trial with pack markers (6 strides, 0.5 mm noise), replayed by the CLI with --rrd."""
    d = tmp_path_factory.mktemp("lab")
    trunk, events, start = gait_source(n_cycles=6)
    st = synthesize(trunk, events, CoreTruth(pm.default_pack()), SynthOptions(noise_m=0.5e-3, gaps=0, seed=3),
                    record_from_s=start)
    paths = write_synth(st, d, name="walk")
    out, rrd = d / "replay", d / "walk.rrd"
    assert main(["replay", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]),
                 "--out", str(out), "--rrd", str(rrd), "--quiet"]) == 0
    return paths, out, rrd


def test_quaternion_order_is_converted_once_and_right():
    R = Rotation.random(50, random_state=1)
    wxyz = R.as_quat(scalar_first=True)
    assert np.allclose(quat_xyzw(wxyz), R.as_quat())                      # scipy's default is scalar-last
    assert np.allclose(np.abs(np.sum(quat_wxyz_of_matrix(R.as_matrix()) * wxyz, axis=1)), 1.0)
    assert np.allclose(quat_xyzw([1.0, 0, 0, 0]), [0, 0, 0, 1.0])


def test_recording_entities_and_sample_counts(lab):
    paths, out, rrd = lab
    ts = pd.read_csv(out / "timeseries.csv")
    n = len(ts)
    n_cycles = int(ts["cycle"].max()) + 1
    rows = read_summary(rrd)
    per_sample = {f"/walk/world/{e}" for e in ("trunk", "trunk/pack", "trunk/pack/force", "trunk/reaction",
                                              "measured_pack", "measured_pack/force", "markers/trunk/measured",
                                              "markers/trunk/model", "markers/pack/measured", "markers/pack/model")}
    per_sample |= {f"/walk/series/{ch}/{k}" for ch in CHANNELS for k in ("sim", "meas")}
    cycles = {f"/cycles/{ch}/{k}" for ch in CHANNELS for k in ("sim", "meas", "sim_ensemble", "meas_ensemble")}
    assert set(rows) == per_sample | cycles
    assert all(rows[e] == n for e in per_sample) and all(rows[e] == N_POINTS for e in cycles)
    tab = chunks_of(rrd)
    assert column(tab["/cycles/Fp_y_N/sim"], "Scalars:scalars").shape == (N_POINTS, n_cycles)
    assert column(tab["/cycles/Fp_y_N/meas_ensemble"], "Scalars:scalars").shape == (N_POINTS, 3)
    assert column(tab["/walk/world/markers/pack/measured"], "Points3D:positions").shape == (n, 8, 3)


def test_recording_values_round_trip(lab):
    """Series equal timeseries.csv / cycles.csv; the trunk's pose is the trial's (quaternion order checked through
    the rotation it gives); the pack sits at d + u along y_t; the arrows are the forces at the stated scale."""
    from packmj.outputs.recording import FORCE_SCALE_M_PER_N

    paths, out, rrd = lab
    ts, cy = pd.read_csv(out / "timeseries.csv"), pd.read_csv(out / "cycles.csv")
    tab = chunks_of(rrd)
    t_ns = np.array(tab["/walk/series/u_m/sim"].column("time").cast("int64").to_pylist())
    assert np.allclose(t_ns * 1e-9, ts["time_s"], atol=1e-9)
    for ch in ("u_m", "Fp_y_N", "Mpack_x_Nm"):
        for k in ("sim", "meas"):
            y = column(tab[f"/walk/series/{ch}/{k}"], "Scalars:scalars")[:, 0]
            assert np.allclose(y, ts[f"{k}_{ch}"], rtol=1e-8, atol=1e-9 * np.abs(ts[f"{k}_{ch}"]).max())
        e = column(tab[f"/cycles/{ch}/sim_ensemble"], "Scalars:scalars")
        assert np.allclose(e[:, 0], cy[f"sim_{ch}_mean"], rtol=1e-8)
        assert np.allclose(e[:, 1] - e[:, 0], cy[f"sim_{ch}_sd"], rtol=1e-6, atol=1e-12)
    q = column(tab["/walk/world/trunk"], "Transform3D:quaternion")[:, 0]     # rerun order: x, y, z, w
    Rq = Rotation.from_quat(q).as_matrix()
    Rt = Rotation.from_quat(ts[["trunk_quat_x", "trunk_quat_y", "trunk_quat_z", "trunk_quat_w"]].to_numpy())
    assert np.max(np.abs(Rq - Rt.as_matrix())) < 1e-6                     # float32 storage
    p = column(tab["/walk/world/trunk"], "Transform3D:translation")[:, 0]
    assert np.allclose(p, ts[["trunk_pos_x_m", "trunk_pos_y_m", "trunk_pos_z_m"]], atol=1e-5)
    pack = pm.load_pack(paths["pack"])
    r = column(tab["/walk/world/trunk/pack"], "Transform3D:translation")[:, 0]
    assert np.allclose(r[:, 1] - pack.d_m[1], ts["sim_u_m"], atol=1e-6)
    assert np.allclose(r[:, [0, 2]], np.tile(pack.d_m[[0, 2]], (len(r), 1)), atol=1e-6)
    f = column(tab["/walk/world/trunk/pack/force"], "Arrows3D:vectors")[:, 0]
    assert np.allclose(f[:, 1] / FORCE_SCALE_M_PER_N, ts["sim_Fp_y_N"], atol=1e-3)


def test_model_markers_follow_the_measured_ones_and_the_arrows_sit_where_stated(lab):
    """The stated model is the truth: the model's markers (rigid thorax; the pack file's markers on the simulated
    pack) lie on the measured ones within the noise and the simulation's u error; the measured pack's recorded pose
    gives the measured u; the reaction arrow starts on the trunk box's back face and is F_pack."""
    from packmj.engines.mujoco import visual_boxes
    from packmj.outputs.recording import FORCE_SCALE_M_PER_N

    paths, out, rrd = lab
    ts = pd.read_csv(out / "timeseries.csv")
    tab = chunks_of(rrd)
    P = {k: column(tab[f"/walk/world/markers/{k}"], "Points3D:positions")
         for k in ("trunk/measured", "trunk/model", "pack/measured", "pack/model")}
    rms = {k: float(np.sqrt(np.mean(np.sum((P[f"{k}/model"] - P[f"{k}/measured"]) ** 2, axis=2))))
           for k in ("trunk", "pack")}
    assert rms["trunk"] < 1.0e-3 and rms["pack"] < 2.0e-3, rms                  # m; noise 0.5 mm
    lab_ = {k: np.array(tab[f"/walk/world/markers/{k}"].column("Points3D:labels").to_pylist()[0])
            for k in ("pack/measured", "pack/model")}
    assert list(lab_["pack/measured"]) == list(lab_["pack/model"]) == list(pm.load_pack(paths["pack"]).marker_labels)
    q = column(tab["/walk/world/measured_pack"], "Transform3D:translation")[:, 0]
    Rt = Rotation.from_quat(column(tab["/walk/world/trunk"], "Transform3D:quaternion")[:, 0]).as_matrix()
    pt = column(tab["/walk/world/trunk"], "Transform3D:translation")[:, 0]
    pack = pm.load_pack(paths["pack"])
    # the recorded trunk is the simulation's (with the orientation's second low-pass); the measured u is in the
    # trunk frame with the markers' low-pass only (Trial.measuring_trunk): within the noise of the recorded one,
    # and exact in its own
    r = np.einsum("nji,nj->ni", Rt, q - pt)                                      # measured pack CoM, trunk axes
    assert np.sqrt(np.mean((r[:, 1] - pack.d_m[1] - ts["meas_u_m"]) ** 2)) < 0.5e-3
    mt = pm.load_trial(paths["c3d"], pm.load_marker_map(paths["markers"]), pack=pack).measuring_trunk.samples
    r = np.einsum("nji,nj->ni", mt.R_trunk_to_world, q - mt.pos_m)
    assert np.allclose(r[:, 1] - pack.d_m[1], ts["meas_u_m"], atol=2e-6)
    tb = visual_boxes(pack)["trunk_box"]
    o = column(tab["/walk/world/trunk/reaction"], "Arrows3D:origins")[:, 0]
    v = column(tab["/walk/world/trunk/reaction"], "Arrows3D:vectors")[:, 0]
    assert np.allclose(o[:, 0], tb.pos_m[0] - tb.half_size_m[0], atol=1e-7)
    assert np.allclose(v / FORCE_SCALE_M_PER_N, ts[["sim_Fpack_x_N", "sim_Fpack_y_N", "sim_Fpack_z_N"]], atol=2e-3)
    mf = column(tab["/walk/world/measured_pack/force"], "Arrows3D:vectors")[:, 0]
    assert np.allclose(mf[:, 1] / FORCE_SCALE_M_PER_N, ts["meas_Fp_y_N"], atol=2e-3)


def test_hidden_markers_keep_their_labels(tmp_path):
    """Pack markers unseen for longer than a fillable gap are left out of their samples: the remaining points keep
    their own labels (a label per point, not one list for every sample)."""
    from dataclasses import replace

    from packmj.lab.c3d import read_c3d, write_c3d
    from packmj.lab.markermap import load_marker_map
    from packmj.outputs.recording import write_recording
    from packmj.workflows.replay import replay

    trunk, events, start = gait_source(n_cycles=6)
    st = synthesize(trunk, events, CoreTruth(pm.default_pack()), SynthOptions(noise_m=0.5e-3, seed=5),
                    record_from_s=start)
    p = write_synth(st, tmp_path, name="gappy")
    mt = read_c3d(p["c3d"])
    xyz = mt.xyz_m.copy()
    xyz[150:180, mt.labels.index("PK2")] = np.nan                               # 0.3 s: not fillable
    xyz[300:340, mt.labels.index("PK5")] = np.nan
    write_c3d(p["c3d"], replace(mt, xyz_m=xyz))
    res = replay([p["c3d"]], pm.load_pack(p["pack"]), load_marker_map(p["markers"]))
    r = res.trials[0]
    rrd = write_recording(res, tmp_path / "g.rrd")
    t = chunks_of(rrd)["/gappy/world/markers/pack/measured"]
    pos, labs = t.column("Points3D:positions").to_pylist(), t.column("Points3D:labels").to_pylist()
    short = [j for j, x in enumerate(pos) if len(x) < len(r.trial.pack_labels)]
    assert short, "the synthetic gaps should hide a pack marker somewhere"
    assert len(short) == 70
    for j in short[::7] + [0]:
        for xyz, name in zip(pos[j], labs[j]):
            assert np.allclose(xyz, r.trial.markers[name][j], atol=1e-6), (j, name)


def test_recorded_pack_pose_with_lateral_slide_and_roll_is_mujocos(tmp_path):
    """With the lateral_slide and pack_roll effects, the recorded pack pose in trunk axes is MuJoCo's own pack
    body (xipos relative to the trunk, the engine's r_pack_m) and a rotation by phi about x_t."""
    from dataclasses import replace

    from packmj.lab.markermap import load_marker_map
    from packmj.model.effects import make_effect
    from packmj.outputs.recording import write_recording
    from packmj.workflows.replay import replay

    trunk, events, start = gait_source(n_cycles=6)
    st = synthesize(trunk, events, CoreTruth(pm.default_pack()), SynthOptions(noise_m=0.5e-3, seed=6),
                    record_from_s=start)
    p = write_synth(st, tmp_path, name="fx")
    pack = replace(pm.load_pack(p["pack"]), effects=(
        make_effect("lateral_slide", {"k_N_per_m": 3000.0, "c_Ns_per_m": 60.0}),
        make_effect("pack_roll", {"k_Nm_per_rad": 150.0, "c_Nms_per_rad": 4.0})))
    res = replay([p["c3d"]], pack, load_marker_map(p["markers"]), sim_mode="continuous")
    sim = res.trials[0].sim
    tab = chunks_of(write_recording(res, tmp_path / "fx.rrd"))["/fx/world/trunk/pack"]
    r = column(tab, "Transform3D:translation")[:, 0]
    q = column(tab, "Transform3D:quaternion")[:, 0]
    assert np.max(np.abs(r - sim.info["r_pack_m"])) < 1e-6 and np.ptp(r[:, 2]) > 1e-3     # it does move sideways
    phi = sim.extra["phi_roll_rad"]
    R = Rotation.from_rotvec(np.c_[phi, 0 * phi, 0 * phi]).as_matrix()
    assert np.max(np.abs(Rotation.from_quat(q).as_matrix() - R)) < 1e-6 and np.ptp(phi) > 1e-3


@pytest.mark.shared
def test_simulate_only_recording_has_no_measured_entities(tmp_path):
    rrd = tmp_path / "w1.rrd"
    assert main(["replay", str(w1("subject01_walk1_15s.trc")), "--grf", str(w1("subject01_walk1_grf_15s.mot")),
                 "--pack", str(ROOT / "models" / "default_pack.toml"),
                 "--markers", str(ROOT / "examples" / "markers_opensim_gait2354.toml"),
                 "--out", str(tmp_path / "out"), "--rrd", str(rrd), "--quiet"]) == 0
    rows = read_summary(rrd)
    assert "/subject01_walk1_15s/world/trunk/pack" in rows and "/cycles/u_m/sim" in rows
    assert [e for e in rows if "meas" in e] == ["/subject01_walk1_15s/world/markers/trunk/measured"]
    assert "/subject01_walk1_15s/world/markers/trunk/model" in rows and not [e for e in rows if "/pack/" in e
                                                                               and "markers" in e]


def _fail(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


def test_bad_recording_arguments_are_refused(tmp_path, capsys, lab):
    paths, _, rrd = lab
    base = ["replay", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]), "--quiet"]
    err = _fail(capsys, base + ["--out", str(tmp_path / "o"), "--rrd", str(tmp_path / "rec.txt")])
    assert "rec.txt" in err and ".rrd" in err and not (tmp_path / "o").exists()
    err = _fail(capsys, base + ["--out", str(tmp_path / "o"), "--rrd", str(tmp_path / "nodir" / "r.rrd")])
    assert "does not exist" in err and not (tmp_path / "o").exists()
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    assert "not a rerun recording" in _fail(capsys, ["view", str(junk), "--viewer", "true"])
    assert "no such recording" in _fail(capsys, ["view", str(tmp_path / "none.rrd"), "--viewer", "true"])
    assert "--pack" in _fail(capsys, ["view", str(paths["c3d"]), "--viewer", "true"])
    assert "one recording" in _fail(capsys, ["view", str(rrd), str(paths["c3d"]), "--viewer", "true"])
    assert junk.read_bytes() == b"not a recording at all"
    err = _fail(capsys, base + ["--out", str(tmp_path / "o"), "--rrd", str(tmp_path / "o" / "r.txt")])
    assert "r.txt" in err and not (tmp_path / "o").exists()
    # an output that fails late leaves none of the others behind
    w2 = c3d("walking2.c3d")
    err = _fail(capsys, ["replay", str(w2), "--pack", str(ROOT / "models" / "default_pack.toml"), "--cycle-side",
                         "right", "--figures", "--out", str(tmp_path / "w"), "--rrd", str(tmp_path / "w" / "w.rrd"),
                         "--quiet"])
    assert "no full gait cycle" in err and not (tmp_path / "w").exists()
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro" / "keep.txt").write_text("x")
    err = _fail(capsys, base + ["--out", str(tmp_path / "ro"), "--rrd", "/proc/packmj_test.rrd"])
    assert "/proc/packmj_test.rrd: cannot write" in err
    assert [q.name for q in (tmp_path / "ro").iterdir()] == ["keep.txt"]


def test_recording_inside_the_new_output_folder(tmp_path, lab, capsys):
    paths = lab[0]
    out = tmp_path / "new"
    assert main(["replay", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]),
                 "--out", str(out), "--rrd", str(out / "walk.rrd"), "--quiet"]) == 0
    assert "/walk/world/trunk" in read_summary(out / "walk.rrd")
    # replayed again into the same folder without --rrd: the earlier recording is named as not from this run
    assert main(["replay", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]),
                 "--out", str(out), "--quiet"]) == 0
    assert f"note: {out} also holds walk.rrd from an earlier run" in capsys.readouterr().out


def test_view_without_a_display_says_what_to_do(capsys, monkeypatch, lab):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    err = _fail(capsys, ["view", str(lab[2])])
    assert "no display" in err and "--web" in err and "--rrd" in err


def test_view_opens_the_recording_in_the_viewer(tmp_path, capsys, lab):
    """The viewer program gets the .rrd path; for trials, a recording that exists while it runs and is removed
    after (without --rrd) or kept (with --rrd)."""
    paths, _, rrd = lab
    spy = tmp_path / "spy.py"
    log = tmp_path / "spy.log"
    spy.write_text("import sys, pathlib\n"
                   f"pathlib.Path({str(log)!r}).open('a').write(sys.argv[-1] + ' ' + "
                   "str(pathlib.Path(sys.argv[-1]).stat().st_size) + '\\n')\n")
    viewer = f"{sys.executable} {spy}"
    assert main(["view", str(rrd), "--viewer", viewer]) == 0
    assert main(["view", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]),
                 "--viewer", viewer, "--quiet"]) == 0
    keep = tmp_path / "kept.rrd"
    assert main(["view", str(paths["c3d"]), "--pack", str(paths["pack"]), "--markers", str(paths["markers"]),
                 "--viewer", viewer, "--rrd", str(keep), "--quiet"]) == 0
    calls = [line.rsplit(" ", 1) for line in log.read_text().splitlines()]
    assert [Path(c[0]) for c in calls][0] == rrd and Path(calls[2][0]) == keep
    assert all(int(size) > 100_000 for _, size in calls)
    assert not Path(calls[1][0]).exists() and keep.exists()
    assert set(read_summary(keep)) == set(read_summary(rrd))


def test_viewer_exit_code_is_passed_on(tmp_path, lab):
    r = subprocess.run([sys.executable, "-m", "packmj", "view", str(lab[2]), "--viewer",
                        f"{sys.executable} -c 'import sys; sys.exit(3)'"], capture_output=True, text=True)
    assert r.returncode == 3


def test_rerun_viewer_loads_the_recording_and_its_blueprint(lab, monkeypatch):
    """rerun's own viewer, headless on a software Vulkan driver, opens the recording: both timelines with the
    trial's span, every view of the blueprint (3D lab and trunk frame, the series plots, the gait-cycle plots)
    with its origin and no view report, no warning or error in the viewer's log, and a screenshot with the
    pack's red drawn."""
    import glob
    import io
    import socket
    import time

    import matplotlib.image as mpimg
    import rerun_cli
    from rerun.experimental import ViewerClient

    if not (glob.glob("/usr/share/vulkan/icd.d/*.json") or glob.glob("/etc/vulkan/icd.d/*.json")):
        pytest.skip("rerun's headless viewer needs a Vulkan driver (Debian package mesa-vulkan-drivers: software "
                    "Vulkan); none installed (.ci/run installs it where apt-get is available)")
    paths, out, rrd = lab
    ts = pd.read_csv(out / "timeseries.csv")
    monkeypatch.setenv("WGPU_BACKEND", "vulkan")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    v = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True,
                           executable_path=str(Path(rerun_cli.__file__).parent / "rerun"))
    try:
        v.open(str(rrd))
        for _ in range(300):
            st = v.get_state()
            if not st.loading and st.recordings and len(st.recordings[0].timelines) == 2:
                break
            time.sleep(0.1)
        tl = {t.name: t for t in st.recordings[0].timelines}
        assert set(tl) == {"time", "gait_pct"} and st.recordings[0].current_timeline == "time"
        assert (tl["gait_pct"].start, tl["gait_pct"].end) == (0, N_POINTS - 1)
        assert abs(tl["time"].end * 1e-9 - ts["time_s"].iloc[-1]) < 1e-6
        views = {vw.name: vw for vw in st.views}
        want = {"walk: lab": "/walk/world", "walk: trunk frame (the slide)": "/walk/world/trunk",
                "u_m": "/walk/series", "Fp_x_N, Fp_y_N, Fp_z_N": "/walk/series",
                "Mpack_x_Nm, Mpack_y_Nm, Mpack_z_Nm": "/walk/series"}
        want |= {n: f"/cycles/{n.split()[0]}" for n in views if n.endswith("thick: mean ± SD")}
        assert len(want) == 5 + 7 and all(views[n].origin == o and views[n].visible for n, o in want.items())
        assert not [r for vw in st.views for r in vw.reports]
        bad = [f"{e.level} {e.message}" for e in v.get_logs() if e.level in ("WARN", "ERROR")
               and "Software rasterizer" not in e.message]
        assert not bad, bad
        shot = mpimg.imread(io.BytesIO(v.take_screenshot()), format="png")[..., :3]
        red = (shot[..., 0] > 0.5) & (shot[..., 1] < 0.3) & (shot[..., 2] < 0.3)
        assert shot.shape[0] > 500 and red.sum() > 2000
    finally:
        v.quit()
