"""Benchmark: what the marker-noise bootstrap (packmj.workflows.uncertainty) adds to a replay.

A 15 s virtual-lab C3D trial (generator gait, ISB landmarks, 8 pack markers, 0.5 mm noise) replayed through the
public API with ``bootstrap=0`` (the replay as before) and with the default 20 replicates. Target (issue 15):
the replay with the bands takes at most 2x the replay without. Prints both times (best of 3) and the ratio.
Run: python scripts/bench_uncertainty.py [--quick]   (--quick: 4 cycles, 4 replicates, one repeat: a smoke run)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import packmj as pm
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth
from packmj.workflows.uncertainty import N_REPLICATES

TARGET_RATIO = 2.0


def best_time(fn, repeats: int) -> tuple[float, object]:
    best, out = None, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best = dt if best is None or dt < best else best
    return best, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 cycles, 4 replicates, one repeat")
    args = ap.parse_args()
    cycles, replicates, repeats = (4, 4, 1) if args.quick else (13, N_REPLICATES, 3)
    with tempfile.TemporaryDirectory() as d:
        trunk, events, start = gait_source(pm.WalkingGait(), n_cycles=cycles)
        st = synthesize(trunk, events, CoreTruth(pm.default_pack()), SynthOptions(noise_m=0.5e-3, seed=1),
                        record_from_s=start)
        files = write_synth(st, Path(d), name="walk")
        pack, mm = pm.load_pack(files["pack"]), pm.load_marker_map(files["markers"])
        pm.replay([files["c3d"]], pack, mm, bootstrap=0)  # first uses (model compile, C3D reader) paid here
        t0, res = best_time(lambda: pm.replay([files["c3d"]], pack, mm, bootstrap=0), repeats)
        t1, res_b = best_time(lambda: pm.replay([files["c3d"]], pack, mm, bootstrap=replicates), repeats)
    span = res.trials[0].trial.time_s
    print(f"virtual-lab C3D, {span[-1] - span[0]:.1f} s at 100 Hz, {res.n_cycles} cycles, pack markers")
    print(f"  replay without bands: {t0:.2f} s; with {replicates} bootstrap replicates: {t1:.2f} s "
          f"({(t1 - t0) / replicates * 1e3:.0f} ms per replicate)")
    print(f"  ratio with / without = {t1 / t0:.2f}, ratio/target = {t1 / t0 / TARGET_RATIO:.2f} (target <= "
          f"{TARGET_RATIO:g}x)")
    worst = max(res_b.bands.noise_to_range(res_b.mean_sim, "sim").values())
    print(f"  largest simulated band: {worst:.1%} of its channel's range")


if __name__ == "__main__":
    main()
