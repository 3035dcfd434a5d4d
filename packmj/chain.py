"""Batched integrator of the pack's motion along y_t: many runs and parameter sets at once (numpy, RK4).

The identification fits simulate dozens of runs for dozens of parameter sets per iteration; a Python loop
per run would be far too slow, so this module integrates a batch of B independent problems in lock-step,
each with its own suspension parameters, forcing and step size.

Model, along y_t (README "Equations"; eq. 8 corrected), with the trunk-induced forcing A0(t), kw(t):

- without tissue: (m + c1) u_dd + c2 sgn(u_dd) u_dd^2 + c3 u_dd^3 + F_pd(u_d) + F_pe(u) + m (A0 - kw u) = 0
- with soft tissue in series (``Tissue``): a contact of effective mass m_c between the trunk and the
  suspension, on a spring-damper k_t, c_t (deflection w along y_t); the pack slides s = w + u from d.
    pack:     m (A0 - kw s + w_dd + u_dd) = F_s,      F_s = -(F_pe(u) + F_pd(u_d) + F_pi(u_dd))
    contact:  m_c (A0 - kw w + w_dd) = -k_t w - c_t w_d - F_s
  Eliminating w_dd: (m_r + c1) u_dd + c2 sgn u_dd^2 + c3 u_dd^3 = -(F_pe + F_pd) + m_r (kw u + (k_t w +
  c_t w_d)/m_c), with the reduced mass m_r = m m_c / (m + m_c); one root for valid suspensions (as the core).

The rig is the special case of an upright mannequin moving vertically: A0 = y_m_dd + g, kw = 0.
Parameters theta (B, 9): a1 a2 a3 b1 b2 b3 c1 c2 c3 (pack file units). Forcing is given on the RK4 half-step
grid: arrays (B, 2 n + 1) at t0 + k h / 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import PackmjError

PARAM_NAMES = ("a1", "a2", "a3", "b1", "b2", "b3", "c1", "c2", "c3")
PARAM_UNITS = ("N/m", "N/m^2", "N/m^3", "N s/m", "N s^2/m^2", "N s^3/m^3", "kg", "kg s^2/m", "kg s^4/m^2")
#: |u| beyond which a batch member counts as diverged (as the engines).
U_LIMIT_M = 0.5


@dataclass(frozen=True)
class Tissue:
    """Soft tissue in series with the suspension: contact mass (kg), stiffness (N/m), damping (N s/m)."""

    k_N_per_m: float
    c_Ns_per_m: float
    mass_kg: float = 1.0

    def __post_init__(self):
        if not (self.k_N_per_m > 0 and self.c_Ns_per_m >= 0 and self.mass_kg > 0):
            raise PackmjError(f"tissue k = {self.k_N_per_m} N/m, c = {self.c_Ns_per_m} N s/m, m = {self.mass_kg} kg: "
                              "expected k > 0, c >= 0, m > 0")


def theta_of(susp) -> np.ndarray:
    """(9,) parameter vector of a Suspension."""
    return np.array([*susp.a, *susp.b, *susp.c], dtype=float)


def signed_cubic(p1, p2, p3, x):
    """p3 x^3 + p2 sgn(x) x^2 + p1 x, elementwise (the form of each line of eq. 7)."""
    return x * (p1 + p2 * np.abs(x) + p3 * x * x)


def solve_cubic_accel(R, M, c2, c3, iters: int = 60):
    """Vectorised root x of M x + c2 sgn(x) x^2 + c3 x^3 = R (M > 0, c2, c3 >= 0): Newton from |R|/M,
    monotone (see pack.solve_u_ddot); stops when every member has converged."""
    r = np.abs(R)
    y = r / M
    if np.all(c2 == 0) and np.all(c3 == 0):
        return R / M
    for _ in range(iters):
        f = ((c3 * y + c2) * y + M) * y - r
        df = (3.0 * c3 * y + 2.0 * c2) * y + M
        step = f / df
        y = y - step
        if np.all(step <= 1e-14 * y + 1e-300):
            break
    return np.copysign(y, R)


@dataclass(frozen=True)
class ChainRun:
    """Batched solution on the step grid: every array (B, n+1). w arrays are zero without tissue.

    F_s_N: suspension force on the pack along y_t (= the simulate output's Fp_y_N).
    """

    t_s: np.ndarray
    u_m: np.ndarray
    u_dot_mps: np.ndarray
    u_ddot_mps2: np.ndarray
    w_m: np.ndarray
    w_dot_mps: np.ndarray
    w_ddot_mps2: np.ndarray
    F_s_N: np.ndarray
    diverged: np.ndarray  # (B,) bool


def _accels(theta, m, A0, kw, u, v, w, wd, tissue):
    a1, a2, a3, b1, b2, b3, c1, c2, c3 = theta.T
    E = signed_cubic(a1, a2, a3, u)
    D = signed_cubic(b1, b2, b3, v)
    if tissue is None:
        udd = solve_cubic_accel(-(E + D) - m * (A0 - kw * u), m + c1, c2, c3)
        return udd, np.zeros_like(udd), -(E + D + signed_cubic(c1, c2, c3, udd))
    kt, ct, mc = tissue
    mr = m * mc / (m + mc)
    T = kt * w + ct * wd
    udd = solve_cubic_accel(-(E + D) + mr * (kw * u + T / mc), mr + c1, c2, c3)
    Fs = -(E + D + signed_cubic(c1, c2, c3, udd))
    wdd = (-T - Fs) / mc - A0 + kw * w
    return udd, wdd, Fs


def integrate(theta, mass_kg, A0, kw, dt_s, x0, *, tissue: Tissue | tuple | None = None, t0_s=0.0,
              where: str = "chain", native: bool | None = None) -> ChainRun:
    """RK4 of B problems in lock-step.

    theta (B,9); mass_kg scalar or (B,); A0, kw (B, 2n+1) on the half-step grid (kw may be a scalar 0);
    dt_s scalar or (B,); x0 (B,2) = (u, u_dot) or (B,4) = (u, u_dot, w, w_dot) with tissue; tissue: a Tissue
    (same for all) or a tuple of (B,) arrays (k, c, m_c).
    """
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    B = theta.shape[0]
    A0 = np.asarray(A0, dtype=float)
    if A0.ndim == 1:
        A0 = np.broadcast_to(A0, (B, A0.size))
    n2 = A0.shape[1]
    if n2 % 2 != 1 or n2 < 3:
        raise PackmjError(f"{where}: forcing must be given on the half-step grid (2 n + 1 points), got {n2}")
    n = (n2 - 1) // 2
    kw = np.broadcast_to(np.asarray(kw, dtype=float), A0.shape) if np.ndim(kw) else np.zeros_like(A0)
    m = np.broadcast_to(np.asarray(mass_kg, dtype=float), (B,))
    h = np.broadcast_to(np.asarray(dt_s, dtype=float), (B,))
    if isinstance(tissue, Tissue):
        tissue = tuple(np.full(B, v) for v in (tissue.k_N_per_m, tissue.c_Ns_per_m, tissue.mass_kg))
    x0 = np.asarray(x0, dtype=float).reshape(B, -1)
    lib = None
    if native is not False:
        from .native import load_chain

        lib = load_chain()
        if lib is None and native:
            raise PackmjError("the compiled chain integrator is not available")
    if lib is not None:
        return _integrate_native(lib, theta, m, A0, kw, h, x0, tissue, t0_s)
    u, v = x0[:, 0].copy(), x0[:, 1].copy()
    if tissue is not None:
        w, wd = (x0[:, 2].copy(), x0[:, 3].copy()) if x0.shape[1] == 4 else (np.zeros(B), np.zeros(B))
    else:
        w = wd = np.zeros(B)
    out = {k: np.empty((B, n + 1)) for k in ("u", "v", "udd", "w", "wd", "wdd", "Fs")}
    diverged = np.zeros(B, dtype=bool)

    def f(u, v, w, wd, j):
        return _accels(theta, m, A0[:, j], kw[:, j], u, v, w, wd, tissue)

    for i in range(n + 1):
        j = 2 * i
        a1u, a1w, Fs = f(u, v, w, wd, j)
        out["u"][:, i], out["v"][:, i], out["udd"][:, i] = u, v, a1u
        out["w"][:, i], out["wd"][:, i], out["wdd"][:, i], out["Fs"][:, i] = w, wd, a1w, Fs
        if i == n:
            break
        hh = 0.5 * h
        u2, v2, w2, wd2 = u + hh * v, v + hh * a1u, w + hh * wd, wd + hh * a1w
        a2u, a2w, _ = f(u2, v2, w2, wd2, j + 1)
        u3, v3, w3, wd3 = u + hh * v2, v + hh * a2u, w + hh * wd2, wd + hh * a2w
        a3u, a3w, _ = f(u3, v3, w3, wd3, j + 1)
        u4, v4, w4, wd4 = u + h * v3, v + h * a3u, w + h * wd3, wd + h * a3w
        a4u, a4w, _ = f(u4, v4, w4, wd4, j + 2)
        u = u + h / 6.0 * (v + 2 * v2 + 2 * v3 + v4)
        v = v + h / 6.0 * (a1u + 2 * a2u + 2 * a3u + a4u)
        if tissue is not None:
            w = w + h / 6.0 * (wd + 2 * wd2 + 2 * wd3 + wd4)
            wd = wd + h / 6.0 * (a1w + 2 * a2w + 2 * a3w + a4w)
        bad = ~(np.abs(u) <= U_LIMIT_M)
        if bad.any():
            diverged |= bad
            u = np.where(bad, 0.0, u)
            v = np.where(bad, 0.0, v)
    t = t0_s + h[:, None] * np.arange(n + 1)
    if diverged.any():
        for k in out:
            out[k][diverged] = np.nan
    return ChainRun(t_s=t, u_m=out["u"], u_dot_mps=out["v"], u_ddot_mps2=out["udd"], w_m=out["w"],
                    w_dot_mps=out["wd"], w_ddot_mps2=out["wdd"], F_s_N=out["Fs"], diverged=diverged)


def _integrate_native(lib, theta, m, A0, kw, h, x0, tissue, t0_s) -> ChainRun:
    import ctypes

    B, n2 = A0.shape
    n = (n2 - 1) // 2
    dp = ctypes.POINTER(ctypes.c_double)
    c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    th, mm, F, K, hh = c(theta), c(m), c(A0), c(kw), c(h)
    X = np.zeros((B, 4))
    X[:, : min(4, x0.shape[1])] = x0[:, :4]
    T = c(np.column_stack(tissue)) if tissue is not None else None
    out = np.empty((7, B, n + 1))
    div = np.zeros(B, dtype=np.int32)
    ptr = lambda a: a.ctypes.data_as(dp) if a is not None else None  # noqa: E731
    lib.packmj_chain(B, n, ptr(th), ptr(mm), ptr(F), ptr(K), ptr(hh), ptr(X), ptr(T), ptr(out),
                     div.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
    diverged = div.astype(bool)
    if diverged.any():
        out[:, diverged] = np.nan
    t = t0_s + h[:, None] * np.arange(n + 1)
    return ChainRun(t_s=t, u_m=out[0], u_dot_mps=out[1], u_ddot_mps2=out[2], w_m=out[3], w_dot_mps=out[4],
                    w_ddot_mps2=out[5], F_s_N=out[6], diverged=diverged)
