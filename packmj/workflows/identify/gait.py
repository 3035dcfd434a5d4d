"""Identification from gait trials with pack markers (in vivo), optionally jointly with rig data."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from packmj.engines.base import half_step_grid
from packmj.engines.chain import integrate
from packmj.errors import PackmjError
from packmj.lab.cycles import find_cycles
from packmj.lab.measured import measure_trial_pack
from packmj.model.frames import forcing_terms
from packmj.model.pack import G_MPS2, PARAM_NAMES, Pack, theta_of
from packmj.workflows.identify.fit import (
    LOWER,
    POOR_REL_SD,
    THETA_SCALE,
    FitResult,
    _cov_unit,
    _covariance,
    _diagnose,
    _finish,
    _fit_nonlinear,
    _scales,
)
from packmj.workflows.identify.rig import _RigHB, identify_rig_harmonic, rig_series
from packmj.workflows.rig import RigData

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
    """Forcing (eq. 8, from the measured trunk) and measured u, F_py (eq. 11) of a trial with pack markers.

    Parameters
    ----------
    trial : Trial
        A loaded trial (:func:`packmj.lab.trial.load_trial` with the pack) that has pack markers.
    pack : Pack
        The pack (its mass, d and markers; the suspension is not used here).

    Returns
    -------
    GaitSeries
        The forcing on the integration grid, the measured u_m and F_py_N per sample, the samples used (after
        the burn-in) and the trial's left gait cycles.

    Raises
    ------
    PackmjError
        A trial without pack markers, or shorter than the burn-in plus 50 samples.
    """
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


class _GaitFit:
    """One weighted fit of the gait residuals (with the rig's rows in a joint fit) for a set of free parameters,
    the others held at ``hold``; its covariance and diagnosis."""

    def __init__(self, gr, rig: RigData | None, rig_fit: FitResult | None, hold: np.ndarray):
        self.gr, self.rig, self.rig_fit, self.hold = gr, rig, rig_fit, hold

    def run(self, free, th0, u_dc) -> dict:
        rig, hold = self.rig, self.hold
        extra = _rig_block(rig, self.rig_fit, free, np.where(free, th0, hold), u_dc=u_dc) if rig is not None else None
        sol, th, scale = _fit_nonlinear(self.gr, np.where(free, th0, hold), free, extra=extra)
        nn = len(sol.x) - int(free.sum())
        J = sol.jac.copy()
        J[:, : free.sum()] /= scale
        if rig is not None:  # known weights (rig rows and effective gait rows at unit variance)
            cov_f = _cov_unit(J, _scales(th, free, nn))[0][: free.sum(), : free.sum()]
            s2, tau = float(sol.fun @ sol.fun) / max(1, len(sol.fun) - J.shape[1]), 1.0
        else:
            cov_f, s2 = _covariance(J, sol.fun, int(free.sum()), _scales(th, free, nn))
            tau = self.gr.correlation_time(sol.fun)
            cov_f = cov_f * tau
        cov = np.zeros((9, 9))
        cov[np.ix_(free, free)] = cov_f
        diag = _diagnose(J, th, cov, free)
        diag["residual_correlation_time_samples"] = tau
        return {"sol": sol, "theta": th, "cov": cov, "s2": s2 * tau, "diag": diag, "free": free,
                "cost": float(sol.cost), "u_dc": None if extra is None else extra[4](sol.x)}


def _starting_point(base: Pack, rig: RigData | None, fix, select: bool):
    """(allowed, start theta, held values and what they are, the first free set, the rig-only fit, its offsets)."""
    allowed = np.array([n not in fix for n in PARAM_NAMES])
    base_th = theta_of(base.suspension)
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
    u_dc = None if rig_fit is None else np.array(list(rig_fit.nuisance["u_dc_m"].values()))
    return allowed, theta, hold, hold_what, core, rig_fit, u_dc


def _forward_selection(fitter: _GaitFit, cur: dict, allowed, select: bool) -> tuple[dict, list]:
    """Hold what turns poorly determined, add the determined parameter that lowers the cost most (likelihood
    ratio > 3.84), repeat (at most MAX_PASSES rounds): (the final fit, the table of what was tried)."""
    tried = []
    for _ in range(MAX_PASSES):
        poor = [PARAM_NAMES.index(n) for n in cur["diag"]["poorly_determined"]]
        if poor and select:  # hold what the data cannot determine, refit the rest
            free = cur["free"].copy()
            free[poor] = False
            if not free.any():
                raise PackmjError("gait identification: no parameter is determined by these data (too little or "
                                  "too noisy pack motion); nothing to fit")
            cur = fitter.run(free, cur["theta"], cur["u_dc"])
            continue
        if not select:
            break
        best = None
        for i in np.flatnonzero(allowed & ~cur["free"]):
            free = cur["free"].copy()
            free[i] = True
            cand = fitter.run(free, cur["theta"], cur["u_dc"])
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
    return cur, tried


def _held_sensitivity(fitter: _GaitFit, cur: dict, theta: np.ndarray, allowed) -> np.ndarray:
    """The covariance with the held values' uncertainty added: the free estimates are conditional on the held
    values, so each held value is moved by HELD_REL_SD of itself, the fit repeated, and the shifts of the free
    ones added as a systematic covariance (cur's diagnosis updated)."""
    cov, free, hold = cur["cov"], cur["free"], fitter.hold
    held_idx = [i for i in np.flatnonzero(~free & allowed)]
    if not (held_idx and free.any()):
        return cov
    sens = {}
    for i in held_idx:
        d = HELD_REL_SD * (abs(hold[i]) if hold[i] != 0 else THETA_SCALE[i])
        th_h = theta.copy()
        th_h[i] = max(hold[i] + d, LOWER[i]) if LOWER[i] > -np.inf else hold[i] + d
        saved = hold[i]
        hold[i] = th_h[i]
        alt = fitter.run(free, th_h, cur["u_dc"])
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
    return cov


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

    Parameters
    ----------
    series : list of GaitSeries
        The trials (:func:`gait_series`).
    base : Pack
        The starting point; its values hold what the data cannot determine (or the rig-only estimates in a
        joint fit).
    fix : sequence of str
        Parameters (of a1 .. c3) held at the base values.
    rig : RigData, optional
        Rig data of the same pack, fitted jointly (its harmonic-balance rows stacked with the gait residuals).
    select : bool
        Forward selection of the determined parameters (default), or every parameter not in ``fix``.

    Returns
    -------
    FitResult
        Estimates, covariance (with the held values' uncertainty added), the selection table, residuals per
        cycle, the weights used and, in a joint fit, the rig-only estimates and the run offsets.

    Raises
    ------
    PackmjError
        No trials; rig data of another pack mass; every parameter fixed; no parameter determined by the data.
    """
    t0 = time.perf_counter()
    if not series:
        raise PackmjError("gait identification: no trials")
    allowed, theta, hold, hold_what, core, rig_fit, u_dc = _starting_point(base, rig, fix, select)
    method = "joint rig + gait" if rig is not None else "gait (in vivo)"
    gr = _GaitResiduals(series)
    fitter = _GaitFit(gr, rig, rig_fit, hold)
    cur = fitter.run(core, theta, u_dc)
    gr.reweight(cur["theta"], effective=rig is not None)
    cur = fitter.run(core, cur["theta"], cur["u_dc"])
    cur, tried = _forward_selection(fitter, cur, allowed, select)
    free = cur["free"]
    theta = np.where(free, cur["theta"], hold)
    cov = _held_sensitivity(fitter, cur, theta, allowed)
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
