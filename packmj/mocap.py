"""Motion-capture trials: C3D (via ezc3d), TRC and OpenSim GRF .mot; the traps of real lab files handled or refused.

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
import io
import os
import re
import struct
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from .errors import PackmjError
from .events import GaitEvent
from .response import write_atomic

#: Length units a file may state, and their size in metres.
LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: Median per-frame spread of the markers (bounding-box diagonal) accepted as a person, m.
PLAUSIBLE_SPREAD_M = (0.05, 10.0)
#: Below this force magnitude a plate is unloaded and its centre of pressure undefined (NaN), N.
COP_MIN_FORCE_N = 20.0  # applied to the vertical component
#: usable_window refuses a common span shorter than this, s.
MIN_WINDOW_S = 0.5
#: C3D POINT parameters that list computed (model output) points.
COMPUTED_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
_JOINT_CENTRE = re.compile(r"(JC|JointCent(re|er))$", re.IGNORECASE)
_PIG_VIRTUAL = re.compile(r"^((PEL|HED|TRX|[LR](FE|TI|FO|TO|HU|RA|HN|CL))[OAPL]|CentreOfMass(Floor)?)$")
_C3D_EVENT_KINDS = {"foot strike": "heel_strike", "foot off": "toe_off"}
_C3D_EVENT_LABELS = {"heel_strike": "Foot Strike", "toe_off": "Foot Off"}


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


def _zero_to_nan(xyz: np.ndarray, labels: list[str], name: str, warnings: list) -> np.ndarray:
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


# ----------------------------------------------------------------------------------------------------------------
# C3D


def _param(c, group: str, name: str, default=None):
    try:
        return c["parameters"][group][name]["value"]
    except KeyError:
        return default


#: C3D format limits: a parameter dimension is one byte (at most 255 entries: labels, events, ...); the header's
#: first/last frame fields are unsigned 16-bit (frame numbers up to 65535), POINT:FRAMES a 16-bit integer.
C3D_MAX_ENTRIES = 255
C3D_MAX_HEADER_FRAME = 65535
#: The EVENT group's per-event parameters (continued in TIMES2, CONTEXTS2, ... beyond 255 events).
_C3D_EVENT_PARAMS = ("TIMES", "CONTEXTS", "LABELS", "DESCRIPTIONS", "SUBJECTS", "ICON_IDS", "GENERIC_FLAGS")


@dataclass(frozen=True)
class _C3DRaw:
    """What the raw C3D header says (ezc3d replaces the frame range with POINT:FRAMES) and the data layout."""

    first: int              # header word 4: first frame number (16-bit)
    last: int               # header word 5: last frame number (16-bit; 65535 when clipped)
    endian: str             # '<' Intel / DEC integers, '>' MIPS
    processor: int          # 84 Intel, 85 DEC, 86 MIPS
    float_data: bool        # header scale < 0: 4-byte float words
    scale: float            # header point scale factor
    words_per_frame: int    # 4 per point + analog samples per frame
    data_start: int         # 512-byte block of the data (1-based)
    file_size: int

    def frames_present(self) -> int:
        """Whole frames of data in the file after data_start."""
        frame_bytes = self.words_per_frame * (4 if self.float_data else 2)
        if frame_bytes <= 0:
            return 0
        return max(0, self.file_size - (self.data_start - 1) * 512) // frame_bytes


def _c3d_raw_frame_range(path: Path) -> _C3DRaw | None:
    """The raw C3D header: frame range (first, last) as recorded (ezc3d replaces it with POINT:FRAMES) and the
    data layout needed to count and read frames beyond ezc3d's 65535; None if unreadable."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(512)
            block = head[0]
            f.seek((block - 1) * 512)
            ph = f.read(4)
        processor = ph[3]
        endian = ">" if processor == 86 else "<"  # 84 Intel, 85 DEC (little-endian integers), 86 MIPS
        n_points, n_analog, first, last = struct.unpack_from(endian + "HHHH", head, 2)
        data_start = struct.unpack_from(endian + "H", head, 16)[0]
        negative = bool(head[{84: 15, 85: 13, 86: 12}.get(processor, 15)] & 0x80)  # the scale's sign bit
        scale = struct.unpack_from(endian + "f", head, 12)[0] if processor != 85 else (-1.0 if negative else 1.0)
        return _C3DRaw(first=int(first), last=int(last), endian=endian, processor=int(processor),
                       float_data=negative, scale=float(scale), words_per_frame=4 * n_points + n_analog,
                       data_start=int(data_start), file_size=int(size))
    except (OSError, IndexError, struct.error):
        return None


