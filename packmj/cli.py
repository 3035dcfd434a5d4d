"""``packmj`` command line: thin wrappers over the library. Bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import PackmjError


#: Longest generated walk for synth, strides (~1 h; a 30-minute treadmill trial is ~1800).
MAX_SYNTH_CYCLES = 4000


def _output_path(path: str) -> Path:
    p = Path(path)
    if not p.parent.exists():
        raise PackmjError(f"{p}: output folder {p.parent} does not exist")
    if p.is_dir():
        raise PackmjError(f"{p}: is a folder; expected an output file name")
    return p


def cmd_simulate(args) -> int:
    from .pack import load_pack
    from .response import write_response_csv
    from .simulate import simulate
    from .trunk import read_trunk_table

    out = _output_path(args.out)
    from .response import check_not_inputs

    check_not_inputs([out], [args.trunk_table, args.pack])
    pack = load_pack(args.pack)
    trunk = read_trunk_table(args.trunk_table, periodic=args.steady_state)
    from .progress import Progress

    with Progress(None, "steady state", quiet=args.quiet or not args.steady_state) as prog:
        resp = simulate(pack, trunk, engine=args.engine, steady=args.steady_state, steady_method=args.steady_method,
                        dt_max_s=args.dt_max, progress=prog)
    write_response_csv(resp, out)
    msg = (f"packmj simulate: {len(resp.time_s)} samples, engine {args.engine}, u {1e3 * resp.u_m.min():.2f} .. "
           f"{1e3 * resp.u_m.max():.2f} mm, Fp_y {resp.Fp_N[:, 1].min():.1f} .. {resp.Fp_N[:, 1].max():.1f} N")
    if args.steady_state:
        msg += (f", steady state ({resp.info['steady_state_method']}) after {resp.info['steady_state_cycles']} "
                f"cycles, residual {resp.info['steady_state_residual']:.1e}")
    print(msg)
    print(f"wrote {out}")
    return 0


def cmd_gait(args) -> int:
    from .gait import WalkingGait, walking_trunk_motion
    from .response import write_atomic

    out = _output_path(args.out)
    if args.cycles < 1:
        raise PackmjError(f"--cycles {args.cycles}: expected at least 1 cycle")
    if not (0.2 <= args.speed <= 3.0) or not (1.0 <= args.step_frequency <= 3.5):
        raise PackmjError(f"--speed {args.speed} m/s / --step-frequency {args.step_frequency} Hz: expected a "
                          "walking gait (0.2-3 m/s, 1-3.5 Hz)")
    g = WalkingGait(speed_mps=args.speed, step_frequency_hz=args.step_frequency,
                    vertical_excursion_m=args.vertical_excursion)
    tr = walking_trunk_motion(g, n_cycles=args.cycles, sample_rate_hz=args.rate)
    df = tr.table()
    write_atomic(out, lambda tmp: df.to_csv(tmp, index=False, float_format="%.17g"))
    print(f"wrote {out}: {args.cycles} strides of {g.stride_period_s:.3f} s at {args.speed} m/s, {len(df)} samples")
    return 0


def _output_dir(path: str) -> Path:
    """An output folder: existing, or created if its parent exists (only after the inputs were read)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise PackmjError(f"{p}: exists and is not a folder; expected an output folder")
    if not p.exists() and not p.parent.exists():
        raise PackmjError(f"{p}: parent folder {p.parent} does not exist")
    return p


def _finite(name: str, v: float, lo: float, hi: float, what: str) -> float:
    """A numeric option must be finite and in [lo, hi]."""
    import math

    if v is None:
        return v
    if not (math.isfinite(v) and lo <= v <= hi):
        raise PackmjError(f"{name} {v}: expected {what}")
    return v


class _NewDir:
    """Create an output folder for writing; remove it again if it was new and the writing failed."""

    def __init__(self, p: Path):
        self.p, self.created = p, not p.exists()

    def __enter__(self):
        self.p.mkdir(exist_ok=True)
        return self.p

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and self.created:
            try:
                self.p.rmdir()
            except OSError:
                pass
        return False


def _rrd_path(path: str, out_dir: Path | None = None) -> Path:
    """--rrd FILE.rrd: in an existing folder, or in the output folder the command creates."""
    p = Path(path)
    if out_dir is None or p.parent.resolve() != out_dir.resolve():
        p = _output_path(path)
    if p.suffix.lower() != ".rrd":
        raise PackmjError(f"--rrd {p}: expected a rerun recording file name ending in .rrd")
    return p


