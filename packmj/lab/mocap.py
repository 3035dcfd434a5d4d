"""Motion-capture trials: the MarkerTrial and ForcePlate every reader returns (C3D: ``packmj.lab.c3d``, TRC:
``packmj.lab.trc``, GRF .mot: ``packmj.lab.grf``; any of them: ``packmj.lab.trial.read_trial``), and the traps of real
lab files handled or refused.

Every reader returns a :class:`MarkerTrial` in the LAB frame of the file (axes as recorded, no rotation), metres,
time-first arrays, NaN for a missing marker sample. Anything that was repaired is said in ``trial.warnings`` (one line
each, for the replay summary); anything that cannot be repaired raises :class:`~packmj.errors.PackmjError` with a
one-line message naming the file, the field / label / value and what was expected. Input files are only read.

Rules (the lab traps)
---------------------
Missing samples
    A marker sample is missing (NaN) when the file says so (C3D residual < 0, which ezc3d also returns as NaN; a blank
    or ``NaN`` TRC cell) and when it is exactly (0, 0, 0): some exporters write zeros for gaps (counted in a warning).
Computed points (C3D)
    A C3D POINT section mixes measured markers with model outputs. A point is *computed* and kept out of ``labels``
    (listed in ``computed_labels``, named in a warning; ``marker()`` on it explains) when

    1. it is listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS or REACTIONS (Vicon / Plug-in Gait outputs); or
    2. its label is a joint-centre name (ends in ``JC``, e.g. Plug-in Gait LHJC LKJC LAJC RSJC; also ``...JointCentre``
       / ``...JointCenter``) or a Plug-in Gait bone/centre-of-mass virtual point (PELO, LFEA, ..., CentreOfMass); or
    3. the file carries real reconstruction residuals (some point has a residual > 0 in a frame where it is valid)
       and the point's residual is exactly 0 in every frame where it is valid (C3D: residual 0 = computed/interpolated).

    Rule 3 alone is not enough: the shared Vicon Nexus 1.8 exports (opensim-core walking2/5, test_walking) write
    residual 0 for *every* valid sample of every point (and empty camera masks), so residuals cannot tell their joint
    centres LAJC LHJC LKJC RAJC RHJC RKJC from the markers; rule 2 catches them. (Their knee/ankle landmarks RLFC RMFC
    LLFC LMFC RMMAL RLMAL LMMAL LLMAL are valid in exactly the same frames as the joint centres — they are probably
    reconstructed from the clusters — but they are named landmarks and are kept as markers.) Rule 2 also applies to
    TRC labels.
Duplicate labels
    Points sharing a label are merged into one marker (with a warning) when no two of them are valid in the same frame.
    If they overlap the label is *ambiguous*: it stays in ``labels`` with no data, and ``marker()``, ``valid()`` and
    :func:`usable_window` on it raise an error naming the label and the points (1-based POINT:LABELS entries / TRC
    marker columns). Other markers load as usual.
Frame counts
    C3D: ezc3d takes the frame count from POINT:FRAMES and reads only the frames present in the file (a file cut
    short gives fewer). The frames read are used; if the raw header frame range (or POINT:FRAMES) disagrees with
    them a warning gives the numbers. Past 65535 frames (the 16-bit header fields) and 255 events (one-byte
    parameter dimensions) the writer and reader follow docs/c3d-long-trials.md. TRC: the data rows are used; if NumFrames disagrees a warning gives both
    numbers. The TRC Time column must agree with DataRate (each row within 0.3 frame — or 0.6 ms, for times rounded
    to 3 decimals — of Time[0] + i/DataRate) and Frame# must count up by one, else the file is refused.
Units
    From POINT:UNITS / the TRC Units field: 'mm', 'cm' or 'm' (anything else is refused). An explicit ``units=``
    (the marker map's ``[lab] units``) overrides the file, with a warning if they disagree. The result is checked
    against human marker geometry: the median over frames of the spread (bounding-box diagonal) of the valid markers
    must be 0.05-10 m (people: ~0.1-3 m); otherwise the file is refused with what the values look like.
Time axes
    C3D: ``time_s = (frame_number - 1) / rate``, the axis of C3D EVENT times; analog (plate) samples at
    ``(first_frame - 1) / rate + j / analog_rate`` with ``analog_rate = rate * samples_per_frame``. TRC:
    ``Time[0] + i / DataRate`` (the Time column with its rounding — often to 1 ms — removed; checked as above).
Force plates
    C3D plates come from ezc3d (``extract_forceplat_data=True``): force and centre of pressure in lab axes. The
    shared files' raw analog Fz is negative in stance while ezc3d's lab force points up (+Z, the side of the plate
    the markers are on): ezc3d already gives the force of the ground on the subject. This is checked per plate (the
    force component along the plate normal, towards the markers, must be positive at its largest magnitude; else the
    force is negated, with a warning). COP converted to m, NaN where the vertical force is below 20 N (unloaded;
    ezc3d's COP is noise there). GRF .mot: OpenSim ``*ground_force_v[xyz]`` / ``*ground_force_p[xyz]`` column sets
    (force on the body, N; point, m; vertical = the component of largest magnitude); side from the prefix
    ('r_'/'l_', 'right_'/'left_'; unprefixed = right when the only other set is 'l_', as in OpenSim's gait2354
    subject01 file; '1_'/'2_' and anything else: None).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from packmj.errors import PackmjError
from packmj.lab.events import GaitEvent

#: Largest marker coordinate accepted, in the file's units (1e7 mm = 10 km; a float32 3.4e38 or inf is corruption).
MAX_COORDINATE = 1e7
#: Length units a file may state, and their size in metres.
LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: Median per-frame spread of the markers (bounding-box diagonal) accepted as a person, m.
PLAUSIBLE_SPREAD_M = (0.05, 10.0)
#: Below this force magnitude a plate is unloaded and its centre of pressure undefined (NaN), N.
COP_MIN_FORCE_N = 20.0  # applied to the vertical component
#: usable_window refuses a common span shorter than this, s.
MIN_WINDOW_S = 0.5
_JOINT_CENTRE = re.compile(r"(JC|JointCent(re|er))$", re.IGNORECASE)
_PIG_VIRTUAL = re.compile(r"^((PEL|HED|TRX|[LR](FE|TI|FO|TO|HU|RA|HN|CL))[OAPL]|CentreOfMass(Floor)?)$")


@dataclass(frozen=True)
class ForcePlate:
    """Ground reaction of one force plate (or one foot's GRF from a .mot), LAB frame, SI.

    Attributes
    ----------
    time_s : (M,) ndarray
        Sample times on the trial's time axis, s.
    force_N : (M, 3) ndarray
        Force of the ground on the subject, lab axes, N (its lab-up component is positive in stance).
    cop_m : (M, 3) ndarray
        Centre of pressure, lab axes, m; NaN where unloaded (vertical force < COP_MIN_FORCE_N) or undefined.
    side : str or None
        'left' / 'right' when the file says (GRF .mot column names), None for plates.
    name : str
        'plate 1', 'plate 2', ... (C3D) or the .mot column set ('ground_force', 'l_ground_force', ...).
    corners_m : (4, 3) ndarray or None
        The plate's corners, lab axes, m (C3D FORCE_PLATFORM:CORNERS); None for a GRF .mot.
    """

    time_s: np.ndarray
    force_N: np.ndarray
    cop_m: np.ndarray
    side: str | None
    name: str
    corners_m: np.ndarray | None = None


@dataclass(frozen=True)
class MarkerTrial:
    """One motion-capture trial: marker trajectories in the lab frame, m, plus plates and gait events.

    Attributes
    ----------
    path : Path
        The file read.
    rate_hz : float
        Marker frame rate, Hz.
    time_s : (N,) ndarray
        Time of each frame, s, on the file's own time axis (C3D: (frame_number - 1) / rate, the axis of C3D EVENT
        times; TRC: its Time column, Time[0] + i / rate).
    first_frame : int
        File frame number of row 0 (C3D: header first frame; TRC: Frame# of row 0).
    labels : tuple of str, length K
        Marker labels (computed points excluded).
    xyz_m : (N, K, 3) ndarray
        Marker positions, lab frame, m; NaN = missing (gap, zero-filled, negative residual).
    units : str
        Length unit of the file ('mm', 'cm', 'm') after any ``units=`` override.
    events : tuple of GaitEvent
        From the C3D EVENT group (source 'c3d').
    plates : tuple of ForcePlate
        C3D force plates, then any GRF .mot sets added by :func:`read_trial`.
    computed_labels : tuple of str
        Computed / model points found and excluded (angles, forces, joint centres, ...).
    warnings : tuple of str
        One line each: what was repaired or trimmed.
    ambiguous : tuple of (label, point numbers)
        Labels shared by points that are valid in the same frames (1-based POINT:LABELS entries / TRC marker
        columns); their column in ``xyz_m`` is all NaN and :meth:`marker` on them raises.
    """

    path: Path
    rate_hz: float
    time_s: np.ndarray
    first_frame: int
    labels: tuple[str, ...]
    xyz_m: np.ndarray
    units: str
    events: tuple[GaitEvent, ...] = ()
    plates: tuple[ForcePlate, ...] = ()
    computed_labels: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    ambiguous: tuple[tuple[str, tuple[int, ...]], ...] = ()

    @property
    def n_frames(self) -> int:
        return int(self.xyz_m.shape[0])

    def _index(self, label: str) -> int:
        name = Path(self.path).name
        amb = dict(self.ambiguous)
        if label in amb:
            pts = amb[label]
            raise PackmjError(
                f"{name}: marker {label} is ambiguous: points {', '.join(map(str, pts[:-1]))} and {pts[-1]} "
                f"are all labelled {label} and valid in the same frames; relabel one of them in the file")
        if label in self.labels:
            return self.labels.index(label)
        if label in self.computed_labels:
            raise PackmjError(
                f"{name}: {label} is a computed point (joint centre / model output), not a measured marker; "
                f"computed points are excluded, use a marker on the skin")
        close = [lab for lab in self.labels if lab.lower() == label.lower()]
        close = close or difflib.get_close_matches(label, self.labels, n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        shown = ", ".join(self.labels[:8]) + (", ..." if len(self.labels) > 8 else "")
        raise PackmjError(f"{name}: no marker {label!r} in the file ({len(self.labels)} markers: {shown}){hint}")

    def marker(self, label: str) -> np.ndarray:
        """Positions of one marker, (N, 3), lab frame, m (a copy); NaN where missing.

        Raises PackmjError naming the file and label if it is absent, computed or ambiguous.
        """
        return self.xyz_m[:, self._index(label), :].copy()

    def valid(self, label: str) -> np.ndarray:
        """(N,) bool: frames where the marker is present. Raises like :meth:`marker`."""
        return np.all(np.isfinite(self.xyz_m[:, self._index(label), :]), axis=1)

    def has(self, label: str) -> bool:
        """True if :meth:`marker` would return the label (present, not computed, not ambiguous)."""
        return label in self.labels and label not in dict(self.ambiguous)


# ----------------------------------------------------------------------------------------------------------------
# shared helpers


def _unit_scale(unit: str, name: str, field: str) -> float:
    u = str(unit).strip()
    if u.lower() not in LENGTH_UNITS_M:
        raise PackmjError(f"{name}: {field} {u!r} is not a length unit packmj reads; expected 'mm', 'cm' or 'm'")
    return LENGTH_UNITS_M[u.lower()]


def _resolve_units(file_units: str | None, units: str | None, name: str, field: str, warnings: list) -> str:
    """The unit to use: ``units`` if given (warning if it disagrees with the file), else the file's."""
    if units is not None:
        _unit_scale(units, name, "units=")
        units = units.strip().lower()
        if file_units is not None and str(file_units).strip().lower() != units:
            warnings.append(f"{name}: {field} says {str(file_units).strip()!r} but units={units!r} was given; "
                            f"using {units!r}")
        return units
    if file_units is None or not str(file_units).strip():
        raise PackmjError(f"{name}: no {field} in the file; pass units= ('mm', 'cm' or 'm'; the marker map's "
                          f"[lab] units)")
    _unit_scale(file_units, name, field)
    return str(file_units).strip().lower()


def _check_spread(xyz_m: np.ndarray, unit: str, given: bool, name: str, field: str) -> None:
    """Refuse units that make the markers implausible as a person (median per-frame spread outside 0.05-10 m)."""
    ok = np.all(np.isfinite(xyz_m), axis=2)  # (N, K)
    frames = np.flatnonzero(ok.sum(axis=1) >= 2)
    if frames.size == 0:
        return
    sub = np.where(ok[frames, :, None], xyz_m[frames], np.nan)
    spread = np.linalg.norm(np.nanmax(sub, axis=1) - np.nanmin(sub, axis=1), axis=1)
    med = float(np.median(spread))
    lo, hi = PLAUSIBLE_SPREAD_M
    if lo <= med <= hi:
        return
    raw = med / LENGTH_UNITS_M[unit]
    guess = min(LENGTH_UNITS_M, key=lambda u: abs(np.log(max(raw * LENGTH_UNITS_M[u], 1e-12))))
    looks = (f"the values look like {guess}" if 0.1 <= raw * LENGTH_UNITS_M[guess] <= 3.0
             else "no length unit makes them look like a person")
    src = f"units={unit!r} (given)" if given else f"{field} {unit!r}"
    raise PackmjError(
        f"{name}: with {src} the markers spread a median {med:.4g} m in a frame (a person: ~0.1-3 m); {looks}; "
        f"pass units= (the marker map's [lab] units) to override")


def _is_computed_name(label: str) -> bool:
    base = label.split(":")[-1].strip()
    return bool(_JOINT_CENTRE.search(base) or _PIG_VIRTUAL.match(base))


def _missing_to_nan(xyz: np.ndarray, labels: list[str], name: str, warnings: list) -> np.ndarray:
    """Samples exactly (0, 0, 0) (zero-filled gaps), and samples with an infinite or absurd coordinate (beyond
    MAX_COORDINATE, in the file's units: corrupted data), as missing (NaN), each kind said in a warning."""
    with np.errstate(invalid="ignore"):
        absurd = np.any(np.isinf(xyz) | (np.abs(xyz) > MAX_COORDINATE), axis=2)
    if absurd.any():
        cols = np.flatnonzero(absurd.any(axis=0))
        warnings.append(f"{name}: {int(absurd.sum())} samples with an infinite or absurd coordinate (beyond "
                        f"{MAX_COORDINATE:g} in the file's units) treated as missing in {cols.size} marker(s): "
                        + ", ".join(labels[k] for k in cols[:6]) + (", ..." if cols.size > 6 else ""))
        xyz = xyz.copy()
        xyz[absurd] = np.nan
    zero = np.all(xyz == 0.0, axis=2)
    if zero.any():
        cols = np.flatnonzero(zero.any(axis=0))
        shown = ", ".join(labels[k] for k in cols[:6]) + (", ..." if cols.size > 6 else "")
        warnings.append(f"{name}: {int(zero.sum())} samples exactly (0, 0, 0) treated as missing "
                        f"(zero-filled gaps) in {cols.size} marker(s): {shown}")
        xyz = xyz.copy()
        xyz[zero] = np.nan
    return xyz


def _merge_duplicates(labels: list[str], xyz: np.ndarray, numbers: list[int], name: str, what: str,
                      warnings: list):
    """Merge points sharing a label when never valid together; else mark the label ambiguous.

    labels: (K,) with duplicates; xyz: (N, K, 3); numbers: the 1-based point number of each column in the file.
    Returns (labels without duplicates, xyz (N, K', 3), ambiguous).
    """
    order: dict[str, list[int]] = {}
    for k, lab in enumerate(labels):
        order.setdefault(lab, []).append(k)
    out_labels, cols, ambiguous = [], [], []
    for lab, ks in order.items():
        out_labels.append(lab)
        if len(ks) == 1:
            cols.append(xyz[:, ks[0], :])
            continue
        valid = np.all(np.isfinite(xyz[:, ks, :]), axis=2)  # (N, len(ks))
        nums = tuple(numbers[k] for k in ks)
        nums_txt = f"{', '.join(map(str, nums[:-1]))} and {nums[-1]}"
        if valid.sum(axis=1).max() <= 1:
            merged = np.full((xyz.shape[0], 3), np.nan)
            for j, k in enumerate(ks):
                merged[valid[:, j]] = xyz[valid[:, j], k, :]
            cols.append(merged)
            warnings.append(f"{name}: label {lab} appears {len(ks)} times ({what} {nums_txt}), never valid in the "
                            f"same frame; merged into one marker")
        else:
            both = int((valid.sum(axis=1) > 1).sum())
            cols.append(np.full((xyz.shape[0], 3), np.nan))
            ambiguous.append((lab, nums))
            warnings.append(f"{name}: label {lab} appears {len(ks)} times ({what} {nums_txt}), valid together in "
                            f"{both} frames; {lab} is ambiguous and cannot be used")
    return out_labels, np.stack(cols, axis=1) if cols else np.zeros((xyz.shape[0], 0, 3)), tuple(ambiguous)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _ranges(starts, ends, first_frame, limit=4) -> str:
    parts = [f"{first_frame + s}-{first_frame + e}" if e > s else f"{first_frame + s}"
             for s, e in zip(starts[:limit], ends[:limit])]
    return ", ".join(parts) + (", ..." if len(starts) > limit else "")


# Text tables (TRC, .mot): cells to floats.
def _numeric_frame(df: pd.DataFrame, lines: list[int], colnames: list[str], name: str, *, allow_missing: bool):
    """Convert a table of strings to float, refusing text and inf; blank (and 'nan' if allow_missing) -> NaN,
    else blank / 'nan' are refused too."""
    out = np.empty(df.shape, dtype=float)
    for j in range(df.shape[1]):
        s = df.iloc[:, j].astype(str).str.strip()
        blank = (s == "") | ((s.str.lower() == "nan") if allow_missing else False)
        vals = pd.to_numeric(s.where(~blank, None), errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(vals) & ~blank.to_numpy())
        if bad.size:
            i = bad[0]
            looks_numeric = s.iloc[i].lower().lstrip("+-") in ("nan", "inf", "infinity")
            what = "is not a finite number" if looks_numeric else "is not a number"
            raise PackmjError(f"{name}: line {lines[i]}, column {colnames[j]}: {s.iloc[i]!r} {what}")
        if not allow_missing and blank.any():
            i = int(np.flatnonzero(blank.to_numpy())[0])
            raise PackmjError(f"{name}: line {lines[i]}, column {colnames[j]}: missing value; expected a number")
        out[:, j] = vals
    return out


# ----------------------------------------------------------------------------------------------------------------
# gaps and the usable window


def gap_runs(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends), inclusive indices, of the runs where ``valid`` (N,) is False."""
    d = np.diff(np.r_[0, (~np.asarray(valid, dtype=bool)).astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def fill_gaps(t: np.ndarray, x: np.ndarray, valid: np.ndarray, max_frames: int) -> np.ndarray:
    """x (N,3) with its interior gaps of at most max_frames filled by a cubic spline through the valid samples;
    longer gaps and gaps at either end stay NaN."""
    v = np.asarray(valid, dtype=bool)
    if v.all() or v.sum() < 4:
        return x
    y = np.array(x, dtype=float)
    spline = CubicSpline(t[v], y[v], axis=0)
    for s, e in zip(*gap_runs(v)):
        if s > 0 and e < len(v) - 1 and e - s + 1 <= max_frames:
            y[s:e + 1] = spline(t[s:e + 1])
    return y


def usable_window(trial: MarkerTrial, labels, *, max_fill_s: float = 0.1) -> MarkerTrial:
    """The trial restricted to ``labels`` over the span where all of them are present, short gaps filled.

    Parameters
    ----------
    trial : MarkerTrial
    labels : sequence of str
        Markers to keep, in this order.
    max_fill_s : float
        Longest interior gap filled by cubic spline through the valid samples, s; a longer one is refused.

    Returns
    -------
    MarkerTrial
        xyz_m (n, len(labels), 3) without NaN, from the latest first-valid frame to the earliest last-valid frame;
        time_s (n,) and first_frame adjusted; plates, events and computed_labels kept; warnings extended (trimmed
        span with the limiting markers, filled gaps).
    """
    name = Path(trial.path).name
    labels = tuple(labels)
    if not labels:
        raise PackmjError(f"{name}: usable_window needs at least one marker label")
    if len(set(labels)) != len(labels):
        dup = next(lab for lab in labels if labels.count(lab) > 1)
        raise PackmjError(f"{name}: marker {dup} requested twice")
    idx = [trial._index(lab) for lab in labels]
    xyz = trial.xyz_m[:, idx, :]
    valid = np.all(np.isfinite(xyz), axis=2)  # (N, L)
    n = valid.shape[0]
    ff, t = trial.first_frame, trial.time_s
    never = [lab for j, lab in enumerate(labels) if not valid[:, j].any()]
    if never:
        raise PackmjError(f"{name}: marker {', '.join(never)} is missing in all {n} frames "
                          f"({ff}-{ff + n - 1})")
    firsts = valid.argmax(axis=0)
    lasts = n - 1 - valid[::-1].argmax(axis=0)
    a, b = int(firsts.max()), int(lasts.min())
    start_by = ", ".join(lab for j, lab in enumerate(labels) if firsts[j] == a)
    end_by = ", ".join(lab for j, lab in enumerate(labels) if lasts[j] == b)
    if a > b:
        raise PackmjError(
            f"{name}: markers {', '.join(labels)} are never all present together: {start_by} first present at frame "
            f"{ff + a} ({t[a]:.3f} s) but {end_by} last present at frame {ff + b} ({t[b]:.3f} s)")
    if t[b] - t[a] < MIN_WINDOW_S:
        raise PackmjError(
            f"{name}: markers {', '.join(labels)} are all present together only in frames {ff + a}-{ff + b} "
            f"({t[a]:.3f}-{t[b]:.3f} s, {t[b] - t[a]:.3f} s); at least {MIN_WINDOW_S:g} s is needed "
            f"(start limited by {start_by}, end by {end_by})")
    warnings = list(trial.warnings)
    if a > 0 or b < n - 1:
        start = f"start limited by {start_by} (first present at frame {ff + a})" if a > 0 else "from the first frame"
        end = f"end by {end_by} (last present at frame {ff + b})" if b < n - 1 else "to the last frame"
        warnings.append(f"{name}: markers {'+'.join(labels)} are all present in frames {ff + a}-{ff + b} "
                        f"({t[a]:.3f}-{t[b]:.3f} s) of {ff}-{ff + n - 1}: {start}, {end}")

    max_frames = int(np.floor(max_fill_s * trial.rate_hz + 1e-9))
    ts = t[a:b + 1]
    out = xyz[a:b + 1].copy()
    for j, lab in enumerate(labels):
        v = valid[a:b + 1, j]
        if v.all():
            continue
        starts, ends = gap_runs(v)
        lengths = ends - starts + 1
        long = np.flatnonzero(lengths > max_frames)
        if long.size:
            s, e = starts[long[0]], ends[long[0]]
            raise PackmjError(
                f"{name}: marker {lab} is missing in frames {ff + a + s}-{ff + a + e} ({ts[s]:.3f}-{ts[e]:.3f} s), "
                f"a {e - s + 1}-frame gap; gaps up to {max_fill_s:g} s ({max_frames} frames) are filled")
        out[:, j, :] = fill_gaps(ts, out[:, j, :], v, max_frames)
        warnings.append(f"{name}: marker {lab}: {starts.size} gap(s) filled by cubic spline, {int(lengths.sum())} "
                        f"frames (frames {_ranges(starts, ends, ff + a)})")
    return replace(trial, time_s=ts.copy(), first_frame=ff + a, labels=labels, xyz_m=out,
                   warnings=tuple(warnings), ambiguous=())