def _c3d_frames_beyond(path: Path, raw: _C3DRaw, n_points: int, start: int, stop: int, *, padding: bool):
    """Point frames start..stop-1 (0-based) read straight from the file, as ezc3d would decode them:
    (4, P, M) values and (M, P) residuals (-1 where invalid); with ``padding``, trailing all-zero frames within the
    last 512-byte block (the block padding) are dropped. Only Intel float files (what vendors write for long
    trials); None otherwise."""
    if not (raw.float_data and raw.processor == 84) or 4 * n_points > raw.words_per_frame:
        return None
    w = raw.words_per_frame
    data = np.fromfile(path, dtype="<f4", count=max(stop - start, 0) * w,
                       offset=(raw.data_start - 1) * 512 + start * w * 4)
    m = data.size // w
    data = data[:m * w].reshape(m, w)
    if padding:
        blank = 0
        while blank < min(m, 512 // (4 * w) + 1) and not data[m - 1 - blank].any():
            blank += 1
        m -= blank
        data = data[:m]
    pts = data[:, :4 * n_points].reshape(m, n_points, 4).astype(float)
    word4 = pts[..., 3]
    residual = np.where(word4 < 0, -1.0,
                        ((np.nan_to_num(word4, nan=-1).clip(0, 2**31 - 1).astype(np.int64) >> 8) & 0xFF)
                        * abs(raw.scale))
    pts[..., 3] = 1.0
    pts[residual < 0, :3] = np.nan
    return np.transpose(pts, (2, 1, 0)), residual


def _split_frame_number(frame: int) -> list[int]:
    """A 32-bit frame number as two 16-bit words (least significant first), the TRIAL:ACTUAL_*_FIELD form;
    each word as a signed int16 value (how it is stored)."""
    lo, hi = frame & 0xFFFF, (frame >> 16) & 0xFFFF
    return [lo - 65536 if lo > 32767 else lo, hi - 65536 if hi > 32767 else hi]


def _join_frame_number(words) -> int | None:
    """Inverse of :func:`_split_frame_number` (words read back as signed or unsigned); None if not 2 words."""
    w = np.asarray(words).ravel()
    if w.size != 2 or not np.all(np.isfinite(w.astype(float))):
        return None
    return (int(w[0]) & 0xFFFF) | ((int(w[1]) & 0xFFFF) << 16)


def _c3d_labels(c, n_points: int, name: str) -> list[str]:
    labels = list(_param(c, "POINT", "LABELS", []) or [])
    i = 2
    while len(labels) < n_points and _param(c, "POINT", f"LABELS{i}") is not None:
        labels += list(_param(c, "POINT", f"LABELS{i}"))
        i += 1
    if len(labels) < n_points:
        raise PackmjError(f"{name}: POINT:LABELS has {len(labels)} labels for {n_points} points")
    return [str(s).strip() for s in labels[:n_points]]


def _c3d_event_param(c, param: str, name: str):
    """EVENT:<param> followed by its continuations <param>2, <param>3, ... (beyond 255 events, as
    POINT:LABELS2): a list, or a (2, n) array for TIMES; None if absent."""
    first = _param(c, "EVENT", param)
    if first is None:
        return None
    parts, i = [first], 2
    while _param(c, "EVENT", f"{param}{i}") is not None:
        parts.append(_param(c, "EVENT", f"{param}{i}"))
        i += 1
    if param != "TIMES":
        return [v for part in parts for v in list(part or [])]
    arrays = []
    for k, part in enumerate(parts):
        a = np.asarray(part, dtype=float)
        if a.size == 0:
            continue
        if a.ndim != 2 or a.shape[0] != 2:
            raise PackmjError(f"{name}: EVENT:TIMES{k + 1 if k else ''} has shape {a.shape}; expected (2, n) "
                              f"minutes/seconds")
        arrays.append(a)
    return np.concatenate(arrays, axis=1) if arrays else np.asarray(first, dtype=float)


def _c3d_events(c, name: str, warnings: list) -> tuple[GaitEvent, ...]:
    labels = list(_c3d_event_param(c, "LABELS", name) or [])
    contexts = list(_c3d_event_param(c, "CONTEXTS", name) or [])
    times = _c3d_event_param(c, "TIMES", name)
    times = np.zeros((2, 0)) if times is None else np.asarray(times, dtype=float)
    used = _param(c, "EVENT", "USED")
    n = int(np.asarray(used).ravel()[0]) if used is not None and np.asarray(used).size else len(labels)
    if times.ndim != 2 or times.shape[0] != 2:
        if n == 0 and times.size == 0:
            return ()
        raise PackmjError(f"{name}: EVENT:TIMES has shape {times.shape}; expected (2, n) minutes/seconds")
    if min(len(labels), len(contexts), times.shape[1]) < n:
        warnings.append(f"{name}: EVENT:USED says {n} events but LABELS/CONTEXTS/TIMES hold "
                        f"{min(len(labels), len(contexts), times.shape[1])}; using those")
        n = min(len(labels), len(contexts), times.shape[1])
    events, skipped = [], []
    for i in range(n):
        side = str(contexts[i]).strip().lower()
        kind = _C3D_EVENT_KINDS.get(str(labels[i]).strip().lower())
        if side not in ("left", "right") or kind is None:
            skipped.append(f"{str(contexts[i]).strip()} {str(labels[i]).strip()!r}")
            continue
        events.append(GaitEvent(time_s=float(60.0 * times[0, i] + times[1, i]), side=side, kind=kind, source="c3d"))
    if skipped:
        warnings.append(f"{name}: {len(skipped)} C3D events are not left/right Foot Strike/Foot Off and were "
                        f"ignored: {', '.join(skipped[:4])}" + (", ..." if len(skipped) > 4 else ""))
    return tuple(sorted(events, key=lambda e: e.time_s))


def _c3d_plates(c, name: str, rate: float, n_frames: int, t0: float, xyz_m: np.ndarray,
                warnings: list) -> tuple[ForcePlate, ...]:
    platforms = c["data"]["platform"] if "platform" in c["data"] else []
    if not platforms:
        return ()
    plates = []
    for i, pl in enumerate(platforms):
        pname = f"plate {i + 1}"
        force = np.asarray(pl["force"], dtype=float).T  # (M, 3)
        m = force.shape[0]
        if m == 0:
            continue
        if str(pl["unit_force"]).strip() != "N":
            raise PackmjError(f"{name}: {pname} force unit {pl['unit_force']!r}; expected 'N'")
        pos = _unit_scale(pl["unit_position"], name, f"{pname} position unit")
        spf = m / n_frames
        arate_param = _param(c, "ANALOG", "RATE")
        arate_param = float(np.asarray(arate_param).ravel()[0]) if arate_param is not None else None
        if abs(spf - round(spf)) < 1e-9 and spf >= 1:
            arate = rate * round(spf)
            if arate_param is not None and abs(arate_param - arate) > 1e-6 * arate:
                warnings.append(f"{name}: ANALOG:RATE {arate_param:g} Hz but {m} analog samples for {n_frames} "
                                f"frames at {rate:g} Hz give {arate:g} Hz; using {arate:g} Hz")
        elif arate_param:
            arate = arate_param
            warnings.append(f"{name}: {m} analog samples are not a whole number per each of the {n_frames} frames; "
                            f"plate times use ANALOG:RATE {arate:g} Hz")
        else:
            raise PackmjError(f"{name}: {m} analog samples for {n_frames} frames and no ANALOG:RATE; "
                              f"cannot time the force plates")
        cop = np.asarray(pl["center_of_pressure"], dtype=float).T * pos
        # Orientation check: the component along the plate normal, towards the markers, is up.
        corners = np.asarray(pl["corners"], dtype=float) * pos  # (3, 4)
        if corners.shape == (3, 4) and np.ptp(corners, axis=1).max() > 0:
            axis = int(np.argmin(np.ptp(corners, axis=1)))
            marker_side = np.nanmedian(xyz_m[..., axis]) - corners[axis].mean() if np.isfinite(xyz_m).any() else 1.0
            up = 1.0 if not np.isfinite(marker_side) or marker_side >= 0 else -1.0
        else:
            axis, up = int(np.argmax(np.abs(force).max(axis=0))), 1.0
        f_up = up * force[:, axis]
        if f_up[np.argmax(np.abs(f_up))] < 0:
            force, f_up = -force, -f_up
            warnings.append(f"{name}: {pname} force pointed into the floor (force on the plate); negated to the "
                            f"force on the subject")
        unloaded = ~(f_up >= COP_MIN_FORCE_N) | ~np.all(np.isfinite(cop), axis=1)
        cop[unloaded] = np.nan
        time = t0 + np.arange(m) / arate
        plates.append(ForcePlate(time_s=time, force_N=force, cop_m=cop, side=None, name=pname,
                                 corners_m=corners.T if corners.shape == (3, 4) else None))
    return tuple(plates)


def read_c3d(path: str | Path, *, units: str | None = None) -> MarkerTrial:
    """Read a C3D trial with ezc3d: markers (computed points excluded), force plates, gait events.

    Parameters
    ----------
    path : str or Path
        The .c3d file.
    units : {'mm', 'cm', 'm'}, optional
        Overrides POINT:UNITS (warning if they disagree).

    Returns
    -------
    MarkerTrial
        xyz_m (N, K, 3) in the lab frame, m; time_s (N,) = (frame_number - 1) / rate. See the module docstring
        for the rules applied.
    """
    import ezc3d

    path = Path(path)
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such file")
    warnings: list[str] = []
    try:
        c = ezc3d.c3d(str(path), extract_forceplat_data=True)
    except Exception as exc:  # ezc3d raises OSError/RuntimeError/ValueError
        try:
            c = ezc3d.c3d(str(path))
        except Exception:
            raise PackmjError(f"{name}: not a readable C3D file ({_first_line(exc)})") from None
        warnings.append(f"{name}: force plates could not be extracted ({_first_line(exc)}); no plates read")

    pts = np.asarray(c["data"]["points"], dtype=float)  # (4, P, N)
    n_points, n_frames = pts.shape[1], pts.shape[2]
    if n_frames == 0:
        raise PackmjError(f"{name}: the file has no point frames")
    rate_v = _param(c, "POINT", "RATE")
    rate = float(np.asarray(rate_v).ravel()[0]) if rate_v is not None and np.asarray(rate_v).size else 0.0
    if not rate > 0:
        rate = float(c["header"]["points"]["frame_rate"])
    if not (np.isfinite(rate) and rate > 0):
        raise PackmjError(f"{name}: POINT:RATE {rate!r}; expected a positive frame rate in Hz")
    first_frame = int(c["header"]["points"]["first_frame"]) + 1  # ezc3d counts from 0, the file from 1

    # Frame counts: raw header, POINT:FRAMES, POINT:LONG_FRAMES / TRIAL fields (past 65535), frames of data read.
    raw = _c3d_raw_frame_range(path)
    frames_v = _param(c, "POINT", "FRAMES")
    n_param = None
    if frames_v is not None and np.asarray(frames_v).size:
        n_param = int(np.asarray(frames_v).ravel()[0])
        n_param = n_param + 65536 if n_param < 0 else n_param  # int16 storage
    long_v = _param(c, "POINT", "LONG_FRAMES")
    n_long = None
    if long_v is not None and np.asarray(long_v).size and np.isfinite(float(np.asarray(long_v).ravel()[0])):
        n_long = int(round(float(np.asarray(long_v).ravel()[0])))
    t_start = _join_frame_number(_param(c, "TRIAL", "ACTUAL_START_FIELD", []))
    t_end = _join_frame_number(_param(c, "TRIAL", "ACTUAL_END_FIELD", []))
    n_trial = t_end - t_start + 1 if t_start is not None and t_end is not None and t_end >= t_start else None
    said, at_limit = [], n_frames == C3D_MAX_HEADER_FRAME  # ezc3d reads at most 65535 frames (16-bit counts)
    if raw is not None and raw.first == C3D_MAX_HEADER_FRAME and t_start is not None:
        first_frame = t_start  # the header's 16-bit first frame is clipped; TRIAL has the 32-bit number
    if at_limit and raw is not None:
        present = raw.frames_present()
        declared = n_long if n_long is not None else n_trial
        want = min(declared if declared is not None else present, present)
        if want > n_frames:
            more = _c3d_frames_beyond(path, raw, n_points, n_frames, want, padding=declared is None)
            if more is None:
                warnings.append(f"{name}: the file declares {declared or present} frames but only the first "
                                f"{n_frames} (the 16-bit limit ezc3d reads) can be read from a C3D that is not Intel "
                                f"floating-point; using those")
                n_long = n_trial = None
            elif more[0].shape[2]:  # (none: only the last block's padding lies past frame 65535)
                pts = np.concatenate([pts, more[0]], axis=2)
                res = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)
                c["data"]["meta_points"]["residuals"] = np.concatenate([res, more[1].T[None]], axis=2)
                n_frames = pts.shape[2]
                if "platform" in c["data"] and len(c["data"]["platform"]):
                    warnings.append(f"{name}: force plates cover the first {C3D_MAX_HEADER_FRAME} frames only "
                                    f"(ezc3d reads no analog data past them)")
            if declared is None and n_frames > C3D_MAX_HEADER_FRAME:
                said.append(f"POINT:FRAMES is {C3D_MAX_HEADER_FRAME} (the 16-bit limit) with neither "
                            f"POINT:LONG_FRAMES nor TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD")
    if raw is not None:
        n_header = raw.last - raw.first + 1
        clipped = raw.last == C3D_MAX_HEADER_FRAME and first_frame + n_frames - 1 >= C3D_MAX_HEADER_FRAME
        if n_header != n_frames and not clipped and raw.first != C3D_MAX_HEADER_FRAME:
            said.append(f"the header says frames {raw.first}-{raw.last} ({n_header} frames)")
    if n_param is not None and n_param != n_frames and not (n_param == C3D_MAX_HEADER_FRAME and n_frames > n_param):
        said.append(f"POINT:FRAMES says {n_param}")
    if n_long is not None and n_long != n_frames:
        said.append(f"POINT:LONG_FRAMES says {n_long}")
    if n_trial is not None and n_trial != n_frames and (at_limit or n_frames > C3D_MAX_HEADER_FRAME):
        said.append(f"TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD say frames {t_start}-{t_end} ({n_trial} frames)")
    if said:
        warnings.append(f"{name}: {' and '.join(said)} but the file holds {n_frames} frames of point data; "
                        f"using the {n_frames} frames present")

    all_labels = _c3d_labels(c, n_points, name)
    xyz = np.transpose(pts[:3], (2, 1, 0)).copy()  # (N, P, 3)
    residuals = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)[0].T  # (N, P)
    xyz[residuals < 0] = np.nan

    # Computed points.
    listed = set()
    for grp in COMPUTED_POINT_GROUPS:
        listed.update(str(s).strip() for s in (_param(c, "POINT", grp, []) or []))
    valid0 = np.all(np.isfinite(xyz), axis=2)
    real_residuals = bool(np.any(residuals[valid0] > 0))
    computed = np.zeros(n_points, dtype=bool)
    reasons: dict[str, list[str]] = {}
    for k, lab in enumerate(all_labels):
        why = None
        if lab in listed:
            why = "listed in POINT:" + "/".join(g for g in COMPUTED_POINT_GROUPS
                                                if lab in {str(s).strip() for s in (_param(c, "POINT", g, []) or [])})
        elif _is_computed_name(lab):
            why = "joint-centre/virtual-point name"
        elif real_residuals and valid0[:, k].any() and np.all(residuals[valid0[:, k], k] == 0):
            why = "residual 0 in every frame"
        if why:
            computed[k] = True
            reasons.setdefault(why, []).append(lab)
    computed_labels = tuple(dict.fromkeys(lab for k, lab in enumerate(all_labels) if computed[k]))
    if computed_labels:
        warnings.append(f"{name}: {len(computed_labels)} computed points excluded from the markers: "
                        + "; ".join(f"{', '.join(v)} ({why})" for why, v in reasons.items()))

    keep = np.flatnonzero(~computed)
    labels = [all_labels[k] for k in keep]
    xyz = xyz[:, keep, :]
    xyz = _zero_to_nan(xyz, labels, name, warnings)

    unit = _resolve_units(_first_or_none(_param(c, "POINT", "UNITS")), units, name, "POINT:UNITS", warnings)
    xyz_m = xyz * LENGTH_UNITS_M[unit]
    _check_spread(xyz_m, unit, units is not None, name, "POINT:UNITS")

    labels, xyz_m, ambiguous = _merge_duplicates(labels, xyz_m, [int(k) + 1 for k in keep], name,
                                                 "POINT:LABELS entries", warnings)
    t0 = (first_frame - 1) / rate
    time_s = t0 + np.arange(n_frames) / rate
    events = _c3d_events(c, name, warnings)
    plates = _c3d_plates(c, name, rate, n_frames, t0, xyz_m, warnings)
    return MarkerTrial(path=path, rate_hz=rate, time_s=time_s, first_frame=first_frame, labels=tuple(labels),
                       xyz_m=xyz_m, units=unit, events=events, plates=plates, computed_labels=computed_labels,
                       warnings=tuple(warnings), ambiguous=ambiguous)


