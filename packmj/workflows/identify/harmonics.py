"""Per-run harmonic series of rig data: each run's two accelerometers as Fourier series at the run's frequency (an
exact least-squares projection: the FFT over whole periods, closed-form normal equations over uniform samples,
else dense least squares), their noise SDs, the harmonics above the noise floor, and the periodicity check."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.fft
import scipy.linalg

from packmj.errors import PackmjError
from packmj.workflows.rig import RigData

#: Most harmonics used per rig run.
K_MAX = 30


#: A harmonic is kept when its amplitude exceeds this many SDs of its estimate (noise floor).
HARMONIC_SNR = 4.0


#: Phase points per period for the harmonic-balance projection.
N_PHASE = 512


#: A record is fitted by its FFT (whole periods, uniform samples) when the highest harmonic's phase at every sample
#: is within this of an exactly whole-period uniform grid's, rad (the times' rounding: ~1e-12 rad); else, within
#: this of a uniform grid's, by closed-form normal equations; else by dense least squares.
WHOLE_PERIOD_PHASE_TOL_RAD = 1e-10


def _harmonic_basis(t, w, K):
    """Columns [1, cos(w t), sin(w t), ..., cos(K w t), sin(K w t)] at the times t (s), w in rad/s: (len(t), 2K+1).

    exp(i k w t) as the k-th power of exp(i w t): a running product of k roundings of relative size ~1e-16, as
    accurate as cos(k w t), whose argument k w t is itself rounded to ~1e-16 k w t."""
    X = np.empty((len(t), 2 * K + 1))
    X[:, 0] = 1.0
    if K:
        e = np.cumprod(np.broadcast_to(np.exp(1j * w * np.asarray(t, dtype=float))[:, None], (len(t), K)), axis=1)
        X[:, 1::2], X[:, 2::2] = e.real, e.imag
    return X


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


def _uniform_lstsq(X, y, t, f_hz: float, K: int):
    """The least-squares coefficients of y in the harmonic basis X at the times t (``_harmonic_basis``) when the
    times are uniform (as ``_whole_periods`` checks them) and K >= 3, else None (also when the basis is not well
    conditioned: its normalised Gram matrix's Gershgorin discs leave [0.5, 1.5]); for K < 3 the QR of the N x
    (2K + 1) basis is as cheap.

    The normal equations with the Gram matrix in closed form (sum_j exp(i m w t_j) over the grid t_0 + j dt is a
    geometric sum), and one step of iterative refinement against X itself: O(N K) rather than the QR's O(N K^2)."""
    n = len(t)
    dt = (t[-1] - t[0]) / (n - 1) if n > 1 else 0.0
    if K < 3 or dt <= 0 or 2 * K * f_hz * dt >= 1.0 or K * 2 * math.pi * f_hz * float(
            np.max(np.abs(t - (t[0] + np.arange(n) * dt)))) > WHOLE_PERIOD_PHASE_TOL_RAD:
        return None
    w, m = 2 * math.pi * f_hz, np.arange(2 * K + 1)
    half = 0.5 * m * w * dt
    with np.errstate(divide="ignore", invalid="ignore"):
        S = np.exp(1j * (m * w * t[0] + (n - 1) * half)) * np.where(m == 0, n, np.sin(n * half) / np.sin(half))
    a = np.arange(K + 1)
    dif, tot, sgn = np.abs(a[:, None] - a), a[:, None] + a, np.sign(a[:, None] - a)
    ic, js = np.r_[0, 2 * a[1:] - 1], 2 * a[1:]          # the columns of cos(a w t) (a = 0: the 1) and sin(a w t)
    G = np.empty((2 * K + 1, 2 * K + 1))
    G[np.ix_(ic, ic)] = 0.5 * (S[dif].real + S[tot].real)
    G[np.ix_(js, js)] = 0.5 * (S[dif].real - S[tot].real)[1:, 1:]
    G[np.ix_(ic, js)] = 0.5 * (S[tot].imag - sgn * S[dif].imag)[:, 1:]
    G[np.ix_(js, ic)] = G[np.ix_(ic, js)].T
    dg = np.sqrt(np.diag(G))
    if not np.all(dg > 0) or np.max(np.sum(np.abs(G / np.outer(dg, dg)), axis=1)) > 1.5:
        return None
    cf = scipy.linalg.cho_factor(G, check_finite=False)
    coef = scipy.linalg.cho_solve(cf, X.T @ y, check_finite=False)
    return coef + scipy.linalg.cho_solve(cf, X.T @ (y - X @ coef), check_finite=False)


def _fourier_fit(t, y, f_hz: float, K: int):
    """Least-squares Fourier series of samples y at times t, harmonics 0..K of f_hz.

    Over whole periods sampled uniformly (``_whole_periods``) the basis columns are orthogonal, so the
    least-squares coefficients are the projections, read off the record's FFT at the bins that are multiples of
    the number of periods; otherwise (e.g. 667 samples of a 3 Hz run at 500 Hz: 4.002 periods) the least
    squares over the same samples (``_uniform_lstsq`` when uniform, else dense).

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
        coef = _uniform_lstsq(X, y, t, f_hz, K)
        if coef is None:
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
        """The oscillating parts on the grid (``signals`` at u_dc = 0), by inverse FFT of the kept harmonics (the
        grid is one whole period: harmonic k is bin k; cached)."""
        key = ("_ac", n_phase)
        cached = self.__dict__.get("_cache", {})
        if key in cached:
            return cached[key]
        k = np.flatnonzero(self.keep) + 1
        if 2 * k[-1] >= n_phase:
            raise ValueError(f"{n_phase} phase points cannot hold harmonic {k[-1]}")
        kw = k * self.omega
        rel = (self.acc_rel[2 * k - 1] - 1j * self.acc_rel[2 * k]) * (n_phase / 2)  # a_k cos + b_k sin
        spec = np.zeros((4, n_phase // 2 + 1), dtype=complex)
        spec[0, k], spec[1, k], spec[2, k] = rel, -rel / kw ** 2, -1j * rel / kw      # u_dd, u - u_dc, u_d
        spec[3, 0] = self.acc_pack[0] * n_phase
        spec[3, k] = (self.acc_pack[2 * k - 1] - 1j * self.acc_pack[2 * k]) * (n_phase / 2)
        udd, u_ac, ud, ap = scipy.fft.irfft(spec, n=n_phase, axis=-1)
        out = (np.arange(n_phase) / (n_phase * self.f_hz), u_ac, ud, udd, ap)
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
