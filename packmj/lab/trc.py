"""TRC marker files (OpenSim, Cortex, Motive exports). The rules are in packmj.lab.mocap."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from packmj.errors import PackmjError
from packmj.lab.mocap import (
    LENGTH_UNITS_M,
    MarkerTrial,
    _check_spread,
    _first_line,
    _is_computed_name,
    _merge_duplicates,
    _missing_to_nan,
    _numeric_frame,
    _resolve_units,
)


def _trc_header(path: Path):
    """(the file's lines, header key -> value, DataRate Hz, NumFrames, NumMarkers or None) of a TRC file."""
    name = path.name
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

    return all_lines, header, rate, num_frames, num_markers


def _trc_table(all_lines: list[str], ncols: int, k: int, colnames: list[str], name: str, warnings: list):
    """(Frame# and Time (n, 2), coordinates (n, 3 k), the file line of each row) of the data rows; short rows are
    gaps (warning), values beyond the header's columns are refused."""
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
    return frame_time, coords, line_nos


def _trc_time(frame_time: np.ndarray, line_nos: list, rate: float, num_frames: int, name: str, warnings: list):
    """The exact time axis Time[0] + i / DataRate, with Frame# and the Time column checked against it."""
    frames, n = frame_time[:, 0], len(frame_time)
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

    return expected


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

    Raises
    ------
    PackmjError
        A file that is missing or not a TRC, a header value or data cell that is not a number, a Frame# or Time
        column that contradicts DataRate, markers that are not a person in the stated units.
    """
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such file")
    warnings: list[str] = []
    all_lines, header, rate, num_frames, num_markers = _trc_header(path)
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

    frame_time, coords, line_nos = _trc_table(all_lines, ncols, k, colnames, name, warnings)
    n = len(frame_time)
    expected = _trc_time(frame_time, line_nos, rate, num_frames, name, warnings)
    xyz = coords.reshape(n, k, 3)
    xyz = _missing_to_nan(xyz, raw_labels, name, warnings)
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
    return MarkerTrial(path=path, rate_hz=float(rate), time_s=expected, first_frame=int(frame_time[0, 0]),
                       labels=tuple(labels), xyz_m=xyz_m, units=unit, computed_labels=computed_labels,
                       warnings=tuple(warnings), ambiguous=ambiguous)
