"""Identification from rig data: harmonic balance over the runs (from their harmonic series,
packmj.workflows.identify.harmonics), the time-domain least squares, and the runs to add."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import cache

import numpy as np
import scipy.fft
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares, lsq_linear
from threadpoolctl import ThreadpoolController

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
from packmj.workflows.identify.harmonics import (
    HARMONIC_SNR,
    K_MAX,
    N_PHASE,
    RunSeries,
    _harmonic_basis,
    rig_series,
)
from packmj.workflows.rig import MAX_ACCEL_G, RigData, RigSetup, simulate_rig


@cache
def _blas() -> ThreadpoolController:
    """The BLAS libraries loaded (numpy's and scipy's, both imported with this module), found on first use."""
    return ThreadpoolController()


def regressors(u, ud, udd) -> np.ndarray:
    """phi (..., 9): [u, sgn(u)u^2, u^3, u_d, ..., u_dd^3]; the law is F_s = -phi @ theta."""
    cols = []
    for x in (u, ud, udd):
        cols += [x, np.sign(x) * x * x, x ** 3]
    return np.stack(cols, axis=-1)


# --------------------------------------------------------------------------- rig: harmonic balance
class _RigHB:
    """Harmonic-balance equations of all runs: rows of w_r * P_r [phi_r(u_dc) theta + F_r], P_r the projection of
    one period's phase grid onto run r's kept harmonics (read off the grid's FFT: harmonic k is bin k).

    Only the columns of u, sgn(u) u^2 and u^3 depend on the offsets u_dc; the others, and b, are made once per
    weighting, and the offset columns of every run at once (one FFT of all the runs' grids)."""

    def __init__(self, series: list[RunSeries], mass_kg: float, g: float = G_MPS2):
        self.series, self.m, self.g = series, mass_kg, g
        self.sig = [mass_kg * s.sigma_acc_pack * math.sqrt(2.0 / s.n_samples) for s in series]
        self.floor = 1e-9 * max(self.m * np.max(np.abs(s.acc_pack[1:])) for s in series)
        self.ks = [[0] + [k for k in range(1, s.K + 1) if s.keep[k - 1]] for s in series]
        n_r = [2 * len(ks) - 1 for ks in self.ks]
        self._rows = np.cumsum([0] + n_r)
        # each row: its run, FFT bin, and part (cos: the real part, sin: minus the imaginary part) x 1/N or 2/N
        self._run = np.repeat(np.arange(len(series)), n_r)
        self._bin = np.concatenate([[0] + [k for k in ks[1:] for _ in (0, 1)] for ks in self.ks]).astype(int)
        self._sin = np.concatenate([[False] + [False, True] * (len(ks) - 1) for ks in self.ks])
        self._fac = np.where(self._bin == 0, 1.0, 2.0) / N_PHASE
        grids = [s.signals(0.0) for s in series]
        self._u_ac = np.array([gr[1] for gr in grids])                     # (R, N_PHASE): u at u_dc = 0
        ud, udd = np.array([gr[2] for gr in grids]), np.array([gr[3] for gr in grids])
        force = self.m * (np.array([gr[4] for gr in grids]) + self.g)      # the pack acceleration: offset-free
        fixed = regressors(np.zeros_like(ud), ud, udd)[..., 3:]
        self._fixed_rows = self._project(np.concatenate([fixed, force[..., None]], axis=-1).transpose(0, 2, 1))
        self.w = [1.0 / max(sg, self.floor) for sg in self.sig]

    @property
    def w(self) -> list:
        """Per-run equation weights (a scalar or a column per run); setting them re-weights the rows."""
        return self._w

    @w.setter
    def w(self, weights: list) -> None:
        self._w = weights
        self._w_rows = np.concatenate([np.broadcast_to(np.ravel(np.asarray(w, dtype=float)), (n,))
                                       for w, n in zip(weights, np.diff(self._rows))])
        self._A_fixed = self._w_rows[:, None] * self._fixed_rows[:, :6]
        self._b = -self._w_rows * self._fixed_rows[:, 6]

    def _project(self, grid: np.ndarray) -> np.ndarray:
        """Harmonic-balance rows (unweighted, every run's stacked) of phase-grid values (R, c, N_PHASE): (n, c)."""
        spec = scipy.fft.rfft(grid, axis=-1)[self._run, :, self._bin]
        return np.where(self._sin[:, None], -spec.imag, spec.real) * self._fac[:, None]

    def _equations(self, u_dc, derivative: bool = True):
        """(A (n, 9), dA (n, 3) or None) at the offsets u_dc (R,), m: dA the derivative of A's first three
        columns (u, sgn(u) u^2, u^3) with respect to the offset of each row's run."""
        u = np.asarray(u_dc, dtype=float)[:, None] + self._u_ac
        grid = np.empty((len(u), 6 if derivative else 3, u.shape[1]))
        grid[:, 0], grid[:, 1], grid[:, 2] = u, np.abs(u) * u, u * u * u
        if derivative:
            grid[:, 3], grid[:, 4], grid[:, 5] = 1.0, 2.0 * np.abs(u), 3.0 * u * u
        rows = self._w_rows[:, None] * self._project(grid)
        return np.hstack([rows[:, :3], self._A_fixed]), (rows[:, 3:] if derivative else None)

    def system(self, u_dc: np.ndarray):
        """Equations A theta = b at the offsets u_dc (R,), m: (A (n, 9), b (n,), dA (n, 3)), dA the derivative of
        A's first three columns with respect to the offset of each row's run (the other columns do not depend
        on the offsets)."""
        A, dA = self._equations(u_dc)
        return A, self._b.copy(), dA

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

    def _solve(self, A, free, base):
        """(theta, residual A theta - b, the free parameters at a bound (9,) bool): the free parameters by
        bounded linear least squares (columns scaled to unit norm), the others at base."""
        b = self._b - A[:, ~free] @ base[~free]
        Af = A[:, free]
        col = np.linalg.norm(Af, axis=0)
        col[col == 0] = 1.0
        res = lsq_linear(Af / col, b, bounds=(LOWER[free] * col, UPPER[free] * col), method="bvls",
                         lsmr_tol="auto", max_iter=2000)
        th = base.copy()
        th[free] = res.x / col
        active = np.zeros(9, dtype=bool)
        active[free] = res.active_mask != 0
        return th, A @ th - self._b, active

    def solve_theta(self, u_dc, free, base):
        """(theta, residual A theta - b) at the offsets u_dc: the parameters ``free`` by bounded least squares."""
        return self._solve(self._equations(u_dc, derivative=False)[0], free, base)[:2]

    def jacobian(self, theta, u_dc):
        """Full Jacobian of the equations over [theta, u_dc]."""
        A, dA = self._equations(u_dc)
        Jd = np.zeros((len(A), len(self.series)))
        Jd[np.arange(len(A)), self._run] = dA @ theta[0:3]
        return np.hstack([A, Jd])

    def reduced(self, dense: np.ndarray, s: np.ndarray):
        """J = [dense (n, c) | S] as Z C, Z (n, R + c) orthonormal, S (n, R) the offset columns (row i's entry s[i]
        in the column of its run): (C (R + c, c + R), x -> Z^T x for x (n,)).

        Z: the offset columns normalised (disjoint rows), then an orthonormal basis of the rest of the dense
        columns (Gram-Schmidt twice). J^T J = C^T C and J^T x = C^T Z^T x: a least-squares problem in J has C's
        solution, covariance and singular values, at a cost linear in the number of runs."""
        starts, run = self._rows[:-1], self._run
        d = np.sqrt(np.add.reduceat(s * s, starts))
        q = s / np.where(d > 0, d, 1.0)[run]

        def qt(x):
            return np.add.reduceat(q[:, None] * x, starts)  # Q_d^T x: sums over each run's rows

        p1 = qt(dense)
        rest = dense - q[:, None] * p1[run]
        p2 = qt(rest)
        q2, r2 = np.linalg.qr(rest - q[:, None] * p2[run])
        x = qt(q2)
        q3, r3 = np.linalg.qr(q2 - q[:, None] * x[run])
        # dense = Q_d (p1 + p2 + x r2) + q3 (r3 r2), S = Q_d diag(d)
        n_r, c = len(d), dense.shape[1]
        C = np.zeros((n_r + c, c + n_r))
        C[:n_r, :c], C[:n_r, c:], C[n_r:, :c] = p1 + p2 + x @ r2, np.diag(d), r3 @ r2
        return C, lambda v: np.concatenate([np.add.reduceat(q * v, starts), q3.T @ v])

    def projected_jacobian(self, A, dA, theta, r, free):
        """Exact Jacobian over the offsets of the variable-projection residual r(u_dc) = A theta(u_dc) - b, reduced
        (``reduced``): (C (R + k, R), x -> Z^T x), J = Z C.

        theta(u_dc) minimises |A theta - b| over the parameters ``free`` (9,) bool (those at a bound left out:
        held there locally); A, dA (``system``) and r are at u_dc. With A_f the free columns, the normal equations
        A_f^T r = 0 give (Golub and Pereyra) dr/du_j = (I - A_f A_f^+) dA/du_j theta - A_f (A_f^T A_f)^-1
        (dA_f/du_j)^T r."""
        s = dA @ theta[0:3]  # dA/du_j theta: the offset columns
        if not free.any():
            return self.reduced(np.zeros((len(s), 0)), s)
        col = np.linalg.norm(A[:, free], axis=0)
        col[col == 0] = 1.0
        U, sv, Vt = np.linalg.svd(A[:, free] / col, full_matrices=False)
        keep = sv > 1e-12 * sv[0]
        U, sv, Vt = U[:, keep], sv[keep], Vt[keep]
        # (dA_f/du_j)^T r: only u, sgn(u) u^2 and u^3 depend on the offset, in run j's rows
        G = np.zeros((int(free.sum()), len(self.series)))
        G[: int(free[:3].sum())] = np.add.reduceat(dA * r[:, None], self._rows[:-1], axis=0).T[free[:3]]
        # J = S - U M: U^T S by runs, and the Golub-Pereyra term
        M = np.add.reduceat(U * s[:, None], self._rows[:-1], axis=0).T + (Vt @ (G / col[:, None])) / sv[:, None]
        C, zt = self.reduced(U, s)
        return C @ np.vstack([-M, np.eye(len(self.series))]), zt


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
    with _blas().limit(limits=1, user_api="blas"):  # its dense solves are small: faster on one thread
        return _identify_harmonic(data, base, fix, k_max)


def _identify_harmonic(data: RigData, base: Pack | None, fix, k_max: int) -> FitResult:
    """``identify_rig_harmonic``'s work."""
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

    sol = _fit_offsets(hb, u0, free, np.where(free, 0.0, base_th))
    if any(s.sigma_acc_pack > 0 for s in series):  # second pass: noise propagated through the law
        th1, _ = hb.solve_theta(sol.x, free, np.where(free, 0.0, base_th))
        hb.set_noise_weights(th1, sol.x)
        sol = _fit_offsets(hb, sol.x, free, np.where(free, 0.0, base_th))
    u_dc = sol.x
    A, dA = hb._equations(u_dc)
    theta, r, _ = hb._solve(A, free, np.where(free, 0.0, base_th))
    Jf = hb.reduced(A[:, free], dA @ theta[0:3])[0]  # the Jacobian over [free theta, u_dc], reduced: same J^T J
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


def _fit_offsets(hb: _RigHB, u0: np.ndarray, free: np.ndarray, base: np.ndarray):
    """The run offsets u_dc (m) minimising the harmonic-balance residual with theta solved for them (variable
    projection: ``_RigHB.solve_theta``, the parameters not ``free`` at ``base``), by scipy's least_squares from u0
    with the exact Jacobian: its OptimizeResult.

    least_squares is given the problem reduced to R + k + 1 rows (``_RigHB.projected_jacobian``): the residual's
    coordinates in the Jacobian's column space and the norm of the rest, so its cost, gradient and Gauss-Newton
    steps are those of the full residual while its SVD of the Jacobian is of (R + k + 1) x R, not n x R."""
    last = {}

    def evaluate(x):
        key = x.tobytes()
        if last.get("key") != key:
            A, dA = hb._equations(x)
            th, r, active = hb._solve(A, free, base)
            C, zt = hb.projected_jacobian(A, dA, th, r, free & ~active)
            f = zt(r)
            last.update(key=key, f=np.append(f, math.sqrt(max(r @ r - f @ f, 0.0))),
                        J=np.vstack([C, np.zeros((1, C.shape[1]))]))
        return last

    return least_squares(lambda x: evaluate(x)["f"], u0, jac=lambda x: evaluate(x)["J"],
                         x_scale=np.full(len(u0), 0.01), xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)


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
    hb = _RigHB(series, m, g)
    A, dA = hb._equations(u_dc)
    J0 = hb.reduced(A[:, free], dA @ fit.theta[0:3])[0]  # the Jacobian over [free theta, u_dc], reduced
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
