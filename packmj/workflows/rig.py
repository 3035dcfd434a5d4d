"""The load-carriage test rig (the paper's Fig. 3): simulator and rig-data file.

A hydraulic ram drives an upright mannequin vertically, y_m = A sin(2 pi f t); the pack hangs on the
mannequin by its suspension, optionally through soft tissue (``Tissue``: the mannequin's neoprene cover, or
none for a stiff rig). Sensors, as on the paper's rig: the ram's displacement transducer, accelerometers on the
mannequin and on the pack (vertical acceleration, gravity removed), and the load cell between ram and mannequin
(the force propelling the mannequin: (M_man + m_c)(y_m_dd + g) + m_c w_dd + m (a_pack + g)). Every run is
recorded over whole periods of its periodic steady state.

Rig-data file (CSV; Parquet alike): ``#`` header lines ``key = value`` (TOML values) with the pack and rig
constants, then one row per sample:

    run, frequency_hz, amplitude_m, time_s, ram_disp_m, acc_mannequin_mps2, acc_pack_mps2, load_cell_N

Header keys: ``format = "packmj rig data 1"``, ``pack_mass_kg``, ``pack_inertia_kgm2``, ``pack_com_offset_m``
(so that an identification can write a complete pack file), ``mannequin_mass_kg``, ``g_mps2``, and optional
``noise`` (the simulator's sensor noise, fraction of each channel's RMS), ``tissue`` (the simulator's
[k, c, m_c], absent for a stiff rig), ``source``.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from packmj.engines.base import MAX_STEPS
from packmj.engines.chain import Tissue, integrate
from packmj.errors import PackmjError
from packmj.files import write_atomic
from packmj.model.pack import G_MPS2, Pack, theta_of
from packmj.model.trunk import MAX_TABLE_ROWS

#: Header keys of a rig-data file: required (format first), and informational (written, not needed to identify).
HEADER_REQUIRED = ("format", "pack_mass_kg", "pack_inertia_kgm2", "pack_com_offset_m", "mannequin_mass_kg", "g_mps2")
HEADER_INFORMATIONAL = ("noise", "tissue", "source", "max_period_drift_m")
RIG_COLUMNS = ("run", "frequency_hz", "amplitude_m", "time_s", "ram_disp_m", "acc_mannequin_mps2",
               "acc_pack_mps2", "load_cell_N")
FORMAT = "packmj rig data 1"
#: Default test grid: 6 frequencies x 2 amplitudes = 12 runs. The large amplitude is 25 mm capped at 0.8 g peak
#: ram acceleration (a real rig's limit; beyond ~1 g the pack would lift off); the small one is 40 % of it.
DEFAULT_FREQUENCIES_HZ = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0)
DEFAULT_AMPLITUDE_M = 0.025
SMALL_AMPLITUDE_FRACTION = 0.4
MAX_ACCEL_G = 0.8


def default_runs(freqs=DEFAULT_FREQUENCIES_HZ, amplitude_m: float = DEFAULT_AMPLITUDE_M,
                 max_accel_g: float = MAX_ACCEL_G) -> list[tuple[float, float]]:
    """(frequency_hz, amplitude_m): at each frequency the amplitude (capped at max_accel_g peak acceleration)
    and 40 % of it."""
    out = []
    for f in freqs:
        a = min(amplitude_m, max_accel_g * G_MPS2 / (2 * math.pi * f) ** 2)
        out += [(float(f), float(SMALL_AMPLITUDE_FRACTION * a)), (float(f), float(a))]
    return out


@dataclass(frozen=True)
class RigSetup:
    mannequin_mass_kg: float = 40.0
    tissue: Tissue | None = None
    sample_rate_hz: float = 500.0
    record_periods: int = 4
    settle_s: float = 4.0                # simulated before recording (transient decay), at least 4 periods
    steps_per_period: int = 256
    noise: float = 0.0                   # sensor noise SD, fraction of each channel's RMS (AC) value
    seed: int = 0
    allow_transient: bool = False        # record even if not yet periodic (to test the identification's checks)


@dataclass(frozen=True)
class RigData:
    """Rig measurements: ``frame`` holds RIG_COLUMNS; ``meta`` the header (pack constants, rig, noise)."""

    frame: pd.DataFrame
    meta: dict = field(default_factory=dict)
    source: str = "<rig data>"

    @property
    def run_ids(self) -> list:
        return list(dict.fromkeys(self.frame["run"].tolist()))

    def runs(self):
        """Yield (run_id, frequency_hz, amplitude_m, per-run DataFrame) in file order."""
        for rid, g in self.frame.groupby("run", sort=False):
            yield rid, float(g["frequency_hz"].iloc[0]), float(g["amplitude_m"].iloc[0]), g

    @property
    def pack_mass_kg(self) -> float:
        return float(self.meta["pack_mass_kg"])


def _check_size(n_steps: int, n_rows: float, setup: RigSetup) -> None:
    """Refuse, before allocating, a rig simulation beyond the engines' step limit or a record beyond the table
    limit (the arrays take ~100 bytes a step)."""
    if n_steps > MAX_STEPS:
        raise PackmjError(f"rig simulation: {n_steps:.3g} integration steps ({setup.record_periods} recorded periods "
                          f"per run; limit {MAX_STEPS:.0e}): record fewer periods or fewer runs")
    if n_rows > MAX_TABLE_ROWS:
        raise PackmjError(f"rig simulation: {n_rows:.3g} rows of rig data at {setup.sample_rate_hz:g} Hz (limit "
                          f"{MAX_TABLE_ROWS:.0e}): record fewer periods or lower the rate")


def simulate_rig(pack: Pack, runs=None, setup: RigSetup = RigSetup()) -> RigData:
    """Steady-state rig responses of ``pack`` for every (frequency, amplitude) run, all runs in one batch.

    Parameters
    ----------
    pack : Pack
        Its mass_kg and suspension are simulated, its inertia and com_offset_m written to the header; its
        [effects] are not simulated (the rig's soft tissue is ``setup.tissue``).
    runs : iterable of (float, float), optional
        (frequency_hz, amplitude_m) of each run (default ``default_runs()``: 0.5, 1, 2, 3, 4 and 6 Hz, each at
        25 mm capped at 0.8 g peak ram acceleration and at 40 % of that).
    setup : RigSetup, optional
        Mannequin mass (kg), tissue, sample rate (Hz), recorded periods, settling time (s), steps per period,
        sensor noise, seed, allow_transient (default ``RigSetup()``).

    Returns
    -------
    RigData
        ``frame``: RIG_COLUMNS, runs numbered from 1 in the order given, each over ``setup.record_periods``
        whole periods of its steady state at ``setup.sample_rate_hz``, time_s from 0; ``meta``: the header (pack
        constants, mannequin_mass_kg, g_mps2, noise, source, max_period_drift_m, tissue if any).

    Raises
    ------
    PackmjError
        No runs; a run outside 0.05-50 Hz or 0 < amplitude <= 0.2 m, or above 1 g peak ram acceleration;
        ``setup.record_periods`` < 2; a mannequin mass <= 0; a run diverging (slide beyond 0.5 m); a run not
        periodic after the settling time (unless ``setup.allow_transient``).
    """
    runs = default_runs() if runs is None else [(float(f), float(a)) for f, a in runs]
    if not runs:
        raise PackmjError("rig simulation: no runs")
    for f, a in runs:
        if not (0.05 <= f <= 50.0) or not (0.0 < a <= 0.2):
            raise PackmjError(f"rig run {f} Hz, {a} m: expected 0.05-50 Hz and 0-0.2 m")
        peak_g = a * (2 * math.pi * f) ** 2 / G_MPS2
        if peak_g > 1.0:
            raise PackmjError(f"rig run {f:g} Hz, {a * 1e3:g} mm: peak ram acceleration {peak_g:.2f} g; above 1 g the "
                              "pack would lift off its suspension (the model has no lift-off): lower the amplitude")
    if setup.record_periods < 2:
        raise PackmjError(f"rig: {setup.record_periods} recorded period(s); expected at least 2 (identification "
                          "needs whole periods of the steady state)")
    if not setup.mannequin_mass_kg > 0:
        raise PackmjError(f"rig: mannequin mass {setup.mannequin_mass_kg} kg: expected > 0")
    f = np.array([r[0] for r in runs])
    A = np.array([r[1] for r in runs])
    w = 2 * np.pi * f
    T = 1.0 / f
    S = setup.steps_per_period
    n_per = int(max(0 if setup.allow_transient else 4, math.ceil(setup.settle_s * f.max()))) + setup.record_periods
    _check_size(len(runs) * n_per * S, float(np.sum(setup.record_periods * T * setup.sample_rate_hz)), setup)
    h = T / S
    k = np.arange(2 * n_per * S + 1)
    t_half = 0.5 * h[:, None] * k[None, :]
    ym_dd = -A[:, None] * w[:, None] ** 2 * np.sin(w[:, None] * t_half)
    A0 = ym_dd + G_MPS2  # upright mannequin: a_ty = y_m_dd, g_py = -g
    m = pack.mass_kg
    B = len(runs)
    th = np.tile(theta_of(pack.suspension), (B, 1))
    u0 = pack.static_sag_m()
    # static start: the tissue carries the pack and the contact mass
    w0 = -(m + setup.tissue.mass_kg) * G_MPS2 / setup.tissue.k_N_per_m if setup.tissue else 0.0
    x0 = np.tile([u0, 0.0] + ([w0, 0.0] if setup.tissue else []), (B, 1))
    run = integrate(th, m, A0, 0.0, h, x0, tissue=setup.tissue, where="rig")
    if run.diverged.any():
        i = int(np.flatnonzero(run.diverged)[0])
        raise PackmjError(f"rig run {f[i]:g} Hz, {A[i]:g} m: the pack's slide exceeded 0.5 m (diverged)")
    # periodicity: state at the start of the last two periods
    i1, i0 = (n_per - setup.record_periods) * S, (n_per - setup.record_periods - 1) * S
    drift = np.abs(run.u_m[:, i1] - run.u_m[:, i0])
    scale = np.maximum(np.ptp(run.u_m[:, i1:], axis=1), 1e-6)
    if np.any(drift > 1e-4 * scale) and not setup.allow_transient:
        r = int(np.argmax(drift / scale))
        raise PackmjError(f"rig run {f[r]:g} Hz, {A[r] * 1e3:g} mm: not periodic after {setup.settle_s:g} s of settling "
                          f"(period-to-period drift {drift[r] * 1e3:.3g} mm); the rig is too lightly damped: increase "
                          "the settling time")
    mc = setup.tissue.mass_kg if setup.tissue else 0.0
    rng = np.random.default_rng(setup.seed)
    rows = []
    for r in range(B):
        t_grid = run.t_s[r]
        n_rec = int(math.ceil(setup.record_periods * T[r] * setup.sample_rate_hz - 1e-9))
        ts = t_grid[i1] + np.arange(n_rec) / setup.sample_rate_hz
        ym = A[r] * np.sin(w[r] * ts)
        a_m = -A[r] * w[r] ** 2 * np.sin(w[r] * ts)
        rel = run.u_ddot_mps2[r] + run.w_ddot_mps2[r]
        a_p = a_m + CubicSpline(t_grid, rel)(ts)
        w_dd = CubicSpline(t_grid, run.w_ddot_mps2[r])(ts)
        load = (setup.mannequin_mass_kg + mc) * (a_m + G_MPS2) + mc * w_dd + m * (a_p + G_MPS2)
        chans = {"ram_disp_m": ym, "acc_mannequin_mps2": a_m, "acc_pack_mps2": a_p, "load_cell_N": load}
        if setup.noise > 0:
            for key, v in chans.items():
                chans[key] = v + rng.normal(0.0, setup.noise * np.std(v), v.shape)
        rows.append(pd.DataFrame({"run": r + 1, "frequency_hz": f[r], "amplitude_m": A[r], "time_s": ts - ts[0],
                                  **chans}))
    meta = {"format": FORMAT, "pack_mass_kg": m, "pack_inertia_kgm2": [list(x) for x in pack.inertia_kgm2],
            "pack_com_offset_m": list(pack.com_offset_m), "mannequin_mass_kg": setup.mannequin_mass_kg,
            "g_mps2": G_MPS2, "noise": setup.noise, "source": f"packmj rig simulate ({pack.source})",
            "max_period_drift_m": float(drift.max())}
    if setup.tissue:
        meta["tissue"] = [setup.tissue.k_N_per_m, setup.tissue.c_Ns_per_m, setup.tissue.mass_kg]
    return RigData(frame=pd.concat(rows, ignore_index=True), meta=meta, source="<simulated rig>")


# ------------------------------------------------------------------------------------------------ file
def _toml_value(v) -> str:
    return json.dumps(v)  # JSON scalars/lists of numbers and strings are valid TOML values


def write_rig_data(data: RigData, path: str | Path) -> None:
    """CSV (header + rows, floats with 12 significant digits) or Parquet (header in the schema metadata)."""
    path = Path(path)
    if path.suffix.lower() not in (".csv", ".parquet"):
        raise PackmjError(f"{path}: rig data is written as .csv or .parquet; got {path.suffix!r}")
    header = "".join(f"# {k} = {_toml_value(v)}\n" for k, v in data.meta.items())
    if path.suffix.lower() == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(data.frame[list(RIG_COLUMNS)], preserve_index=False)
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"packmj": header.encode()})
        write_atomic(path, lambda tmp: pq.write_table(table, tmp))
        return

    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(header)
            data.frame[list(RIG_COLUMNS)].to_csv(fh, index=False, float_format="%.12g")

    write_atomic(path, write)


def _parse_header(lines: list[str], name: str) -> dict:
    text = "\n".join(line.lstrip("#").strip() for line in lines if line.lstrip("#").strip())
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise PackmjError(f"{name}: header lines are not 'key = value' ({e})") from None


def read_rig_data(path: str | Path) -> RigData:
    """Read and validate a rig-data file (module docstring).

    Parameters
    ----------
    path : str or Path
        A .parquet file (header in the schema metadata) or, for any other suffix, a CSV with ``#`` header lines.

    Returns
    -------
    RigData
        ``frame``: exactly RIG_COLUMNS, numeric; ``meta``: the parsed header; ``source``: ``str(path)``.

    Raises
    ------
    PackmjError
        A missing or unparsable file; header lines that are not TOML ``key = value``; a missing or unknown
        column; a format other than "packmj rig data 1"; a missing header key (pack_mass_kg, pack_inertia_kgm2,
        pack_com_offset_m, mannequin_mass_kg, g_mps2) or a mass or g_mps2 out of range; a non-finite data cell;
        no rows; per run: frequency_hz or amplitude_m changing, frequency_hz <= 0, time_s not strictly
        increasing over at least 8 samples or not uniform, fewer than 2 whole periods.
    """
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise PackmjError(f"{path}: no such rig-data file")
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(b"packmj", b"").decode()
            meta = _parse_header(raw.splitlines(), name)
            df = table.to_pandas()
        else:
            with open(path, encoding="utf-8") as fh:
                lines = fh.read().splitlines()
            head = [ln for ln in lines if ln.startswith("#")]
            meta = _parse_header(head, name)
            df = pd.read_csv(path, comment="#")
    except PackmjError:
        raise
    except Exception as e:  # noqa: BLE001 - any parse failure is bad input
        raise PackmjError(f"{name}: cannot read rig data ({str(e).splitlines()[0]})") from None
    missing = [c for c in RIG_COLUMNS if c not in df.columns]
    if missing:
        raise PackmjError(f"{name}: missing column {missing[0]!r}; expected {', '.join(RIG_COLUMNS)}")
    extra = [c for c in df.columns if c not in RIG_COLUMNS]
    if extra:
        raise PackmjError(f"{name}: unknown column {extra[0]!r}; expected {', '.join(RIG_COLUMNS)}")
    if meta.get("format") != FORMAT:
        raise PackmjError(f"{name}: header 'format = \"{FORMAT}\"' missing or different ({meta.get('format')!r})")
    for key in HEADER_REQUIRED:
        if key not in meta:
            raise PackmjError(f"{name}: header key {key!r} missing (# {key} = ...)")
    unknown = [k for k in meta if k not in HEADER_REQUIRED + HEADER_INFORMATIONAL]
    if unknown:
        raise PackmjError(f"{name}: unknown header key {unknown[0]!r}; expected "
                          f"{', '.join(HEADER_REQUIRED + HEADER_INFORMATIONAL)}")
    for key, lo, hi in (("pack_mass_kg", 0.0, 500.0), ("mannequin_mass_kg", 0.0, 1000.0), ("g_mps2", 0.0, 30.0)):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < v < hi:
            raise PackmjError(f"{name}: header {key} = {v!r}: expected a number between {lo:g} and {hi:g}")
    for c in RIG_COLUMNS[1:]:
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise PackmjError(f"{name}: column {c!r}, data row {i + 1}: {str(df[c].iloc[i])!r} is not a finite number")
        df[c] = v
    if len(df) == 0:
        raise PackmjError(f"{name}: no data rows")
    for rid, g in df.groupby("run", sort=False):
        for c in ("frequency_hz", "amplitude_m"):
            if g[c].nunique() != 1:
                raise PackmjError(f"{name}: run {rid}: {c} changes within the run; expected one value per run")
        fr = float(g["frequency_hz"].iloc[0])
        if not fr > 0:
            raise PackmjError(f"{name}: run {rid}: frequency_hz = {fr}: expected > 0")
        t = g["time_s"].to_numpy()
        dt = np.diff(t)
        if len(t) < 8 or np.any(dt <= 0):
            raise PackmjError(f"{name}: run {rid}: time_s must increase over at least 8 samples")
        if np.max(np.abs(dt - dt.mean())) > 1e-3 * dt.mean():
            raise PackmjError(f"{name}: run {rid}: time_s is not uniformly sampled")
        periods = (t[-1] - t[0] + dt.mean()) * fr
        if periods < 1.999:
            raise PackmjError(f"{name}: run {rid}: {periods:.2f} periods recorded at {fr:g} Hz; expected at least 2 "
                              "whole periods of the steady state")
        for c in ("ram_disp_m", "acc_mannequin_mps2", "acc_pack_mps2"):
            if np.ptp(g[c].to_numpy()) == 0.0:
                raise PackmjError(f"{name}: run {rid}: {c} is constant ({g[c].iloc[0]:g}); expected the measured "
                                  "motion of a driven rig")
    return RigData(frame=df[list(RIG_COLUMNS)].reset_index(drop=True), meta=meta, source=str(path))
