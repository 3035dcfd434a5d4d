"""``packmj`` command line: thin wrappers over the library. Bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import PackmjError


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
    pack = load_pack(args.pack)
    trunk = read_trunk_table(args.trunk_table, periodic=args.steady_state)
    resp = simulate(pack, trunk, engine=args.engine, steady=args.steady_state, steady_method=args.steady_method,
                    dt_max_s=args.dt_max)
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


def cmd_replay(args) -> int:
    from .markermap import load_marker_map
    from .pack import load_pack
    from .replay import replay, summary_text, write_replay

    out = _output_dir(args.out)
    pack = load_pack(args.pack)
    mm = load_marker_map(args.markers)
    if args.cutoff is not None:
        from dataclasses import replace

        _finite("--cutoff", args.cutoff, 0.0, 1e4, "a cut-off frequency >= 0 Hz (0: no filter)")
        mm = replace(mm, cutoff_hz=args.cutoff)
    if args.cycle_side:
        from dataclasses import replace

        mm = replace(mm, cycle_side=args.cycle_side)
    res = replay(args.trials, pack, mm, grf=args.grf, engine=args.engine, sim_mode=args.sim)
    with _NewDir(out):
        paths = write_replay(res, out)
    print(summary_text(res))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def cmd_synth(args) -> int:
    from dataclasses import replace

    from .gait import WalkingGait
    from .markermap import load_marker_map
    from .pack import load_pack
    from .synth import CoreTruth, SynthOptions, gait_source, steady_start, synthesize, write_synth
    from .trial import load_trial

    out = _output_dir(args.out)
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
        trial = load_trial(args.trunk, load_marker_map(args.markers), grf=args.grf)
        trunk, events, what = trial.trunk, list(trial.events), f"trunk motion of {args.trunk}"
        start, x0 = steady_start(pack, trunk, events)
        if start is None:
            print("packmj synth: warning: no full left cycle in the source: the truth starts at the static sag "
                  "(start-up transient in the trial)", file=sys.stderr)
        else:
            what += f" from its first left heel strike at {start:.2f} s (truth in steady state)"
    else:
        if not 1 <= args.cycles <= 1000:
            raise PackmjError(f"--cycles {args.cycles}: expected 1-1000 cycles")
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
    r.add_argument("--markers", metavar="MAP.toml", help="marker map (default: fallback labels, lab axes detected)")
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
    r.set_defaults(func=cmd_replay)

    y = sub.add_parser("synth", help="virtual lab: make a measured trial from trunk motion and a truth pack",
                       description="Reads a truth pack file and a trunk motion source (a real trial with --trunk, "
                       "else the walking generator); writes DIR/NAME.c3d (trunk landmarks C7, T8, IJ, PX and pack "
                       "markers, noise, gaps, gait events), DIR/markers.toml and DIR/pack.toml (to replay it), "
                       "DIR/truth.csv (the true response and pack pose) and DIR/synth.json.")
    y.add_argument("--pack", required=True, metavar="TRUTH.toml")
    y.add_argument("--out", required=True, metavar="DIR")
    y.add_argument("--trunk", metavar="TRIAL", help="real trial (C3D/TRC) whose trunk motion drives the pack")
    y.add_argument("--markers", metavar="MAP.toml", help="marker map of the --trunk trial")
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
