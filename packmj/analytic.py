"""Analytic reference engine: the paper's scalar equations (3), (5), (7)-(10), (4b) in numpy, no MuJoCo.

Written from the derivation in the README ("Equations"), with the print's slips corrected:

- (6)/(8): the suspension force on the pack is F_py = -(F_pe + F_pd + F_pi).
- (2d): Coriolis 2 w x (u_dot e_y), not "2 w x u_dot/u".
- (5b)/(8): gravity's y component in pack axes is -g(-sin psi sin phi + cos psi cos theta cos phi); computed
  here as R^T g from the rotation matrix (``gravity_pack``); the ZXZ form ``gravity_pack_zxz`` is kept only as
  a cross-check.
- (10): M_pack = r x (-F_p) - M_p with r = d + u e_y the pack CoM relative to the trunk CoM.

Equation of motion along y_t (eq. 8, corrected), with A0 and kw from the trunk motion:

    (m + c1) u_dd + c2 sgn(u_dd) u_dd^2 + c3 u_dd^3 + F_pd(u_d) + F_pe(u) + m (A0 - kw u) = 0
    A0 = a_ty + alpha_z d_x - alpha_x d_z + w_x w_y d_x + w_y w_z d_z - (w_x^2 + w_z^2) d_y - g_py
    kw = w_x^2 + w_z^2
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .errors import PackmjError
from .pack import G_MPS2, Pack, solve_u_ddot
from .chain import U_LIMIT_M  # noqa: F401  (re-exported: the engines' divergence limit)
from .response import PackResponse, check_finite
from .trunk import TrunkMotion, TrunkState

#: Default largest integration step, s.
DT_MAX_S = 1e-3
#: Most integration steps one run may take (the MuJoCo engine's reference tables need ~200 bytes a step).
MAX_STEPS = 10_000_000


def gravity_pack(R_trunk_to_world: np.ndarray, g_mps2: float = G_MPS2) -> np.ndarray:
    """Gravity in pack (= trunk) axes, R^T (0, -g, 0). (N,3,3) -> (N,3)."""
    return -g_mps2 * R_trunk_to_world[:, 1, :]


def gravity_pack_zxz(psi, theta, phi, g_mps2: float = G_MPS2) -> np.ndarray:
    """Gravity in pack axes from ZXZ Euler angles, R = Rz(psi) Rx(theta) Rz(phi): eq. (5) with (5b) corrected."""
    sps, cps = np.sin(psi), np.cos(psi)
    sth, cth = np.sin(theta), np.cos(theta)
    sph, cph = np.sin(phi), np.cos(phi)
    gx = -g_mps2 * (sps * cph + cps * cth * sph)
    gy = -g_mps2 * (-sps * sph + cps * cth * cph)  # the print has +sin(psi) sin(phi)
    gz = -g_mps2 * (-cps * sth)
    return np.stack([gx, gy, gz], axis=-1)


def pack_acceleration(a_t, w, al, d, u, ud, udd) -> np.ndarray:
    """Pack CoM acceleration in pack axes, eq. (3a)-(3c) (corrected (2d)). Inputs time-first, trunk axes."""
    ax_, ay_, az_ = a_t.T
    wx, wy, wz = w.T
    alx, aly, alz = al.T
    dx, dy, dz = d
    ry = dy + u
    apx = ax_ + aly * dz - alz * ry + wx * wy * ry - (wy**2 + wz**2) * dx + wx * wz * dz - 2 * wz * ud
    apy = ay_ + alz * dx - alx * dz + wy * wz * dz - (wx**2 + wz**2) * ry + wx * wy * dx + udd
    apz = az_ + alx * ry - aly * dx + wx * wz * dx - (wx**2 + wy**2) * dz + wy * wz * ry + 2 * wx * ud
    return np.column_stack([apx, apy, apz])


def forcing_terms(pack: Pack, ks: TrunkState, g_mps2: float = G_MPS2) -> tuple[np.ndarray, np.ndarray]:
    """(A0, kw) of the corrected eq. (8) at the times of ``ks``, each (N,)."""
    a_t = ks.acc_trunk_mps2
    w, al = ks.omega_radps, ks.alpha_radps2
    dx, dy, dz = pack.d_m
    kw = w[:, 0] ** 2 + w[:, 2] ** 2
    gpy = gravity_pack(ks.R_trunk_to_world, g_mps2)[:, 1]
    A0 = (a_t[:, 1] + al[:, 2] * dx - al[:, 0] * dz + w[:, 0] * w[:, 1] * dx + w[:, 1] * w[:, 2] * dz
          - kw * dy - gpy)
    return A0, kw


def pack_outputs(pack: Pack, ks: TrunkState, u, ud, *, g_mps2: float = G_MPS2, info=None) -> PackResponse:
    """Forces and moments from the trunk kinematics and the pack state (u, u_dot) at the same times."""
    s = pack.suspension
    m = pack.mass_kg
    A0, kw = forcing_terms(pack, ks, g_mps2)
    Fe, Fd = s.elastic_N(u), s.damping_N(ud)
    R = -(Fe + Fd + m * (A0 - kw * u))
    udd = np.array([solve_u_ddot(r, m + s.c[0], s.c[1], s.c[2]) for r in R])
    Fi = s.inertial_N(udd)
    a_p = pack_acceleration(ks.acc_trunk_mps2, ks.omega_radps, ks.alpha_radps2, pack.d_m, u, ud, udd)
    g_p = gravity_pack(ks.R_trunk_to_world, g_mps2)
    Fp = m * (a_p - g_p)  # eq. (4a)/(9); its y component equals -(Fe + Fd + Fi) by eq. (8)
    J = pack.J_kgm2
    w, al = ks.omega_radps, ks.alpha_radps2
    Mp = al @ J.T + np.cross(w, w @ J.T)  # eq. (4b)
    r = np.tile(pack.d_m, (len(u), 1))
    r[:, 1] += u
    Fpack = -Fp  # eq. (10)
    Mpack = np.cross(r, -Fp) - Mp  # eq. (10) with r from the trunk CoM to the pack CoM
    resp = PackResponse(
        time_s=ks.t_s, u_m=np.asarray(u, float), u_dot_mps=np.asarray(ud, float), u_ddot_mps2=udd,
        Fp_N=Fp, Mp_Nm=Mp, Fpack_N=Fpack, Mpack_Nm=Mpack,
        Fp_y_elastic_N=-Fe, Fp_y_damping_N=-Fd, Fp_y_inertial_N=-Fi, info=dict(info or {}),
    )
    check_finite(resp.columns(), "analytic engine")
    return resp


def pack_acceleration_rel(a_t, w, al, r, v_rel, a_rel) -> np.ndarray:
    """Pack CoM acceleration, trunk axes: a_t + al x r + w x (w x r) + 2 w x v_rel + a_rel (all (N,3))."""
    return a_t + np.cross(al, r) + np.cross(w, np.cross(w, r)) + 2.0 * np.cross(w, v_rel) + a_rel


def rot_x(phi) -> np.ndarray:
    """Rotations about x by phi, (...,) -> (..., 3, 3): the pack axes of a pack rolled by phi, in trunk axes."""
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    R = np.zeros(phi.shape + (3, 3))
    R[..., 0, 0], R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = 1.0, c, -s, s, c
    return R


def roll_swing(h_m, phi, phi_dot=0.0, phi_ddot=0.0) -> tuple:
    """The pack CoM's offset along y_t and z_t when the pack rolls by phi about a pivot h above it, with its first and
    second time derivatives: (dy, dy', dy'', dz, dz', dz'') = (h (1 - cos phi), ..., -h sin phi, ...)."""
    c, s = np.cos(phi), np.sin(phi)
    return (h_m * (1 - c), h_m * s * phi_dot, h_m * (s * phi_ddot + c * phi_dot ** 2),
            -h_m * s, -h_m * c * phi_dot, -h_m * (c * phi_ddot - s * phi_dot ** 2))


def pack_com_in_trunk(pack: Pack, resp: PackResponse) -> tuple[np.ndarray, np.ndarray]:
    """From a response: the pack CoM relative to the trunk CoM, trunk axes (N,3), and the pack-to-trunk axes
    rotation (N,3,3) (the identity unless the pack rolls). u_m is already the CoM's whole slide along y_t."""
    n = len(resp.u_m)
    r = np.tile(pack.d_m, (n, 1))
    r[:, 1] += resp.u_m
    R_pt = np.tile(np.eye(3), (n, 1, 1))
    if "z_lateral_m" in resp.extra:
        r[:, 2] += resp.extra["z_lateral_m"]
    if "phi_roll_rad" in resp.extra:
        ph = resp.extra["phi_roll_rad"]
        r[:, 2] += roll_swing(pack.effect("pack_roll")["pivot_above_com_m"], ph)[3]
        R_pt = rot_x(ph)
    return r, R_pt


