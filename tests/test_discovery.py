"""Discovery on virtual-lab data with a hidden effect: named, parameters recovered, the gap shrinks; negative
controls (none, recalibrate, unexplained); two hidden effects; the CLI; simulate-only refusal."""

import json
import os
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from datafiles import gait_file, shared_file

import packmj as pm
from packmj.cli import main
from packmj.lab.markermap import load_marker_map
from packmj.model.effects import CATALOGUE, make_effect
from packmj.model.gait import WalkingGait
from packmj.workflows.discovery import discover_files
from packmj.workflows.synth import CoreTruth, PackDelayTruth, SynthOptions, gait_source, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]
BASE = pm.default_pack()
#: Trials per virtual-lab data set (each ~10 gait cycles at a different speed and cadence), 0.5 mm marker noise.
N_TRIALS, N_CYCLES = 5, 10


def c3d(name: str) -> Path:
    """A real walking C3D of opensim-core (vendored in tests/data)."""
    return gait_file(f"opensim_core_walking_c3d/{name}")


def w1(name: str) -> Path:
    """A file of the 15 s treadmill trial subject01_walk1 (its TRC is only in ../shared: tests marked shared)."""
    return shared_file(f"opensim_gait2354_subject01_walk1/{name}")


def lab(tmp: Path, truth, *, n_trials=N_TRIALS, seed=0):
    """Virtual-lab C3D trials of ``truth`` (a pack with hidden effects, or a truth model); returns
    (trial paths, marker map, the stated pack = BASE with the pack markers the lab put on it)."""
    model = CoreTruth(truth) if isinstance(truth, pm.Pack) else truth
    paths = []
    for k in range(n_trials):
        g = WalkingGait(speed_mps=1.3 + 0.1 * k, step_frequency_hz=1.85 + 0.05 * k)
        trunk, evs, rec = gait_source(g, n_cycles=N_CYCLES)
        st = synthesize(trunk, evs, model, SynthOptions(seed=seed + k, noise_m=0.5e-3), record_from_s=rec,
                        name=f"trial{k}")
        d = tmp / f"t{k}"
        d.mkdir()
        paths.append(write_synth(st, d, name=f"trial{k}"))
    stated = replace(BASE, markers_m=pm.load_pack(paths[0]["pack"]).markers_m, source="stated pack")
    return [p["c3d"] for p in paths], load_marker_map(paths[0]["markers"]), stated


def _rng(name: str) -> np.random.Generator:
    """Random sizes per effect; PACKMJ_TEST_SEED varies them between runs (the default keeps CI reproducible)."""
    return np.random.default_rng(zlib.crc32(name.encode()) + int(os.environ.get("PACKMJ_TEST_SEED", "0")))


def hidden(name: str) -> tuple:
    """A random realistic size of the catalogue effect ``name``, and the relative tolerance of each parameter."""
    r = _rng(name)
    u = lambda lo, hi: float(r.uniform(lo, hi))  # noqa: E731
    sag = BASE.static_sag_m()
    return {
        "tissue_compliance": ({"k_N_per_m": u(8e3, 3e4), "c_Ns_per_m": u(150.0, 500.0)},
                              {"k_N_per_m": 0.10, "c_Ns_per_m": 0.30}),
        "lateral_slide": ({"k_N_per_m": u(1000.0, 4000.0), "c_Ns_per_m": u(30.0, 80.0)},
                          {"k_N_per_m": 0.05, "c_Ns_per_m": 0.25}),
        "back_friction": ({"mu": u(0.3, 0.8)}, {"mu": 0.35}),
        "strap_preload": ({"F0_N": float(r.choice([-1, 1])) * u(15.0, 40.0)}, {"F0_N": 0.05}),
        "bilinear_stiffness": ({"dk_N_per_m": u(0.5, 1.0) * BASE.suspension.a[0], "knee_m": sag + u(-0.003, 0.003)},
                               {"dk_N_per_m": 0.10, "knee_m": 0.10}),
        "mass_error": ({"dm_kg": float(r.choice([-1, 1])) * u(1.5, 3.0)}, {"dm_kg": 0.10}),
        "pack_roll": ({"k_Nm_per_rad": u(40.0, 150.0), "c_Nms_per_rad": u(4.0, 12.0)},
                      {"k_Nm_per_rad": 0.10, "c_Nms_per_rad": 0.30}),
    }[name]


