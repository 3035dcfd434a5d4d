"""Benchmark: discovery on 6 virtual-lab trials x ~10 gait cycles (target <= 2 min on 2 cores).

Hidden effect: tissue compliance (12 kN/m, 300 N s/m); 0.5 mm marker noise; 100 Hz. Prints the time of each
stage and the ratio to the target. Run: python scripts/bench_discover.py [--quick]   (--quick: 2 trials x 6
cycles, a smoke run: the ratio is not the target's)
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import packmj as pm
from packmj.lab.markermap import load_marker_map
from packmj.model.effects import make_effect
from packmj.model.gait import WalkingGait
from packmj.workflows.discovery import discover_files, write_discovery
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

TARGET_S = 120.0
N_TRIALS, N_CYCLES = 6, 10


def main():
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 trials x 6 cycles (a smoke run)")
    n_trials, n_cycles = (2, 6) if ap.parse_args().quick else (N_TRIALS, N_CYCLES)
    base = pm.default_pack()
    truth = replace(base, effects=(make_effect("tissue_compliance", {"k_N_per_m": 12000.0, "c_Ns_per_m": 300.0}),))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        paths = []
        for k in range(n_trials):
            trunk, evs, rec = gait_source(WalkingGait(speed_mps=1.3 + 0.1 * k, step_frequency_hz=1.85 + 0.05 * k),
                                          n_cycles=n_cycles)
            st = synthesize(trunk, evs, CoreTruth(truth), SynthOptions(seed=k), record_from_s=rec)
            d = Path(tmp) / f"t{k}"
            d.mkdir()
            paths.append(write_synth(st, d, name=f"trial{k}"))
        t_synth = time.perf_counter() - t0
        stated = replace(base, markers_m=pm.load_pack(paths[0]["pack"]).markers_m)
        mm = load_marker_map(paths[0]["markers"])
        t1 = time.perf_counter()
        d, _ = discover_files([p["c3d"] for p in paths], stated, mm)
        t_disc = time.perf_counter() - t1
        t2 = time.perf_counter()
        out = Path(tmp) / "out"
        out.mkdir()
        write_discovery(d, out)
        t_out = time.perf_counter() - t2
    total = t_disc + t_out
    print(f"virtual lab ({n_trials} trials x {n_cycles} cycles, not timed against the target): {t_synth:.1f} s")
    print(f"discover: {d.n_cycles} cycles, {len(d.steps)} round(s), answer {d.effect} {d.after.params}")
    print(f"  load + prepare + rounds + engine check: {t_disc:.1f} s; outputs (json, md, png, toml): {t_out:.1f} s")
    print(f"  total {total:.1f} s, target {TARGET_S:.0f} s, ratio {total / TARGET_S:.2f}")


if __name__ == "__main__":
    main()
