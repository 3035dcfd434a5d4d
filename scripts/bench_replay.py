"""Benchmark: replay of the 15 s shared treadmill trial (TRC 60 Hz + GRF) and of a 15 s virtual-lab C3D trial.

Target (issue 3): a 15 s trial replays in <= 5 s. Prints the wall time of each stage and the ratio to the target,
then what the visual outputs (issue 6: rerun recording, figures, HTML report) add to it.
Run: python scripts/bench_replay.py [--quick]   (--quick: a 4-cycle virtual-lab trial, one repeat, the shared
trial only if ../shared is there: a smoke run, figures not representative)
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import packmj as pm
from packmj.lab.markermap import load_marker_map
from packmj.lab.trial import load_trial
from packmj.workflows.replay import ensemble, replay_trial, write_replay
from packmj.workflows.synth import CoreTruth, SynthOptions, gait_source, synthesize, write_synth

ROOT = Path(__file__).resolve().parents[1]
W1 = ROOT.parent / "shared" / "data" / "gait" / "opensim_gait2354_subject01_walk1"
TARGET_S = 5.0


def bench(label, path, pack, mm, grf=None, repeats=3):
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        trial = load_trial(path, mm, pack=pack, grf=grf)
        t1 = time.perf_counter()
        r = replay_trial(trial, pack)
        t2 = time.perf_counter()
        res = ensemble([r], pack, engine="mujoco", cycle_side=mm.cycle_side)
        with tempfile.TemporaryDirectory() as d:
            write_replay(res, d)
        t3 = time.perf_counter()
        times = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
        best = times if best is None or times[-1] < best[-1] else best
    load, sim, out, total = best
    dur = trial.time_s[-1] - trial.time_s[0]
    print(f"{label}: {dur:.1f} s of data, {len(trial.time_s)} frames, {len(r.cycles)} cycles "
          f"({'compare' if r.meas is not None else 'simulate-only'})")
    print(f"  load+prepare {load:.2f} s, simulate+measure+cycles {sim:.2f} s, ensemble+write {out:.2f} s; "
          f"total {total:.2f} s (best of {repeats}); total/target = {total / TARGET_S:.2f}")
    bench_visual(res, total)


def bench_visual(res, replay_s: float) -> None:
    """The visual outputs of one replay: rerun recording (--rrd), paper figures (--figures), the HTML report."""
    from packmj.outputs.figures import paper_figures
    from packmj.outputs.recording import write_recording
    from packmj.outputs.report import write_report

    with tempfile.TemporaryDirectory() as d:
        write_replay(res, d)
        t0 = time.perf_counter()
        rrd = write_recording(res, Path(d) / "rec.rrd")
        t1 = time.perf_counter()
        paper_figures(res, d)
        t2 = time.perf_counter()
        html = write_report(d)
        t3 = time.perf_counter()
        print(f"  visual outputs: recording {t1 - t0:.2f} s ({rrd.stat().st_size / 1e6:.1f} MB), figures "
              f"{t2 - t1:.2f} s, report {t3 - t2:.2f} s ({html.stat().st_size / 1e6:.2f} MB); together "
              f"{(t3 - t0) / replay_s:.2f} x the replay")


def bench_cli(repeats=3):
    """Wall clock of the whole command (interpreter start, imports, replay, outputs) for the 15 s TRC."""
    import subprocess
    import sys

    best = None
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "packmj", "replay", str(W1 / "subject01_walk1_15s.trc"), "--grf",
               str(W1 / "subject01_walk1_grf_15s.mot"), "--pack", str(ROOT / "models" / "default_pack.toml"),
               "--markers", str(ROOT / "examples" / "markers_opensim_gait2354.toml"), "--out", d]
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
    print(f"packmj replay command on the 15 s TRC, wall clock incl. start-up and imports: {best:.2f} s "
          f"(best of {repeats}); /target = {best / TARGET_S:.2f}")


def main():
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a short virtual-lab trial, one repeat (a smoke run)")
    quick = ap.parse_args().quick
    repeats, cycles = (1, 4) if quick else (3, 15)
    pack = pm.default_pack()
    if (W1 / "subject01_walk1_15s.trc").is_file():
        bench("shared treadmill trial subject01_walk1_15s.trc (60 Hz)", W1 / "subject01_walk1_15s.trc", pack,
              load_marker_map(ROOT / "examples" / "markers_opensim_gait2354.toml"),
              grf=W1 / "subject01_walk1_grf_15s.mot", repeats=repeats)
    else:
        print(f"shared treadmill trial: not run ({W1} not found: ../shared is absent)")
    with tempfile.TemporaryDirectory() as d:
        trunk, events, start = gait_source(n_cycles=cycles, gait=None)
        st = synthesize(trunk, events, CoreTruth(pack), SynthOptions(rate_hz=100.0, gaps=4), record_from_s=start)
        p = write_synth(st, d)
        bench(f"virtual-lab C3D, {cycles} cycles at 100 Hz, 12 markers with pack markers", p["c3d"],
              pm.load_pack(p["pack"]), load_marker_map(p["markers"]), repeats=repeats)
    if (W1 / "subject01_walk1_15s.trc").is_file():
        bench_cli(repeats=repeats)


if __name__ == "__main__":
    main()
