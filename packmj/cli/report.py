"""``packmj report``: one self-contained HTML report of a replay, identify or discover folder."""

from __future__ import annotations

from pathlib import Path

from packmj.cli.common import output_path
from packmj.outputs.report import write_report


def cmd_report(args) -> int:
    folder = Path(args.folder)
    out = output_path(args.out) if args.out else None
    path = write_report(folder, out)
    print(f"packmj report: wrote {path}")
    return 0


def register(subparsers) -> None:
    """Add the ``report`` parser to ``subparsers`` (of ``packmj``'s parser)."""
    rp = subparsers.add_parser(
        "report", help="one self-contained HTML report of a replay, identify or discover folder",
        description="Reads an output folder of packmj replay (summary.json, cycles.csv), discover (discovery.json, "
        "discovery_curves.png) or identify (PARAMS.json) and writes one HTML file (default DIR/report.html): the "
        "verdict, figures embedded, metrics, parameters with units, warnings. Nothing is re-simulated.")
    rp.add_argument("folder", metavar="DIR")
    rp.add_argument("--out", metavar="FILE.html", help="report file (default DIR/report.html)")
    rp.set_defaults(func=cmd_report)
