"""Benchmark: identification of the 9 suspension parameters from 12 rig runs (target <= 10 s on 2 cores).

Prints the wall time of rig simulation (12 runs in one batch), harmonic-balance identification (with and
without the extra-run recommendation), its scaling with the number of runs (noise-free, 48 runs against 12:
target ratio <= 4.4, 48 runs <= 1 s), time-domain least squares (12 runs x 10 parameter sets per Jacobian in
one batch), and the gait fit of two 8-stride virtual-lab trials, with the ratios to the target.
Run: python scripts/bench_identify.py [--quick]   (--quick: one repeat, 4-stride gait trials, 24 runs instead of
48 for the scaling: a smoke run)
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

import packmj as pm
from packmj.lab.markermap import load_marker_map
from packmj.lab.trial import load_trial
from packmj.workflows.identify import gait_series, identify_gait, identify_rig_harmonic, identify_rig_time_domain
from packmj.workflows.rig import RigSetup, default_runs, simulate_rig
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

TARGET_S = 10.0
#: Scaling targets of the harmonic identification (issue 13, part 7): time(48 runs) / time(12 runs), and 48 runs.
TARGET_SCALING_RATIO = 4.4
TARGET_48_RUNS_S = 1.0

REPEATS = 3
#: Repeats of the scaling measurement (its runs are short; the best of more is steadier under load).
SCALING_REPEATS = 7


def best_of(fn, n=None):
    best, out = None, None
    for _ in range(REPEATS if n is None else min(n, REPEATS)):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best, out


def grid_runs(n_runs: int) -> list[tuple[float, float]]:
    """n_runs rig runs made as the default 12 are (``default_runs``: two amplitudes per frequency, the large one
    capped at 0.8 g) at n_runs / 2 frequencies from 0.5 Hz in steps of 6 Hz / (n_runs / 2): 24 runs at 0.5-6 Hz
    by 0.5 Hz, 48 runs at 0.5-6.25 Hz by 0.25 Hz (both include the default frequencies)."""
    n_f = n_runs // 2
    return default_runs(tuple(float(f) for f in 0.5 + (6.0 / n_f) * np.arange(n_f)))


def scaling(pack, clean, n_runs: int, repeats: int) -> None:
    """Print the noise-free harmonic identification's time for n_runs grid runs and its ratio to the 12 default
    runs' (``clean``), each the best of ``repeats``, the two timed alternately (so both see the same load)."""
    many = simulate_rig(pack, grid_runs(n_runs))
    times, fit = {12: [], n_runs: []}, None
    for _ in range(repeats):
        for n, data in ((12, clean), (n_runs, many)):
            t0 = time.perf_counter()
            fit = identify_rig_harmonic(data)
            times[n].append(time.perf_counter() - t0)
    t_12, t_n = min(times[12]), min(times[n_runs])
    ratio = t_n / t_12
    print(f"harmonic balance, noise-free, {n_runs} runs ({len(fit.poorly_determined)} poorly determined): "
          f"{t_n:.3f} s; /target = {t_n / TARGET_48_RUNS_S:.2f}" + ("" if n_runs == 48 else " (target for 48 runs)"))
    print(f"harmonic balance scaling: {n_runs}-run / 12-run time ratio = {ratio:.2f} ({t_n:.3f} s / {t_12:.3f} s; "
          f"runs ratio {n_runs / 12:g}); /target = {ratio / (TARGET_SCALING_RATIO * n_runs / 48):.2f}")


def main():
    import argparse

    global REPEATS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one repeat, short gait trials (a smoke run)")
    quick = ap.parse_args().quick
    REPEATS, strides, n_many = (1, 4, 24) if quick else (3, 8, 48)
    pack = pm.default_pack()
    t_sim, clean = best_of(lambda: simulate_rig(pack))
    noisy = simulate_rig(pack, setup=RigSetup(noise=0.01, seed=1))
    print(f"rig simulation, 12 runs (4 recorded periods each, 500 Hz): {t_sim:.3f} s")
    t_hb, _ = best_of(lambda: identify_rig_harmonic(clean))
    print(f"harmonic balance, noise-free (nothing poorly determined): {t_hb:.3f} s; /target = {t_hb / TARGET_S:.3f}")
    scaling(pack, clean, n_many, 2 if quick else SCALING_REPEATS)
    t_hbn, hbn = best_of(lambda: identify_rig_harmonic(noisy))
    print(f"harmonic balance, 1 % noise, with the extra-run recommendation ({len(hbn.poorly_determined)} poorly "
          f"determined): {t_hbn:.3f} s; /target = {t_hbn / TARGET_S:.3f}")
    t_td, td = best_of(lambda: identify_rig_time_domain(noisy, start=hbn), n=1)
    print(f"time-domain least squares from it, 1 % noise ({td.info['evaluations']} evaluations): {t_td:.2f} s; "
          f"/target = {t_td / TARGET_S:.2f}")
    with tempfile.TemporaryDirectory() as d:
        series = []
        for k, (v, f) in enumerate(((1.4, 1.9), (1.6, 2.0))):
            trunk, ev, start = gait_source(pm.WalkingGait(speed_mps=v, step_frequency_hz=f), n_cycles=strides)
            st = synthesize(trunk, ev, CoreTruth(pack), SynthOptions(seed=k), record_from_s=start)
            (Path(d) / str(k)).mkdir()
            p = write_synth(st, Path(d) / str(k))
            pk = pm.load_pack(p["pack"])
            series.append(gait_series(load_trial(p["c3d"], load_marker_map(p["markers"]), pack=pk), pk))
        base = pack.with_suspension(a=(3500.0, 5e3, 5e4), b=(80.0, 10.0, 1.0), c=(0.5, 0.01, 0.0005))
        t_g, _ = best_of(lambda: identify_gait(series, base), n=1)
        print(f"gait fit, 2 trials x {strides} strides (forward selection): {t_g:.2f} s")
        t_j, _ = best_of(lambda: identify_gait(series, base, rig=noisy, select=False), n=1)
        print(f"joint rig + gait fit, all 9 free: {t_j:.2f} s")


if __name__ == "__main__":
    main()
