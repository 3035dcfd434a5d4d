"""Shared by the rig and gait identification: the fit result, parameter scales and bounds, the covariance and identifiability diagnosis, and the bounded nonlinear least squares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from packmj.errors import PackmjError
from packmj.model.pack import PARAM_NAMES, PARAM_UNITS, Pack, suspension_of

#: |c1| above this fraction of the pack mass is reported as implausible (the default pack: 0.8 kg of 11.5 kg).
C1_PLAUSIBLE_FRACTION = 0.5

#: Relative SD above which a parameter is reported as poorly determined (10 % at 3 SD).
POOR_REL_SD = 0.1 / 3.0


#: Typical magnitude of each parameter (for scaling only).
THETA_SCALE = np.array([5e3, 1e4, 1e5, 100.0, 30.0, 5.0, 1.0, 0.05, 1e-3])


#: Bounds that keep a suspension valid (a1 > 0; a3, b1, b3, c2, c3 >= 0); a2, b2, c1 free (checked after).
LOWER = np.array([1e-6, -np.inf, 0.0, 0.0, -np.inf, 0.0, -np.inf, 0.0, 0.0])


UPPER = np.full(9, np.inf)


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
    return replace(base, suspension=suspension_of(theta), source=source)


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


def _cov_unit(J, scale):
    """(J^T J)^-1 by the SVD of the column-scaled J (unit residual variance)."""
    _, sv, Vt = np.linalg.svd(J * scale, full_matrices=False)
    # directions the data do not see (condition > 1e12) get the variance of condition 1e12: huge, finite
    inv = 1.0 / np.maximum(sv, 1e-12 * max(sv.max(), 1e-300)) ** 2
    return (Vt.T * inv) @ Vt * np.outer(scale, scale), sv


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
