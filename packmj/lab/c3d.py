"""C3D files (via ezc3d): markers, computed points, force plates, gait events; long trials (docs/c3d-long-trials.md); the writer used by the virtual lab. The rules are in packmj.lab.mocap."""

from __future__ import annotations

import faulthandler
import multiprocessing as mp
import os
import struct
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from packmj.errors import PackmjError
from packmj.files import write_atomic
from packmj.lab.events import GaitEvent
from packmj.lab.mocap import (
    COP_MIN_FORCE_N,
    LENGTH_UNITS_M,
    ForcePlate,
    MarkerTrial,
    _check_spread,
    _first_line,
    _is_computed_name,
    _merge_duplicates,
    _missing_to_nan,
    _resolve_units,
    _unit_scale,
)

#: C3D format limits: a parameter dimension is one byte (at most 255 entries: labels, events, ...); the header's
#: first/last frame fields are unsigned 16-bit (frame numbers up to 65535), POINT:FRAMES a 16-bit integer.
C3D_MAX_ENTRIES = 255
C3D_MAX_HEADER_FRAME = 65535
#: The EVENT group's per-event parameters (continued in TIMES2, CONTEXTS2, ... beyond 255 events).
_C3D_EVENT_PARAMS = ("TIMES", "CONTEXTS", "LABELS", "DESCRIPTIONS", "SUBJECTS", "ICON_IDS", "GENERIC_FLAGS")

#: C3D POINT parameters that list computed (model output) points.
COMPUTED_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


_C3D_EVENT_KINDS = {"foot strike": "heel_strike", "foot off": "toe_off"}


_C3D_EVENT_LABELS = {"heel_strike": "Foot Strike", "toe_off": "Foot Off"}


def _param(c, group: str, name: str, default=None):
    try:
        return c["parameters"][group][name]["value"]
    except KeyError:
        return default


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


#: Largest force-plate force accepted, N (a person is ~1 kN; beyond this the analog data is corrupted).
MAX_PLATE_FORCE_N = 1e5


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
        with np.errstate(invalid="ignore"):
            bad = ~np.all(np.isfinite(force) & (np.abs(force) <= MAX_PLATE_FORCE_N), axis=1)
        if bad.any():  # corrupted analog data: an infinite or absurd force cannot time events
            warnings.append(f"{name}: {pname}: {int(bad.sum())} force samples are not finite or beyond "
                            f"{MAX_PLATE_FORCE_N:g} N (corrupted analog data); plate not used")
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