def _run(tmp, truth, **kw):
    trials, mm, stated = lab(tmp, truth, **kw)
    d, _ = discover_files(trials, stated, mm, check_engine=False)
    return d, d.to_json()


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_a_hidden_catalogue_effect_is_named_and_recovered(tmp_path, name):
    """The workflow sees only the stated pack and the C3D files. Tolerances: hidden() (measured errors are a
    few % at most except the friction coefficient, biased low by the noise of the trunk-derived normal force)."""
    values, tol = hidden(name)
    truth = replace(BASE, effects=(make_effect(name, values),))
    d, js = _run(tmp_path, truth)
    assert js["effect"] == name and js["effects"][0] == name, (js["effect"], js["evidence"])
    for k, v in values.items():
        got = js["params"][f"{name}.{k}"]
        assert abs(got - v) <= tol[k] * abs(v), (k, got, v)
    # the affected channel: of the channels the first round found different, the largest gap before; held-out
    # nRMSE after <= half of before
    sig = [c for c, g in js["steps"][0]["gaps"].items() if g["significant"]]
    ch = max(sig, key=lambda c: js["gap_before"][c])
    assert js["gap_after"][ch] <= 0.5 * js["gap_before"][ch], (ch, js["gap_before"], js["gap_after"])
    assert set(js) >= {"effect", "effects", "ranking", "params", "gap_before", "gap_after", "evidence"}
    assert {"effect", "score", "heldout_nrmse", "params"} <= set(js["ranking"][0])


def test_no_effect_gives_none(tmp_path):
    d, js = _run(tmp_path, BASE)
    assert js["effect"] == "none" and js["effects"] == [] and js["params"] == {}, js["evidence"]


def test_suspension_off_by_20_percent_gives_recalibrate(tmp_path):
    """Every one of the nine parameters 20 % off, up or down (not a uniform scaling, which a mass error would be)."""
    s = BASE.suspension
    th = np.array([*s.a, *s.b, *s.c]) * np.array([1.2, 0.8, 1.2, 0.8, 1.2, 0.8, 1.2, 0.8, 1.2])
    truth = BASE.with_suspension(a=tuple(th[:3]), b=tuple(th[3:6]), c=tuple(th[6:]))
    d, js = _run(tmp_path, truth)
    assert js["effect"] == "recalibrate", js["evidence"]
    assert js["params"]["recalibrate.a1_N_per_m"] == pytest.approx(1.2 * s.a[0], rel=0.1)


def test_an_effect_outside_the_catalogue_is_unexplained(tmp_path):
    """Pack markers lagging 20 ms (a second capture system's clock): no catalogue effect explains it."""
    d, js = _run(tmp_path, PackDelayTruth(CoreTruth(BASE), 0.02))
    assert js["effect"] == "unexplained" and js["effects"] == [], js["evidence"]
    assert "No catalogue effect explains it" in js["evidence"]


def test_two_hidden_effects_are_both_found_in_order(tmp_path):
    effects = (make_effect("lateral_slide", {"k_N_per_m": 2000.0, "c_Ns_per_m": 50.0}),
               make_effect("strap_preload", {"F0_N": 25.0}))
    d, js = _run(tmp_path, replace(BASE, effects=effects))
    assert set(js["effects"]) == {"lateral_slide", "strap_preload"} and js["effect"] == js["effects"][0], js["evidence"]
    assert js["params"]["strap_preload.F0_N"] == pytest.approx(25.0, rel=0.05)
    assert js["params"]["lateral_slide.k_N_per_m"] == pytest.approx(2000.0, rel=0.05)
    assert len(js["steps"]) == 3 and js["steps"][2]["winner"] is None


