"""Suspension identification: the nine parameters a1..c3 from rig data, from gait trials, or from both.

Rig, by harmonic analysis (the paper's method, its refs. [18, 19]): every run's steady state is periodic at the
ram frequency, so each measured channel is a Fourier series (least-squares harmonic fit; harmonics below the
noise floor dropped). The pack's motion relative to the mannequin follows from the two accelerometers,
u_dd = a_pack - a_mannequin, integrated harmonic by harmonic (u = u_dc - sum u_dd_k / (k w)^2, its mean u_dc
unknown: the accelerometers do not see the static sag); the suspension force on the pack is m (a_pack + g).
The suspension law, F_s = -sum_j theta_j phi_j(u, u_d, u_dd), is linear in theta; projected onto the harmonics
0..K of each run (harmonic balance) it gives 2K + 1 linear equations per run. theta is solved by bounded
linear least squares for given offsets u_dc, and the offsets (one per run) by an outer nonlinear least
squares (variable projection; the k = 0 equation of each run pins its offset).

Rig, by time-domain least squares (for comparison): the rig simulated with theta (all runs, and the Jacobian's
perturbed parameter sets, in one batch: packmj.engines.chain) until periodic, its pack acceleration compared with the
measured one sample by sample (scipy.optimize.least_squares from the harmonic estimate).

Gait (in vivo): the pack slide simulated with theta, driven by the measured trunk motion of each trial from the
measured u, u_dot at the first sample, compared with the measured u and F_py (eq. 11) after a 1 s burn-in.

Joint: the rig's harmonic-balance equations and the gait residuals stacked. Weights (stated): every residual is
divided by its noise SD, estimated from the data (rig: per run, from the harmonic-fit residual; gait: per trial
and channel, the RMS residual of a first fit), so each block enters as in maximum likelihood.

Uncertainty: covariance s^2 (J^T J)^-1 at the solution (J over theta and the nuisance offsets; s^2 the
residual variance), correlations, and a diagnosis: a parameter is *poorly determined* when its SD exceeds
1/3 of |estimate| (so a determined one is within 10 % at 3 SD); the weakest directions of the scaled
J^T J are named by their dominant parameters; for the rig, candidate extra runs (frequency x amplitude) are
ranked by how much they would shrink the poorly determined parameters' SD (linearised, same noise).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.fft
import scipy.linalg
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares, lsq_linear

from packmj.engines.base import half_step_grid
from packmj.engines.chain import integrate
from packmj.errors import PackmjError
from packmj.files import check_not_inputs, json_safe, write_all_atomic
from packmj.lab.cycles import find_cycles
from packmj.lab.measured import measure_trial_pack
from packmj.model.frames import forcing_terms
from packmj.model.pack import G_MPS2, PARAM_NAMES, PARAM_UNITS, Pack, Suspension, pack_to_toml, theta_of
from packmj.workflows.rig import MAX_ACCEL_G, RigData, RigSetup, simulate_rig

#: Relative SD above which a parameter is reported as poorly determined (10 % at 3 SD).
POOR_REL_SD = 0.1 / 3.0
#: |c1| above this fraction of the pack mass is reported as implausible (the default pack: 0.8 kg of 11.5 kg).
C1_PLAUSIBLE_FRACTION = 0.5
#: Typical magnitude of each parameter (for scaling only).
THETA_SCALE = np.array([5e3, 1e4, 1e5, 100.0, 30.0, 5.0, 1.0, 0.05, 1e-3])
#: Bounds that keep a suspension valid (a1 > 0; a3, b1, b3, c2, c3 >= 0); a2, b2, c1 free (checked after).
LOWER = np.array([1e-6, -np.inf, 0.0, 0.0, -np.inf, 0.0, -np.inf, 0.0, 0.0])
UPPER = np.full(9, np.inf)
#: Most harmonics used per rig run.
K_MAX = 30
#: A harmonic is kept when its amplitude exceeds this many SDs of its estimate (noise floor).
HARMONIC_SNR = 4.0
#: Phase points per period for the harmonic-balance projection.
N_PHASE = 512
#: A record is fitted by its FFT (whole periods, uniform samples) when the highest harmonic's phase at every sample
#: is within this of an exactly whole-period uniform grid's, rad (the times' rounding: ~1e-12 rad); else by lstsq.
WHOLE_PERIOD_PHASE_TOL_RAD = 1e-10


def regressors(u, ud, udd) -> np.ndarray:
    """phi (..., 9): [u, sgn(u)u^2, u^3, u_d, ..., u_dd^3]; the law is F_s = -phi @ theta."""
    cols = []
    for x in (u, ud, udd):
        cols += [x, np.sign(x) * x * x, x ** 3]
    return np.stack(cols, axis=-1)


def _harmonic_basis(t, w, K):
    """Columns [1, cos(w t), sin(w t), ..., cos(K w t), sin(K w t)] at the times t (s), w in rad/s: (len(t), 2K+1)."""
    cols = [np.ones_like(t)]
    for k in range(1, K + 1):
        cols += [np.cos(k * w * t), np.sin(k * w * t)]
    return np.stack(cols, axis=-1)


def _whole_periods(t, f_hz: float, K: int) -> int:
    """P when the sample times t (s) are uniform and span exactly P whole periods of f_hz (N samples, N dt = P / f:
    the last sample one interval before the period's end), else 0. Exactly: the phase of harmonic K at every
    sample is within WHOLE_PERIOD_PHASE_TOL_RAD of that grid's, and K P < N / 2 (no harmonic aliases onto another)."""
    n = len(t)
    if n < 2:
        return 0
    p = round(n * f_hz * (t[-1] - t[0]) / (n - 1))
    if p < 1 or 2 * K * p >= n:
        return 0
    grid_s = t[0] + np.arange(n) * (p / (n * f_hz))
    return p if K * 2 * math.pi * f_hz * float(np.max(np.abs(t - grid_s))) <= WHOLE_PERIOD_PHASE_TOL_RAD else 0


def _fourier_fit(t, y, f_hz: float, K: int):
    """Least-squares Fourier series of samples y at times t, harmonics 0..K of f_hz.

    Over whole periods sampled uniformly (``_whole_periods``) the basis columns are orthogonal, so the
    least-squares coefficients are the projections, read off the record's FFT at the bins that are multiples of
    the number of periods; otherwise (e.g. 667 samples of a 3 Hz run at 500 Hz: 4.002 periods) the dense least
    squares over the same samples.

    Parameters
    ----------
    t : (N,) array
        Sample times, s.
    y : (N,) or (N, M) array
        Samples (M channels in columns).
    f_hz : float
        Fundamental frequency, Hz.
    K : int
        Highest harmonic.

    Returns
    -------
    coef : (2K+1,) or (2K+1, M) array
        [c0, a1, b1, ..., aK, bK]: y ~ c0 + sum_k a_k cos(2 pi k f t) + b_k sin(2 pi k f t).
    fitted : array shaped like y
        The series at the sample times (y minus the fit's residual).
    """
    P = _whole_periods(t, f_hz, K)
    if not P:
        X = _harmonic_basis(t, 2 * math.pi * f_hz, K)
        coef = scipy.linalg.lstsq(X, y, lapack_driver="gelsy")[0]
        return coef, X @ coef
    n = len(t)
    spec = scipy.fft.rfft(y, axis=0)
    bins = P * np.arange(1, K + 1)
    kept = np.zeros_like(spec)
    kept[0], kept[bins] = spec[0], spec[bins]
    fitted = scipy.fft.irfft(kept, n=n, axis=0)
    # a_k - i b_k = (2 / N) Y[k P] exp(-i k w t0): the FFT's phase is relative to the first sample
    rot = np.exp(-1j * 2 * math.pi * f_hz * t[0] * np.arange(1, K + 1))
    cplx = (2.0 / n) * spec[bins] * (rot if spec.ndim == 1 else rot[:, None])
    coef = np.empty((2 * K + 1,) + spec.shape[1:])
    coef[0], coef[1::2], coef[2::2] = spec[0].real / n, cplx.real, -cplx.imag
    return coef, fitted


@dataclass(frozen=True)
class RunSeries:
    """One rig run as Fourier series at its frequency: coefficients [c0, a1, b1, ..., aK, bK]."""

    run: object
    f_hz: float
    amp_m: float
    K: int
    acc_pack: np.ndarray
    acc_rel: np.ndarray
    sigma_acc_pack: float      # noise SD of the pack accelerometer (fit residual), m/s^2
    keep: np.ndarray           # (K,) bool: harmonics above the noise floor
    n_samples: int
    t: np.ndarray = field(repr=False)
    acc_pack_samples: np.ndarray = field(repr=False)
    acc_mannequin_samples: np.ndarray = field(repr=False)
    sigma_acc_mannequin: float = 0.0

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.f_hz

    def signals(self, u_dc: float, n_phase: int = N_PHASE):
        """u, u_dot, u_ddot, a_pack on a phase grid of one period (kept harmonics only): (tau, u, ud, udd, ap)."""
        tau, u_ac, ud, udd, ap = self._ac(n_phase)
        return tau, u_dc + u_ac, ud, udd, ap

    def _ac(self, n_phase: int):
        key = ("_ac", n_phase)
        cached = self.__dict__.get("_cache", {})
        if key in cached:
            return cached[key]
        w = self.omega
        tau = np.arange(n_phase) / (n_phase * self.f_hz)
        k = np.flatnonzero(self.keep) + 1
        ph = np.outer(k * w, tau)
        c, s = np.cos(ph), np.sin(ph)
        a, b = self.acc_rel[2 * k - 1], self.acc_rel[2 * k]
        kw = (k * w)[:, None]
        udd = a @ c + b @ s
        u_ac = -((a[:, None] * c + b[:, None] * s) / kw ** 2).sum(axis=0)
        ud = ((a[:, None] * s - b[:, None] * c) / kw).sum(axis=0)
        ap = self.acc_pack[0] + self.acc_pack[2 * k - 1] @ c + self.acc_pack[2 * k] @ s
        out = (tau, u_ac, ud, udd, ap)
        object.__setattr__(self, "_cache", {**cached, key: out})
        return out


def _noise_sd(x: np.ndarray) -> float:
    """White-noise SD of a smooth signal from its second differences (the signal's part is negligible at the
    sample rate): var(d2) = 6 sigma^2."""
    d2 = np.diff(x, 2)
    return float(np.median(np.abs(d2 - np.median(d2))) * 1.4826 / math.sqrt(6.0))


def rig_series(data: RigData, *, k_max: int = K_MAX) -> list[RunSeries]:
    """Fourier series of every run of the rig data, with its noise SD and the harmonics above the noise floor.

    Each run's two accelerometers are fitted by least squares with harmonics 0..K of the run's frequency,
    K = min(k_max, floor(0.45 f_s / f)), over all its samples (``_fourier_fit``: the FFT when the record is whole
    periods, else dense least squares).

    Parameters
    ----------
    data : RigData
        The rig measurements (every run in steady state, recorded over whole periods).
    k_max : int
        Most harmonics per run.

    Returns
    -------
    list of RunSeries
        One per run, in file order.

    Raises
    ------
    PackmjError
        A run is not periodic: a decaying transient, the two halves of the record disagree, or fewer than 1.9
        periods.
    """
    return [_run_series(data.source, rid, f, A, g, k_max) for rid, f, A, g in data.runs()]


def _run_series(name: str, rid, f: float, A: float, g, k_max: int) -> RunSeries:
    """RunSeries of one run (``rig_series``): g the run's rows of the rig data."""
    t = g["time_s"].to_numpy()
    ap = g["acc_pack_mps2"].to_numpy()
    am = g["acc_mannequin_mps2"].to_numpy()
    fs = 1.0 / np.mean(np.diff(t))
    K = int(max(1, min(k_max, math.floor(0.45 * fs / f))))
    coef, fitted = _fourier_fit(t, np.column_stack([ap, am]), f, K)
    cp, cm = coef.T
    res_p = ap - fitted[:, 0]
    res_m = am - fitted[:, 1]
    dof = max(1, len(t) - (2 * K + 1))
    sp = float(np.sqrt(np.sum(res_p ** 2) / dof))
    sm = float(np.sqrt(np.sum(res_m ** 2) / dof))
    _check_periodic(name, rid, f, t, ap, sp)
    crel = cp - cm
    sig_c = math.sqrt(sp ** 2 + sm ** 2) * math.sqrt(2.0 / len(t))
    amps = np.hypot(crel[1::2], crel[2::2])
    amps_p = np.hypot(cp[1::2], cp[2::2])
    floor = HARMONIC_SNR * sig_c
    keep = (amps > floor) | (amps_p > HARMONIC_SNR * sp * math.sqrt(2.0 / len(t)))
    if sig_c == 0.0:
        keep = amps > 1e-12 * max(amps.max(), 1e-300)
    keep[0] = True
    return RunSeries(run=rid, f_hz=f, amp_m=A, K=K, acc_pack=cp, acc_rel=crel, sigma_acc_pack=sp, keep=keep,
                     n_samples=len(t), t=t, acc_pack_samples=ap, acc_mannequin_samples=am, sigma_acc_mannequin=sm)


def _check_periodic(name: str, rid, f: float, t, ap, sp: float) -> None:
    """Refuse a run whose pack acceleration ap(t) is not periodic (sp: its harmonic fit's residual SD)."""
    # periodicity: fundamental of the pack accelerometer in each half of the record
    half = len(t) // 2
    amp = []
    for sl in (slice(0, half), slice(half, None)):
        c = _fourier_fit(t[sl], ap[sl], f, 1)[0]
        amp.append(np.hypot(c[1], c[2]))
    per = (t[-1] - t[0]) * f
    se = sp * math.sqrt(2.0 / max(half, 1)) * 3.0
    # a decaying transient: successive periods differ more at the start than at the end of the record
    T = 1.0 / f
    n_per = int(np.floor((t[-1] - t[0]) * f + 1e-6))
    if n_per >= 3:
        ph = t[0] + np.linspace(0.0, T, 64, endpoint=False)
        d_first = np.interp(ph + T, t, ap) - np.interp(ph, t, ap)
        d_last = np.interp(ph + (n_per - 1) * T - 1e-9, t, ap) - np.interp(ph + (n_per - 2) * T, t, ap)
        r_first, r_last = float(np.sqrt(np.mean(d_first ** 2))), float(np.sqrt(np.mean(d_last ** 2)))
        floor = 3.0 * math.sqrt(2.0) * _noise_sd(ap) + 1e-6 * float(np.std(ap))
        if r_first > 2.0 * r_last + floor:
            raise PackmjError(f"{name}: run {rid} ({f:g} Hz): not periodic: successive periods differ by "
                              f"{r_first:.3g} m/s^2 RMS at the start of the record and {r_last:.3g} at its end "
                              "(a decaying transient); record the steady state only")
    if abs(amp[0] - amp[1]) > 0.02 * max(amp) + se or per < 1.9:
        raise PackmjError(f"{name}: run {rid} ({f:g} Hz): not periodic: the pack acceleration's fundamental is "
                          f"{amp[0]:.3g} m/s^2 in the first half of the record and {amp[1]:.3g} in the second; "
                          "record the steady state (whole periods after the transient)")


# ------------------------------------------------------------------------------------------- results
@dataclass
class FitResult:
    """An identification: theta (9,), its covariance, diagnosis, residuals, and the pack it gives."""

    method: str
    theta: np.ndarray
    cov: np.ndarray
    held: np.ndarray                      # (9,) bool: held at the base value (not fitted)
    pack: Pack
    residuals: list = field(default_factory=list)      # per run / trial / cycle dicts
    nuisance: dict = field(default_factory=dict)       # e.g. rig offsets u_dc per run
    diagnosis: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    @property
    def sd(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @property
    def poorly_determined(self) -> list[str]:
        return list(self.diagnosis.get("poorly_determined", []))

    def report(self) -> dict:
        sd = self.sd
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = self.cov / np.outer(sd, sd)
        params = {}
        for i, (n, unit) in enumerate(zip(PARAM_NAMES, PARAM_UNITS)):
            rel = sd[i] / abs(self.theta[i]) if self.theta[i] != 0 else math.inf
            params[n] = {"value": float(self.theta[i]), "sd": float(sd[i]), "rel_sd": float(rel), "unit": unit,
                         "determined": bool(n not in self.poorly_determined and not self.held[i]),
                         "held": bool(self.held[i])}
        return {"method": self.method, "parameters": params,
                "correlation": {"order": list(PARAM_NAMES),
                                "matrix": [[_jf(x) for x in row] for row in np.nan_to_num(corr, nan=0.0)]},
                "diagnosis": self.diagnosis, "residuals": self.residuals, "nuisance": self.nuisance,
                "info": self.info, "warnings": self.warnings}


def _jf(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _pack_with(base: Pack, theta: np.ndarray, source: str) -> Pack:
    s = Suspension(a=tuple(theta[0:3]), b=tuple(theta[3:6]), c=tuple(theta[6:9]))
    return replace(base, suspension=s, source=source)


def _scales(theta, free, n_nuisance: int, nuisance_scale: float = 0.01) -> np.ndarray:
    """Column scales: |estimate| (typical magnitude where 0) for free parameters, then the nuisance unknowns."""
    th = theta[free]
    return np.concatenate([np.where(th != 0, np.abs(th), THETA_SCALE[free]), np.full(n_nuisance, nuisance_scale)])


def _diagnose(J: np.ndarray, theta: np.ndarray, cov: np.ndarray, free: np.ndarray) -> dict:
    """Poorly determined parameters and the weakest parameter combinations (scaled J^T J eigenvectors)."""
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    poor = [PARAM_NAMES[i] for i in range(9) if free[i] and (theta[i] == 0 or sd[i] > POOR_REL_SD * abs(theta[i]))]
    idx = np.flatnonzero(free)
    scale = np.where(theta[idx] != 0, np.abs(theta[idx]), THETA_SCALE[idx])
    Js = J[:, : len(idx)] * scale
    sv, Vt = np.linalg.svd(Js, full_matrices=False)[1:]
    weak = []
    for j in np.argsort(sv)[:3]:
        v = Vt[j]
        order = np.argsort(-np.abs(v))[:3]
        weak.append({"singular_value": float(sv[j] / sv.max()),
                     "combination": {PARAM_NAMES[idx[k]]: float(v[k]) for k in order}})
    return {"poorly_determined": poor, "weakest_directions": weak,
            "condition_number": float(sv.max() / max(sv.min(), 1e-300)),
            "rel_sd": {PARAM_NAMES[i]: float(sd[i] / abs(theta[i])) if theta[i] else None for i in idx}}


def _covariance(J: np.ndarray, r: np.ndarray, n_par: int, scale: np.ndarray | None = None):
    """Covariance s^2 (J^T J)^-1 of the first n_par unknowns, from the SVD of the column-scaled J (no
    truncation: a direction the data do not see gets a huge variance, not a hidden zero), and s^2."""
    dof = max(1, len(r) - J.shape[1])
    s2 = float(r @ r) / dof
    d = np.ones(J.shape[1]) if scale is None else np.asarray(scale, dtype=float)
    C, _ = _cov_unit(J, d)
    return C[:n_par, :n_par] * s2, s2


# --------------------------------------------------------------------------- rig: harmonic balance
class _RigHB:
    """Harmonic-balance equations of all runs: rows of w_r * P_r [phi_r(u_dc) theta + F_r]."""

    def __init__(self, series: list[RunSeries], mass_kg: float, g: float = G_MPS2):
        self.series, self.m, self.g = series, mass_kg, g
        self.P = []
        self.sig = []
        for s in series:
            tau = np.arange(N_PHASE) / (N_PHASE * s.f_hz)
            ks = [0] + [k for k in range(1, s.K + 1) if s.keep[k - 1]]
            cols = [np.ones(N_PHASE) / N_PHASE]
            for k in ks[1:]:
                cols += [2 * np.cos(k * s.omega * tau) / N_PHASE, 2 * np.sin(k * s.omega * tau) / N_PHASE]
            self.P.append(np.stack(cols))                       # (2K'+1, N_PHASE): grid -> coefficients
            sigF = mass_kg * s.sigma_acc_pack * math.sqrt(2.0 / s.n_samples)
            self.sig.append(sigF)
        self.floor = 1e-9 * max(self.m * np.max(np.abs(s.acc_pack[1:])) for s in series)
        self.w = [1.0 / max(sg, self.floor) for sg in self.sig]
        self.ks = [[0] + [k for k in range(1, s.K + 1) if s.keep[k - 1]] for s in series]

    @property
    def w(self) -> list:
        """Per-run equation weights (a scalar or a column per run); setting them drops the cached blocks."""
        return self._w

    @w.setter
    def w(self, weights: list) -> None:
        self._w = weights
        self._weighted = [None] * len(self.series)     # per run: (w_r P_r, b_r), b_r = -w_r P_r F_r
        self._blocks = [{} for _ in self.series]        # per run: {u_dc: (A_r = w_r P_r phi_r, u_r)}, the last two
        self._stacked = None

    def _block(self, r: int, ud0: float):
        """(A_r, b_r, w_r P_r, u_r) of run r at the offset ud0 (m), as ``system`` stacks them (cached)."""
        if self._weighted[r] is None:
            s, P, w = self.series[r], self.P[r], self.w[r]
            F = self.m * (s.signals(0.0)[4] + self.g)  # the pack acceleration does not depend on the offset
            self._weighted[r] = (w * P, -w * P @ F)
        wP, b_r = self._weighted[r]
        cache, key = self._blocks[r], float(ud0)
        if key in cache:
            cache[key] = cache.pop(key)  # the most recent last
        else:
            _, u, ud, udd, _ = self.series[r].signals(ud0)
            if len(cache) >= 2:
                del cache[next(iter(cache))]
            cache[key] = (wP @ regressors(u, ud, udd), u)
        A_r, u = cache[key]
        return A_r, b_r, wP, u

    def set_noise_weights(self, theta: np.ndarray, u_dc: np.ndarray) -> None:
        """Per-equation weights from the noise propagated through the law (errors in variables, linearised):
        the k-th harmonic's residual moves by m dp_k + Z_k (dp_k - dm_k) with Z_k = c1 - K/(k w)^2 + i b_eff/(k w)
        (K: tangent stiffness at the run's offset); dp, dm the accelerometers' coefficient noise."""
        a1, a2, a3, b1, _, _, c1, _, _ = theta
        weights = []
        for s, ks, ud0 in zip(self.series, self.ks, u_dc):
            c = math.sqrt(2.0 / s.n_samples)
            sp, sm = s.sigma_acc_pack * c, s.sigma_acc_mannequin * c
            rows = [(self.m + c1) * sp / math.sqrt(2.0)]  # k = 0 (the offset is an unknown)
            Kt = a1 + 2 * a2 * abs(ud0) + 3 * a3 * ud0 * ud0
            for k in ks[1:]:
                kw = k * s.omega
                Z = complex(c1 - Kt / kw ** 2, b1 / kw)
                sd = math.sqrt(abs(self.m + Z) ** 2 * sp ** 2 + abs(Z) ** 2 * sm ** 2)
                rows += [sd, sd]
            weights.append(1.0 / np.maximum(np.array(rows), self.floor)[:, None])
        self.w = weights

    def system(self, u_dc: np.ndarray):
        """(A, b, dA/du_dc blocks): equations A theta = b.

        The stacked system of the previous call is kept and only the runs whose offset changed are rebuilt: the
        offsets' finite differences move one run at a time, and rebuilding every run for each of them made the
        harmonic identification's cost grow with the square of the number of runs."""
        u_dc = np.asarray(u_dc, dtype=float)
        if self._stacked is None:
            blocks = [self._block(r, ud0) for r, ud0 in enumerate(u_dc)]
            self._rows = np.cumsum([0] + [blk[0].shape[0] for blk in blocks])
            self._stacked = (np.vstack([blk[0] for blk in blocks]), np.concatenate([blk[1] for blk in blocks]),
                             u_dc.copy(), [blk[2:] for blk in blocks])
        A, b, cur, D = self._stacked
        for r in np.flatnonzero(u_dc != cur):
            A_r, _, wP, u = self._block(r, u_dc[r])
            A[self._rows[r]:self._rows[r + 1]] = A_r
            cur[r], D[r] = u_dc[r], (wP, u)
        return A.copy(), b.copy(), list(D)

    def solve_theta(self, u_dc, free, base):
        A, b, _ = self.system(u_dc)
        b = b - A[:, ~free] @ base[~free]
        Af = A[:, free]
        col = np.linalg.norm(Af, axis=0)
        col[col == 0] = 1.0
        res = lsq_linear(Af / col, b, bounds=(LOWER[free] * col, UPPER[free] * col), method="bvls",
                         lsmr_tol="auto", max_iter=2000)
        th = base.copy()
        th[free] = res.x / col
        return th, A @ th - (b + A[:, ~free] @ base[~free])

    def jacobian(self, theta, u_dc):
        """Full Jacobian of the equations over [theta, u_dc]."""
        A, _, D = self.system(u_dc)
        Jd = np.zeros((A.shape[0], len(u_dc)))
        row = 0
        a1, a2, a3 = theta[0:3]
        for r, (WP, u) in enumerate(D):
            dFe = a1 + 2 * a2 * np.abs(u) + 3 * a3 * u * u
            n = WP.shape[0]
            Jd[row:row + n, r] = WP @ dFe
            row += n
        return np.hstack([A, Jd])


def identify_rig_harmonic(data: RigData, *, base: Pack | None = None, fix=(), k_max: int = K_MAX) -> FitResult:
    """Harmonic-balance identification of the nine parameters from rig data (module docstring)."""
    t0 = time.perf_counter()
    series = rig_series(data, k_max=k_max)
    m = data.pack_mass_kg
    g = float(data.meta.get("g_mps2", G_MPS2))
    freqs = sorted({round(s.f_hz, 9) for s in series})
    if len(series) < 3 or len(freqs) < 2:
        raise PackmjError(f"{data.source}: {len(series)} run(s) at {len(freqs)} frequency(ies): too few to identify 9 "
                          "parameters; expected at least 3 runs at 2 or more frequencies (e.g. 6 frequencies x 2 "
                          "amplitudes)")
    if fix and base is None:
        raise PackmjError("--fix needs the values to hold the fixed parameters at: give a base pack (--pack)")
    base_pack = base or _base_pack_from_meta(data)
    if abs(base_pack.mass_kg - m) > 1e-6 * m:
        raise PackmjError(f"{data.source}: the rig's pack weighed {m:g} kg but the base pack says "
                          f"{base_pack.mass_kg:g} kg; a suspension fitted with one mass does not belong to the other")
    base_th = theta_of(base_pack.suspension)
    free = np.array([n not in fix for n in PARAM_NAMES])
    if not free.any():
        raise PackmjError("every parameter is fixed (--fix); nothing to identify")
    hb = _RigHB(series, m, g)
    n_eq = sum(2 * len(k) - 1 for k in hb.ks)
    n_unk = int(free.sum()) + len(series)
    if n_eq < n_unk + max(5, n_unk // 2):
        raise PackmjError(f"{data.source}: {n_eq} harmonic-balance equations for {n_unk} unknowns ({int(free.sum())} "
                          f"parameters + {len(series)} run offsets): too few to identify; add runs (other "
                          "frequencies and amplitudes) or lower the noise so that more harmonics stand out")
    # start: linear law (a1, b1, c1) on the oscillating part with u_dc = 0, then u_dc = -m g / a1
    lin = free & np.isin(np.arange(9), [0, 3, 6])
    th0, _ = hb.solve_theta(np.zeros(len(series)), lin, np.where(lin, 0.0, 0.0))
    a1 = th0[0] if th0[0] > 0 else 5e3
    u0 = np.full(len(series), -m * g / a1)

    def vp(u_dc):
        return hb.solve_theta(u_dc, free, np.where(free, 0.0, base_th))[1]

    sol = least_squares(vp, u0, x_scale=np.full(len(series), 0.01), xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=200)
    if any(s.sigma_acc_pack > 0 for s in series):  # second pass: noise propagated through the law
        th1, _ = hb.solve_theta(sol.x, free, np.where(free, 0.0, base_th))
        hb.set_noise_weights(th1, sol.x)
        sol = least_squares(vp, sol.x, x_scale=np.full(len(series), 0.01), xtol=1e-14, ftol=1e-14, gtol=1e-14,
                            max_nfev=200)
    u_dc = sol.x
    theta, r = hb.solve_theta(u_dc, free, np.where(free, 0.0, base_th))
    J = hb.jacobian(theta, u_dc)
    Jf = np.hstack([J[:, :9][:, free], J[:, 9:]])
    cov_f, s2 = _covariance(Jf, r, int(free.sum()), _scales(theta, free, len(u_dc)))
    cov = np.zeros((9, 9))
    cov[np.ix_(free, free)] = cov_f
    diag = _diagnose(Jf, theta, cov, free)
    fit = _finish("rig harmonic balance", theta, cov, ~free, base_pack, diag, data.source)
    fit.nuisance = {"u_dc_m": {str(s.run): float(x) for s, x in zip(series, u_dc)}}
    fit.residuals = _rig_residuals(series, theta, u_dc, m, g)
    if s2 > 10.0 and any(x.sigma_acc_pack > 0 for x in series):
        fit.warnings.append(f"lack of fit: the residuals are {math.sqrt(s2):.1f}x the propagated sensor noise; the "
                            "suspension law does not describe these data (e.g. soft tissue on the mannequin, or "
                            "runs not in steady state): the SDs are scaled up accordingly")
    fit.info.update({"runs": len(series), "equations": int(len(r)), "harmonics_per_run":
                     {str(s.run): int(s.keep.sum()) for s in series}, "residual_variance": s2,
                     "time_s": time.perf_counter() - t0})
    if diag["poorly_determined"]:
        fit.diagnosis["recommended_runs"] = recommend_runs(fit, series, m, g)
    return fit


def _base_pack_from_meta(data: RigData) -> Pack:
    """A pack with the rig file's mass, inertia and d, and a placeholder suspension (replaced by the fit)."""
    meta = data.meta
    try:
        return Pack(mass_kg=meta["pack_mass_kg"], inertia_kgm2=tuple(tuple(r) for r in meta["pack_inertia_kgm2"]),
                    com_offset_m=tuple(meta["pack_com_offset_m"]),
                    suspension=Suspension(a=(5e3, 0, 0), b=(100.0, 0, 0), c=(0.0, 0, 0)), source=data.source)
    except (PackmjError, TypeError, ValueError) as e:
        raise PackmjError(f"{data.source}: header pack constants are not a valid pack ({e})") from None


def _finish(method, theta, cov, held, base_pack, diag, source) -> FitResult:
    warnings = []
    try:
        pack = _pack_with(base_pack, theta, f"identified ({method}) from {source}")
    except PackmjError as e:
        # a2/b2 outside the valid region: the fit is not a usable suspension; say so, keep the numbers
        warnings.append(f"the estimate is not a valid suspension ({e}); the pack file is not written")
        pack = None
    if diag["poorly_determined"]:
        warnings.append("poorly determined (3 SD > 10 % of the estimate): " + ", ".join(diag["poorly_determined"]))
    c1, m = float(theta[6]), base_pack.mass_kg
    if not held[6] and abs(c1) > C1_PLAUSIBLE_FRACTION * m:
        warnings.append(f"implausible: c1 = {c1:.3g} kg is {100 * abs(c1) / m:.0f} % of the {m:g} kg pack (a "
                        "suspension's inertial coupling is a small part of the pack's mass); the law may be absorbing "
                        "an effect it lacks (packmj discover looks for one)")
    return FitResult(method=method, theta=theta, cov=cov, held=held, pack=pack, diagnosis=diag, warnings=warnings)


def _rig_residuals(series, theta, u_dc, m, g) -> list[dict]:
    out = []
    for s, ud0 in zip(series, u_dc):
        _, u, ud, udd, ap = s.signals(ud0)
        F = m * (ap + g)
        Fm = -(regressors(u, ud, udd) @ theta)
        rng = np.ptp(F)
        out.append({"run": str(s.run), "frequency_hz": s.f_hz, "amplitude_m": s.amp_m,
                    "rms_N": float(np.sqrt(np.mean((Fm - F) ** 2))), "nrmse": float(np.sqrt(np.mean((Fm - F) ** 2))
                                                                              / rng) if rng else None,
                    "harmonics": int(s.keep.sum())})
    return out


# ------------------------------------------------------------------------- rig: time-domain (simulation)
def _rig_forcing(f, A, S, n_per, g=G_MPS2):
    w = 2 * np.pi * np.asarray(f)
    h = 1.0 / (np.asarray(f) * S)
    k = np.arange(2 * n_per * S + 1)
    th = 0.5 * h[:, None] * k[None, :]
    return -np.asarray(A)[:, None] * w[:, None] ** 2 * np.sin(w[:, None] * th) + g, h


def simulate_rig_pack_acc(thetas: np.ndarray, mass_kg: float, f, A, t_samples: list, *, S: int = 256,
                          settle_s: float = 2.0, x0=None, g: float = G_MPS2):
    """Steady-state pack accelerations at each run's sample times for many parameter sets at once.

    thetas (P,9); runs f, A (R,); t_samples: R arrays of record times (t = 0 at a ram zero crossing, rising).
    Returns (P, R) list of arrays, and the final offsets u_dc (P,R).
    """

    P, R = len(thetas), len(f)
    f = np.asarray(f, float)
    n_rec = [int(math.ceil(ts[-1] * fr)) + 1 for ts, fr in zip(t_samples, f)]
    n_per = int(max(3, math.ceil(settle_s * f.max()))) + max(n_rec)
    A0, h = _rig_forcing(f, A, S, n_per, g)
    th = np.repeat(thetas, R, axis=0)
    A0 = np.tile(A0, (P, 1))
    hh = np.tile(h, P)
    if x0 is None:
        x0 = np.zeros((P * R, 2))
        x0[:, 0] = -mass_kg * g / np.maximum(th[:, 0], 1.0)
    run = integrate(th, mass_kg, A0, 0.0, hh, x0, where="rig fit")
    out = [[None] * R for _ in range(P)]
    udc = np.zeros((P, R))
    for p in range(P):
        for r in range(R):
            b = p * R + r
            start = (n_per - n_rec[r]) * S
            tg = run.t_s[b, start:] - run.t_s[b, start]
            am = -A[r] * (2 * np.pi * f[r]) ** 2 * np.sin(2 * np.pi * f[r] * t_samples[r])
            rel = CubicSpline(tg, run.u_ddot_mps2[b, start:])(t_samples[r]) if np.isfinite(run.u_m[b, -1]) \
                else np.full(len(t_samples[r]), np.nan)
            out[p][r] = am + rel
            udc[p, r] = float(np.mean(run.u_m[b, -S:]))
    return out, udc


def identify_rig_time_domain(data: RigData, *, start: FitResult | None = None, fix=(), max_nfev: int = 30) -> FitResult:
    """Output-error least squares on the pack accelerometer, from the harmonic estimate (for comparison)."""
    t0 = time.perf_counter()
    start = start or identify_rig_harmonic(data, fix=fix)
    series = rig_series(data)
    m = data.pack_mass_kg
    g_rig = float(data.meta.get("g_mps2", G_MPS2))
    f = np.array([s.f_hz for s in series])
    # record times relative to a rising zero crossing of the ram (the simulator's phase); from the ram channel
    ts, meas, sig, A = [], [], [], []
    for (rid, fr, amp, g), s in zip(data.runs(), series):
        t = g["time_s"].to_numpy()
        X = _harmonic_basis(t, s.omega, 1)
        c, *_ = np.linalg.lstsq(X, g["ram_disp_m"].to_numpy(), rcond=None)
        phase = math.atan2(c[1], c[2]) % (2 * math.pi)  # ram = amp sin(w t + phase), phase in [0, 2 pi)
        A.append(float(np.hypot(c[1], c[2])))             # the measured ram amplitude
        ts.append(t + phase / s.omega)
        meas.append(g["acc_pack_mps2"].to_numpy())
        sig.append(max(s.sigma_acc_pack, 1e-9 * np.ptp(meas[-1])))
    A = np.array(A)
    free = ~start.held & np.array([n not in fix for n in PARAM_NAMES])
    base = start.theta.copy()
    scale = np.where(base[free] != 0, np.abs(base[free]), THETA_SCALE[free])

    def thetas_of(xs):
        th = np.tile(base, (len(xs), 1))
        th[:, free] = np.asarray(xs) * scale
        return th

    def resid_many(xs):
        sims, _ = simulate_rig_pack_acc(thetas_of(xs), m, f, A, ts, g=g_rig)
        return [np.concatenate([(sp - mp) / sg for sp, mp, sg in zip(sims_p, meas, sig)]) for sims_p in sims]

    cache = {}

    def fun(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = resid_many([x])[0]
        return cache[key]

    def jac(x):
        eps = 1e-6
        xs = [x] + [x + eps * np.eye(len(x))[i] for i in range(len(x))]
        rs = resid_many(xs)
        return np.column_stack([(ri - rs[0]) / eps for ri in rs[1:]])

    lo, hi = LOWER[free] / scale, UPPER[free] / scale
    x0 = np.clip(base[free] / scale, lo + 1e-12, hi)
    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale=1.0, max_nfev=max_nfev, xtol=1e-10, ftol=1e-12)
    theta = thetas_of([sol.x])[0]
    stopped = sol.status == 0
    J = sol.jac / scale
    cov_f, s2 = _covariance(J, sol.fun, int(free.sum()), scale)
    cov = np.zeros((9, 9))
    cov[np.ix_(free, free)] = cov_f
    diag = _diagnose(J, theta, cov, free)
    fit = _finish("rig time-domain least squares", theta, cov, ~free, start.pack or _base_pack_from_meta(data), diag,
                  data.source)
    sims, _ = simulate_rig_pack_acc(theta[None], m, f, A, ts, g=g_rig)
    fit.residuals = [{"run": str(s.run), "frequency_hz": s.f_hz, "amplitude_m": s.amp_m,
                      "rms_acc_pack_mps2": float(np.sqrt(np.mean((sp - mp) ** 2))),
                      "nrmse": float(np.sqrt(np.mean((sp - mp) ** 2)) / np.ptp(mp))}
                     for s, sp, mp in zip(series, sims[0], meas)]
    if stopped:
        fit.warnings.append(f"time-domain fit stopped after {sol.nfev} evaluations before converging")
    fit.info.update({"runs": len(series), "evaluations": int(sol.nfev), "status": sol.message,
                     "residual_variance": s2, "time_s": time.perf_counter() - t0})
    return fit


# ---------------------------------------------------------------------------- experiment design (rig)
def candidate_runs(max_accel_g: float = MAX_ACCEL_G):
    freqs = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0]
    out = []
    for fr in freqs:
        cap = max_accel_g * G_MPS2 / (2 * math.pi * fr) ** 2
        out += [(fr, min(0.03, cap)), (fr, 0.4 * min(0.03, cap))]
    return out


def recommend_runs(fit: FitResult, series, m, g, n_best: int = 3) -> list[dict]:
    """Extra rig runs that would best determine the poorly determined parameters (linearised design).

    Each candidate (frequency x amplitude, ``candidate_runs``) is simulated with the estimate; its
    harmonic-balance rows, with the harmonics that would stand above the data's noise floor and weighted by the
    data's noise, are added to the fit's Jacobian (with the candidate's own offset as a new unknown), and the
    candidates are ranked by the summed log-reduction of the poorly determined parameters' SD.
    """

    poor = [PARAM_NAMES.index(n) for n in fit.poorly_determined]
    if not poor or fit.pack is None:
        return []
    cands = candidate_runs()
    sim = simulate_rig(fit.pack, cands, RigSetup(record_periods=2, sample_rate_hz=500.0))
    sig = float(np.median([s.sigma_acc_pack for s in series]))
    n_med = int(np.median([s.n_samples for s in series]))
    cand = rig_series(RigData(frame=sim.frame, meta=sim.meta, source="candidate runs"), k_max=K_MAX)
    free = ~fit.held
    u_dc = np.array(list(fit.nuisance["u_dc_m"].values()))
    J0 = _RigHB(series, m, g).jacobian(fit.theta, u_dc)
    J0 = np.hstack([J0[:, :9][:, free], J0[:, 9:]])
    s2 = fit.info.get("residual_variance", 1.0)
    pidx = [int(np.sum(free[:i])) for i in poor]
    sc = _scales(fit.theta, free, len(u_dc) + 1)
    J0p = np.hstack([J0, np.zeros((J0.shape[0], 1))])
    cov0, _ = _cov_unit(J0, sc[:-1])
    base = np.sqrt(np.diag(cov0)[pidx] * s2)
    scores = []
    for (fr, A), cs in zip(cands, cand):
        sig_c = sig * math.sqrt(2.0 / n_med)
        amps = np.hypot(cs.acc_rel[1::2], cs.acc_rel[2::2])
        keep = amps > HARMONIC_SNR * sig_c if sig > 0 else amps > 1e-12 * amps.max()
        keep[0] = True
        cs = replace(cs, keep=keep, sigma_acc_pack=sig, n_samples=n_med)
        Jc = _RigHB([cs], m, g).jacobian(fit.theta, np.array([float(np.mean(u_dc))]))
        Jc = np.hstack([Jc[:, :9][:, free], np.zeros((Jc.shape[0], len(u_dc))), Jc[:, 9:]])
        cov, _ = _cov_unit(np.vstack([J0p, Jc]), sc)
        sd = np.sqrt(np.diag(cov)[pidx] * s2)
        scores.append((float(np.sum(np.log(sd / base))), fr, A, sd))
    scores.sort(key=lambda x: x[0])
    return [{"frequency_hz": fr, "amplitude_m": A,
             "predicted_rel_sd": {PARAM_NAMES[i]: float(v / abs(fit.theta[i])) if fit.theta[i] else None
                                  for i, v in zip(poor, sd)}}
            for _, fr, A, sd in scores[:n_best]]


def _cov_unit(J, scale):
    """(J^T J)^-1 by the SVD of the column-scaled J (unit residual variance)."""
    _, sv, Vt = np.linalg.svd(J * scale, full_matrices=False)
    # directions the data do not see (condition > 1e12) get the variance of condition 1e12: huge, finite
    inv = 1.0 / np.maximum(sv, 1e-12 * max(sv.max(), 1e-300)) ** 2
    return (Vt.T * inv) @ Vt * np.outer(scale, scale), sv


# ----------------------------------------------------------------------------------------- gait (in vivo)
#: Residuals start this long after the first sample (the simulation starts from the measured, noisy state).
BURN_IN_S = 1.0
#: Assumed uncertainty (1 SD) of a held parameter's value, relative to itself (for the systematic covariance).
HELD_REL_SD = 0.5
#: Most fit passes of identify_gait (each holds the parameters the previous one could not determine).
MAX_PASSES = 5
#: Integration step for gait fits (the trunk sample interval is divided down to at most this), s.
GAIT_DT_MAX_S = 0.005


@dataclass(frozen=True)
class GaitSeries:
    """One trial prepared for fitting: forcing on the RK4 half-step grid and the measured pack channels."""

    name: str
    mass_kg: float
    h_s: float
    n_sub: int
    A0: np.ndarray
    kw: np.ndarray
    time_s: np.ndarray
    u_meas: np.ndarray
    udot0: float
    F_meas: np.ndarray
    use: np.ndarray          # (N,) bool: samples in the residual (after the burn-in)
    cycles: tuple = ()       # packmj.lab.cycles.Cycle of the trial


def gait_series(trial, pack: Pack) -> GaitSeries:
    """Forcing (eq. 8, from the measured trunk) and measured u, F_py (eq. 11) of a trial with pack markers."""

    meas = measure_trial_pack(trial, pack, needed_by="gait identification")
    tr = trial.trunk
    n_sub, h, tau_half = half_step_grid(tr, GAIT_DT_MAX_S)
    A0, kw = forcing_terms(pack, tr.evaluate_since_start(tau_half))
    use = (tr.time_s - tr.time_s[0]) >= BURN_IN_S
    if use.sum() < 50:
        raise PackmjError(f"{trial.path}: {tr.time_s[-1] - tr.time_s[0]:.2f} s of data: too short for gait "
                          f"identification (the first {BURN_IN_S:g} s are burn-in)")
    cycles = tuple(find_cycles(trial.events, side="left", t_start_s=tr.time_s[0], t_end_s=tr.time_s[-1]))
    return GaitSeries(name=trial.name, mass_kg=pack.mass_kg, h_s=h, n_sub=n_sub, A0=A0, kw=kw, time_s=tr.time_s,
                      u_meas=meas.u_m, udot0=float(meas.u_dot_mps[0]), F_meas=meas.Fp_N[:, 1], use=use,
                      cycles=cycles)


def simulate_gait(thetas: np.ndarray, gs: GaitSeries) -> tuple[np.ndarray, np.ndarray]:
    """u (P,N) and F_py (P,N) at the trial's samples for P parameter sets (from the measured initial state)."""
    P = len(thetas)
    run = integrate(thetas, gs.mass_kg, np.broadcast_to(gs.A0, (P, gs.A0.size)),
                    np.broadcast_to(gs.kw, (P, gs.kw.size)), gs.h_s,
                    np.tile([gs.u_meas[0], gs.udot0], (P, 1)), where=gs.name)
    return run.u_m[:, :: gs.n_sub], run.F_s_N[:, :: gs.n_sub]


def _correlation_time(x: np.ndarray, max_lag: int = 200) -> float:
    """Integrated autocorrelation time of a residual series, in samples (1 for white noise)."""
    x = x - x.mean()
    v = float(x @ x)
    n = len(x)
    if v <= 0 or n < 10:
        return 1.0
    ac = np.correlate(x, x, mode="full")[n - 1: n - 1 + min(n, max_lag)] / v
    cut = np.flatnonzero(ac < 0.05)
    m = int(cut[0]) if cut.size else len(ac)
    return max(1.0, 1.0 + 2.0 * float(np.sum(ac[1:m])))


class _GaitResiduals:
    """Stacked gait residuals (u and F_py, each divided by its SD per trial) for many parameter sets."""

    def __init__(self, series: list[GaitSeries], sig_u=None, sig_F=None):
        self.series = series
        self.sig_u = list(sig_u or [1e-3] * len(series))
        self.sig_F = list(sig_F or [10.0] * len(series))

    def __call__(self, thetas: np.ndarray) -> np.ndarray:
        out = []
        for gs, su, sf in zip(self.series, self.sig_u, self.sig_F):
            u, F = simulate_gait(thetas, gs)
            ru = (u[:, gs.use] - gs.u_meas[gs.use]) / su
            rf = (F[:, gs.use] - gs.F_meas[gs.use]) / sf
            out.append(np.hstack([ru, rf]))
        r = np.hstack(out)
        return np.where(np.isfinite(r), r, 1e6)  # a diverged trial: a huge residual, never a silent fit

    def correlation_time(self, r: np.ndarray) -> float:
        """Integrated autocorrelation time (samples) of the gait residuals r (as stacked by __call__), the largest
        over trials and channels: filtered marker data and model error make neighbouring residuals alike, so
        the samples count as N / tau independent ones (covariance and likelihood ratios are scaled by tau)."""
        taus, i = [1.0], 0
        for gs in self.series:
            n = int(gs.use.sum())
            for _ in range(2):
                taus.append(_correlation_time(r[i:i + n]))
                i += n
        return max(taus)

    def reweight(self, theta, *, effective: bool = False):
        """Per trial and channel SD = the RMS residual at theta (maximum-likelihood weights). With
        ``effective``, each SD is also multiplied by sqrt(tau), tau the residuals' integrated correlation time,
        so that N correlated samples weigh as N / tau independent ones (used when stacked with rig rows)."""
        su, sf = [], []
        for gs in self.series:
            u, F = simulate_gait(theta[None], gs)
            for out, e, floor in ((su, u[0, gs.use] - gs.u_meas[gs.use], 1e-7),
                                  (sf, F[0, gs.use] - gs.F_meas[gs.use], 1e-5)):
                sd = max(float(np.sqrt(np.mean(e ** 2))), floor)
                out.append(sd * math.sqrt(_correlation_time(e)) if effective else sd)
        self.sig_u, self.sig_F = su, sf


def _fit_nonlinear(resid_many, theta0, free, *, extra=None, max_nfev=40):
    """least_squares over the free parameters (scaled by |theta0|), batched finite-difference Jacobian.

    resid_many(thetas (P,9)) -> (P, M). extra: optional (fun(theta)->rows, jac(theta)->rows x free) blocks
    stacked below (the rig's harmonic-balance equations in the joint fit, with its own nuisance unknowns).
    """
    scale = np.where(theta0[free] != 0, np.abs(theta0[free]), THETA_SCALE[free])

    def theta_of_x(x):
        th = theta0.copy()
        th[free] = x[: free.sum()] * scale
        return th

    def fun(x):
        r = resid_many(theta_of_x(x)[None])[0]
        return r if extra is None else np.concatenate([r, extra[0](x)])

    def jac(x):
        eps = 1e-6
        k = int(free.sum())
        ths = [theta_of_x(x)] + [theta_of_x(x + eps * np.eye(len(x))[i]) for i in range(k)]
        rs = resid_many(np.array(ths))
        J = (rs[1:] - rs[0]).T / eps
        if len(x) > k:
            J = np.hstack([J, np.zeros((J.shape[0], len(x) - k))])
        return J if extra is None else np.vstack([J, extra[1](x)])

    n_extra = 0 if extra is None else extra[2]
    lo = np.concatenate([LOWER[free] / scale, np.full(n_extra, -np.inf)])
    hi = np.concatenate([UPPER[free] / scale, np.full(n_extra, np.inf)])
    x0 = np.concatenate([np.clip(theta0[free] / scale, lo[: free.sum()] + 1e-9, None),
                         np.zeros(0) if extra is None else extra[3]])
    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), max_nfev=max_nfev, xtol=1e-10, ftol=1e-12)
    return sol, theta_of_x(sol.x), scale


def _gait_cycle_residuals(series, theta) -> list[dict]:
    out = []
    for gs in series:
        u, F = simulate_gait(theta[None], gs)
        spans = [(c.start_s, c.end_s) for c in gs.cycles] or [(gs.time_s[gs.use][0], gs.time_s[-1])]
        for k, (a, b) in enumerate(spans):
            i = gs.use & (gs.time_s >= a) & (gs.time_s <= b)
            if not i.any():
                continue
            out.append({"trial": gs.name, "cycle": k if gs.cycles else None, "start_s": float(a), "end_s": float(b),
                        "rms_u_mm": float(np.sqrt(np.mean((u[0, i] - gs.u_meas[i]) ** 2)) * 1e3),
                        "rms_F_N": float(np.sqrt(np.mean((F[0, i] - gs.F_meas[i]) ** 2)))})
    return out


def identify_gait(series: list[GaitSeries], base: Pack, *, fix=(), rig: RigData | None = None,
                  select: bool = True) -> FitResult:
    """In-vivo identification (output error on u and F_py), optionally jointly with rig data.

    Gait data rarely determine all nine parameters: with ``select`` (default) the fit is built up by forward
    selection. It starts with the linear law (a1, b1, c1; with rig data: every parameter the rig determines),
    the others held at the base values; each other parameter is then tried in turn and kept when it is
    determined (3 SD < 10 % of the estimate), leaves the others determined, and lowers the cost significantly
    (likelihood ratio > 3.84, chi-square 1 dof at 95 %); the best is added and the round repeated. A free
    parameter that turns poorly determined is held again. Residual weights: a first fit, then each trial and
    channel re-weighted by its RMS residual. ``select=False`` fits every parameter not in ``fix``.
    """
    t0 = time.perf_counter()
    if not series:
        raise PackmjError("gait identification: no trials")
    allowed = np.array([n not in fix for n in PARAM_NAMES])
    base_th = theta_of(base.suspension)
    gr = _GaitResiduals(series)
    rig_fit = None
    theta = base_th.copy()
    hold, hold_what = base_th.copy(), "the base pack's values"
    if rig is not None:
        if abs(rig.pack_mass_kg - base.mass_kg) > 1e-6 * base.mass_kg:
            raise PackmjError(f"{rig.source}: the rig's pack weighed {rig.pack_mass_kg:g} kg but the gait trials' pack "
                              f"is {base.mass_kg:g} kg; a joint fit needs the same pack")
        rig_fit = identify_rig_harmonic(rig, base=base, fix=fix)
        theta = np.where(allowed, rig_fit.theta, base_th)
        hold, hold_what = theta.copy(), "the rig-only estimates"
        core = allowed & ~np.isin(np.array(PARAM_NAMES), rig_fit.poorly_determined)
    else:
        core = allowed & np.isin(np.arange(9), [0, 3, 6])
    if not select:
        core = allowed.copy()
    if not core.any():
        core = allowed & np.isin(np.arange(9), [0, 3, 6])
    if not core.any():
        core = allowed.copy()
    if not core.any():
        raise PackmjError("gait identification: every parameter is fixed (--fix); nothing to fit")
    method = "joint rig + gait" if rig is not None else "gait (in vivo)"
    u_dc = None if rig_fit is None else np.array(list(rig_fit.nuisance["u_dc_m"].values()))

    def run(free, th0, u_dc):
        extra = _rig_block(rig, rig_fit, free, np.where(free, th0, hold), u_dc=u_dc) if rig is not None else None
        sol, th, scale = _fit_nonlinear(gr, np.where(free, th0, hold), free, extra=extra)
        nn = len(sol.x) - int(free.sum())
        J = sol.jac.copy()
        J[:, : free.sum()] /= scale
        if rig is not None:  # known weights (rig rows and effective gait rows at unit variance)
            cov_f = _cov_unit(J, _scales(th, free, nn))[0][: free.sum(), : free.sum()]
            s2, tau = float(sol.fun @ sol.fun) / max(1, len(sol.fun) - J.shape[1]), 1.0
        else:
            cov_f, s2 = _covariance(J, sol.fun, int(free.sum()), _scales(th, free, nn))
            tau = gr.correlation_time(sol.fun)
            cov_f = cov_f * tau
        cov = np.zeros((9, 9))
        cov[np.ix_(free, free)] = cov_f
        diag = _diagnose(J, th, cov, free)
        diag["residual_correlation_time_samples"] = tau
        return {"sol": sol, "theta": th, "cov": cov, "s2": s2 * tau, "diag": diag, "free": free,
                "cost": float(sol.cost),
                "u_dc": None if extra is None else extra[4](sol.x)}

    cur = run(core, theta, u_dc)
    gr.reweight(cur["theta"], effective=rig is not None)
    cur = run(core, cur["theta"], cur["u_dc"])
    tried = []
    for _ in range(MAX_PASSES):
        poor = [PARAM_NAMES.index(n) for n in cur["diag"]["poorly_determined"]]
        if poor and select:  # hold what the data cannot determine, refit the rest
            free = cur["free"].copy()
            free[poor] = False
            if not free.any():
                raise PackmjError("gait identification: no parameter is determined by these data (too little or "
                                  "too noisy pack motion); nothing to fit")
            cur = run(free, cur["theta"], cur["u_dc"])
            continue
        if not select:
            break
        best = None
        for i in np.flatnonzero(allowed & ~cur["free"]):
            free = cur["free"].copy()
            free[i] = True
            cand = run(free, cur["theta"], cur["u_dc"])
            gain = 2.0 * (cur["cost"] - cand["cost"]) / max(cur["s2"], 1e-300)
            ok = not cand["diag"]["poorly_determined"] and gain > 3.84
            tried.append({"parameter": PARAM_NAMES[i], "likelihood_ratio": float(gain),
                          "determined": not cand["diag"]["poorly_determined"], "accepted": False})
            if ok and (best is None or gain > best[0]):
                best = (gain, cand, len(tried) - 1)
        if best is None:
            break
        tried[best[2]]["accepted"] = True
        cur = best[1]
    theta, cov, free = cur["theta"], cur["cov"], cur["free"]
    theta = np.where(free, theta, hold)
    sens = {}
    held_idx = [i for i in np.flatnonzero(~free & allowed)]
    if held_idx and free.any():
        # the free estimates are conditional on the held values: move each held value by HELD_REL_SD of itself
        # (its assumed uncertainty), refit, and add the shifts of the free ones as a systematic covariance
        for i in held_idx:
            d = HELD_REL_SD * (abs(hold[i]) if hold[i] != 0 else THETA_SCALE[i])
            th_h = theta.copy()
            th_h[i] = max(hold[i] + d, LOWER[i]) if LOWER[i] > -np.inf else hold[i] + d
            saved = hold[i]
            hold[i] = th_h[i]
            alt = run(free, th_h, cur["u_dc"])
            hold[i] = saved
            shift = np.where(free, alt["theta"] - theta, 0.0)
            cov = cov + np.outer(shift, shift)
            sens[PARAM_NAMES[i]] = {PARAM_NAMES[j]: float(shift[j] / theta[j]) if theta[j] else None
                                    for j in np.flatnonzero(free)}
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
        newly = [PARAM_NAMES[j] for j in np.flatnonzero(free) if sd[j] > POOR_REL_SD * abs(theta[j])]
        cur["diag"]["poorly_determined"] = sorted(set(cur["diag"]["poorly_determined"]) | set(newly),
                                                  key=PARAM_NAMES.index)
        cur["diag"]["held_sensitivity"] = sens
    fit = _finish(method, theta, cov, ~free, base, cur["diag"], ", ".join(s.name for s in series))
    fit.diagnosis["selection"] = tried
    held_names = [PARAM_NAMES[i] for i in np.flatnonzero(~free) if PARAM_NAMES[i] not in fix]
    if held_names:
        fit.warnings.append(f"not determined by these data, held at {hold_what}: " + ", ".join(held_names))
    fit.residuals = _gait_cycle_residuals(series, theta)
    names = [s.name if [x.name for x in series].count(s.name) == 1 else f"{s.name}#{k + 1}"
             for k, s in enumerate(series)]
    fit.info.update({"trials": names, "weights": {
        "u_sd_m": dict(zip(names, gr.sig_u)),
        "F_sd_N": dict(zip(names, gr.sig_F)),
        "rig": "harmonic-balance rows divided by the rig-only fit's residual SD" if rig is not None else None},
        "residual_variance": cur["s2"], "time_s": time.perf_counter() - t0})
    if rig_fit is not None:
        fit.info["rig_only"] = {n: float(v) for n, v in zip(PARAM_NAMES, rig_fit.theta)}
        fit.nuisance = {"u_dc_m": {str(k): float(v) for k, v in zip(rig_fit.nuisance["u_dc_m"], cur["u_dc"])}}
    return fit


def _rig_block(rig: RigData, rig_fit: FitResult, free, theta_start, u_dc=None):
    """(fun, jac, n_extra, x0_extra, u_dc_of_x) for the rig's harmonic-balance rows in a joint fit, scaled to unit
    variance by the rig-only fit's residual SD."""
    series = rig_series(rig)
    hb = _RigHB(series, rig.pack_mass_kg, float(rig.meta.get("g_mps2", G_MPS2)))
    s_rig = math.sqrt(max(rig_fit.info.get("residual_variance", 1.0), 1e-300))
    k = int(free.sum())
    th_fixed = theta_start.copy()
    scale = np.where(theta_start[free] != 0, np.abs(theta_start[free]), THETA_SCALE[free])
    u0 = np.array(list(rig_fit.nuisance["u_dc_m"].values())) if u_dc is None else np.asarray(u_dc)
    UD = 0.01

    def split(x):
        th = th_fixed.copy()
        th[free] = x[:k] * scale
        return th, x[k:] * UD

    def fun(x):
        th, ud = split(x)
        A, b, _ = hb.system(ud)
        return (A @ th - b) / s_rig

    def jac(x):
        th, ud = split(x)
        J = hb.jacobian(th, ud) / s_rig
        return np.hstack([J[:, :9][:, free] * scale, J[:, 9:] * UD])

    return fun, jac, len(u0), u0 / UD, lambda x: x[k:] * UD


# ------------------------------------------------------------------------------------------ reports
def report_text(fit: FitResult, *, comparison: FitResult | None = None) -> str:
    """The text fit report: estimates with SD, flags, weakest directions, recommendations, residuals."""
    rep = fit.report()
    lines = [f"packmj identify: {fit.method}"]
    for k in ("runs", "equations", "trials", "residual_variance", "time_s"):
        if k in fit.info:
            v = fit.info[k]
            lines.append(f"  {k}: {v if not isinstance(v, float) else f'{v:.4g}'}")
    lines.append(f"  {'param':<6}{'estimate':>14}{'SD':>12}{'rel SD':>9}  unit           status"
                 + (f"{'  ' + comparison.method:>40}" if comparison else ""))
    cmp = comparison.report()["parameters"] if comparison else {}
    for n, p in rep["parameters"].items():
        status = "held" if p["held"] else ("determined" if p["determined"] else "POORLY DETERMINED")
        rel = "" if not math.isfinite(p["rel_sd"]) else f"{100 * p['rel_sd']:.1f} %"
        extra = f"{cmp[n]['value']:>16.6g} ± {cmp[n]['sd']:.2g}" if comparison else ""
        lines.append(f"  {n:<6}{p['value']:>14.6g}{p['sd']:>12.3g}{rel:>10}  {p['unit']:<14} {status:<18}{extra}")
    for wd in fit.diagnosis.get("weakest_directions", [])[:2]:
        combo = " ".join(f"{v:+.2f} {k}" for k, v in wd["combination"].items())
        lines.append(f"  weak direction (relative singular value {wd['singular_value']:.1e}): {combo}")
    for r in fit.diagnosis.get("recommended_runs", []):
        sds = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["predicted_rel_sd"].items() if v is not None)
        lines.append(f"  add a run at {r['frequency_hz']:g} Hz, {1e3 * r['amplitude_m']:.1f} mm: predicted rel SD {sds}")
    for s in fit.diagnosis.get("selection", []):
        lines.append(f"  tried freeing {s['parameter']}: likelihood ratio {s['likelihood_ratio']:.1f}, "
                     f"{'determined' if s['determined'] else 'not determined'}"
                     f"{', accepted' if s['accepted'] else ''}")
    for r in fit.residuals[:30]:
        lines.append("  residual " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                for k, v in r.items() if v is not None))
    if len(fit.residuals) > 30:
        lines.append(f"  ... {len(fit.residuals) - 30} more residual rows in the JSON report")
    for w in fit.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def write_fit(fit: FitResult, out_toml, *, comparison: FitResult | None = None, inputs=()) -> dict:
    """PARAMS.toml (a pack file simulate/replay accept), PARAMS.json and PARAMS.txt (the fit report), all or
    nothing. Refused when the estimate is not a valid suspension (the report says why)."""


    out = Path(out_toml)
    if out.suffix.lower() != ".toml":
        raise PackmjError(f"{out}: the identified pack is written as PARAMS.toml (with PARAMS.json and PARAMS.txt "
                          "beside it); expected a .toml name")
    check_not_inputs((out, out.with_suffix(".json"), out.with_suffix(".txt")), inputs)
    if fit.pack is None:
        raise PackmjError(f"{out}: not written: {fit.warnings[0]}")
    rep = fit.report()
    if comparison is not None:
        rep["comparison"] = comparison.report()
    header = (f"identified by packmj ({fit.method}); estimates, SD and flags in {out.with_suffix('.json').name}\n"
              + "".join(f"{n} = {p['value']:.6g} +- {p['sd']:.2g} {p['unit']}"
                        f"{' (held)' if p['held'] else '' if p['determined'] else ' (POORLY DETERMINED)'}\n"
                        for n, p in rep["parameters"].items()))
    paths = {"pack": out, "json": out.with_suffix(".json"), "text": out.with_suffix(".txt")}
    text = report_text(fit, comparison=comparison)
    write_all_atomic({
        paths["pack"]: lambda tmp: Path(tmp).write_text(pack_to_toml(fit.pack, header.rstrip()), encoding="utf-8"),
        paths["json"]: lambda tmp: Path(tmp).write_text(json.dumps(json_safe(rep), indent=1), encoding="utf-8"),
        paths["text"]: lambda tmp: Path(tmp).write_text(text + "\n", encoding="utf-8"),
    })
    return paths
