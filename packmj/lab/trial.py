"""A measured trial, ready for the engine: file -> markers in the paper frame -> filtered trunk motion + events.

``load_trial`` reads a C3D or TRC file (packmj.lab.mocap), resolves the marker map against its labels, keeps the
span where every marker it needs is present (short gaps filled, long ones refused), maps the lab axes onto
the paper frame (x forward, y up, z right), low-pass filters the markers, builds the thorax frame and the
trunk CoM motion, and finds the gait events (C3D EVENT group, else force plates / GRF, else foot kinematics).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from packmj.errors import PackmjError
from packmj.lab import events as ev
from packmj.lab.c3d import read_c3d
from packmj.lab.grf import read_grf_mot
from packmj.lab.kinematics import (
    UP_DOMINANCE,
    body_motion,
    detect_lab_axes,
    detect_up,
    lab_to_paper,
    lowpass,
    lowpass_rotation,
    thorax_frame,
    travel_direction,
    walking_evidence,
)
from packmj.lab.labels import label_index
from packmj.lab.markermap import AUTO, C7_TO_IJ_M, EVENT_CUTOFF_HZ, THORAX_ROLES, MarkerMap, ResolvedMap, resolve
from packmj.lab.mocap import MarkerTrial, fill_gaps, gap_runs, usable_window
from packmj.lab.smoothing import Smoothing, choose_smoothing
from packmj.lab.trc import read_trc
from packmj.model.pack import Pack
from packmj.model.trunk import TrunkMotion


@dataclass(frozen=True)
class Trial:
    """A trial in the paper frame. markers: label -> (N,3) filtered positions, m, on time_s."""

    path: Path
    time_s: np.ndarray
    rate_hz: float
    trunk: TrunkMotion
    markers: dict
    resolved: ResolvedMap
    pack_labels: tuple[str, ...]          # pack markers present (empty: simulate-only)
    events: tuple[ev.GaitEvent, ...]
    event_source: str
    lab_up: str
    lab_forward: str
    lab_how: str
    first_frame: int
    warnings: tuple[str, ...] = field(default=())
    smoothing: Smoothing | None = None     # the low-pass the markers got (packmj.lab.smoothing)
    #: The trunk the measured pack is expressed in (Smoothing.pack_frame_filtered): with automatic smoothing the
    #: markers' low-pass only, as the pack markers got. None: the same as ``trunk``.
    measuring_trunk: TrunkMotion | None = None
    com_offset_m: tuple[float, float, float] | None = None   # the trunk CoM offset used ([thorax] com_offset_m)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def has_pack_markers(self) -> bool:
        return bool(self.pack_labels)

    def pack_markers_m(self) -> np.ndarray:
        """(N, K, 3) filtered pack marker positions, in pack_labels order."""
        return np.stack([self.markers[k] for k in self.pack_labels], axis=1)


def _pack_labels(raw: MarkerTrial, pack: Pack | None, subject: str | None, warnings: list[str]) -> dict:
    """The pack file's markers found in the trial: {pack label: file label}, matched as the trunk's labels are
    (packmj.lab.labels: exact spelling, else case, subject prefix and separators ignored)."""
    if pack is None or not pack.markers_m:
        return {}
    # every subject's labels: Nexus often labels the pack as a subject of its own (Pack:PK1)
    idx = label_index([x for x in raw.labels if raw.has(x)], subject, where=str(raw.path), every_subject=True)
    found = {k: idx.find(k) for k in pack.marker_labels}
    present = {k: v for k, v in found.items() if v is not None}
    missing = [k for k, v in found.items() if v is None]
    if not present:
        warnings.append(f"no pack markers ({', '.join(pack.marker_labels[:3])}, ...) in the trial: simulate-only")
        return {}
    if len(present) < 3:
        raise PackmjError(f"{raw.path}: only {len(present)} of the pack's {len(pack.marker_labels)} markers are in the "
                          f"trial ({', '.join(present)}); the pack pose needs at least 3")
    if missing:
        warnings.append(f"pack markers not in the trial: {', '.join(missing)}; fitting the pose to {len(present)}")
    renamed = [f"{k} = {v!r}" for k, v in present.items() if k != v]
    if renamed:
        warnings.append(f"pack markers matched by name: {', '.join(renamed)}")
    return present


def _event_markers(raw: MarkerTrial, rm: ResolvedMap, mm: MarkerMap, t0: float, t1: float, warnings):
    """Feet and pelvis markers (lab frame, filtered, short gaps filled) over the longest span inside [t0, t1]
    where all are present.

    Returns (time_s, {'lh','rh','lt','rt': (M,3)}, pelvis (M,3)) or None without both heels and a pelvis.
    """
    labels = tuple(rm.feet.get(k) for k in ("left_heel", "right_heel", "left_toe", "right_toe"))
    if not (labels[0] and labels[1] and rm.pelvis):
        return None
    use = tuple(x for x in labels if x) + tuple(x for x in rm.pelvis if x not in labels)
    i = np.flatnonzero((raw.time_s >= t0 - 1e-9) & (raw.time_s <= t1 + 1e-9))
    if i.size < 2:
        return None
    rows = slice(int(i[0]), int(i[-1]) + 1)
    cutoff = mm.cutoff_hz if mm.cutoff_hz != AUTO else EVENT_CUTOFF_HZ
    tracks = {k: visible_track(raw, k, rows, cutoff, mm.max_gap_s)[0] for k in use}
    ok = np.all([np.isfinite(v).all(axis=1) for v in tracks.values()], axis=0)
    if not ok.any():
        return None
    # longest run of frames where every event marker is present
    d = np.diff(np.concatenate([[0], ok.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    a, b = starts[k], ends[k]
    if (b - a) / raw.rate_hz < 0.5:
        return None
    t = raw.time_s[rows]
    if (b - a) < len(t):
        warnings.append(f"kinematic events from {t[a]:.3f}-{t[b - 1]:.3f} s only "
                        "(foot/pelvis markers missing elsewhere)")
    pick = {k: v[a:b] for k, v in tracks.items()}
    return t[a:b], {role: pick[lab] for role, lab in zip(("lh", "rh", "lt", "rt"), labels) if lab}, \
        np.mean([pick[k] for k in rm.pelvis], axis=0)


def _found(findings: dict | None, **kw) -> None:
    if findings is not None:
        findings.update(kw)


def _lab_axes(path: Path, t, raw, rm, mm: MarkerMap, lm_lab: dict, rows: slice, feet, warnings: list):
    """(up, forward, how) of the lab: from the trunk above the feet (else the pelvis, else the sacrum), the travel
    and the feet's direction; a map's axis is checked against the markers where they can tell."""
    where = str(path)
    R_lab = thorax_frame(rm.trunk_set, lm_lab, where=where)  # unfiltered, lab axes
    top = lm_lab["IJ"] if "IJ" in lm_lab else lm_lab["C7"]
    front = back = None
    bottom_what = "feet"
    if feet is not None:
        ft, fm, _ = feet
        i0 = np.searchsorted(t, ft[0] - 1e-9)
        n = min(len(ft), len(t) - i0)
        bottom = np.full_like(top, np.nan)
        bottom[i0:i0 + n] = 0.5 * (fm["lh"][:n] + fm["rh"][:n])
        if "lt" in fm and "rt" in fm:
            front = np.full_like(top, np.nan)
            back = np.full_like(top, np.nan)
            front[i0:i0 + n] = 0.5 * (fm["lt"][:n] + fm["rt"][:n])
            back[i0:i0 + n] = bottom[i0:i0 + n]
    elif rm.pelvis:
        bottom = np.mean([raw.marker(x)[rows] for x in rm.pelvis], axis=0)
        bottom_what = "pelvis"
    else:
        bottom = lm_lab.get("sacrum")
        bottom_what = "sacrum"
    if bottom is not None and not np.isfinite(bottom).all(axis=1).any():
        bottom = None
    up, fwd, how = detect_lab_axes(time_s=t, top_m=top, bottom_m=bottom, travel_m=top, front_m=front, back_m=back,
                                   up=mm.up, forward=mm.forward, where=where, bottom_what=bottom_what,
                                   thorax_R=R_lab)
    travel, speed = travel_direction(t, top, up) if mm.forward != "auto" else (None, 0.0)
    if travel is not None and travel != fwd:
        warnings.append(f"the marker map says [lab] forward = {fwd!r} but the trunk travels {travel} "
                        f"({speed:.2f} m/s overground); check [lab] forward")
    if mm.up != "auto":  # a map's axis is checked against the markers where they can tell
        seen, dominance = detect_up(top, bottom) if bottom is not None else (mm.up, 0.0)
        if dominance >= UP_DOMINANCE and seen != mm.up:
            raise PackmjError(f"{path}: the marker map says [lab] up = {mm.up!r} but the trunk sits above the "
                              f"{bottom_what} along {seen}; fix [lab] up")
    return up, fwd, how


def _smoothing(path: Path, raw_paper: dict, rm, rate_hz: float, rule: tuple, warnings) -> Smoothing:
    """The trial's low-pass: rule's numbers, or chosen from the raw trunk landmarks (paper frame, by label)."""
    roles = {role: raw_paper[lab] for role, lab in rm.trunk.items()}
    thorax = thorax_frame(rm.trunk_set, roles, where=str(path)) if rule[1] == AUTO else None
    return choose_smoothing(roles, thorax, rate_hz, *rule, where=str(path), warnings=warnings)


def _min_stretch(rate_hz: float) -> int:
    """Shortest visible stretch of a marker that is filtered (shorter ones are dropped), frames."""
    return max(int(0.3 * rate_hz), 16)


def _trunk_motion(path: Path, t, rate_hz: float, raw_paper: dict, rm, com_offset_m, sm: Smoothing):
    """(the trunk markers low-passed in the paper frame, by label; the trunk's motion: CoM and thorax axes, with
    the orientation's second low-pass, for the simulation; the trunk the measured pack is expressed in: the same
    unless Smoothing.pack_frame_filtered says the frame without the second low-pass)."""
    where = str(path)
    markers = {k: lowpass(raw_paper[k], rate_hz, sm.position_cutoff_hz, where=where) for k in rm.trunk_labels}
    lm = {role: markers[lab] for role, lab in rm.trunk.items()}
    R_markers = thorax_frame(rm.trunk_set, lm, where=where)
    R_trunk = R_markers
    if sm.orientation_filtered:
        R_trunk = lowpass_rotation(R_markers, rate_hz, sm.orientation_cutoff_hz, where=where)
    if "IJ" not in lm:  # davis: IJ estimated from C7 (packmj.lab.markermap)
        lm["IJ"] = lm["C7"] + R_trunk @ np.asarray(C7_TO_IJ_M)
    tilt = np.degrees(np.arccos(np.clip(np.mean(R_trunk[:, 1, 1]), -1, 1)))
    if tilt > 45.0:
        raise PackmjError(f"{path}: the trunk leans {tilt:.0f} deg from vertical on average: check [lab] up / "
                          "forward and the thorax labels in the marker map")
    # The CoM is IJ + R offset; on a rigid thorax it is equally the thorax landmarks' centroid + R (offset -
    # centroid in trunk axes), which averages the landmarks' noise instead of taking IJ's alone.
    cen = np.mean([lm[k] for k in THORAX_ROLES[rm.trunk_set]], axis=0)  # measured, on the thorax (not the sacrum)

    def motion(R_t):
        cen_local = np.mean(np.einsum("nji,nj->ni", R_t, cen - lm["IJ"]), axis=0)
        return body_motion(t, cen, R_t, np.asarray(com_offset_m) - cen_local, source=f"{path} trunk")

    trunk = motion(R_trunk)
    return markers, trunk, (motion(R_markers) if sm.orientation_filtered and not sm.pack_frame_filtered else trunk)


def load_trial(path: str | Path, mm: MarkerMap, *, pack: Pack | None = None, grf: str | Path | None = None,
               findings: dict | None = None) -> Trial:
    """Read and prepare one trial (see module docstring). pack: supplies [pack.markers] (None: trunk only).

    findings: a dict filled as the steps succeed (the raw trial, the matched labels, span, lab axes, walking
    evidence), so that ``packmj inspect`` can say what was found before a refusal.

    Parameters
    ----------
    path : str or Path
        A .c3d or .trc trial (suffix case ignored).
    mm : MarkerMap
        Labels, lab axes, event source and filtering (``load_marker_map(None)``: every default).
    pack : Pack or None, optional
        Its [pack.markers] are looked up in the trial (default None: trunk only, simulate-only).
    grf : str, Path or None, optional
        An OpenSim GRF .mot whose force sets are added as force plates; TRC trials only (default None).
    findings : dict or None, optional
        Filled with the keys raw, warnings, matched, span_s, frames, first_frame, lab_up, lab_forward, lab_how
        and walking as the steps succeed (default None).

    Returns
    -------
    Trial
        In the paper frame (x forward, y up, z right), m: ``time_s`` (N,) uniform over the usable span on the
        file's time axis, ``trunk`` (TrunkMotion of the trunk CoM and thorax frame), ``markers`` label -> (N, 3)
        filtered positions (trunk landmarks and pack markers), ``pack_labels``, ``events`` with their
        ``event_source``, the lab axes found, ``warnings``.

    Raises
    ------
    PackmjError
        The errors of read_trial; a marker named in the map that is not in the trial, or no complete trunk
        landmark set; only 1 or 2 of the pack's markers in the trial, or fewer than 3 (or only collinear ones)
        seen in some frame; ``grf`` given for a C3D; the trunk markers never present together long enough, or a
        gap in them longer than [processing] max_gap_s; a [lab] up the markers contradict; a trial that shows no
        walking; a trunk leaning more than 45 deg from vertical on average; an [events] source without its data
        ("c3d": no EVENT group; "forces": no plates or GRF, or no contact; "kinematic": no heel or pelvis markers).
    """
    path = Path(path)
    raw = read_trial(path, units=None if mm.units == "auto" else mm.units, grf=grf)
    warnings = list(raw.warnings)
    _found(findings, raw=raw, warnings=warnings)
    rm = resolve(mm, [x for x in raw.labels if raw.has(x)], str(path), explain=raw.marker)
    _found(findings, matched=rm)
    pack_files = _pack_labels(raw, pack, rm.subject, warnings)
    both = {lab: role for role, lab in rm.trunk.items() if lab in pack_files.values()}
    if both:
        lab, role = next(iter(both.items()))
        raise PackmjError(f"{path}: marker {lab!r} is both a pack marker ([pack.markers]) and the trunk's {role} "
                          "landmark; a marker is on the pack or on the trunk: fix the marker map or the pack file")
    if grf is not None and path.suffix.lower() == ".c3d":
        raise PackmjError(f"{path}: --grf is for TRC trials; a C3D carries its own force plates")
    win = usable_window(raw, rm.trunk_labels, max_fill_s=mm.max_gap_s)
    warnings += [w for w in win.warnings if w not in warnings]
    t = win.time_s
    # Exact uniform time axis (the file's rate), as the engines step on it.
    t = t[0] + np.arange(len(t)) / win.rate_hz
    _found(findings, span_s=(float(t[0]), float(t[-1])), frames=len(t), first_frame=win.first_frame)
    lm_lab = {role: win.marker(lab) for role, lab in rm.trunk.items()}
    rows = slice(win.first_frame - raw.first_frame, win.first_frame - raw.first_frame + len(t))

    # Lab axes -> paper frame.
    feet = _event_markers(raw, rm, mm, t[0], t[-1], warnings)
    up, fwd, how = _lab_axes(path, t, raw, rm, mm, lm_lab, rows, feet, warnings)
    _found(findings, lab_up=up, lab_forward=fwd, lab_how=how)
    R = lab_to_paper(up, fwd)
    walk = walking_evidence(t, np.mean(list(lm_lab.values()), axis=0) @ R.T)
    _found(findings, walking=walk)
    if not walk.walking:
        raise PackmjError(f"{path}: {walk.refusal()}; lab axes found: {how}")

    raw_paper = {k: win.marker(k) @ R.T for k in rm.trunk_labels}
    sm = _smoothing(path, raw_paper, rm, win.rate_hz, (mm.cutoff_hz, mm.orientation_cutoff_hz), warnings)
    markers, trunk, measuring_trunk = _trunk_motion(path, t, win.rate_hz, raw_paper, rm, mm.com_offset_m, sm)
    pack_labels: tuple[str, ...] = ()
    if pack_files:
        pk = _pack_tracks(raw, pack, pack_files, rows, sm.position_cutoff_hz, mm.max_gap_s, R, warnings)
        pack_labels = tuple(pk)
        markers.update(pk)

    # Gait events.
    events, source = _find_events(raw, mm, rm, R, feet, warnings)
    return Trial(path=path, time_s=t, rate_hz=win.rate_hz, trunk=trunk, markers=markers, resolved=rm,
                 pack_labels=pack_labels, events=tuple(events), event_source=source, lab_up=up, lab_forward=fwd,
                 lab_how=how, first_frame=win.first_frame, warnings=tuple(warnings), smoothing=sm,
                 measuring_trunk=measuring_trunk, com_offset_m=tuple(mm.com_offset_m))


#: Fraction of a plate record, lowest vertical force first, whose median is the plate's unloaded offset.
UNLOADED_FRACTION = 0.3
#: Margin around a plate within which the heel marker counts as on it at heel strike, m: the marker sits on
#: the back of the calcaneus, a few cm behind the heel's contact point.
PLATE_MARGIN_M = 0.05


def unloaded_offset_N(f_vertical_N: np.ndarray) -> float:
    """A plate's reading when nobody stands on it: the median of every sample within 5 N of the median of the
    lowest 30 % (an overground plate is unloaded most of the trial; the second step removes the bias of taking
    the lowest samples of the noise); 0 if that lowest part is not flat (a plate loaded throughout)."""
    f = f_vertical_N[np.isfinite(f_vertical_N)]
    low = np.sort(f)[: max(1, int(UNLOADED_FRACTION * len(f)))]
    if np.ptp(low) >= 10.0:
        return 0.0
    level = np.median(low)
    return float(np.median(f[np.abs(f - level) < 5.0]))


def _on_plate(events, plate, R, kw, warnings):
    """Drop heel strikes whose heel is off the plate at contact (the foot landed partly off it: the plate's
    contact starts late); toe-offs are kept."""
    c = plate.corners_m @ R.T
    lo, hi = c.min(axis=0) - PLATE_MARGIN_M, c.max(axis=0) + PLATE_MARGIN_M
    out = []
    for e in events:
        if e.kind == "heel_strike":
            heel = kw["heel_left_m"] if e.side == "left" else kw["heel_right_m"]
            h = np.array([np.interp(e.time_s, kw["marker_time_s"], heel[:, j]) for j in (0, 2)])
            if np.isfinite(h).all() and not (lo[0] <= h[0] <= hi[0] and lo[2] <= h[1] <= hi[2]):
                warnings.append(f"{plate.name}: {e.side} heel strike at {e.time_s:.3f} s dropped: the heel is off "
                                "the plate (the foot landed partly off it)")
                continue
        out.append(e)
    return out


def visible_track(raw: MarkerTrial, label: str, rows: slice, cutoff_hz: float, max_gap_s: float,
                  R: np.ndarray | None = None):
    """One marker over ``rows`` (rotated by R if given), short gaps (<= max_gap_s) filled, each visible stretch
    low-passed at cutoff_hz on its own, NaN where unseen; stretches too short to filter are dropped.
    Returns (track (M,3), frames filled)."""
    max_frames = int(round(max_gap_s * raw.rate_hz))
    min_len = _min_stretch(raw.rate_hz)
    x0 = raw.marker(label)[rows]
    x0 = x0 if R is None else x0 @ R.T
    seen = np.isfinite(x0).all(axis=1)
    x = fill_gaps(raw.time_s[rows], x0, seen, max_frames)
    ok = np.isfinite(x).all(axis=1)
    return lowpass_stretches(x, raw.rate_hz, cutoff_hz, min_len, where=str(raw.path)), int(ok.sum() - seen.sum())


def lowpass_stretches(x: np.ndarray, rate_hz: float, cutoff_hz: float, min_len: int, *, where: str = "") -> np.ndarray:
    """Each stretch of finite rows of x (M, 3) low-passed on its own; stretches shorter than min_len, and the
    rows between stretches, NaN."""
    ok = np.isfinite(x).all(axis=1)
    y = np.full_like(x, np.nan)
    gs, ge = gap_runs(~ok)  # runs of visible frames
    for a, b in zip(gs, ge + 1):
        if b - a >= min_len:
            y[a:b] = lowpass(x[a:b], rate_hz, cutoff_hz, where=where) if cutoff_hz > 0 else x[a:b]
    return y


def with_markers(trial: Trial, markers_m: dict) -> Trial:
    """The trial processed again from other marker tracks on its time axis (paper frame, m, NaN where unseen):
    the same landmark set, CoM offset and smoothing rule: its numeric cut-offs, or automatic ones chosen anew from
    these tracks (a bootstrap replicate, packmj.workflows.uncertainty: a new recording of the same walk would get
    its own). The trunk landmarks must be seen throughout, as in the trial."""
    sm, rm = trial.smoothing, trial.resolved
    raw = {k: markers_m[k] for k in rm.trunk_labels}
    if AUTO in sm.rule:
        sm = _smoothing(trial.path, raw, rm, trial.rate_hz, sm.rule, warnings=[])
    min_len = _min_stretch(trial.rate_hz)
    markers, trunk, measuring = _trunk_motion(trial.path, trial.time_s, trial.rate_hz, raw, rm, trial.com_offset_m,
                                              sm)
    for k in trial.pack_labels:
        markers[k] = lowpass_stretches(markers_m[k], trial.rate_hz, sm.position_cutoff_hz, min_len,
                                       where=str(trial.path))
    return replace(trial, trunk=trunk, measuring_trunk=measuring, markers=markers, smoothing=sm)


def _pack_tracks(raw: MarkerTrial, pack: Pack, labels: dict, rows: slice, cutoff_hz: float, max_gap_s: float,
                 R: np.ndarray, warnings):
    """Filtered pack marker positions (paper frame) over the trunk's span, NaN where a marker is not seen, keyed
    by the pack file's labels (``labels``: pack label -> file label).

    Short gaps are filled; a marker missing for longer is left out in those frames (the rigid fit uses the
    others: >= 3, not collinear, in every frame). Each visible stretch is filtered on its own; stretches too
    short to filter are dropped."""
    out = {}
    for lab, file_lab in labels.items():
        y, filled = visible_track(raw, file_lab, rows, cutoff_hz, max_gap_s, R)
        if filled:
            warnings.append(f"pack marker {lab}: {filled} frame(s) of short gaps filled by cubic spline")
        if np.isfinite(y).all(axis=1).any():
            out[lab] = y
            missing = int((~np.isfinite(y).all(axis=1)).sum())
            if missing:
                warnings.append(f"pack marker {lab}: not seen in {missing} frame(s); the pose there uses the others")
        else:
            warnings.append(f"pack marker {lab}: not seen in the analysed span; left out")
    if len(out) < 3:
        raise PackmjError(f"{raw.path}: only {len(out)} pack marker(s) are seen in the analysed span; the pack pose "
                          "needs at least 3")
    local = dict(pack.markers_m)
    vis = np.stack([np.isfinite(v).all(axis=1) for v in out.values()], axis=1)
    labs = list(out)
    few = vis.sum(axis=1) < 3
    if few.any():
        i = np.flatnonzero(few)
        raise PackmjError(f"{raw.path}: fewer than 3 pack markers are seen in frames {raw.first_frame + rows.start + i[0]}"
                          f"-{raw.first_frame + rows.start + i[-1]} ({len(i)} frames); the pack pose needs 3")
    for pattern in np.unique(vis, axis=0):
        X = np.array([local[labs[j]] for j in np.flatnonzero(pattern)])
        if np.linalg.svd(X - X.mean(axis=0), compute_uv=False)[1] < 1e-3:
            raise PackmjError(f"{raw.path}: in some frames only collinear pack markers "
                              f"({', '.join(labs[j] for j in np.flatnonzero(pattern))}) are seen; the pack "
                              "orientation is undetermined there")
    return out


def _find_events(raw: MarkerTrial, mm: MarkerMap, rm: ResolvedMap, R: np.ndarray, feet, warnings):
    """Events from the preferred source that yields at least one full cycle; the source's name."""
    want = mm.event_source
    tried = []
    if want in ("auto", "c3d"):
        if raw.events:
            return list(raw.events), "c3d"
        if want == "c3d":
            raise PackmjError(f"{raw.path}: [events] source = \"c3d\" but the file has no events in its EVENT group")
        tried.append("no C3D EVENT group")
    if want in ("auto", "forces"):
        if raw.plates:
            found = []
            for p in raw.plates:
                kw = {}
                if p.side is None and feet is not None:
                    ft, fm, _ = feet
                    kw = dict(heel_left_m=fm["lh"] @ R.T, heel_right_m=fm["rh"] @ R.T, marker_time_s=ft)
                elif p.side is None:
                    continue
                F = p.force_N @ R.T
                off = unloaded_offset_N(F[:, 1])
                if abs(off) > 1.0:
                    F[:, 1] -= off
                    warnings.append(f"{p.name}: unloaded vertical force {off:.1f} N (plate not zeroed) removed "
                                    "before thresholding")
                got = ev.events_from_forces(p.time_s, F, p.cop_m @ R.T, side=p.side,
                                            threshold_N=mm.force_threshold_N, name=p.name, **kw)
                if p.corners_m is not None and kw:
                    got = _on_plate(got, p, R, kw, warnings)
                found += got
            hs = [e for e in found if e.kind == "heel_strike" and e.side == mm.cycle_side]
            if want == "forces" and not found:
                raise PackmjError(f"{raw.path}: [events] source = \"forces\" but the force data give no foot contact "
                                  f"above {mm.force_threshold_N:g} N")
            plate_source = "grf" if all(p.side for p in raw.plates) else "forceplate"
            if len(hs) >= 2 or want == "forces":
                return sorted(found, key=lambda e: e.time_s), plate_source
            tried.append(f"force plates give {len(hs)} {mm.cycle_side} heel strike(s), a cycle needs 2")
            if found and feet is not None:
                return _plates_and_kinematics(found, plate_source, feet, R, warnings)
        else:
            if want == "forces":
                raise PackmjError(f"{raw.path}: [events] source = \"forces\" but the trial has no force plates or "
                                  "GRF (give the TRC's GRF .mot with --grf)")
            tried.append("no force plates or GRF")
    if feet is None:
        if want == "kinematic":
            raise PackmjError(f"{raw.path}: kinematic events need both heel markers and pelvis markers "
                              "([events] left_heel, right_heel, pelvis in the marker map)")
        warnings.append(f"no gait events ({'; '.join(tried)}; no heel/pelvis markers): no cycles")
        return [], "none"
    found = _kinematic_events(feet, R)
    if tried and want == "auto":
        warnings.append(f"gait events from foot kinematics (Zeni): {'; '.join(tried)}")
    return sorted(found, key=lambda e: e.time_s), "kinematic"