def pack_outputs_effects(pack: Pack, ks: TrunkState, X, A, Fs, *, g_mps2: float = G_MPS2, info=None) -> PackResponse:
    """Forces and moments of a pack with effects (packmj.chain "With effects") from its state at the samples.

    X (N,8) = (u, u_dot, w, w_dot, z, z_dot, phi, phi_dot), A (N,4) = (u_ddot, w_ddot, z_ddot, phi_ddot), Fs (N,)
    the suspension force on the pack along y_t. ``pack`` is resolved (real mass). The pack CoM is at
    r = d + (0, s + h (1 - cos phi), z - h sin phi), s = w + u; the pack axes are the trunk's rotated by phi about
    x_t. u_m, u_dot, u_ddot: r_y - d_y and its derivatives (what markers measure). F_p, M_p in pack axes.
    """
    from .chain import efx_of, law_extra

    u, ud, w, wd, z, zd, ph, phd = X.T
    udd, wdd, zdd, phdd = A.T
    roll = pack.effect("pack_roll")
    hp = roll["pivot_above_com_m"] if roll is not None else 0.0
    s_, sd, sdd = u + w, ud + wd, udd + wdd
    zero = np.zeros_like(u)
    n = len(u)
    dy, dyd, dydd, dz, dzd, dzdd = roll_swing(hp, ph, phd, phdd)
    ry, ryd, rydd = s_ + dy, sd + dyd, sdd + dydd
    rz, rzd, rzdd = z + dz, zd + dzd, zdd + dzdd
    r = np.tile(pack.d_m, (n, 1)) + np.column_stack([zero, ry, rz])
    w_, al = ks.omega_radps, ks.alpha_radps2
    a_p = pack_acceleration_rel(ks.acc_trunk_mps2, w_, al, r, np.column_stack([zero, ryd, rzd]),
                                np.column_stack([zero, rydd, rzdd]))
    m = pack.mass_kg
    F_t = m * (a_p - gravity_pack(ks.R_trunk_to_world, g_mps2))  # trunk axes
    R = rot_x(ph)  # pack axes -> trunk axes
    RT = np.transpose(R, (0, 2, 1))
    ex = np.array([1.0, 0.0, 0.0])
    wp = np.einsum("nij,nj->ni", RT, w_ + phd[:, None] * ex)
    ap = np.einsum("nij,nj->ni", RT, al + phdd[:, None] * ex + phd[:, None] * np.cross(w_, ex))
    J = pack.J_kgm2
    Mp = ap @ J.T + np.cross(wp, wp @ J.T)
    Fp = np.einsum("nij,nj->ni", RT, F_t)
    Mpack = np.cross(r, -F_t) - np.einsum("nij,nj->ni", R, Mp)
    sus = pack.suspension
    e = efx_of([x for x in pack.effects if x.name == "bilinear_stiffness"])
    elastic = -(sus.elastic_N(u) - law_extra(e, u, ud, zero))  # the bilinear part is elastic
    damping, inertial = -sus.damping_N(ud), -sus.inertial_N(udd)
    extra = {"Fp_y_effects_N": Fs - elastic - damping - inertial}
    cols = [u, ud]
    for name, key, q, qd in (("tissue_compliance", "w_tissue_m", w, wd), ("lateral_slide", "z_lateral_m", z, zd),
                             ("pack_roll", "phi_roll_rad", ph, phd)):
        if pack.effect(name) is not None:
            extra[key] = q
            cols += [q, qd]
    resp = PackResponse(time_s=ks.t_s, u_m=ry, u_dot_mps=ryd, u_ddot_mps2=rydd, Fp_N=Fp, Mp_Nm=Mp, Fpack_N=-F_t,
                        Mpack_Nm=Mpack, Fp_y_elastic_N=elastic, Fp_y_damping_N=damping, Fp_y_inertial_N=inertial,
                        info=dict(info or {}), state=np.column_stack(cols), extra=extra)
    check_finite(resp.columns(), "analytic engine")
    return resp


