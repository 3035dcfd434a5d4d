"""Identification from rig data: per-run harmonic series (an exact projection onto the harmonics of whole periods), harmonic balance over the runs, the time-domain least squares, and the runs to add."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.fft
import scipy.linalg
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares, lsq_linear

from packmj.engines.chain import integrate
from packmj.errors import PackmjError
from packmj.model.pack import G_MPS2, PARAM_NAMES, Pack, Suspension, theta_of
from packmj.workflows.identify.fit import (
    LOWER,
    THETA_SCALE,
    UPPER,
    FitResult,
    _cov_unit,
    _covariance,
    _diagnose,
    _finish,
    _scales,
)
from packmj.workflows.rig import MAX_ACCEL_G, RigData, RigSetup, simulate_rig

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
    """Harmonic-balance identification of the nine parameters from rig data (packmj.workflows.identify).

    Parameters
    ----------
    data : RigData
        The rig runs (``packmj.workflows.rig.read_rig_data`` or ``simulate_rig``): at least 3 runs at 2 or more
        frequencies, each an integer number of steady-state periods.
    base : Pack, optional
        The pack whose mass, inertia, d and markers the identified pack keeps, and whose values hold the
        parameters in ``fix``; default: the pack described by the rig file's header.
    fix : sequence of str
        Parameters (of a1 .. c3) held at the base pack's values.
    k_max : int
        Most harmonics per run (fewer where they do not stand out of the noise).

    Returns
    -------
    FitResult
        Estimates (9,), covariance, diagnosis (poorly determined parameters, weakest directions, recommended
        runs), residuals per run, the run offsets u_dc, and the identified pack (None with a warning when the
        estimate is not a valid suspension).

    Raises
    ------
    PackmjError
        Too few runs, frequencies or harmonic-balance equations for the unknowns; ``fix`` without ``base``; a
        base pack of another mass than the rig's; every parameter fixed; a run that is not periodic; rig header
        pack constants that are not a valid pack (without ``base``).
    """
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
    """Output-error least squares on the pack accelerometer, from the harmonic estimate (for comparison).

    Parameters
    ----------
    data : RigData
        The rig runs, as for :func:`identify_rig_harmonic`.
    start : FitResult, optional
        The starting estimate and the parameters it held; default: ``identify_rig_harmonic(data, fix=fix)``.
    fix : sequence of str
        Parameters held at the starting values (besides those ``start`` held).
    max_nfev : int
        Most function evaluations of scipy.optimize.least_squares.

    Returns
    -------
    FitResult
        As :func:`identify_rig_harmonic`, from the simulated rig's pack acceleration against the measured one.

    Raises
    ------
    PackmjError
        As :func:`identify_rig_harmonic` (for the starting estimate), or a simulated rig that diverges.
    """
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