def _marker_map(args):
    """The marker map of --markers (default: everything matched and detected), with the command's --subject,
    --cutoff and --cycle-side applied (those it has)."""
    from dataclasses import replace

    from .markermap import load_marker_map

    mm = load_marker_map(args.markers)
    subject = getattr(args, "subject", None)
    if subject is not None and not subject.strip():
        raise PackmjError(f"--subject {subject!r}: expected a subject name (the NAME of NAME:LABEL)")
    if subject:
        mm = replace(mm, subject=subject)
    if getattr(args, "cutoff", None) is not None:
        _finite("--cutoff", args.cutoff, 0.0, 1e4, "a cut-off frequency >= 0 Hz (0: no filter)")
        mm = replace(mm, cutoff_hz=args.cutoff)
    if getattr(args, "cycle_side", None):
        mm = replace(mm, cycle_side=args.cycle_side)
    return mm


def _replay_inputs(args):
    """The pack and the marker map (options applied: _marker_map) of a replay-like command."""
    from .pack import load_pack

    return load_pack(args.pack), _marker_map(args)


def cmd_view(args) -> int:
    import subprocess
    import tempfile

    from .recording import display_available, read_summary, viewer_command, write_recording

    given = [Path(t) for t in args.inputs]
    rrds = [p for p in given if p.suffix.lower() == ".rrd"]
    if rrds and len(given) > 1:
        raise PackmjError(f"{rrds[0]}: give one recording FILE.rrd alone, or trials (C3D/TRC) to replay")
    if not rrds and args.pack is None:
        raise PackmjError(f"{given[0]}: viewing a trial replays it: --pack PACK.toml is required")
    if args.viewer is None and not args.web and not display_available():
        raise PackmjError("no display for the rerun viewer (DISPLAY / WAYLAND_DISPLAY unset): use --web (rerun's "
                          "web viewer on localhost), or write the recording with `packmj replay ... --rrd FILE.rrd` "
                          "and open it where there is a screen (`rerun FILE.rrd`)")
    if rrds:
        rows = read_summary(rrds[0])
        print(f"packmj view: {rrds[0]} ({len(rows)} entities)")
        return subprocess.call(viewer_command(rrds[0], web=args.web, program=args.viewer))
    keep = _rrd_path(args.rrd) if args.rrd else None
    from .progress import Progress
    from .replay import replay, summary_text

    pack, mm = _replay_inputs(args)
    with Progress(len(given), "replay", quiet=args.quiet) as prog:
        res = replay(given, pack, mm, grf=args.grf, engine=args.engine, progress=prog)
    print(summary_text(res))
    with tempfile.TemporaryDirectory(prefix="packmj_view_") as tmp:
        path = keep or Path(tmp) / f"{Path(given[0]).stem}.rrd"
        write_recording(res, path)
        print(f"wrote {path}" if keep else f"recording in {path} (removed when the viewer closes; --rrd keeps it)")
        return subprocess.call(viewer_command(path, web=args.web, program=args.viewer))


def cmd_report(args) -> int:
    from .report import write_report

    folder = Path(args.folder)
    out = _output_path(args.out) if args.out else None
    path = write_report(folder, out)
    print(f"packmj report: wrote {path}")
    return 0


def cmd_replay(args) -> int:
    from .replay import replay

    out = _output_dir(args.out)
    pack, mm = _replay_inputs(args)
    rrd = _rrd_path(args.rrd, out) if args.rrd else None
    from .progress import Progress

    prog = Progress(len(args.trials), "replay", quiet=args.quiet)
    try:
        res = replay(args.trials, pack, mm, grf=args.grf, engine=args.engine, sim_mode=args.sim, progress=prog)
        prog.status("writing the outputs")
        return _write_replay_outputs(args, res, out, rrd, prog)
    finally:
        prog.close()


def _write_replay_outputs(args, res, out: Path, rrd: Path | None, prog) -> int:
    from .replay import replay_outputs, summary_text
    from .response import check_not_inputs, write_all_atomic

    if args.figures and not res.n_cycles:
        raise PackmjError("--figures: no full gait cycle in the trials: the figures are over the gait cycle "
                          "(nothing written)")
    writers, paths = replay_outputs(res, out)
    extra = []
    if args.opensim:
        from .opensim import external_loads_outputs

        extra.append(external_loads_outputs(res, out, body=args.opensim_body))
    if args.figures:
        from .figures import figure_outputs

        prog.status("drawing the figures")
        extra.append(figure_outputs(res, out))
    if rrd is not None:
        from .recording import recording_outputs

        prog.status("recording for rerun")
        extra.append(recording_outputs(res, rrd))
    for w, p in extra:
        writers.update(w)
        paths.update(p)
    check_not_inputs(writers, [*args.trials, args.pack, args.markers, *(args.grf or [])])
    with _NewDir(out):
        write_all_atomic(writers)  # every output, or none
    prog.close()
    print(summary_text(res))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    written = {Path(p).resolve() for p in writers}
    stale = sorted(q.name for pat in ("report.html", "fig_*.png", "fig_*.svg", "*_pack_loads.mot", "*_pack_loads.xml",
                                      "*.rrd") for q in out.glob(pat) if q.resolve() not in written)
    if stale:
        print(f"note: {out} also holds {', '.join(stale)} from an earlier run, not from this one"
              + (f" (packmj report {out} writes the report anew)" if "report.html" in stale else ""))
    return 0


