"""The suspension parameters and the load-carriage test rig: ``packmj rig simulate`` (rig data from a pack),
``packmj identify rig`` and ``packmj identify gait`` (the parameters from rig data or gait trials)."""

from __future__ import annotations

from pathlib import Path

from packmj.cli.common import finite, marker_map, output_path, pack_file, quiet, trial_inputs
from packmj.engines.chain import Tissue
from packmj.errors import PackmjError
from packmj.lab.trial import load_trial
from packmj.model.pack import PARAM_NAMES, load_pack
from packmj.progress import Progress
from packmj.workflows.identify import (
    gait_series,
    identify_gait,
    identify_rig_harmonic,
    identify_rig_time_domain,
    report_text,
    write_fit,
)
from packmj.workflows.identify.report import lack_of_fit_summary
from packmj.workflows.replay import pair_grf
from packmj.workflows.rig import RigSetup, default_runs, read_rig_data, simulate_rig, write_rig_data


def _parse_fix(text: str | None) -> tuple[str, ...]:
    """--fix a3,b3,...: the parameter names held fixed (checked against the model's nine)."""
    if not text:
        return ()
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [n for n in names if n not in PARAM_NAMES]
    if bad:
        raise PackmjError(f"--fix {text!r}: unknown parameter {bad[0]!r}; expected names from "
                          f"{', '.join(PARAM_NAMES)}")
    return names


def _parse_runs(text: str) -> list[tuple[float, float]]:
    """--runs F:A,...: (frequency Hz, amplitude m) of each rig run, from FREQ_HZ:AMPLITUDE_MM pairs."""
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
    pack = load_pack(path)
    if pack.effects:
        raise PackmjError(f"{path}: [effects.{pack.effects[0].name}]: {command} covers the paper's model (the nine "
                          "suspension parameters) only; give a pack file without [effects] (packmj discover fits "
                          "effects)")
    return pack


def cmd_rig_simulate(args) -> int:
    out = output_path(args.out)  # a FIFO, device or folder is refused before the simulation
    pack = _core_pack(args.pack, "packmj rig simulate")
    finite("--noise", args.noise, 0.0, 0.5, "a sensor noise of 0-0.5 (fraction of each channel's RMS)")
    finite("--rate", args.rate, 20.0, 1e5, "a sample rate of 20-100000 Hz")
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
    output_path(args.out)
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
    output_path(args.out)
    fix = _parse_fix(args.fix)
    pack = _core_pack(args.pack, "packmj identify gait")
    if not pack.markers_m:
        raise PackmjError(f"{args.pack}: no [pack.markers]: gait identification needs the measured pack motion")
    mm = marker_map(args)
    rig = read_rig_data(args.with_rig) if args.with_rig else None

    grf_of = pair_grf(args.trials, args.grf)
    if len({Path(t).resolve() for t in args.trials}) != len(args.trials):
        raise PackmjError("a trial is given twice; each trial counts once")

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
    det = [n for n, p in fit.report()["parameters"].items() if p["determined"]]
    print(f"packmj identify gait: {len(series)} trial{'s' if len(series) > 1 else ''}, determined "
          f"{', '.join(det) or 'none'}; {lack_of_fit_summary(fit.diagnosis['lack_of_fit'])}")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def _register_rig(subparsers) -> None:
    rg = subparsers.add_parser("rig", help="the load-carriage test rig (simulate rig data)")
    rsub = rg.add_subparsers(dest="rig_command", required=True)
    rs = rsub.add_parser(
        "simulate", help="simulate rig data from a pack",
        description="Reads a pack file; writes a rig-data file (CSV, or Parquet by suffix): the steady-state "
        "responses of the mannequin-and-pack rig driven by the ram at each run's frequency and amplitude, sensors "
        "ram_disp_m, acc_mannequin_mps2, acc_pack_mps2, load_cell_N (docs/formats.md#rig-data).")
    rs.add_argument("pack", metavar="PACK.toml")
    rs.add_argument("--out", required=True, metavar="RIGDATA", help="rig-data file (.csv or .parquet)")
    rs.add_argument("--runs", metavar="F:A,...", help="runs as FREQ_HZ:AMPLITUDE_MM pairs (default: 6 frequencies "
                    "0.5-6 Hz x 2 amplitudes, 12 runs, peak acceleration <= 0.8 g)")
    rs.add_argument("--noise", type=float, default=0.0, help="sensor noise SD, fraction of each channel's RMS")
    rs.add_argument("--tissue", metavar="K,C,M", help="soft tissue between mannequin and pack: N/m, N s/m, kg "
                    "(default: a stiff mannequin)")
    rs.add_argument("--rate", type=float, default=500.0, help="sample rate, Hz")
    rs.add_argument("--periods", type=int, default=4, help="steady-state periods recorded per run")
    rs.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    rs.set_defaults(func=cmd_rig_simulate)


def _register_identify_rig(isub) -> None:
    ir = isub.add_parser(
        "rig", help="from rig data, by harmonic analysis (and time-domain least squares)",
        description="Reads a rig-data file (docs/formats.md#rig-data); writes PARAMS.toml (a pack file with the "
        "identified a1..c3, usable by simulate/replay), PARAMS.json and PARAMS.txt (estimates, SD, correlations, "
        "identifiability, recommended runs, residuals per run).")
    ir.add_argument("rigdata", metavar="RIGDATA")
    ir.add_argument("--out", required=True, metavar="PARAMS.toml", help="identified pack file (with .json, .txt)")
    ir.add_argument("--pack", metavar="BASE.toml", help="pack whose mass, inertia, d and markers the output keeps "
                    "(default: the rig file's header)")
    ir.add_argument("--method", choices=("harmonic", "time"), default="harmonic",
                    help="which estimate goes into PARAMS.toml (the other is reported for comparison)")
    ir.add_argument("--fix", metavar="a3,b3,...", help="parameters held at the base pack's values")
    ir.set_defaults(func=cmd_identify_rig)


def _register_identify_gait(isub) -> None:
    ig = isub.add_parser(
        "gait", parents=[pack_file(), trial_inputs(many=True), quiet()],
        help="from gait trials with pack markers (in vivo), optionally with rig data",
        description="Reads trials (C3D/TRC) with pack markers, the pack file (its [pack.markers]; its suspension is "
        "the starting point and holds what the data cannot determine) and an optional marker map; writes "
        "PARAMS.toml, PARAMS.json, PARAMS.txt (residuals per cycle). --with-rig RIGDATA fits rig and gait data "
        "jointly.")
    ig.add_argument("trials", nargs="+", metavar="TRIAL")
    ig.add_argument("--out", required=True, metavar="PARAMS.toml", help="identified pack file (with .json, .txt)")
    ig.add_argument("--with-rig", metavar="RIGDATA", help="fit jointly with this rig data")
    ig.add_argument("--fix", metavar="a3,b3,...", help="parameters held at the pack file's values")
    ig.add_argument("--no-select", action="store_true", help="fit every parameter not in --fix (no forward "
                    "selection of the determined ones)")
    ig.set_defaults(func=cmd_identify_gait)


def register(subparsers) -> None:
    """Add the ``rig`` (``rig simulate``) and ``identify`` (``identify rig``, ``identify gait``) parsers to
    ``subparsers`` (of ``packmj``'s parser)."""
    _register_rig(subparsers)
    idp = subparsers.add_parser("identify", help="identify the suspension parameters from rig or gait data")
    isub = idp.add_subparsers(dest="identify_command", required=True)
    _register_identify_rig(isub)
    _register_identify_gait(isub)
