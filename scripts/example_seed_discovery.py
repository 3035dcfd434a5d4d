"""The paper's scenario, discovered: a stiff-rig suspension, soft tissue in vivo, and packmj naming it.

Ren, Jones & Howard (2013) identified the suspension on a test rig and found "an additional harmonic" in the
simulated longitudinal pack force that the measurement did not show; they blamed the rig's mannequin, too stiff
for human soft tissue. Here, in the virtual lab:

1. the suspension is identified on a stiff rig (harmonic balance, 1 % sensor noise): the pack file users get;
2. in vivo the truth has soft tissue (10 kN/m, 300 N s/m, 1 kg contact) in series, driven by the real treadmill
   trunk motion of the shared OpenSim trial (one 15 s trial), recorded N_REPEATS times with independent marker
   noise (0.5 mm), as a lab records repeated trials of one subject;
3. replay with the rig's pack: simulated F_py carries too much of stride harmonics 4-8 (the paper's extra harmonic);
4. ``packmj discover`` names ``tissue_compliance`` and fits it; replay with pack_discovered.toml: the extra
   harmonic is gone.

Run: python scripts/example_seed_discovery.py [DIR]   (about a minute; DIR keeps the outputs: discovery report,
paper-style figures before (rig_pack_*) and after (discovered_pack_*))
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import packmj as pm
from packmj.lab.markermap import load_marker_map
from packmj.lab.trial import load_trial
from packmj.model.effects import make_effect
from packmj.outputs.figures import paper_figures
from packmj.workflows.discovery import discover_files, write_discovery
from packmj.workflows.identify import identify_rig_harmonic
from packmj.workflows.replay import replay
from packmj.workflows.rig import RigSetup, simulate_rig
from packmj.workflows.synth import CoreTruth, SynthOptions, steady_start, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]
W1 = ROOT.parent / "shared" / "data" / "gait" / "opensim_gait2354_subject01_walk1"
TISSUE = {"k_N_per_m": 10000.0, "c_Ns_per_m": 300.0}
N_REPEATS = 4


def high_band(metrics: dict, ks=range(4, 9)) -> float:
    """sqrt(sum amp_sim^2 / sum amp_meas^2) of F_py over stride harmonics ks."""
    h = {x["k"]: x for x in metrics["harmonics"]}
    return (sum(h[k]["amp_sim"] ** 2 for k in ks) / sum(h[k]["amp_meas"] ** 2 for k in ks)) ** 0.5


def run(out_dir: Path, n_repeats: int = N_REPEATS, progress=print) -> dict:
    """The scenario end to end in out_dir; returns the figures printed by main()."""
    truth = pm.default_pack()
    rig_fit = identify_rig_harmonic(simulate_rig(truth, setup=RigSetup(noise=0.01, seed=2)))
    src = load_trial(W1 / "subject01_walk1_15s.trc", load_marker_map(ROOT / "examples" / "markers_opensim_gait2354.toml"),
                     grf=W1 / "subject01_walk1_grf_15s.mot")
    in_vivo = replace(truth, effects=(make_effect("tissue_compliance", TISSUE),))
    start, x0 = steady_start(in_vivo, src.trunk, list(src.events))
    trials = []
    for k in range(n_repeats):
        st = synthesize(src.trunk, list(src.events), CoreTruth(in_vivo), SynthOptions(seed=10 + k),
                        record_from_s=start, x0=x0, name=f"walk{k}")
        d = out_dir / f"walk{k}"
        d.mkdir()
        trials.append(write_synth(st, d, name=f"walk{k}"))
    mm = load_marker_map(trials[0]["markers"])
    rig_pack = replace(pm.load_pack(trials[0]["pack"]), suspension=rig_fit.pack.suspension, source="stiff-rig pack")
    before = replay([t["c3d"] for t in trials], rig_pack, mm)
    d, _ = discover_files([t["c3d"] for t in trials], rig_pack, mm, progress=progress)
    paths = write_discovery(d, out_dir)
    after = replay([t["c3d"] for t in trials], pm.load_pack(paths["pack"]), mm)
    figs = {**paper_figures(before, out_dir, name="rig_pack"), **paper_figures(after, out_dir, name="discovered_pack")}
    js = d.to_json()
    return {"rig_a1": rig_fit.theta[0], "rig_b1": rig_fit.theta[3], "effect": js["effect"], "params": js["params"],
            "high_before": high_band(before.metrics["Fp_y_N"]), "high_after": high_band(after.metrics["Fp_y_N"]),
            "k6_before": {h["k"]: h for h in before.metrics["Fp_y_N"]["harmonics"]}[6]["amplitude_ratio"],
            "k6_after": {h["k"]: h for h in after.metrics["Fp_y_N"]["harmonics"]}[6]["amplitude_ratio"],
            "gap_before": js["gap_before"], "gap_after": js["gap_after"], "evidence": js["evidence"],
            "cycles": d.n_cycles, "report": paths["md"], "figures": figs}


def main(keep: str | None = None):
    with tempfile.TemporaryDirectory() as tmp:
        r = run(Path(keep or tmp))
        print(f"stiff-rig suspension: a1 = {r['rig_a1']:.0f} N/m, b1 = {r['rig_b1']:.1f} N s/m")
        print(f"replay with the rig pack: F_py stride harmonics 4-8 sim/meas {r['high_before']:.2f} "
              f"(k = 6: {r['k6_before']:.2f})")
        print(f"discover ({r['cycles']} cycles): {r['effect']} {r['params']}")
        print(f"  {r['evidence']}")
        print(f"replay with pack_discovered.toml: harmonics 4-8 sim/meas {r['high_after']:.2f} (k = 6: "
              f"{r['k6_after']:.2f})")


if __name__ == "__main__":
    import sys

    main(sys.argv[1] if len(sys.argv) > 1 else None)  # optional: a folder to keep the outputs in
