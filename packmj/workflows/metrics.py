"""Agreement between a simulated and a measured gait-normalised curve (0 … 100 % of one stride).

Curves are (P,) arrays sampled at equally spaced instants from 0 to 100 % of the stride, the last sample (100 %)
being the end of the stride, i.e. the start of the next one (P = 101 from :func:`packmj.lab.cycles.normalise`).

Harmonics use the first P − 1 samples (the 100 % sample duplicates 0 % for a periodic curve) and
``numpy.fft.rfft``: with N = P − 1 and X_k = Σ_j x_j exp(−2πi k j / N),

    mean = X_0 / N,   amplitude_k = 2 |X_k| / N (single-sided),   phase_k = arg X_k,

so that x(p) ≈ mean + Σ_k amplitude_k cos(2π k p / 100 + phase_k) at p % of the stride. A curve delayed by δ %
has its phase_k lowered by 2π k δ / 100.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats

from packmj.errors import PackmjError

#: A harmonic with amplitude below this fraction of the curve's largest |value| counts as absent: its phase is
#: undefined (NaN) and so is any phase error involving it.
ABSENT_HARMONIC_RTOL = 1e-9


@dataclass(frozen=True)
class Harmonics:
    """Fourier description of one stride curve. k: (n,) harmonic numbers 1..n; amplitude (n,) in the curve's
    units; phase_rad (n,) in (−π, π], NaN where the harmonic is absent (see ABSENT_HARMONIC_RTOL)."""

    mean: float
    k: np.ndarray
    amplitude: np.ndarray
    phase_rad: np.ndarray
    coefficients: np.ndarray  # (n,) complex rfft coefficients X_1..X_n (unnormalised)


def _curve(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size < 4:
        raise PackmjError(f"{name}: expected a 1-D gait-normalised curve (e.g. 101 points, 0-100 %), "
                          f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise PackmjError(f"{name}: NaN/inf at {100.0 * int(np.argmin(np.isfinite(a))) / (a.size - 1):.1f} % "
                          "of the stride; expected finite values")
    return a


def _wrap(angle):
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2 * np.pi)


def _n_harmonics(n, n_samples: int) -> int:
    n_max = (n_samples - 1) // 2  # below Nyquist
    if isinstance(n, bool) or int(n) != n or not 1 <= int(n) <= n_max:
        raise PackmjError(f"n_harmonics: expected an integer 1..{n_max} for {n_samples + 1}-point curves, got {n!r}")
    return int(n)


def harmonics(curve, n: int = 8) -> Harmonics:
    """Mean and the first ``n`` stride harmonics (amplitude, phase) of a (P,) curve on 0 … 100 % (see module)."""
    x = _curve(curve, "curve")
    N = x.size - 1
    n = _n_harmonics(n, N)
    X = np.fft.rfft(x[:N])
    amp = 2.0 * np.abs(X[1:n + 1]) / N
    scale = float(np.max(np.abs(x)))
    absent = amp <= ABSENT_HARMONIC_RTOL * scale
    phase = np.where(absent, np.nan, _wrap(np.angle(X[1:n + 1])))
    return Harmonics(mean=float(X[0].real / N), k=np.arange(1, n + 1), amplitude=amp, phase_rad=phase,
                     coefficients=X[1:n + 1].copy())




def compare(sim, meas, *, n_harmonics: int = 8) -> dict:
    """Agreement of a simulated with a measured gait-normalised curve (same length P, 0 … 100 %).

    Returns a JSON-ready dict (plain floats, ints, lists, strings)::

        {"n_points": P,
         "rmse": sqrt(mean((sim - meas)^2)) over all P points, curve units,
         "nrmse": rmse / (max(meas) - min(meas)), the measured curve's range over all P points (dimensionless),
         "r": Pearson correlation (scipy.stats.pearsonr) over all P points,
         "mean_sim", "mean_meas": mean over the first P - 1 points (the k = 0 harmonic),
         "mean_difference": mean_sim - mean_meas,
         "harmonics": [{"k": 1, "amp_sim", "amp_meas", "amplitude_ratio": amp_sim / amp_meas,
                        "phase_sim_rad", "phase_meas_rad",
                        "phase_error_rad": phase_sim - phase_meas wrapped to (−π, π]}, ... up to k = n],
         "notes": [one-line explanations of every NaN / inf above]}

    Undefined values: nrmse is inf when the measured curve is constant (range 0) and rmse > 0, NaN when both are
    0; r is NaN when either curve is constant; a harmonic is absent from a curve when its amplitude is
    <= 1e-9 x that curve's max |value| (numerically zero): its phase, and the phase error, are NaN, and
    amplitude_ratio is inf if it is absent only in meas, NaN if absent in both. Each such case adds a line to
    "notes". (Python's json writes NaN / Infinity for these; strict-JSON writers should map them to null.)
    """
    s = _curve(sim, "sim")
    m = _curve(meas, "meas")
    if s.shape != m.shape:
        raise PackmjError(f"sim, meas: expected curves of equal length, got {s.size} and {m.size} points")
    n = _n_harmonics(n_harmonics, s.size - 1)
    notes: list[str] = []

    rmse = float(np.sqrt(np.mean((s - m) ** 2)))
    rng = float(np.max(m) - np.min(m))
    if rng > 0.0:
        nrmse = rmse / rng
    else:
        nrmse = math.nan if rmse == 0.0 else math.inf
        notes.append(f"nrmse: measured curve is constant (range 0), so nrmse = {nrmse} (rmse = {rmse:.6g})")

    if np.ptp(s) == 0.0 or np.ptp(m) == 0.0:
        r = math.nan
        which = " and ".join(nm for nm, c in (("sim", s), ("meas", m)) if np.ptp(c) == 0.0)
        notes.append(f"r: {which} constant, correlation undefined (NaN)")
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.ConstantInputWarning)
            r = float(stats.pearsonr(s, m).statistic)

    hs, hm = harmonics(s, n), harmonics(m, n)
    rows = []
    for i in range(n):
        k = i + 1
        a_s, a_m = float(hs.amplitude[i]), float(hm.amplitude[i])
        ps, pm = float(hs.phase_rad[i]), float(hm.phase_rad[i])
        if not math.isnan(pm):
            ratio = a_s / a_m
        else:
            ratio = math.nan if math.isnan(ps) else math.inf
        if math.isnan(ps) or math.isnan(pm):
            err = math.nan
            which = " and ".join(nm for nm, p in (("sim", ps), ("meas", pm)) if math.isnan(p))
            notes.append(f"harmonic {k}: absent in {which} (amplitude <= {ABSENT_HARMONIC_RTOL:g} x max |curve|), "
                         f"amplitude_ratio = {ratio}, phase_error_rad = nan")
        else:
            err = float(_wrap(np.angle(hs.coefficients[i] * np.conj(hm.coefficients[i]))))
        rows.append({"k": k, "amp_sim": a_s, "amp_meas": a_m, "amplitude_ratio": float(ratio),
                     "phase_sim_rad": ps, "phase_meas_rad": pm, "phase_error_rad": err})

    return {"n_points": int(s.size), "rmse": rmse, "nrmse": float(nrmse), "r": float(r),
            "mean_sim": hs.mean, "mean_meas": hm.mean, "mean_difference": hs.mean - hm.mean,
            "harmonics": rows, "notes": notes}