def static_state(pack: Pack, g_pack_mps2) -> tuple[float, ...]:
    """Engine state of the pack at rest with gravity g_pack (trunk axes, (3,)): the suspension's static slide
    (with preload and bilinear stiffness), the tissue's deflection (pack and contact weigh on it), the lateral
    slide's (friction and velocities zero). Length as the engine state of this pack."""
    from scipy.optimize import brentq

    pack = pack.resolved()
    m, gy, gz = pack.mass_kg, float(g_pack_mps2[1]), float(g_pack_mps2[2])
    if not pack.effects:
        return pack.static_sag_m(gy), 0.0
    pre = pack.effect("strap_preload")
    bl = pack.effect("bilinear_stiffness")
    target = m * gy + (pre["F0_N"] if pre is not None else 0.0)

    def f(u):
        extra = bl["dk_N_per_m"] * max(u - bl["knee_m"], 0.0) if bl is not None else 0.0
        return pack.suspension.elastic_N(u) + extra - target

    hi = abs(target) / pack.suspension.a[0] + 1e-6
    while f(hi) < 0 and hi < U_LIMIT_M:
        hi *= 2
    lo = -hi
    while f(lo) > 0 and lo > -U_LIMIT_M:
        lo *= 2
    out = [brentq(f, lo, hi, xtol=1e-15), 0.0]
    tis = pack.effect("tissue_compliance")
    if tis is not None:
        out += [(m + tis["mass_kg"]) * gy / tis["k_N_per_m"], 0.0]
    lat = pack.effect("lateral_slide")
    if lat is not None:
        out += [m * gz / lat["k_N_per_m"], 0.0]
    roll = pack.effect("pack_roll")
    if roll is not None:  # k phi = m h (g_y sin phi - g_z cos phi): a pendulum on a torsion spring
        k, hp = roll["k_Nm_per_rad"], roll["pivot_above_com_m"]
        out += [brentq(lambda p: k * p - m * hp * (gy * np.sin(p) - gz * np.cos(p)), -1.0, 1.0, xtol=1e-15), 0.0]
    return tuple(float(v) for v in out)


