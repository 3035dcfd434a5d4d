"""The paper's situation, reproduced: a suspension identified on a stiff rig mispredicts the pack in vivo.

Ren, Jones & Howard (2013) identified a1..c3 on a test rig and found "an additional harmonic" in the simulated
longitudinal pack force that the measurement did not show; they blamed the rig's mannequin, too stiff for
human soft tissue. Here: the truth in vivo has soft tissue (10 kN/m, 300 N s/m, 1 kg contact) in series with the
suspension (packmj.workflows.synth.TissueTruth), driven by the real treadmill trunk motion of the shared OpenSim trial.

1. rig without tissue (stiff mannequin), 1 % noise -> identify (harmonic balance) -> replay the in-vivo trial;
2. rig whose mannequin carries the same tissue (the paper's neoprene cover) -> identify -> replay;
3. control: in-vivo truth without tissue, stiff-rig parameters.

Prints F_py's harmonic amplitudes (simulated / measured) per stride harmonic and the nRMSE of u and F_py.
Run: python scripts/example_stiff_rig.py
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import packmj as pm
from packmj.engines.chain import Tissue
from packmj.lab.markermap import load_marker_map
from packmj.lab.trial import load_trial
from packmj.workflows.identify import identify_rig_harmonic
from packmj.workflows.replay import replay
from packmj.workflows.rig import RigSetup, simulate_rig
from packmj.workflows.synth import CoreTruth, SynthOptions, TissueTruth, steady_start, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]
W1 = ROOT.parent / "shared" / "data" / "gait" / "opensim_gait2354_subject01_walk1"
TISSUE = Tissue(10000.0, 300.0, 1.0)


def high_band_ratio(metrics: dict, ks=range(4, 9)) -> float:
    """sqrt(sum amp_sim^2) / sqrt(sum amp_meas^2) over the stride harmonics ks (robust to single small ones)."""
    h = {x["k"]: x for x in metrics["harmonics"]}
    return (sum(h[k]["amp_sim"] ** 2 for k in ks) / sum(h[k]["amp_meas"] ** 2 for k in ks)) ** 0.5


def main():
    truth = pm.default_pack()
    src = load_trial(W1 / "subject01_walk1_15s.trc", load_marker_map(ROOT / "examples" / "markers_opensim_gait2354.toml"),
                     grf=W1 / "subject01_walk1_grf_15s.mot")
    start, x0 = steady_start(truth, src.trunk, list(src.events))
    stiff = identify_rig_harmonic(simulate_rig(truth, setup=RigSetup(noise=0.01, seed=2)))
    soft = identify_rig_harmonic(simulate_rig(truth, setup=RigSetup(noise=0.01, seed=2, tissue=TISSUE)))
    cases = [("stiff rig, tissue in vivo", stiff, TissueTruth(truth, TISSUE)),
             ("tissue-covered rig, tissue in vivo", soft, TissueTruth(truth, TISSUE)),
             ("stiff rig, no tissue in vivo (control)", stiff, CoreTruth(truth))]
    print(f"in-vivo trunk: {src.name}, {src.trunk.t_end_s - src.trunk.t0_s:.1f} s of treadmill walking")
    print(f"stiff-rig a1 = {stiff.theta[0]:.0f} N/m, b1 = {stiff.theta[3]:.1f} N s/m; tissue-covered rig "
          f"a1 = {soft.theta[0]:.0f} N/m, b1 = {soft.theta[3]:.1f} N s/m (lumps the tissue)")
    with tempfile.TemporaryDirectory() as d:
        for k, (name, fit, tr) in enumerate(cases):
            st = synthesize(src.trunk, list(src.events), tr, SynthOptions(seed=1), record_from_s=start, x0=x0)
            (Path(d) / str(k)).mkdir()
            p = write_synth(st, Path(d) / str(k))
            res = replay([p["c3d"]], replace(pm.load_pack(p["pack"]), suspension=fit.pack.suspension),
                         load_marker_map(p["markers"]))
            m = res.metrics["Fp_y_N"]
            ratios = "  ".join(f"k{h['k']} {h['amplitude_ratio']:.2f}" for h in m["harmonics"])
            mu = res.metrics["u_m"]
            print(f"{name}: u mean offset sim - meas {1e3 * (mu['mean_sim'] - mu['mean_meas']):+.1f} mm, "
                  f"nRMSE u {mu['nrmse']:.3f}, F_py {m['nrmse']:.3f}; high-band (k 4-8) F_py amplitude "
                  f"sim/meas {high_band_ratio(m):.2f}; per stride harmonic: {ratios}")


if __name__ == "__main__":
    main()