def _kinematic_events(feet, R: np.ndarray) -> list[ev.GaitEvent]:
    ft, fm, pelvis = feet
    return ev.events_kinematic(ft, fm["lh"] @ R.T, fm["rh"] @ R.T, fm["lt"] @ R.T if "lt" in fm else None,
                               fm["rt"] @ R.T if "rt" in fm else None, pelvis @ R.T)


#: A kinematic event this close to a plate event of the same foot and kind is the same event, s (Zeni's events
#: agree with plate contact within ~40 ms on the shared C3Ds; a step is ~0.5 s).
SAME_EVENT_S = 0.15


def _plates_and_kinematics(plate_events, plate_source: str, feet, R: np.ndarray, warnings):
    """Plate events where the plates saw the foot, kinematic (Zeni) events elsewhere.

    Every plate event is kept; a kinematic event within SAME_EVENT_S of a plate event of the same foot and
    kind is that event and is dropped. The others are shifted by the median plate-minus-kinematic time of the
    matched pairs of their kind (Zeni's systematic offset from contact, measured on this trial), so that a
    cycle between a plate event and a kinematic one is not biased by it; unshifted where none matched."""
    kin = _kinematic_events(feet, R)

    def plate_twins(k):  # plate events of k's foot and kind within SAME_EVENT_S of it
        return [p for p in plate_events
                if (p.side, p.kind) == (k.side, k.kind) and abs(p.time_s - k.time_s) < SAME_EVENT_S]

    pairs = {}
    keep = []
    for k in kin:
        match = plate_twins(k)
        if match:
            pairs.setdefault(k.kind, []).append(min(match, key=lambda p: abs(p.time_s - k.time_s)).time_s - k.time_s)
        else:
            keep.append(k)
    shift = {kind: float(np.median(d)) for kind, d in pairs.items()}
    # shifted; one that now lies at a plate event of its foot and kind is that event too
    keep = [k for k in (replace(k, time_s=k.time_s + shift.get(k.kind, 0.0)) for k in keep) if not plate_twins(k)]
    said = ", ".join(f"{kind} by {1e3 * v:+.0f} ms ({len(pairs[kind])} matched)" for kind, v in shift.items())
    warnings.append(f"gait events: {len(plate_events)} from the force plates, {len(keep)} from foot kinematics (Zeni) "
                    f"where the plates saw no contact" + (f", shifted to the plates' timing: {said}" if said else
                                                          ", unshifted (no kinematic event matched a plate event)")
                    + "; the plates alone give fewer heel strikes than a cycle needs")
    return ev.sort_events(list(plate_events) + keep), f"{plate_source}+kinematic"