def full_state(pack: Pack, x) -> np.ndarray:
    """(8,) = (u, u_dot, w, w_dot, z, z_dot, phi, phi_dot) from an engine state of the pack's own length (absent
    DOF zero; given only (u, u_dot), the others start at zero)."""
    from .effects import find, state_size

    x = [float(v) for v in x]
    if len(x) not in (2, state_size(pack.effects)):
        raise PackmjError(f"initial state {x}: expected {state_size(pack.effects)} values for this pack's effects "
                          "(u, u_dot, then w, w_dot for tissue_compliance, z, z_dot for lateral_slide, phi, phi_dot "
                          "for pack_roll)")
    out, k = np.zeros(8), 2
    out[:2] = x[:2]
    for i, name in ((2, "tissue_compliance"), (4, "lateral_slide"), (6, "pack_roll")):
        if find(pack.effects, name) is not None and len(x) > 2:
            out[i:i + 2] = x[k:k + 2]
            k += 2
    return out


def theta_of_pack(p: Pack) -> np.ndarray:
    s = p.suspension
    return np.array([*s.a, *s.b, *s.c], dtype=float)


def substeps(sample_dt_s: float, dt_max_s: float) -> int:
    """Integration steps per sample interval: the smallest n with sample_dt / n <= dt_max."""
    if not (math.isfinite(dt_max_s) and dt_max_s > 0):
        raise PackmjError(f"largest integration step {dt_max_s!r} s: expected a positive number of seconds")
    return max(1, int(math.ceil(sample_dt_s / dt_max_s * (1 - 1e-12))))


def half_step_grid(trunk: TrunkMotion, dt_max_s: float) -> tuple[int, float, np.ndarray]:
    """(steps per sample interval, step h, the RK4 half-step times 0, h/2, ..., since the first sample) for a
    batched integration of the whole trunk motion at steps <= dt_max_s."""
    n_sub = substeps(trunk.dt_s, dt_max_s)
    h = trunk.dt_s / n_sub
    return n_sub, h, 0.5 * h * np.arange(2 * (trunk.n - 1) * n_sub + 1)


