"""OpenSim export: the .mot parses as OpenSim storage, values round-trip, and force + point + torque reproduce the
pack's moment about the trunk CoM (eq. 10) in the ground frame; the ExternalLoads XML points at the right columns."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from datafiles import gait_file, shared_file

import packmj as pm
from packmj.cli import main
from packmj.lab.kinematics import lab_to_paper
from packmj.lab.markermap import load_marker_map
from packmj.lab.opensim import COLUMNS, ground_from_lab, pack_load
from packmj.workflows.replay import replay

ROOT = Path(__file__).resolve().parents[1]


def c3d(name: str) -> Path:
    """A real walking C3D of opensim-core (vendored in tests/data)."""
    return gait_file(f"opensim_core_walking_c3d/{name}")


def w1(name: str) -> Path:
    """A file of the 15 s treadmill trial subject01_walk1 (its TRC is only in ../shared: tests marked shared)."""
    return shared_file(f"opensim_gait2354_subject01_walk1/{name}")


def parse_storage(path: Path):
    """A minimal independent reader of OpenSim storage: header lines up to 'endheader', then names, then rows."""
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    header = {k: v for k, v in (ln.split("=", 1) for ln in lines[1:end] if "=" in ln)}
    names = lines[end + 1].split("\t")
    rows = np.loadtxt(lines[end + 2:], delimiter="\t", ndmin=2)
    return lines[0], header, names, rows


def test_ground_frame_is_y_up():
    G = ground_from_lab("+Z")
    np.testing.assert_allclose(G @ [0, 0, 1], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(G @ [1, 0, 0], [1, 0, 0], atol=1e-12)  # x kept: (x, z, -y)
    np.testing.assert_allclose(G @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_array_equal(ground_from_lab("+Y"), np.eye(3))


@pytest.mark.parametrize("case", [pytest.param("trc", marks=pytest.mark.shared), "c3d"])
def test_cli_replay_writes_external_loads(tmp_path, case):
    if case == "trc":
        trial, extra = w1("subject01_walk1_15s.trc"), ["--grf", str(w1("subject01_walk1_grf_15s.mot"))]
        mm = ROOT / "examples" / "markers_opensim_gait2354.toml"
    else:
        trial, extra = c3d("walking2.c3d"), []
        mm = ROOT / "examples" / "markers_plugin_gait.toml"
    out = tmp_path / "rep"
    pack = ROOT / "models" / "default_pack.toml"
    assert main(["replay", str(trial), "--pack", str(pack), "--markers", str(mm), "--out", str(out), "--opensim", "--quiet",
                 *extra]) == 0
    mot, xml = out / f"{trial.stem}_pack_loads.mot", out / f"{trial.stem}_pack_loads.xml"
    name, header, names, rows = parse_storage(mot)
    assert name == mot.stem and header["version"] == "1" and header["inDegrees"] == "no"
    assert int(header["nRows"]) == len(rows) and int(header["nColumns"]) == len(names) == 10
    assert tuple(names) == COLUMNS
    # values round-trip against the API's load, and reproduce eq. (10) about the trunk CoM in ground
    res = replay([trial], pm.load_pack(pack), load_marker_map(mm), grf=extra[1:] or None)
    r = res.trials[0]
    load = pack_load(r.trial, res.pack, r.sim)
    np.testing.assert_allclose(rows[:, 0], r.trial.time_s, rtol=0, atol=1e-9)
    for cols, key in ((slice(1, 4), "force_N"), (slice(4, 7), "point_m"), (slice(7, 10), "torque_Nm")):
        np.testing.assert_allclose(rows[:, cols], load[key], rtol=1e-10, atol=1e-9 * np.max(np.abs(load[key])))
    tr = r.trial
    G = ground_from_lab(tr.lab_up) @ lab_to_paper(tr.lab_up, tr.lab_forward).T
    ks = tr.trunk.samples
    com = ks.pos_m @ G.T
    M = np.cross(rows[:, 4:7] - com, rows[:, 1:4]) + rows[:, 7:10]
    M_ref = np.einsum("nij,nj->ni", np.einsum("ij,njk->nik", G, ks.R_trunk_to_world), r.sim.Mpack_Nm)
    np.testing.assert_allclose(M, M_ref, rtol=0, atol=1e-6 * np.max(np.abs(M_ref)))
    # the pack presses down on the trunk with about its weight (Y up), from behind the trunk CoM
    assert np.mean(rows[:, 2]) == pytest.approx(-pm.load_pack(pack).mass_kg * 9.81, rel=0.05)
    assert 0.15 < np.median(np.linalg.norm(rows[:, 4:7] - com, axis=1)) < 0.3
    # the ExternalLoads XML reads that file and those columns
    root = ET.parse(xml).getroot()
    f = root.find("./ExternalLoads/objects/ExternalForce")
    assert root.find("./ExternalLoads/datafile").text == mot.name == f.find("data_source_name").text
    assert f.find("applied_to_body").text == "torso"
    assert f.find("force_expressed_in_body").text == f.find("point_expressed_in_body").text == "ground"
    for tag, first in (("force_identifier", 1), ("point_identifier", 4), ("torque_identifier", 7)):
        ident = f.find(tag).text
        assert [ident + a for a in "xyz"] == names[first:first + 3]