def read_trial(path: str | Path, *, units: str | None = None, grf: str | Path | None = None) -> MarkerTrial:
    """Read a marker trial by suffix (.c3d or .trc, any case); ``grf``: an OpenSim GRF .mot added as plates.

    Parameters
    ----------
    path : str or Path
        A .c3d or .trc file.
    units : {'mm', 'cm', 'm'} or None, optional
        Overrides the file's length unit (warning if they disagree); None (default) uses the file's.
    grf : str, Path or None, optional
        An OpenSim ground-reaction .mot whose force sets are added as force plates (default None).

    Returns
    -------
    MarkerTrial
        As :func:`read_c3d` / :func:`read_trc`, with the .mot's ForcePlates appended to ``plates``.

    Raises
    ------
    PackmjError
        Another suffix; the errors of read_c3d / read_trc (a missing or malformed file, an unknown or missing
        unit, markers that are not a person in the stated units) and of read_grf_mot; GRF times that do not
        overlap the markers'.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        trial = read_c3d(path, units=units)
    elif suffix == ".trc":
        trial = read_trc(path, units=units)
    else:
        raise PackmjError(f"{path.name}: unknown marker file type {path.suffix!r}; expected .c3d or .trc")
    if grf is None:
        return trial
    grf = Path(grf)
    plates = read_grf_mot(grf)
    warnings = list(trial.warnings)
    g0, g1 = plates[0].time_s[0], plates[0].time_s[-1]
    t0, t1 = trial.time_s[0], trial.time_s[-1]
    if g1 < t0 or g0 > t1:
        raise PackmjError(f"{grf.name}: GRF times {g0:.3f}-{g1:.3f} s do not overlap the markers of {path.name} "
                          f"({t0:.3f}-{t1:.3f} s)")
    if g0 > t0 + 0.5 / trial.rate_hz or g1 < t1 - 0.5 / trial.rate_hz:
        warnings.append(f"{grf.name}: GRF covers {g0:.3f}-{g1:.3f} s, the markers {t0:.3f}-{t1:.3f} s")
    return replace(trial, plates=trial.plates + plates, warnings=tuple(warnings))
