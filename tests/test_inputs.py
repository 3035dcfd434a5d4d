"""Bad input: one-line error naming the problem, exit code 2, no output file. Good input round-trips."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from datafiles import shared_file

import packmj as pm
from packmj.cli import main
from packmj.model.pack import pack_from_dict

ROOT = Path(__file__).resolve().parents[1]

PACK_TOML = """
[pack]
mass_kg = 11.5
inertia_kgm2 = [[0.35, 0, 0], [0, 0.25, 0], [0, 0, 0.2]]
com_offset_m = [-0.22, 0.05, 0.0]
[suspension]
a = [6000.0, 2.0e4, 4.0e5]
b = [120.0, 40.0, 10.0]
c = [0.8, 0.05, 0.001]
"""


@pytest.fixture
def files(tmp_path):
    trunk = pm.walking_trunk_motion(n_cycles=1).table()
    tp = tmp_path / "trunk.csv"
    trunk.to_csv(tp, index=False)
    pp = tmp_path / "pack.toml"
    pp.write_text(PACK_TOML)
    return tmp_path, tp, pp, trunk


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def assert_refused(capsys, out, argv, pattern):
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("packmj: error: "), err
    assert pattern in lines[0], lines[0]
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}*"))  # no temporary left behind


def test_simulate_cli_writes_the_contract_columns(files, capsys):
    d, tp, pp, _ = files
    out = d / "out.csv"
    code, stdout, _ = run_cli(capsys, "simulate", tp, "--pack", pp, "--out", out)
    assert code == 0 and "wrote" in stdout
    df = pd.read_csv(out)
    assert tuple(df.columns[:16]) == pm.OUTPUT_COLUMNS
    assert df["u_m"].iloc[0] == 0.0 and df["u_dot_mps"].iloc[0] == 0.0
    out2 = d / "out2.csv"
    assert run_cli(capsys, "simulate", tp, "--pack", pp, "--out", out2, "--engine", "analytic")[0] == 0
    df2 = pd.read_csv(out2)
    for c in pm.OUTPUT_COLUMNS[1:]:
        assert np.max(np.abs(df[c] - df2[c])) <= 1e-6 * np.max(np.abs(df2[c])), c


def test_steady_state_cli_is_periodic(files, capsys):
    d, tp, pp, _ = files
    out = d / "ss.csv"
    code, stdout, _ = run_cli(capsys, "simulate", tp, "--pack", pp, "--out", out, "--steady-state")
    assert code == 0 and "steady state (shooting) after" in stdout
    df = pd.read_csv(out)
    assert abs(df.u_m.iloc[-1] - df.u_m.iloc[0]) < 1e-6 and abs(df.u_dot_mps.iloc[-1] - df.u_dot_mps.iloc[0]) < 1e-6


def test_parquet_input_equals_csv(files, capsys):
    d, tp, pp, trunk = files
    pq = d / "trunk.parquet"
    trunk.to_parquet(pq)
    a, b = pm.read_trunk_table(tp), pm.read_trunk_table(pq)
    np.testing.assert_allclose(a.pos_m, b.pos_m, rtol=1e-15)
    np.testing.assert_allclose(a.quat_wxyz, b.quat_wxyz, rtol=1e-15)


def test_inputs_are_not_modified(files, capsys):
    d, tp, pp, _ = files
    before = (tp.read_bytes(), pp.read_bytes())
    run_cli(capsys, "simulate", tp, "--pack", pp, "--out", d / "o.csv")
    assert (tp.read_bytes(), pp.read_bytes()) == before


def _edit_trunk(trunk, how):
    df = trunk.copy()
    if how == "missing":
        df = df.drop(columns=["trunk_quat_z"])
    elif how == "extra":
        df["pelvis_x_m"] = 0.0
    elif how == "time_back":
        df.loc[5, "time_s"] = df.loc[3, "time_s"]
    elif how == "nan":
        df.loc[7, "trunk_pos_y_m"] = np.nan
    elif how == "text":
        df["trunk_pos_x_m"] = df["trunk_pos_x_m"].astype(object)
        df.loc[2, "trunk_pos_x_m"] = "abc"
    elif how == "nonunit":
        df.loc[9, ["trunk_quat_w", "trunk_quat_x", "trunk_quat_y", "trunk_quat_z"]] *= 1.1
    elif how == "flip":
        df.loc[10:, ["trunk_quat_w", "trunk_quat_x", "trunk_quat_y", "trunk_quat_z"]] *= -1
    elif how == "short":
        df = df.iloc[:3]
    elif how == "nonuniform":
        df.loc[4, "time_s"] += 0.004
    return df


@pytest.mark.parametrize("how, pattern", [
    ("missing", "missing column 'trunk_quat_z'"),
    ("extra", "unexpected column 'pelvis_x_m'"),
    ("time_back", "time_s must increase strictly; data row 6"),
    ("nan", "column trunk_pos_y_m, data row 8"),
    ("text", "column trunk_pos_x_m, data row 3: 'abc' is not a number"),
    ("nonunit", "data row 10 has norm 1.1"),
    ("flip", "flips sign between data row 10 and data row 11"),
    ("short", "3 samples; need at least 4"),
    ("nonuniform", "not uniformly sampled"),
])
def test_bad_trunk_table(files, capsys, how, pattern):
    d, tp, pp, trunk = files
    bad = d / "bad.csv"
    _edit_trunk(trunk, how).to_csv(bad, index=False)
    assert_refused(capsys, d / "out.csv", ["simulate", bad, "--pack", pp, "--out", d / "out.csv"], pattern)


@pytest.mark.parametrize("edit, pattern", [
    (("mass_kg = 11.5", "mass_kg = 11.5\ncolour = 'red'"), "unknown key [pack] 'colour'"),
    (("[suspension]", "[straps]\nx = 1\n[suspension]"), "unknown section [straps]"),
    (("mass_kg = 11.5", "mass_kg = '11.5'"), "[pack] mass_kg: expected a number, got str"),
    (("a = [6000.0, 2.0e4, 4.0e5]", "a = [6000.0, 2.0e4]"), "[suspension] a: expected a list of 3 numbers"),
    (("c = [0.8, 0.05, 0.001]", "c = [0.8, -0.05, 0.001]"), "c2 = -0.05"),
    (("c = [0.8, 0.05, 0.001]", "c = [0.8, 0.05, -0.001]"), "c3 = -0.001"),
    (("c = [0.8, 0.05, 0.001]", "c = [-12.0, 0.05, 0.001]"), "m + c1 = -0.5 kg must be > 0"),
    (("a = [6000.0, 2.0e4, 4.0e5]", "a = [-6000.0, 2.0e4, 4.0e5]"), "a1 = -6000.0 N/m"),
    (("b = [120.0, 40.0, 10.0]", "b = [-120.0, 40.0, 10.0]"), "b1 = -120.0 N s/m"),
    (("mass_kg = 11.5", "mass_kg = 0"), "mass_kg = 0.0: expected a finite mass > 0 kg"),
    (("[0, 0, 0.2]]", "[0, 0, 0.9]]"), "violate the triangle inequality"),
    (("[0, 0.25, 0]", "[0.1, 0.25, 0]"), "inertia_kgm2: matrix is not symmetric"),
    (("com_offset_m = [-0.22, 0.05, 0.0]", "com_offset_m = [-220, 50, 0]"), "expected metres"),
    (("[pack]", "[pack"), "not valid TOML"),
    (("[suspension]\n", ""), "unknown key [pack] 'a'"),
])
def test_bad_pack_file(files, capsys, edit, pattern):
    d, tp, pp, _ = files
    bad = d / "bad.toml"
    text = PACK_TOML.replace(*edit)
    assert text != PACK_TOML
    bad.write_text(text)
    assert_refused(capsys, d / "out.csv", ["simulate", tp, "--pack", bad, "--out", d / "out.csv"], pattern)


def test_diverging_solution_is_refused(files, capsys):
    """A suspension far too soft for the load: the pack slides off (> 0.5 m): error, no output."""
    d, tp, pp, _ = files
    soft = d / "soft.toml"
    soft.write_text(PACK_TOML.replace("a = [6000.0, 2.0e4, 4.0e5]", "a = [1.0, 0.0, 0.0]")
                    .replace("b = [120.0, 40.0, 10.0]", "b = [1.0, 0.0, 0.0]"))
    for engine in ("mujoco", "analytic"):
        assert_refused(capsys, d / "out.csv", ["simulate", tp, "--pack", soft, "--out", d / "out.csv",
                                               "--engine", engine], "the pack solution diverges at t =")


def test_missing_files_and_folders(files, capsys):
    d, tp, pp, _ = files
    assert_refused(capsys, d / "o.csv", ["simulate", d / "nope.csv", "--pack", pp, "--out", d / "o.csv"],
                   "trunk table not found")
    assert_refused(capsys, d / "o.csv", ["simulate", tp, "--pack", d / "nope.toml", "--out", d / "o.csv"],
                   "cannot read pack file")
    assert_refused(capsys, d / "x" / "o.csv", ["simulate", tp, "--pack", pp, "--out", d / "x" / "o.csv"],
                   "does not exist")


def test_too_many_steps_is_refused_before_allocating(files, capsys):
    d, tp, pp, _ = files
    assert_refused(capsys, d / "o.csv", ["simulate", tp, "--pack", pp, "--out", d / "o.csv", "--dt-max", "1e-9"],
                   "integration steps at a largest step of 1e-09 s")


@pytest.mark.parametrize("dt", ["0", "-0.001", "nan"])
def test_bad_step_size(files, capsys, dt):
    d, tp, pp, _ = files
    assert_refused(capsys, d / "o.csv", ["simulate", tp, "--pack", pp, "--out", d / "o.csv", "--dt-max", dt],
                   "largest integration step")


def test_pack_toml_round_trip():
    p = pm.default_pack()
    q = pack_from_dict(__import__("tomllib").loads(pm.pack_to_toml(p)))
    assert p == q


def test_api_refuses_bad_parameters_too():
    p = pm.default_pack()
    with pytest.raises(pm.PackmjError, match="c2"):
        p.with_suspension(c=(0.8, -1.0, 0.0))
    with pytest.raises(pm.PackmjError, match="expected numbers"):
        p.with_suspension(a=("x", 1, 1))


def test_non_finite_results_name_column_and_sample():
    from packmj.model.response import check_finite

    check_finite({"u_m": np.zeros(4), "Fp_N": np.zeros((4, 3))}, "engine")
    with pytest.raises(pm.PackmjError, match="Fp_N is not finite at sample 2"):
        check_finite({"u_m": np.zeros(4), "Fp_N": np.array([[0, 0, 0], [0, 0, 0], [0, np.inf, 0], [0, 0, 0]])},
                     "engine")


def test_outputs_never_overwrite_inputs(files, capsys):
    """simulate and synth refuse an output that is one of their inputs (one line, exit 2), and leave the input as
    it was (replay: the next test)."""
    tmp, tp, pp, _ = files
    before = tp.read_bytes()
    err = run_cli(capsys, "simulate", str(tp), "--pack", str(pp), "--out", str(tp))[2]
    assert "would overwrite the input" in err and tp.read_bytes() == before
    lab = tmp / "lab"
    lab.mkdir()
    assert main(["synth", "--pack", str(pp), "--out", str(lab), "--cycles", "4"]) == 0
    stated = (lab / "pack.toml").read_bytes()
    err = run_cli(capsys, "synth", "--pack", str(lab / "pack.toml"), "--out", str(lab))[2]
    assert "pack.toml: would overwrite the input" in err and (lab / "pack.toml").read_bytes() == stated


@pytest.mark.shared
def test_replay_opensim_output_never_overwrites_its_grf_input(files, capsys):
    """replay --opensim into the trial's own folder, whose GRF file is named as the load file would be: refused
    as simulate and synth refuse theirs (one line, exit 2), the input left as it was."""
    import shutil

    tmp, _, pp, _ = files
    w1 = "opensim_gait2354_subject01_walk1"
    shutil.copy(shared_file(f"{w1}/subject01_walk1_15s.trc"), tmp / "w.trc")
    shutil.copy(shared_file(f"{w1}/subject01_walk1_grf_15s.mot"), tmp / "w_pack_loads.mot")
    grf = (tmp / "w_pack_loads.mot").read_bytes()
    code, _, err = run_cli(capsys, "replay", tmp / "w.trc", "--grf", tmp / "w_pack_loads.mot", "--pack", pp,
                           "--markers", ROOT / "examples" / "markers_opensim_gait2354.toml", "--out", tmp, "--opensim",
                           "--quiet")
    assert code == 2 and "w_pack_loads.mot: would overwrite the input" in err and err.count("\n") == 1
    assert (tmp / "w_pack_loads.mot").read_bytes() == grf and not (tmp / "summary.json").exists()


def test_same_named_trials_get_distinct_outputs(tmp_path):
    """Two trials called trial.c3d (two folders): two OpenSim load pairs and two recording entities."""
    from packmj.outputs.recording import read_summary

    for d, seed in (("a", "1"), ("b", "2")):
        assert main(["synth", "--pack", str(ROOT / "models" / "default_pack.toml"), "--out", str(tmp_path / d),
                     "--cycles", "4", "--seed", seed]) == 0
    out = tmp_path / "out"
    assert main(["replay", str(tmp_path / "a" / "trial.c3d"), str(tmp_path / "b" / "trial.c3d"), "--pack",
                 str(tmp_path / "a" / "pack.toml"), "--markers", str(tmp_path / "a" / "markers.toml"), "--out",
                 str(out), "--opensim", "--rrd", str(out / "r.rrd"), "--quiet"]) == 0
    assert sorted(p.name for p in out.glob("*_pack_loads.*")) == [
        "trial_2_pack_loads.mot", "trial_2_pack_loads.xml", "trial_pack_loads.mot", "trial_pack_loads.xml"]
    assert (out / "trial_pack_loads.mot").read_text() != (out / "trial_2_pack_loads.mot").read_text()
    rows = read_summary(out / "r.rrd")
    assert "/trial/world/trunk" in rows and "/trial_2/world/trunk" in rows
