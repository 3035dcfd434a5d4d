"""``packmj inspect``: what replay would use for a trial, found without simulating, and a marker map to edit.

:func:`inspect_trial` runs the loading steps of :func:`packmj.lab.trial.load_trial` (the same code, not a copy) and
reports what each step found — labels matched and the fallbacks taken, the trunk landmark set, the lab axes and
how they were found, the walking evidence, the gait events with their sources, the cycles a replay would use,
the analysed span and the warnings — or, when replay would refuse the trial, what was found up to the refusal
and its one-line reason. :func:`marker_map_toml` writes a complete marker map of the resolved labels and
settings: replaying with it gives what replaying without a map gives.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from packmj.errors import PackmjError
from packmj.lab.events import describe_events
from packmj.lab.labels import subjects
from packmj.lab.markermap import SET_ROLES, MarkerMap, ResolvedMap
from packmj.lab.trial import Trial, load_trial
from packmj.model.pack import Pack
from packmj.workflows.replay import trial_cycles


@dataclass
class Inspection:
    """What :func:`inspect_trial` found. trial: the prepared trial (None when refused); refusal: the reason."""

    path: Path
    mm: MarkerMap
    findings: dict = field(default_factory=dict)
    trial: Trial | None = None
    pack: Pack | None = None
    refusal: str | None = None
    cycles: list = field(default_factory=list)
    rejected: list = field(default_factory=list)

    @property
    def replayable(self) -> bool:
        return self.trial is not None and self.refusal is None


def inspect_trial(path: str | Path, mm: MarkerMap, *, grf: str | Path | None = None,
                  pack: Pack | None = None) -> Inspection:
    """Load a trial as replay does (with ``pack``: its [pack.markers] too) and say what was found. A file that
    cannot be read at all, or a subject it does not hold, raises PackmjError; a trial replay would refuse (no
    walking, no trunk landmarks, ...) is returned with ``refusal``."""
    path = Path(path)
    ins = Inspection(path=path, mm=mm, pack=pack)
    try:
        ins.trial = load_trial(path, mm, grf=grf, pack=pack, findings=ins.findings)
    except PackmjError as e:
        raw = ins.findings.get("raw")
        if raw is None or (mm.subject is not None and mm.subject not in subjects(raw.labels)):
            raise  # not a readable trial, or a wrong --subject: bad input
        ins.refusal = str(e)
        return ins
    ins.cycles, ins.rejected = trial_cycles(ins.trial, mm.cycle_side)
    if not ins.cycles:
        ins.refusal = (f"{path}: no full {mm.cycle_side} gait cycle (replay runs simulate-only over the whole "
                       "trial: no cycle curves, no figures)")
    return ins


def _labels(d: dict) -> str:
    return ", ".join(f"{role} {lab!r}" for role, lab in d.items()) or "none"


def inspection_text(ins: Inspection) -> str:
    """The report ``packmj inspect`` prints."""
    f = ins.findings
    raw = f["raw"]
    lines = [f"{ins.path}: {raw.path.suffix.lstrip('.').upper()}, {raw.rate_hz:g} Hz, {raw.n_frames} frames "
             f"({raw.time_s[0]:.3f}-{raw.time_s[-1]:.3f} s), units {raw.units}, {len(raw.labels)} markers, "
             f"{len(raw.plates)} force plate(s)/GRF set(s), {len(raw.events)} C3D event(s)"]
    rm: ResolvedMap | None = f.get("matched")
    if rm is not None:
        if rm.subject:
            lines.append(f"  subject:    {rm.subject}")
        lines.append(f"  trunk set:  {rm.trunk_set}: {_labels(rm.trunk)}")
        lines.append(f"  feet:       {_labels(rm.feet)}")
        lines.append(f"  pelvis:     {', '.join(repr(x) for x in rm.pelvis) or 'none'}")
        for n in rm.notes:
            lines.append(f"  matched:    {n}")
    if "span_s" in f:
        a, b = f["span_s"]
        lines.append(f"  span:       {a:.3f}-{b:.3f} s ({f['frames']} frames from frame {f['first_frame']}) where "
                     "every trunk landmark is present")
    if "lab_up" in f:
        lines.append(f"  lab axes:   up {f['lab_up']}, forward {f['lab_forward']} ({f['lab_how']})")
    w = f.get("walking")
    if w is not None:
        step = (f"step autocorrelation {w.step_autocorrelation:.2f} at {w.step_period_s:.2f} s"
                if w.step_period_s == w.step_period_s else "no step-period autocorrelation peak")
        lines.append(f"  walking:    {'yes' if w.walking else 'no'}: trunk travel {w.travel_m:.2f} m in "
                     f"{w.duration_s:.1f} s ({w.travel_m / w.duration_s:.2f} m/s), vertical RMS "
                     f"{1e3 * w.vertical_rms_m:.1f} mm, {step}")
    tr = ins.trial
    if tr is not None and ins.pack is not None:
        lines.append(f"  pack:       {len(tr.pack_labels)} of the pack file's {len(ins.pack.marker_labels)} markers: "
                     + ("compare mode (simulated against measured)" if tr.has_pack_markers else
                        "simulate-only (no pack markers in the trial)"))
    elif tr is not None:
        lines.append("  pack:       not checked (give --pack PACK.toml to check its [pack.markers] in the trial)")
    if tr is not None:
        lines.append(f"  events:     {tr.event_source}")
        lines += [f"              {x}" for x in describe_events(tr.events).splitlines()]
        lines.append(f"  cycles:     {len(ins.cycles)} full {ins.mm.cycle_side} cycle(s)"
                     + (": " + ", ".join(f"{c.start_s:.3f}-{c.end_s:.3f} s" for c in ins.cycles) if ins.cycles else ""))
        for rc in ins.rejected:
            lines.append(f"              rejected {rc.cycle.start_s:.3f}-{rc.cycle.end_s:.3f} s: {rc.reason}")
    for x in f.get("warnings", []):
        lines.append(f"  warning:    {x}")
    if ins.replayable:
        lines.append(f"replay: would use {len(ins.cycles)} cycle(s) of {tr.name}")
    elif tr is not None:
        lines.append(f"replay: {ins.refusal}")
    else:
        lines.append(f"replay: refuses this trial: {ins.refusal}")
    return "\n".join(lines)


def marker_map_toml(ins: Inspection) -> str:
    """A complete marker map (every section, every key the trial resolved) for the inspected trial; strings are
    quoted by json.dumps (a JSON string is a TOML basic string, as packmj.model.pack writes keys).

    Needs the trunk landmarks matched and the lab axes found (raises PackmjError otherwise)."""
    f, mm = ins.findings, ins.mm
    rm: ResolvedMap | None = f.get("matched")
    if rm is None or "lab_up" not in f:
        raise PackmjError(f"--write-map: no map written: the trunk landmarks and lab axes were not found "
                          f"({ins.refusal})")
    raw = f["raw"]
    out = [f"# packmj marker map for {ins.path.name}, written by packmj inspect. Every key is optional: delete a",
           "# key to have it detected again. Labels are the file's own spelling.", "", "[lab]",
           f"up = {json.dumps(f['lab_up'])}        # found: {f['lab_how']}",
           f"forward = {json.dumps(f['lab_forward'])}",
           f"units = {json.dumps(mm.units if mm.units != 'auto' else raw.units)}"]
    if rm.subject:
        out.append(f"subject = {json.dumps(rm.subject)}")
    out += ["", "[thorax]", f"set = {json.dumps(rm.trunk_set)}"]
    for role in SET_ROLES[rm.trunk_set]:
        out.append(f"{role} = {json.dumps(rm.trunk[role])}")
    out.append(f"com_offset_m = [{', '.join(repr(float(x)) for x in mm.com_offset_m)}]   # trunk CoM from IJ, "
               "trunk axes, m")
    out += ["", "[events]", f"source = {json.dumps(mm.event_source)}"]
    for role, lab in rm.feet.items():
        out.append(f"{role} = {json.dumps(lab)}")
    if rm.pelvis:
        out.append(f"pelvis = [{', '.join(json.dumps(x) for x in rm.pelvis)}]")
    out += [f"force_threshold_N = {mm.force_threshold_N!r}", f"cycle_side = {json.dumps(mm.cycle_side)}",
            "", "[processing]", f"cutoff_hz = {mm.cutoff_hz!r}",
            f"orientation_cutoff_hz = {mm.orientation_cutoff_hz!r}", f"max_gap_s = {mm.max_gap_s!r}", ""]
    return "\n".join(out)