def check_step_count(n_intervals: int, n_sub: int, dt_max_s: float) -> int:
    """Total integration steps; refuse runs whose reference tables would not fit in memory."""
    nstep = n_intervals * n_sub
    if nstep > MAX_STEPS:
        raise PackmjError(f"the trunk table needs {nstep:.3g} integration steps at a largest step of {dt_max_s:g} s "
                          f"(limit {MAX_STEPS:.0e}): increase the largest step (--dt-max) or split the table")
    return nstep


def divergence_error(engine: str, t: float, u: float) -> PackmjError:
    return PackmjError(f"{engine} engine: the pack solution diverges at t = {t:.4f} s (|u| = {abs(u):.3g} m, "
                       f"limit {U_LIMIT_M} m); check the suspension parameters and the trunk motion")


class AnalyticEngine:
    """Reference engine: RK4 on the same step grid as the MuJoCo engine (or scipy DOP853 with ``method``).

    The trunk kinematics are evaluated from the splines at every stage time; the pack state is integrated from
    the corrected eq. (8); outputs from eqs. (3), (4), (9), (10).
    """

    name = "analytic"

    def __init__(self, pack: Pack, trunk: TrunkMotion, *, dt_max_s: float = DT_MAX_S, method: str = "rk4",
                 rtol: float = 1e-11, g_mps2: float = G_MPS2, native: bool | None = None):
        if method not in ("rk4", "dop853"):
            raise PackmjError(f"analytic engine: unknown method {method!r}; expected 'rk4' or 'dop853'")
        pack = pack.resolved()
        self.pack, self.trunk, self.method, self.rtol, self.g = pack, trunk, method, rtol, g_mps2
        self.n_sub = substeps(trunk.dt_s, dt_max_s)
        self.h_s = trunk.dt_s / self.n_sub
        self.nstep = check_step_count(trunk.n - 1, self.n_sub, dt_max_s)
        self._ks_samples = trunk.samples
        self.native = native
        if pack.effects:
            if method != "rk4":
                raise PackmjError("analytic engine: method 'dop853' covers the paper's model only; a pack with "
                                  "[effects] runs with method 'rk4'")
            from .chain import kinematic_rows

            tau_half = 0.5 * self.h_s * np.arange(2 * self.nstep + 1)
            self._F = kinematic_rows(trunk.evaluate_since_start(tau_half), g_mps2)
        elif method == "rk4":
            tau_half = 0.5 * self.h_s * np.arange(2 * self.nstep + 1)
            A0, kw = forcing_terms(pack, trunk.evaluate_since_start(tau_half), g_mps2)
            self._A0, self._kw = A0.tolist(), kw.tolist()

    def _accel(self, u: float, ud: float, A0: float, kw: float) -> float:
        s, m = self.pack.suspension, self.pack.mass_kg
        a1, a2, a3 = s.a
        b1, b2, b3 = s.b
        Fe = u * (a1 + a2 * abs(u) + a3 * u * u)
        Fd = ud * (b1 + b2 * abs(ud) + b3 * ud * ud)
        return solve_u_ddot(-(Fe + Fd + m * (A0 - kw * u)), m + s.c[0], s.c[1], s.c[2])

    def run(self, u0_m: float = 0.0, udot0_mps: float = 0.0, *extra: float) -> PackResponse:
        """Integrate from (u0, u_dot0) at the first sample; the response at every trunk sample.

        With effect DOF, ``extra`` = (w, w_dot) and/or (z, z_dot) (default 0)."""
        if self.pack.effects:
            return self._run_effects(full_state(self.pack, (u0_m, udot0_mps, *extra)))
        if self.method == "rk4":
            u, ud = self._rk4(float(u0_m), float(udot0_mps))
        else:
            u, ud = self._dop853(float(u0_m), float(udot0_mps))
        info = {"engine": self.name, "method": self.method, "dt_s": self.h_s if self.method == "rk4" else None}
        resp = pack_outputs(self.pack, self._ks_samples, u, ud, g_mps2=self.g, info=info)
        return replace(resp, time_s=self.trunk.time_s.copy())  # the table's own sample times

    def _run_effects(self, x0: np.ndarray) -> PackResponse:
        from .chain import efx_of, flags_of, integrate_effects

        p = self.pack
        geom = np.concatenate([p.d_m, p.J_kgm2.ravel()])
        run = integrate_effects(theta_of_pack(p)[None], p.mass_kg, self._F, self.h_s, x0[None],
                                efx_of(p.effects)[None], geom, flags=flags_of(p.effects), native=self.native)
        sl = slice(None, None, self.n_sub)
        if run.diverged[0]:
            raise divergence_error(self.name, self.trunk.t0_s, float("nan"))
        X = np.column_stack([a[0, sl] for a in (run.u_m, run.u_dot_mps, run.w_m, run.w_dot_mps, run.z_m,
                                                 run.z_dot_mps, run.phi_rad, run.phi_dot_radps)])
        A = np.column_stack([a[0, sl] for a in (run.u_ddot_mps2, run.w_ddot_mps2, run.z_ddot_mps2,
                                                 run.phi_ddot_radps2)])
        info = {"engine": self.name, "method": "rk4 (effects, packmj.chain)", "dt_s": self.h_s,
                "effects": [e.name for e in p.effects]}
        resp = pack_outputs_effects(p, self._ks_samples, X, A, run.F_s_N[0, sl], g_mps2=self.g, info=info)
        return replace(resp, time_s=self.trunk.time_s.copy())

    def _rk4(self, u: float, ud: float):
        A0, kw, h, f = self._A0, self._kw, self.h_s, self._accel
        n_sub, n = self.n_sub, self.trunk.n
        us, uds = [u], [ud]
        for i in range(self.nstep):
            j = 2 * i
            k1v = f(u, ud, A0[j], kw[j])
            k2u = ud + 0.5 * h * k1v
            k2v = f(u + 0.5 * h * ud, k2u, A0[j + 1], kw[j + 1])
            k3u = ud + 0.5 * h * k2v
            k3v = f(u + 0.5 * h * k2u, k3u, A0[j + 1], kw[j + 1])
            k4u = ud + h * k3v
            k4v = f(u + h * k3u, k4u, A0[j + 2], kw[j + 2])
            u += h / 6.0 * (ud + 2.0 * k2u + 2.0 * k3u + k4u)
            ud += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            if not abs(u) <= U_LIMIT_M:
                raise divergence_error(self.name, self.trunk.t0_s + (i + 1) * h, u)
            if (i + 1) % n_sub == 0:
                us.append(u)
                uds.append(ud)
        assert len(us) == n
        return np.array(us), np.array(uds)

    def _dop853(self, u: float, ud: float):
        """scipy DOP853, one sample interval at a time (the spline knots), with the forcing A0, kw represented
        inside each interval by degree-15 Chebyshev interpolants (the splines are analytic between knots, so
        this is exact to rounding) to avoid evaluating the rotation spline at every right-hand-side call."""
        from numpy.polynomial import chebyshev as C
        from scipy.integrate import solve_ivp

        tr, K = self.trunk, 16
        t = tr.dt_s * np.arange(tr.n)  # tau, s since the first sample
        xk = np.cos(np.pi * (np.arange(K) + 0.5) / K)  # Chebyshev nodes on [-1, 1]
        mid, half = 0.5 * (t[1:] + t[:-1]), 0.5 * tr.dt_s
        A0, kw = forcing_terms(self.pack, tr.evaluate_since_start((mid[:, None] + half * xk[None, :]).ravel()),
                                self.g)
        cA = C.chebfit(xk, A0.reshape(-1, K).T, K - 1)  # (K, n-1)
        ck = C.chebfit(xk, kw.reshape(-1, K).T, K - 1)
        us, uds = [u], [ud]
        x = [u, ud]
        for i in range(tr.n - 1):
            ca, cw, tm = cA[:, i], ck[:, i], mid[i]

            def rhs(tt, y, ca=ca, cw=cw, tm=tm):
                s = (tt - tm) / half
                return [y[1], self._accel(y[0], y[1], float(C.chebval(s, ca)), float(C.chebval(s, cw)))]

            sol = solve_ivp(rhs, (t[i], t[i + 1]), x, method="DOP853", rtol=self.rtol, atol=self.rtol * 1e-3)
            if not sol.success:
                raise PackmjError(f"analytic engine: DOP853 failed ({sol.message})")
            x = [float(sol.y[0, -1]), float(sol.y[1, -1])]
            if not abs(x[0]) <= U_LIMIT_M:
                raise divergence_error(self.name, tr.t0_s + float(t[i + 1]), x[0])
            us.append(x[0])
            uds.append(x[1])
        return np.array(us), np.array(uds)
