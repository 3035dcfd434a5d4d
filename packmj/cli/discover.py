"""``packmj discover``: find the effect missing from the model, add it, show the gap shrink."""

from __future__ import annotations

from packmj.cli.common import marker_map, out_dir, output_dir, pack_file, quiet, trial_inputs, writing_into
from packmj.errors import PackmjError
from packmj.model.pack import load_pack
from packmj.progress import Progress
from packmj.workflows.discovery import discover_files, write_discovery
from packmj.workflows.discrepancy import display_unit


def cmd_discover(args) -> int:
    out = output_dir(args.out)
    pack = load_pack(args.pack)
    mm = marker_map(args)
    if not 1 <= args.max_effects <= 6:
        raise PackmjError(f"--max-effects {args.max_effects}: expected 1-6")

    with Progress(None, "discover", quiet=args.quiet) as prog:
        d, _ = discover_files(args.trials, pack, mm, grf=args.grf, max_effects=args.max_effects, progress=prog)
    inputs = [*args.trials, args.pack] + ([args.markers] if args.markers else [])
    with writing_into(out):
        paths = write_discovery(d, out, inputs=inputs)
    js = d.to_json()
    print(f"packmj discover: {d.n_cycles} cycles from {len(d.trials)} trial(s): {d.effect}"
          + (f" (effects in order: {', '.join(d.effects)})" if d.effects else ""))
    print(f"  {d.evidence}")
    if js["remainder"]:
        print("  remainder (flagged, not explained): " + "; ".join(
            _remainder_line(ch, c) for ch, c in js["remainder"]["channels"].items()))
    first = (js["steps"][0]["gaps"] if js["steps"] else {})
    sig = [k for k in js["gap_before"] if first.get(k, {}).get("significant")] or list(js["gap_before"])
    ch = max(sig, key=lambda k: js["gap_before"][k] or 0.0)  # the largest of the gaps beyond the variability
    print("  held-out nRMSE before -> after: " + ", ".join(
        f"{k} {js['gap_before'][k]:.3f} -> {js['gap_after'][k]:.3f}" for k in js["gap_before"]
        if js["gap_before"][k] is not None and js["gap_after"][k] is not None) + f" (largest significant gap: {ch})")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def _remainder_line(ch: str, c: dict) -> str:
    """One channel of discovery.json's ``remainder`` in a few words (display unit)."""
    sc, unit = display_unit(ch)
    where = ", ".join(f"{r['start_pct']:.0f}-{r['end_pct']:.0f} %" for r in c["regions"]) or "the cycle"
    return (f"{ch} up to {abs(c['peak_residual']) * sc:.3g} {unit} at {where} of the cycle (p = {c['p_value']:.2g}; "
            f"RMS {c['ratio_to_cycle_sd']:.2f} of the cycle-to-cycle SD)")


def register(subparsers) -> None:
    """Add the ``discover`` parser to ``subparsers`` (of ``packmj``'s parser)."""
    dc = subparsers.add_parser(
        "discover", parents=[pack_file(), trial_inputs(many=True), out_dir(), quiet()],
        help="find the effect missing from the model, add it, show the gap shrink",
        description="Reads mocap trials with pack markers, a pack file and an optional marker map; compares the "
        "model with the measured pack over gait cycles, fits every catalogue effect (and a recalibration) with "
        "cross-validation by whole cycles, names the winner (or none, recalibrate, unexplained), adds it and "
        "repeats. Writes DIR/discovery.json, DIR/discovery.md (+ discovery_curves.png) and "
        "DIR/pack_discovered.toml.")
    dc.add_argument("trials", nargs="+", metavar="TRIAL")
    dc.add_argument("--max-effects", type=int, default=3, help="most effects added, one per round (default 3)")
    dc.set_defaults(func=cmd_discover)