def cmd_inspect(args) -> int:
    from .inspection import inspect_trial, inspection_text, marker_map_toml
    from .pack import load_pack
    from .response import check_not_inputs, write_atomic

    out = _output_path(args.write_map) if args.write_map else None
    if out is not None:
        check_not_inputs([out], [args.trial, args.markers, args.grf, args.pack])
    mm = _marker_map(args)
    ins = inspect_trial(args.trial, mm, grf=args.grf, pack=load_pack(args.pack) if args.pack else None)
    print(inspection_text(ins))
    if out is not None:
        text = marker_map_toml(ins)
        write_atomic(out, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        print(f"wrote {out} (a complete marker map: edit it and pass it with --markers)")
    return 0


def cmd_discover(args) -> int:
    from .discovery import discover_files, write_discovery
    from .pack import load_pack

    out = _output_dir(args.out)
    pack = load_pack(args.pack)
    mm = _marker_map(args)
    if not 1 <= args.max_effects <= 6:
        raise PackmjError(f"--max-effects {args.max_effects}: expected 1-6")
    from .progress import Progress

    with Progress(None, "discover", quiet=args.quiet) as prog:
        d, _ = discover_files(args.trials, pack, mm, grf=args.grf, max_effects=args.max_effects, progress=prog)
    with _NewDir(out):
        paths = write_discovery(d, out, inputs=list(args.trials) + [args.pack] + ([args.markers] if args.markers else []))
    js = d.to_json()
    print(f"packmj discover: {d.n_cycles} cycles from {len(d.trials)} trial(s): {d.effect}"
          + (f" (effects in order: {', '.join(d.effects)})" if d.effects else ""))
    print(f"  {d.evidence}")
    first = (js["steps"][0]["gaps"] if js["steps"] else {})
    sig = [k for k in js["gap_before"] if first.get(k, {}).get("significant")] or list(js["gap_before"])
    ch = max(sig, key=lambda k: js["gap_before"][k] or 0.0)  # the largest of the gaps beyond the variability
    print("  held-out nRMSE before -> after: " + ", ".join(
        f"{k} {js['gap_before'][k]:.3f} -> {js['gap_after'][k]:.3f}" for k in js["gap_before"]
        if js["gap_before"][k] is not None and js["gap_after"][k] is not None) + f" (largest significant gap: {ch})")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def cmd_synth(args) -> int:
    from dataclasses import replace

    from .gait import WalkingGait
    from .pack import load_pack
    from .synth import CoreTruth, SynthOptions, gait_source, steady_start, synthesize, write_synth
    from .trial import load_trial

    out = _output_dir(args.out)
    from .response import check_not_inputs
    from .synth import synth_paths

    check_not_inputs(synth_paths(out, args.name).values(), [args.pack, args.trunk, args.markers, args.grf])
    pack = load_pack(args.pack)
    _finite("--noise-mm", args.noise_mm, 0.0, 50.0, "a marker noise SD of 0-50 mm")
    _finite("--rate", args.rate, 20.0, 2000.0, "a marker rate of 20-2000 Hz")
    _finite("--speed", args.speed, 0.2, 3.0, "a walking speed of 0.2-3 m/s")
    if not 0 <= args.gaps <= 1000:
        raise PackmjError(f"--gaps {args.gaps}: expected 0-1000 short gaps")
    if not args.name or "/" in args.name or "\\" in args.name or args.name.startswith("."):
        raise PackmjError(f"--name {args.name!r}: expected a plain file name (no folder, not starting with '.')")
    from .kinematics import lab_to_paper
    from .markermap import AXES

    for opt, v in (("--lab-up", args.lab_up), ("--lab-forward", args.lab_forward)):
        if v not in AXES:
            raise PackmjError(f"{opt} {v!r}: expected one of {', '.join(AXES)}")
    lab_to_paper(args.lab_up, args.lab_forward)
    if args.trunk:
        trial = load_trial(args.trunk, _marker_map(args), grf=args.grf)
        trunk, events, what = trial.trunk, list(trial.events), f"trunk motion of {args.trunk}"
        start, x0 = steady_start(pack, trunk, events)
        if start is None:
            print("packmj synth: warning: no full left cycle in the source: the truth starts at the static sag "
                  "(start-up transient in the trial)", file=sys.stderr)
        else:
            what += f" from its first left heel strike at {start:.2f} s (truth in steady state)"
    else:
        if not 1 <= args.cycles <= MAX_SYNTH_CYCLES:
            raise PackmjError(f"--cycles {args.cycles}: expected 1-{MAX_SYNTH_CYCLES} cycles (about an hour of walking)")
        trunk, events, start = gait_source(replace(WalkingGait(), speed_mps=args.speed), args.cycles)
        x0 = None
        what = f"generated walking, {args.cycles} strides at {args.speed} m/s (after a warm-up)"
    opts = SynthOptions(rate_hz=args.rate, noise_m=args.noise_mm * 1e-3, gaps=args.gaps, seed=args.seed,
                        lab_up=args.lab_up, lab_forward=args.lab_forward)
    st = synthesize(trunk, events, CoreTruth(pack), opts, name=args.name, record_from_s=start, x0=x0)
    with _NewDir(out):
        paths = write_synth(st, out, name=args.name)
    u = st.truth.response.u_m
    print(f"packmj synth: {what}; {len(st.markers.time_s)} frames at {args.rate:g} Hz, {len(st.markers.labels)} "
          f"markers, noise {args.noise_mm:g} mm, {args.gaps} gap(s), {len(st.markers.events)} events; truth u "
          f"{u.min() * 1e3:.1f} .. {u.max() * 1e3:.1f} mm")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def _parse_fix(text: str | None) -> tuple[str, ...]:
    from .chain import PARAM_NAMES

    if not text:
        return ()
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [n for n in names if n not in PARAM_NAMES]
    if bad:
        raise PackmjError(f"--fix {text!r}: unknown parameter {bad[0]!r}; expected names from {', '.join(PARAM_NAMES)}")
    return names


def _parse_runs(text: str) -> list[tuple[float, float]]:
    runs = []
    for item in text.split(","):
        try:
            f, a = item.split(":")
            runs.append((float(f), float(a) * 1e-3))
        except ValueError:
            raise PackmjError(f"--runs {text!r}: expected FREQ_HZ:AMPLITUDE_MM pairs separated by commas, "
                              "e.g. 1:25,2:25,3:15") from None
    return runs


def _core_pack(path, command: str):
    """A pack file for the rig and identification commands, which cover the paper's nine parameters only."""
    from .pack import load_pack

    pack = load_pack(path)
    if pack.effects:
        raise PackmjError(f"{path}: [effects.{pack.effects[0].name}]: {command} covers the paper's model (the nine "
                          "suspension parameters) only; give a pack file without [effects] (packmj discover fits effects)")
    return pack


def cmd_rig_simulate(args) -> int:
    from .chain import Tissue
    from .rig import RigSetup, default_runs, simulate_rig, write_rig_data

    out = Path(args.out)
    if not out.parent.exists():
        raise PackmjError(f"{out}: output folder {out.parent} does not exist")
    pack = _core_pack(args.pack, "packmj rig simulate")
    _finite("--noise", args.noise, 0.0, 0.5, "a sensor noise of 0-0.5 (fraction of each channel's RMS)")
    _finite("--rate", args.rate, 20.0, 1e5, "a sample rate of 20-100000 Hz")
    tissue = None
    if args.tissue:
        try:
            k, c, mc = (float(x) for x in args.tissue.split(","))
        except ValueError:
            raise PackmjError(f"--tissue {args.tissue!r}: expected K_N_PER_M,C_NS_PER_M,MASS_KG") from None
        tissue = Tissue(k, c, mc)
    runs = _parse_runs(args.runs) if args.runs else default_runs()
    if args.periods < 2:
        raise PackmjError(f"--periods {args.periods}: expected at least 2 recorded periods")
    if Path(args.out).suffix.lower() not in (".csv", ".parquet"):
        raise PackmjError(f"--out {args.out}: expected a .csv or .parquet file name")
    data = simulate_rig(pack, runs, RigSetup(tissue=tissue, sample_rate_hz=args.rate, noise=args.noise,
                                             seed=args.seed, record_periods=args.periods))
    write_rig_data(data, out)
    print(f"packmj rig simulate: {len(runs)} runs ({', '.join(f'{f:g} Hz/{a * 1e3:.1f} mm' for f, a in runs[:4])}"
          f"{', ...' if len(runs) > 4 else ''}), {len(data.frame)} samples, noise {args.noise:g}, "
          f"{'tissue k ' + format(tissue.k_N_per_m, 'g') + ' N/m' if tissue else 'stiff mannequin'}")
    print(f"wrote {out}")
    return 0


def cmd_identify_rig(args) -> int:
    from .identify import identify_rig_harmonic, identify_rig_time_domain, report_text, write_fit
    from .rig import read_rig_data

    _output_path(args.out)
    fix = _parse_fix(args.fix)
    data = read_rig_data(args.rigdata)
    base = _core_pack(args.pack, "packmj identify rig") if args.pack else None
    hb = identify_rig_harmonic(data, base=base, fix=fix)
    td = identify_rig_time_domain(data, start=hb, fix=fix)
    fit, other = (hb, td) if args.method == "harmonic" else (td, hb)
    paths = write_fit(fit, args.out, comparison=other, inputs=[args.rigdata] + ([args.pack] if args.pack else []))
    print(report_text(fit, comparison=other))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def cmd_identify_gait(args) -> int:
    from .identify import gait_series, identify_gait, report_text, write_fit
    from .rig import read_rig_data
    from .trial import load_trial

    _output_path(args.out)
    fix = _parse_fix(args.fix)
    pack = _core_pack(args.pack, "packmj identify gait")
    if not pack.markers_m:
        raise PackmjError(f"{args.pack}: no [pack.markers]: gait identification needs the measured pack motion")
    mm = _marker_map(args)
    rig = read_rig_data(args.with_rig) if args.with_rig else None
    from .replay import pair_grf

    grf_of = pair_grf(args.trials, args.grf)
    if len({Path(t).resolve() for t in args.trials}) != len(args.trials):
        raise PackmjError("a trial is given twice; each trial counts once")
    from .progress import Progress

    with Progress(len(args.trials) + 1, "identify gait", quiet=args.quiet) as prog:
        series = []
        for t in args.trials:
            series.append(gait_series(load_trial(t, mm, pack=pack, grf=grf_of.get(Path(t))), pack))
            prog(f"{Path(t).name} loaded")
        fit = identify_gait(series, pack, fix=fix, rig=rig, select=not args.no_select)
        prog("fitted")
    paths = write_fit(fit, args.out, inputs=list(args.trials) + [args.pack] + ([args.with_rig] if args.with_rig else [])
                      + ([args.markers] if args.markers else []))
    print(report_text(fit))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(Path(args.out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="packmj", description="Backpack-bearer interaction forces during walking "
                                "(Ren, Jones & Howard 2013) computed with MuJoCo from trunk motion.")
    p.add_argument("--version", action="version", version=f"packmj {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="pack response to a trunk pose table",
                       description="Reads a trunk pose table (CSV/Parquet: time_s, trunk_pos_{x,y,z}_m, "
                       "trunk_quat_{w,x,y,z}) and a pack TOML file; writes the pack response CSV (time_s, u_m, "
                       "u_dot_mps, u_ddot_mps2, Fp_*, Mp_*, Fpack_*, Mpack_*, Fp_y_{elastic,damping,inertial}_N) "
                       "at the table's sample times, from u = u_dot = 0 at the first sample.")
    s.add_argument("trunk_table", metavar="TRUNK_TABLE")
    s.add_argument("--pack", required=True, metavar="PACK.toml")
    s.add_argument("--out", required=True, metavar="OUT.csv")
    s.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    s.add_argument("--steady-state", action="store_true",
                   help="take the table as exactly one gait cycle (last sample = first + period) and output the "
                   "periodic solution over it")
    s.add_argument("--steady-method", choices=("shooting", "paper"), default="shooting",
                   help="Newton shooting (default) or the paper's repeat-until-periodic")
    s.add_argument("--dt-max", type=float, default=1e-3, metavar="S", help="largest integration step (s)")
    s.add_argument("--quiet", action="store_true", help="no progress bar for the steady-state search (it is drawn "
                   "only on a terminal)")
    s.set_defaults(func=cmd_simulate)

    g = sub.add_parser("gait", help="write a generated walking trunk pose table",
                       description="Writes a trunk pose table (CSV) of a generated walking gait with "
                       "literature-based defaults (README 'Walking generator').")
    g.add_argument("out", metavar="OUT.csv")
    g.add_argument("--cycles", type=int, default=10)
    g.add_argument("--speed", type=float, default=1.6, help="m/s")
    g.add_argument("--step-frequency", type=float, default=2.0, help="Hz")
    g.add_argument("--vertical-excursion", type=float, default=0.048, help="trunk CoM peak-to-peak, m")
    g.add_argument("--rate", type=float, default=100.0, help="samples per second")
    g.set_defaults(func=cmd_gait)

    r = sub.add_parser("replay", help="replay measured trials in the model and compare over gait cycles",
                       description="Reads mocap trials (C3D, or TRC with --grf for forces), a pack file (with "
                       "[pack.markers] to measure the pack) and an optional marker map; writes DIR/timeseries.csv "
                       "(per sample: trunk CoM, sim_* and meas_* channels), DIR/cycles.csv (gait-%% mean and SD) "
                       "and DIR/summary.json, and prints a summary. Without pack markers: simulate-only.")
    r.add_argument("trials", nargs="+", metavar="TRIAL")
    r.add_argument("--pack", required=True, metavar="PACK.toml")
    r.add_argument("--markers", metavar="MAP.toml", help="marker map (default: labels matched, lab axes detected)")
    r.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--grf", action="append", metavar="GRF.mot",
                   help="OpenSim GRF .mot for a trial (repeat: one per trial, in order)")
    r.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    r.add_argument("--sim", choices=("steady", "continuous"), default="steady",
                   help="simulated cycle curves: each cycle's steady state (the paper's method, default) or cut "
                   "from the whole-trial simulation")
    r.add_argument("--cutoff", type=float, metavar="HZ", help="low-pass cut-off (default 15 Hz or the map's)")
    r.add_argument("--cycle-side", choices=("left", "right"), help="gait cycle = heel strike to heel strike of this "
                   "side (default left, or the map's)")
    r.add_argument("--opensim", action="store_true", help="also write DIR/<trial>_pack_loads.mot + .xml: the pack's "
                   "load on the trunk as OpenSim ExternalLoads (ground frame, Y up)")
    r.add_argument("--opensim-body", default="torso", metavar="BODY", help="OpenSim body the load is applied to "
                   "(default torso)")
    r.add_argument("--quiet", action="store_true", help="no progress bar (it is drawn only on a terminal)")
    r.add_argument("--figures", action="store_true", help="also write DIR/fig_displacement.{png,svg} and "
                   "DIR/fig_forces.{png,svg} in the layout of the paper's Figs. 6-11")
    r.add_argument("--rrd", metavar="FILE.rrd", help="also write a rerun recording: trunk and pack boxes, markers "
                   "(measured and model), force arrows, time series and gait-cycle curves (open with packmj view)")
    r.set_defaults(func=cmd_replay)

    ip = sub.add_parser("inspect", help="say what replay would use for a trial (labels, trunk set, lab axes, events, "
                        "cycles) without simulating; write a marker map to edit",
                        description="Loads a trial as replay does and prints what it found: the labels matched and "
                        "the fallbacks taken, the trunk landmark set, the lab axes and how they were found, whether "
                        "it is walking, the gait events and their sources, the cycles, the analysed span and the "
                        "warnings; or, for a trial replay would refuse, what was found and why. Exit 0 either way "
                        "(2: unreadable file or bad option).")
    ip.add_argument("trial", metavar="TRIAL")
    ip.add_argument("--markers", metavar="MAP.toml", help="marker map (default: labels matched, lab axes detected)")
    ip.add_argument("--grf", metavar="GRF.mot", help="OpenSim GRF .mot of a TRC trial")
    ip.add_argument("--pack", metavar="PACK.toml", help="also check the pack file's [pack.markers] in the trial")
    ip.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    ip.add_argument("--cycle-side", choices=("left", "right"), help="gait cycle side (default left, or the map's)")
    ip.add_argument("--write-map", metavar="MAP.toml", help="also write a complete marker map of what was found")
    ip.set_defaults(func=cmd_inspect)

    rp = sub.add_parser("report", help="one self-contained HTML report of a replay, identify or discover folder",
                        description="Reads an output folder of packmj replay (summary.json, cycles.csv), discover "
                        "(discovery.json, discovery_curves.png) or identify (PARAMS.json) and writes one HTML file "
                        "(default DIR/report.html): the verdict, figures embedded, metrics, parameters with units, "
                        "warnings. Nothing is re-simulated.")
    rp.add_argument("folder", metavar="DIR")
    rp.add_argument("--out", metavar="FILE.html", help="report file (default DIR/report.html)")
    rp.set_defaults(func=cmd_report)

    v = sub.add_parser("view", help="open a rerun recording, or replay trials and open theirs",
                       description="packmj view FILE.rrd opens a recording written by replay --rrd; packmj view "
                       "TRIAL... --pack PACK.toml replays the trials (as replay) and opens their recording (kept "
                       "with --rrd). Opens rerun's viewer (rerun-sdk), or its web viewer on localhost with --web.")
    v.add_argument("inputs", nargs="+", metavar="FILE.rrd|TRIAL")
    v.add_argument("--pack", metavar="PACK.toml", help="pack file (required for trials)")
    v.add_argument("--markers", metavar="MAP.toml", help="marker map (default: labels matched, lab axes detected)")
    v.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    v.add_argument("--grf", action="append", metavar="GRF.mot", help="OpenSim GRF .mot for a TRC trial (repeat)")
    v.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    v.add_argument("--rrd", metavar="FILE.rrd", help="keep the recording of the trials in this file")
    v.add_argument("--web", action="store_true", help="serve rerun's web viewer on localhost instead of a window")
    v.add_argument("--viewer", metavar="PROGRAM", help="program to open the recording with (default: rerun-sdk's "
                   "viewer); it is given the .rrd path as its last argument")
    v.add_argument("--quiet", action="store_true", help="no progress bar (it is drawn only on a terminal)")
    v.set_defaults(func=cmd_view)

    dc = sub.add_parser("discover", help="find the effect missing from the model, add it, show the gap shrink",
                        description="Reads mocap trials with pack markers, a pack file and an optional marker map; "
                        "compares the model with the measured pack over gait cycles, fits every catalogue effect "
                        "(and a recalibration) with cross-validation by whole cycles, names the winner (or none, "
                        "recalibrate, unexplained), adds it and repeats. Writes DIR/discovery.json, "
                        "DIR/discovery.md (+ discovery_curves.png) and DIR/pack_discovered.toml.")
    dc.add_argument("trials", nargs="+", metavar="TRIAL")
    dc.add_argument("--pack", required=True, metavar="PACK.toml")
    dc.add_argument("--markers", metavar="MAP.toml", help="marker map (default: fallback labels, lab axes detected)")
    dc.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    dc.add_argument("--out", required=True, metavar="DIR")
    dc.add_argument("--grf", action="append", metavar="GRF.mot", help="OpenSim GRF .mot for a TRC trial (repeat)")
    dc.add_argument("--max-effects", type=int, default=3, help="most effects added, one per round (default 3)")
    dc.add_argument("--quiet", action="store_true", help="no progress bar (it is drawn only on a terminal)")
    dc.set_defaults(func=cmd_discover)

    y = sub.add_parser("synth", help="virtual lab: make a measured trial from trunk motion and a truth pack",
                       description="Reads a truth pack file and a trunk motion source (a real trial with --trunk, "
                       "else the walking generator); writes DIR/NAME.c3d (trunk landmarks C7, T8, IJ, PX and pack "
                       "markers, noise, gaps, gait events), DIR/markers.toml and DIR/pack.toml (to replay it), "
                       "DIR/truth.csv (the true response and pack pose) and DIR/synth.json.")
    y.add_argument("--pack", required=True, metavar="TRUTH.toml")
    y.add_argument("--out", required=True, metavar="DIR")
    y.add_argument("--trunk", metavar="TRIAL", help="real trial (C3D/TRC) whose trunk motion drives the pack")
    y.add_argument("--markers", metavar="MAP.toml", help="marker map of the --trunk trial")
    y.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    y.add_argument("--grf", metavar="GRF.mot", help="GRF .mot of the --trunk trial (events)")
    y.add_argument("--cycles", type=int, default=10, help="strides of generated walking (no --trunk)")
    y.add_argument("--speed", type=float, default=1.6, help="generated walking speed, m/s")
    y.add_argument("--rate", type=float, default=100.0, help="marker rate, Hz")
    y.add_argument("--noise-mm", type=float, default=0.5, help="marker noise SD per coordinate, mm")
    y.add_argument("--gaps", type=int, default=0, help="short gaps (2-8 frames) put into random markers")
    y.add_argument("--seed", type=int, default=0)
    y.add_argument("--lab-up", default="+Z", help="lab axis that is up in the C3D (default +Z)")
    y.add_argument("--lab-forward", default="+X", help="lab axis of the walking direction (default +X)")
    y.add_argument("--name", default="trial", help="C3D file name (without .c3d)")
    y.set_defaults(func=cmd_synth)

    rg = sub.add_parser("rig", help="the load-carriage test rig (simulate rig data)")
    rsub = rg.add_subparsers(dest="rig_command", required=True)
    rs = rsub.add_parser("simulate", help="simulate rig data from a pack",
                         description="Reads a pack file; writes a rig-data file (CSV, or Parquet by suffix): the "
                         "steady-state responses of the mannequin-and-pack rig driven by the ram at each run's "
                         "frequency and amplitude, sensors ram_disp_m, acc_mannequin_mps2, acc_pack_mps2, "
                         "load_cell_N (README 'Rig data').")
    rs.add_argument("pack", metavar="PACK.toml")
    rs.add_argument("--out", required=True, metavar="RIGDATA")
    rs.add_argument("--runs", metavar="F:A,...", help="runs as FREQ_HZ:AMPLITUDE_MM pairs (default: 6 frequencies "
                    "0.5-6 Hz x 2 amplitudes, 12 runs, peak acceleration <= 0.8 g)")
    rs.add_argument("--noise", type=float, default=0.0, help="sensor noise SD, fraction of each channel's RMS")
    rs.add_argument("--tissue", metavar="K,C,M", help="soft tissue between mannequin and pack: N/m, N s/m, kg "
                    "(default: a stiff mannequin)")
    rs.add_argument("--rate", type=float, default=500.0, help="sample rate, Hz")
    rs.add_argument("--periods", type=int, default=4, help="steady-state periods recorded per run")
    rs.add_argument("--seed", type=int, default=0)
    rs.set_defaults(func=cmd_rig_simulate)

    idp = sub.add_parser("identify", help="identify the suspension parameters from rig or gait data")
    isub = idp.add_subparsers(dest="identify_command", required=True)
    ir = isub.add_parser("rig", help="from rig data, by harmonic analysis (and time-domain least squares)",
                         description="Reads a rig-data file; writes PARAMS.toml (a pack file with the identified "
                         "a1..c3, usable by simulate/replay), PARAMS.json and PARAMS.txt (estimates, SD, "
                         "correlations, identifiability, recommended runs, residuals per run).")
    ir.add_argument("rigdata", metavar="RIGDATA")
    ir.add_argument("--out", required=True, metavar="PARAMS.toml")
    ir.add_argument("--pack", metavar="BASE.toml", help="pack whose mass, inertia, d and markers the output keeps "
                    "(default: the rig file's header)")
    ir.add_argument("--method", choices=("harmonic", "time"), default="harmonic",
                    help="which estimate goes into PARAMS.toml (the other is reported for comparison)")
    ir.add_argument("--fix", metavar="a3,b3,...", help="parameters held at the base pack's values")
    ir.set_defaults(func=cmd_identify_rig)
    ig = isub.add_parser("gait", help="from gait trials with pack markers (in vivo), optionally with rig data",
                         description="Reads trials (C3D/TRC) with pack markers, the pack file (its [pack.markers]; "
                         "its suspension is the starting point and holds what the data cannot determine) and an "
                         "optional marker map; writes PARAMS.toml, PARAMS.json, PARAMS.txt (residuals per cycle). "
                         "--with-rig RIGDATA fits rig and gait data jointly.")
    ig.add_argument("trials", nargs="+", metavar="TRIAL")
    ig.add_argument("--pack", required=True, metavar="PACK.toml")
    ig.add_argument("--markers", metavar="MAP.toml")
    ig.add_argument("--subject", metavar="NAME", help="the subject prefix (NAME:LABEL) of a file with several")
    ig.add_argument("--out", required=True, metavar="PARAMS.toml")
    ig.add_argument("--with-rig", metavar="RIGDATA", help="fit jointly with this rig data")
    ig.add_argument("--grf", action="append", metavar="GRF.mot", help="GRF .mot of a TRC trial (repeat, in order)")
    ig.add_argument("--fix", metavar="a3,b3,...", help="parameters held at the pack file's values")
    ig.add_argument("--no-select", action="store_true", help="fit every parameter not in --fix (no forward "
                    "selection of the determined ones)")
    ig.add_argument("--quiet", action="store_true", help="no progress bar (it is drawn only on a terminal)")
    ig.set_defaults(func=cmd_identify_gait)

    d = sub.add_parser("demo", help="simulate the default pack on the default walking gait",
                       description="Writes trunk_motion.csv, pack.toml, response.csv (from rest), "
                       "steady_state.csv (one periodic cycle) and summary.json into OUT and prints a summary.")
    d.add_argument("--out", default="packmj_demo_output", metavar="DIR")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except PackmjError as e:
        print(f"packmj: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"packmj: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