def _plain(o):
    """ezc3d's mapping objects as plain dicts and lists (picklable), numpy arrays as they are."""
    if isinstance(o, Mapping):
        return {k: _plain(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_plain(v) for v in o]
    return o


def _ezc3d_read(path: str, plates: bool):
    """(the file as plain dicts, None) or (None, the one-line reason ezc3d refused it)."""
    import ezc3d

    try:
        return _plain(ezc3d.c3d(path, extract_forceplat_data=plates)), None
    except Exception as exc:  # ezc3d raises OSError/RuntimeError/ValueError
        return None, _first_line(exc)


#: What a C3D read says when ezc3d crashed the child process reading the file.
EZC3D_CRASHED = "ezc3d crashed reading it: the file is corrupted"


def _ezc3d_child(path: str, plates: bool):
    faulthandler.disable()  # in the forked child a crash is expected and reported by the parent: no dump
    return _ezc3d_read(path, plates)


def _ezc3d_guarded(path: Path, plates: bool):
    """_ezc3d_read in a forked child process where the platform forks: ezc3d's C++ parser can crash the whole
    process on a corrupted parameter section, which must be a one-line refusal instead."""
    if "fork" not in mp.get_all_start_methods():
        return _ezc3d_read(str(path), plates)
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork")) as pool:
        try:
            return pool.submit(_ezc3d_child, str(path), plates).result()
        except BrokenProcessPool:
            return None, EZC3D_CRASHED


def _open_c3d(path: Path, warnings: list):
    """The C3D file as read by ezc3d (plain dicts), with force plates extracted where ezc3d can (else a warning)."""
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such file")
    c, why = _ezc3d_guarded(path, plates=True)
    if c is not None:
        return c
    c, why_plain = _ezc3d_guarded(path, plates=False)
    if c is None:
        raise PackmjError(f"{name}: not a readable C3D file ({why_plain if why_plain == EZC3D_CRASHED else why})")
    warnings.append(f"{name}: force plates could not be extracted ({why}); no plates read")
    return c


def _c3d_rate(c, name: str) -> float:
    """POINT:RATE, else the header's frame rate, Hz."""
    rate_v = _param(c, "POINT", "RATE")
    rate = float(np.asarray(rate_v).ravel()[0]) if rate_v is not None and np.asarray(rate_v).size else 0.0
    if not rate > 0:
        rate = float(c["header"]["points"]["frame_rate"])
    if not (np.isfinite(rate) and rate > 0):
        raise PackmjError(f"{name}: POINT:RATE {rate!r}; expected a positive frame rate in Hz")
    return rate


def _c3d_frame_counts(c):
    """(POINT:FRAMES, POINT:LONG_FRAMES, TRIAL start frame, end frame, TRIAL frame count); None where absent."""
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
    return n_param, n_long, t_start, t_end, n_trial


def _c3d_frames(c, path: Path, pts: np.ndarray, first_frame: int, warnings: list):
    """(points (4, P, N), first frame number) with the frames past 65535 read where the file declares them;
    a warning where the frame counts the file states disagree with the frames it holds."""
    name, n_points, n_frames = path.name, pts.shape[1], pts.shape[2]
    # Frame counts: raw header, POINT:FRAMES, POINT:LONG_FRAMES / TRIAL fields (past 65535), frames of data read.
    raw = _c3d_raw_frame_range(path)
    n_param, n_long, t_start, t_end, n_trial = _c3d_frame_counts(c)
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
    return pts, first_frame


def _c3d_computed(c, all_labels: list, xyz: np.ndarray, residuals: np.ndarray, name: str, warnings: list):
    """(mask of the computed points, their labels) by the rules of packmj.lab.mocap (named in a warning)."""
    n_points = len(all_labels)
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
    return computed, computed_labels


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
        xyz_m (N, K, 3) in the lab frame, m; time_s (N,) = (frame_number - 1) / rate. See packmj.lab.mocap for
        the rules applied.

    Raises
    ------
    PackmjError
        A file that is missing or not a C3D, without point frames or a frame rate, or whose markers are not a
        person in the stated units.
    """
    path = Path(path)
    name = path.name
    warnings: list[str] = []
    c = _open_c3d(path, warnings)
    pts = np.asarray(c["data"]["points"], dtype=float)  # (4, P, N)
    if pts.shape[2] == 0:
        raise PackmjError(f"{name}: the file has no point frames")
    rate = _c3d_rate(c, name)
    first_frame = int(c["header"]["points"]["first_frame"]) + 1  # ezc3d counts from 0, the file from 1
    pts, first_frame = _c3d_frames(c, path, pts, first_frame, warnings)
    n_points, n_frames = pts.shape[1], pts.shape[2]

    all_labels = _c3d_labels(c, n_points, name)
    xyz = np.transpose(pts[:3], (2, 1, 0)).copy()  # (N, P, 3)
    residuals = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)[0].T  # (N, P)
    xyz[residuals < 0] = np.nan
    computed, computed_labels = _c3d_computed(c, all_labels, xyz, residuals, name, warnings)

    keep = np.flatnonzero(~computed)
    labels = [all_labels[k] for k in keep]
    xyz = xyz[:, keep, :]
    xyz = _missing_to_nan(xyz, labels, name, warnings)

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