# -------------------------------------------------------------------------------------------------- CLI
def test_cli_discover_writes_the_outputs_replay_accepts(tmp_path, capsys):
    truth = replace(BASE, effects=(make_effect("strap_preload", {"F0_N": -30.0}),))
    trials, mm, stated = lab(tmp_path, truth, n_trials=2)
    pack = tmp_path / "stated.toml"
    pack.write_text(pm.pack_to_toml(stated))
    mmf = tmp_path / "t0" / "markers.toml"
    before = {p: p.read_bytes() for p in trials + [pack, mmf]}
    out = tmp_path / "disc"
    assert main(["discover", *map(str, trials), "--pack", str(pack), "--markers", str(mmf), "--out", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "strap_preload" in text and "nRMSE before -> after" in text
    js = json.loads((out / "discovery.json").read_text())
    assert js["effect"] == "strap_preload" and js["engine_check"]["u_m"] < 1e-4  # MuJoCo vs the fits' twin, m
    md = (out / "discovery.md").read_text()
    assert "discovery_curves.png" in md and (out / "discovery_curves.png").stat().st_size > 10_000
    disc = pm.load_pack(out / "pack_discovered.toml")
    assert disc.effect("strap_preload")["F0_N"] == pytest.approx(-30.0, rel=0.05)
    assert {p: p.read_bytes() for p in before} == before  # inputs untouched
    # the report of the discover folder: the effect named with its parameter and unit, the curves embedded
    assert main(["report", str(out)]) == 0
    html = (out / "report.html").read_text()
    assert "Missing effect found: strap_preload</b> (F0_N = " in html and " N)" in html
    assert html.count("src='data:image/png;base64,") == 1 and "Round 1: strap_preload" in html
    # replay accepts the augmented pack, and its gap is gone
    rep = tmp_path / "rep"
    assert main(["replay", str(trials[0]), "--pack", str(out / "pack_discovered.toml"), "--markers", str(mmf),
                 "--out", str(rep)]) == 0
    s = json.loads((rep / "summary.json").read_text())
    assert s["metrics"]["u_m"]["nrmse"] < 0.05


@pytest.mark.parametrize("trial", ["c3d", pytest.param("trc", marks=pytest.mark.shared)])
def test_simulate_only_trials_are_refused(tmp_path, capsys, trial):
    """Both real datasets have no pack markers: a clear one-line message, exit 2, no output."""
    if trial == "c3d":
        path, extra = c3d("walking2.c3d"), []
    else:
        path, extra = w1("subject01_walk1_15s.trc"), ["--grf", str(w1("subject01_walk1_grf_15s.mot"))]
    assert path.exists()
    mm = ROOT / "examples" / ("markers_plugin_gait.toml" if trial == "c3d" else "markers_opensim_gait2354.toml")
    for pack in (ROOT / "models" / "default_pack.toml", None):
        if pack is None:  # a pack file with markers that the trial does not have
            pack = tmp_path / "with_markers.toml"
            pack.write_text(pm.pack_to_toml(replace(BASE, markers_m=(
                ("PK1", (0.1, 0.2, 0.1)), ("PK2", (-0.1, 0.2, 0.1)), ("PK3", (0.1, -0.2, -0.1))))))
        out = tmp_path / "out"
        assert main(["discover", str(path), "--pack", str(pack), "--markers", str(mm), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert "discovery needs measured pack motion" in err and "\n" not in err, err
        assert not out.exists()


def test_discover_bad_input(tmp_path, capsys):
    trials, mm, stated = lab(tmp_path, BASE, n_trials=1)
    pack = tmp_path / "stated.toml"
    pack.write_text(pm.pack_to_toml(stated))
    mmf = tmp_path / "t0" / "markers.toml"
    for args, expect in ((["--max-effects", "0"], "--max-effects 0"),
                         ([str(trials[0])], "given twice")):
        assert main(["discover", str(trials[0]), *args, "--pack", str(pack), "--markers", str(mmf), "--out",
                     str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and "\n" not in err, err
    short = tmp_path / "short"
    short.mkdir()
    g = WalkingGait()
    trunk, evs, rec = gait_source(g, n_cycles=3)
    p = write_synth(synthesize(trunk, evs, CoreTruth(BASE), SynthOptions(), record_from_s=rec), short)
    assert main(["discover", str(p["c3d"]), "--pack", str(pack), "--markers", str(p["markers"]), "--out",
                 str(tmp_path / "o")]) == 2
    assert "discovery needs at least 5" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.shared
def test_seed_scenario_stiff_rig_tissue_is_discovered(tmp_path):
    """The paper's scenario (scripts/example_seed_discovery.py): suspension from a stiff rig, soft tissue in vivo
    on the real treadmill trunk motion. Replay shows the extra high harmonic in simulated F_py (k = 4-8 band
    > 1.25x measured); discovery names tissue_compliance (k, c within 15 / 35 %); with pack_discovered.toml the
    band is within 10 % of the measured."""
    import importlib.util

    data = w1("subject01_walk1_15s.trc").parent  # the script reads the treadmill trial from ../shared
    spec = importlib.util.spec_from_file_location("example_seed_discovery", ROOT / "scripts" / "example_seed_discovery.py")
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    ex.W1 = data
    r = ex.run(tmp_path, progress=None)
    assert r["effect"] == "tissue_compliance", r["evidence"]
    assert r["params"]["tissue_compliance.k_N_per_m"] == pytest.approx(ex.TISSUE["k_N_per_m"], rel=0.15)
    assert r["params"]["tissue_compliance.c_Ns_per_m"] == pytest.approx(ex.TISSUE["c_Ns_per_m"], rel=0.35)
    assert r["high_before"] > 1.25 and 0.9 < r["high_after"] < 1.1, r


def test_paired_p_counts_the_unflipped_pattern():
    """The observed sign pattern belongs to the null: a difference of the same sign in all 12 cycles gives the
    test's floor, 1/4096, never 0, whatever the scale and rounding of the losses."""
    from packmj.workflows.discovery_fit import paired_p

    rng = np.random.default_rng(0)
    for scale in (1e-9, 1.0, 3e7):
        for _ in range(200):
            d = scale * rng.uniform(0.1, 1.0, 12)
            assert paired_p(d) == pytest.approx(1 / 4096)
    assert paired_p(-np.ones(12)) == 1.0