def _first_or_none(v):
    if v is None:
        return None
    v = list(v) if not isinstance(v, str) else [v]
    return v[0] if v else None


def write_c3d(path: str | Path, trial: MarkerTrial) -> None:
    """Write the trial's markers and gait events to a C3D file, atomically (plates are not written).

    Points in mm (POINT:UNITS 'mm'), missing samples as (0, 0, 0) with residual -1. Events in the EVENT group
    (CONTEXTS 'Left'/'Right', LABELS 'Foot Strike'/'Foot Off', TIMES (2, n) minutes/seconds). The header first
    frame is ``time_s[0] * rate + 1`` so that :func:`read_c3d` gives back the same time axis.

    Format limits (docs/c3d-long-trials.md): a parameter holds at most 255 entries, so events beyond the first 255
    go to EVENT:TIMES2, CONTEXTS2, LABELS2, ... (255 each, like POINT:LABELS2), EVENT:USED giving the total. The
    header frame fields are 16-bit: past frame 65535 the header last frame is 65535, POINT:FRAMES 65535 (stored
    as -1), and the exact range is in TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (Vicon: 32-bit frame numbers as
    two 16-bit words) and POINT:LONG_FRAMES (C-Motion: the frame count as a float).
    """
    import ezc3d

    path = Path(path)
    rate = float(trial.rate_hz)
    n, k = trial.xyz_m.shape[:2]
    if n == 0:
        raise PackmjError(f"{path.name}: trial {Path(trial.path).name} has no frames to write")
    f0 = float(trial.time_s[0]) * rate
    if abs(f0 - round(f0)) > 1e-3 or round(f0) < 0:
        raise PackmjError(f"{path.name}: trial starts at {trial.time_s[0]:.6g} s, not a frame time of a C3D at "
                          f"{rate:g} Hz ((frame - 1) / rate with frame >= 1)")
    events = sorted(trial.events, key=lambda e: e.time_s)
    if len(events) > 32767:
        raise PackmjError(f"{path.name}: {len(events)} gait events; a C3D EVENT:USED (16-bit) holds at most 32767")
    first, last = int(round(f0)) + 1, int(round(f0)) + n
    if last >= 2**31:
        raise PackmjError(f"{path.name}: frames {first}-{last} exceed the 32-bit TRIAL frame numbers of a C3D")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(trial.labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    # The header's first-frame field is 16-bit; ezc3d counts from 0.
    c["header"]["points"]["first_frame"] = min(first, C3D_MAX_HEADER_FRAME) - 1
    missing = ~np.all(np.isfinite(trial.xyz_m), axis=2)  # (N, K)
    mm = np.where(missing[..., None], 0.0, trial.xyz_m * 1000.0)
    pts = np.ones((4, k, n))
    pts[:3] = np.transpose(mm, (2, 1, 0))
    c["data"]["points"] = pts
    residuals = np.where(missing.T, -1.0, 0.0)[None]
    c["data"]["meta_points"] = {"residuals": residuals, "camera_masks": np.zeros((7, k, n), dtype=bool)}
    if last > C3D_MAX_HEADER_FRAME:
        # ezc3d writes header last frame 65535 and POINT:FRAMES -1 (65535); the exact range goes here.
        c.add_parameter("POINT", "LONG_FRAMES", float(n))
        for pname, frame in (("ACTUAL_START_FIELD", first), ("ACTUAL_END_FIELD", last)):
            c.add_parameter("TRIAL", pname, _split_frame_number(frame))
            c["parameters"]["TRIAL"][pname]["type"] = ezc3d.ezc3d.INT  # add_parameter stores a list as floats
    if events:
        minutes = [float(np.floor(ev.time_s / 60.0)) for ev in events]
        values = {
            "TIMES": np.array([minutes, [float(ev.time_s - 60.0 * m) for ev, m in zip(events, minutes)]]),
            "CONTEXTS": [ev.side.capitalize() for ev in events],
            "LABELS": [_C3D_EVENT_LABELS[ev.kind] for ev in events],
            "DESCRIPTIONS": [""] * len(events),
            "SUBJECTS": [""] * len(events),
            "ICON_IDS": [0] * len(events),
            "GENERIC_FLAGS": [0] * len(events),
        }
        c.add_parameter("EVENT", "USED", len(events))
        for j, lo in enumerate(range(0, len(events), C3D_MAX_ENTRIES)):
            hi = lo + C3D_MAX_ENTRIES
            for pname in _C3D_EVENT_PARAMS:
                v = values[pname]
                c.add_parameter("EVENT", pname + (str(j + 1) if j else ""),
                                v[:, lo:hi] if pname == "TIMES" else v[lo:hi])

    def _write(tmp):
        # ezc3d appends '.c3d' to names that do not end in it: write next to tmp, then move onto tmp.
        tmp_c3d = str(tmp) + ".c3d"
        try:
            c.write(tmp_c3d)
            os.replace(tmp_c3d, tmp)
        finally:
            Path(tmp_c3d).unlink(missing_ok=True)

    write_atomic(path, _write)


# ----------------------------------------------------------------------------------------------------------------
# TRC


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


def read_trc(path: str | Path, *, units: str | None = None) -> MarkerTrial:
    """Read an OpenSim/Motion Analysis TRC marker file.

    Parameters
    ----------
    path : str or Path
        The .trc file (tab-separated; header: PathFileType line, DataRate/... keys and values, Frame#/Time/labels,
        X1/Y1/Z1 line, then data rows).
    units : {'mm', 'cm', 'm'}, optional
        Overrides the Units field (warning if they disagree).

    Returns
    -------
    MarkerTrial
        xyz_m (N, K, 3) in the lab frame, m; time_s (N,) = Time[0] + i / DataRate; no plates or events.
    """
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise PackmjError(f"{name}: cannot read ({_first_line(exc)})") from None
    all_lines = text.splitlines()
    if len(all_lines) < 5 or not all_lines[0].startswith("PathFileType"):
        raise PackmjError(f"{name}: not a TRC file (expected a 'PathFileType' first line and a 5-line header)")
    keys = [s.strip() for s in all_lines[1].split("\t")]
    values = [s.strip() for s in all_lines[2].split("\t")]
    header = dict(zip(keys, values))
    warnings: list[str] = []

    def _num(key, kind=float):
        if key not in header or header[key] == "":
            raise PackmjError(f"{name}: header has no {key} value (line 2/3)")
        try:
            v = kind(float(header[key]))
        except ValueError:
            raise PackmjError(f"{name}: header {key} {header[key]!r} is not a number") from None
        return v

    rate = _num("DataRate")
    if not (np.isfinite(rate) and rate > 0):
        raise PackmjError(f"{name}: header DataRate {header['DataRate']!r}; expected a positive rate in Hz")
    num_frames = _num("NumFrames", int)
    num_markers = _num("NumMarkers", int) if header.get("NumMarkers", "") != "" else None

    label_cells = all_lines[3].split("\t")
    if len(label_cells) < 2 or label_cells[0].strip().lower() != "frame#" or label_cells[1].strip().lower() != "time":
        raise PackmjError(f"{name}: line 4 should start 'Frame#<tab>Time' followed by the marker labels")
    raw_labels = [s.strip() for s in label_cells[2:] if s.strip()]
    if num_markers is not None and num_markers != len(raw_labels):
        warnings.append(f"{name}: NumMarkers says {num_markers} but line 4 has {len(raw_labels)} labels; "
                        f"using the {len(raw_labels)} labels")
    k = len(raw_labels)
    ncols = 2 + 3 * k
    colnames = ["Frame#", "Time"] + [f"{ax}{i + 1} ({lab} {ax.lower()})" for i, lab in enumerate(raw_labels)
                                     for ax in "XYZ"]

    data_lines, line_nos = [], []
    for i, line in enumerate(all_lines[5:], start=6):
        if line.strip():
            data_lines.append(line)
            line_nos.append(i)
    if not data_lines:
        raise PackmjError(f"{name}: no data rows after the 5-line header")
    width = max(line.count("\t") + 1 for line in data_lines)
    short = [(ln, line.count("\t") + 1) for ln, line in zip(line_nos, data_lines) if line.count("\t") + 1 < ncols]
    if short:
        shown = ", ".join(f"line {ln} ({(ncols - c + 2) // 3} markers)" for ln, c in short[:3])
        warnings.append(f"{name}: {len(short)} data row(s) have fewer cells than the header's {ncols} columns "
                        f"(truncated rows?); their missing markers are treated as gaps: {shown}"
                        + (", ..." if len(short) > 3 else ""))
    df = pd.read_csv(io.StringIO("\n".join(data_lines)), sep="\t", header=None, dtype=str, keep_default_na=False,
                     names=list(range(max(width, ncols))), quoting=3, engine="c")
    if df.shape[1] > ncols:
        extra = df.iloc[:, ncols:].apply(lambda s: s.str.strip() != "")
        if extra.to_numpy().any():
            i = int(np.flatnonzero(extra.to_numpy().any(axis=1))[0])
            raise PackmjError(f"{name}: line {line_nos[i]} has values beyond the {k} markers of the header "
                              f"({ncols} columns expected)")
        df = df.iloc[:, :ncols]
    frame_time = _numeric_frame(df.iloc[:, :2], line_nos, colnames[:2], name, allow_missing=False)
    coords = _numeric_frame(df.iloc[:, 2:], line_nos, colnames[2:], name, allow_missing=True)
    n = len(df)

    frames = frame_time[:, 0]
    if np.any(frames != np.round(frames)):
        i = int(np.flatnonzero(frames != np.round(frames))[0])
        raise PackmjError(f"{name}: line {line_nos[i]}, Frame# {frames[i]:g} is not a whole number")
    jumps = np.flatnonzero(np.diff(frames) != 1)
    if jumps.size:
        i = int(jumps[0])
        raise PackmjError(f"{name}: line {line_nos[i + 1]}: Frame# goes from {frames[i]:g} to {frames[i + 1]:g}; "
                          f"expected consecutive frames")
    time_col = frame_time[:, 1]
    expected = time_col[0] + np.arange(n) / rate
    tol = max(0.3 / rate, 6e-4)
    off = np.abs(time_col - expected)
    if off.max() > tol:
        i = int(np.flatnonzero(off > tol)[0])
        implied = (time_col[-1] - time_col[0]) / (n - 1) if n > 1 else float("nan")
        raise PackmjError(
            f"{name}: line {line_nos[i]}: Time {time_col[i]:g} s contradicts DataRate {rate:g} Hz (expected "
            f"{expected[i]:.6g} s); the Time column steps {implied:.6g} s on average ({1 / implied:.6g} Hz)")
    if n != num_frames:
        warnings.append(f"{name}: header NumFrames says {num_frames} but the file has {n} data rows (consistent "
                        f"with DataRate {rate:g} Hz); using the {n} rows")

    xyz = coords.reshape(n, k, 3)
    xyz = _zero_to_nan(xyz, raw_labels, name, warnings)
    computed_mask = np.array([_is_computed_name(lab) for lab in raw_labels], dtype=bool)
    computed_labels = tuple(dict.fromkeys(lab for lab, cmp in zip(raw_labels, computed_mask) if cmp))
    if computed_labels:
        warnings.append(f"{name}: {len(computed_labels)} computed points excluded from the markers: "
                        f"{', '.join(computed_labels)} (joint-centre/virtual-point name)")
    keep = np.flatnonzero(~computed_mask)
    labels = [raw_labels[j] for j in keep]
    xyz = xyz[:, keep, :]

    unit = _resolve_units(header.get("Units"), units, name, "Units", warnings)
    xyz_m = xyz * LENGTH_UNITS_M[unit]
    _check_spread(xyz_m, unit, units is not None, name, "Units")
    labels, xyz_m, ambiguous = _merge_duplicates(labels, xyz_m, [int(j) + 1 for j in keep], name,
                                                 "marker columns", warnings)
    return MarkerTrial(path=path, rate_hz=float(rate), time_s=expected, first_frame=int(frames[0]),
                       labels=tuple(labels), xyz_m=xyz_m, units=unit, computed_labels=computed_labels,
                       warnings=tuple(warnings), ambiguous=ambiguous)


# ----------------------------------------------------------------------------------------------------------------
# OpenSim GRF .mot

_GRF_COLUMN = re.compile(r"^(?P<prefix>.*?)ground_force_(?P<q>[vp])(?P<ax>[xyz])$", re.IGNORECASE)


def _side_of_prefix(prefix: str, prefixes: set[str]) -> str | None:
    tokens = [t for t in prefix.lower().strip("_").split("_") if t]
    if any(t in ("l", "left") for t in tokens):
        return "left"
    if any(t in ("r", "right") for t in tokens):
        return "right"
    if prefix == "":
        others = {p.lower() for p in prefixes} - {""}
        if others == {"l_"}:
            return "right"
    return None


def read_grf_mot(path: str | Path) -> tuple[ForcePlate, ...]:
    """Read an OpenSim ground-reaction .mot: one ForcePlate per ``<prefix>ground_force_v[xyz]/p[xyz]`` set.

    Parameters
    ----------
    path : str or Path
        Header lines up to ``endheader``, then a whitespace-separated table with a ``time`` column.

    Returns
    -------
    tuple of ForcePlate
        In column order; force_N (M, 3) force on the body, N; cop_m (M, 3) point of application, m, NaN where
        the vertical force < COP_MIN_FORCE_N; side from the prefix (module docstring); time_s (M,) the file's
        time column.
    """
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such file")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise PackmjError(f"{name}: no 'endheader' line; expected an OpenSim .mot/.sto header")
    if end + 1 >= len(lines):
        raise PackmjError(f"{name}: no column names after 'endheader'")
    columns = lines[end + 1].split()
    body = [(i + 1, line) for i, line in enumerate(lines[end + 2:], start=end + 2) if line.strip()]
    if not body:
        raise PackmjError(f"{name}: no data rows")
    if "time" not in [c.lower() for c in columns]:
        raise PackmjError(f"{name}: no 'time' column (columns: {', '.join(columns[:6])}, ...)")
    if len(set(columns)) != len(columns):
        dup = next(c for c in columns if columns.count(c) > 1)
        raise PackmjError(f"{name}: column {dup} appears twice")
    df = pd.read_csv(io.StringIO("\n".join(line for _, line in body)), sep=r"\s+", header=None, dtype=str,
                     keep_default_na=False, names=list(range(len(columns) + 1)))
    if df.iloc[:, len(columns)].str.strip().ne("").any():
        i = int(np.flatnonzero(df.iloc[:, len(columns)].str.strip().ne("").to_numpy())[0])
        raise PackmjError(f"{name}: line {body[i][0]} has more values than the {len(columns)} columns")
    df = df.iloc[:, :len(columns)]
    line_nos = [ln for ln, _ in body]

    groups: dict[str, dict[str, int]] = {}
    for j, col in enumerate(columns):
        m = _GRF_COLUMN.match(col)
        if m:
            groups.setdefault(m["prefix"], {})[m["q"].lower() + m["ax"].lower()] = j
    if not groups:
        raise PackmjError(f"{name}: no '<prefix>ground_force_vx' columns; expected OpenSim GRF columns such as "
                          f"ground_force_vx/vy/vz and ground_force_px/py/pz")
    tcol = [c.lower() for c in columns].index("time")
    needed = [tcol] + sorted({j for g in groups.values() for j in g.values()})
    vals = _numeric_frame(df.iloc[:, needed], line_nos, [columns[j] for j in needed], name, allow_missing=False)
    col = {j: vals[:, n] for n, j in enumerate(needed)}
    time = col[tcol]
    steps = np.diff(time)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise PackmjError(f"{name}: line {line_nos[i + 1]}: time {time[i + 1]:g} s does not increase (previous "
                          f"{time[i]:g} s)")
    plates = []
    for prefix, g in groups.items():
        missing = [f"{prefix}ground_force_{q}" for q in ("vx", "vy", "vz", "px", "py", "pz") if q not in g]
        if missing:
            raise PackmjError(f"{name}: column {missing[0]} missing; a GRF set needs v[xyz] and p[xyz] columns")
        force = np.column_stack([col[g["vx"]], col[g["vy"]], col[g["vz"]]])
        cop = np.column_stack([col[g["px"]], col[g["py"]], col[g["pz"]]])
        axis = int(np.argmax(np.abs(force).max(axis=0)))  # vertical: the largest component
        f_up = force[:, axis] * np.sign(force[np.argmax(np.abs(force[:, axis])), axis])
        cop[~(f_up >= COP_MIN_FORCE_N)] = np.nan
        plates.append(ForcePlate(time_s=time.copy(), force_N=force, cop_m=cop,
                                 side=_side_of_prefix(prefix, set(groups)), name=f"{prefix}ground_force"))
    return tuple(plates)


# ----------------------------------------------------------------------------------------------------------------
# dispatch and the usable window


def read_trial(path: str | Path, *, units: str | None = None, grf: str | Path | None = None) -> MarkerTrial:
    """Read a marker trial by suffix (.c3d or .trc, any case); ``grf``: an OpenSim GRF .mot added as plates.

    Returns
    -------
    MarkerTrial
        As :func:`read_c3d` / :func:`read_trc`, with the .mot's ForcePlates appended to ``plates``.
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
