"""Discovery: find where the model and the measured pack disagree, name the missing effect, add it, show the gap shrink.

Workflow (README "Discovery"), on trials with measured pack motion:

1. **Gap.** The current model (the pack file; at first the paper's model) is simulated through every trial's
   measured trunk (packmj.chain's analytic twin of the engines, from the measured pack state at the first
   sample). Per channel (``CHANNELS``) its cycle curves are tested against the measured ones
   (packmj.discrepancy: where in the cycle, which stride harmonics, beyond cycle-to-cycle variability; a
   channel counts at p < 0.05 / number of channels).
2. **Candidates.** Every catalogue effect not yet in the model, and ``recalibrate`` (a1, a3, b1, c1 refitted),
   is added in turn; its few parameters (and those of effects found before) are fitted by least squares on
   the samples of training cycles, weighted per channel by the cycle-to-cycle variability of the residual.
   Each is scored on held-out cycles: ``FOLDS``-fold cross-validation by whole cycles (never by samples).
   Per cycle the held-out loss l = sum over channels of the mean squared weighted residual. A candidate's
   score is the fraction of the current model's systematic held-out loss (l - number of channels, the noise
   floor) that it removes; its significance a one-sided sign-flip permutation test over cycles of the paired
   loss differences; BIC with one observation per cycle and channel; and the correlation of its
   parameters (collinearity within) and of its predicted change with the runner-up's (between candidates).
3. **Name.** The best candidate is named when it is significant (p < 0.05), explains at least
   ``MIN_EXPLAINED`` of the gap, and is distinguishable from the runner-up (predictions not collinear, or its
   held-out loss significantly lower). Else the answer is ``unexplained`` (a significant gap no candidate
   explains) -- never a confident wrong name. No significant gap at all: ``none``.
4. **Add** the winner, re-simulate, and repeat from 1 while a further effect is significant (at most
   ``max_effects``). The gap before and after is the held-out nRMSE per channel (mean curves over all
   cycles, each cycle predicted by the fit that did not see it). The MuJoCo engine re-simulates the final model
   as a cross-check of the analytic twin.

The prediction of a measured channel is what the measurement pipeline would compute (packmj.measured): the
pack's slide s = w + u and lateral position z relative to the trunk, and the forces as the stated mass times
the pack CoM's acceleration minus gravity (so a ``mass_error`` changes the motion, not the scale of eq. 11).
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from . import cycles as cyc
from .analytic import gravity_pack, half_step_grid, roll_swing
from .chain import EffectRun, efx_of, integrate_effects
from .discrepancy import MIN_CYCLES, compare_cycles
from .effects import CATALOGUE, make_effect
from .errors import PackmjError
from .measured import measure_pack
from .pack import Pack, pack_to_toml
from .response import check_not_inputs, json_safe, write_all_atomic

#: Channels compared (simulate-output names; z_lateral_m: pack CoM along z_t relative to d; phi_roll_rad: the
#: pack's rotation about x_t relative to the trunk).
CHANNELS = ("u_m", "z_lateral_m", "phi_roll_rad", "Fp_x_N", "Fp_y_N", "Fp_z_N")
FOLDS = 5
#: Smallest fraction of the current systematic gap the winner must explain on held-out cycles.
MIN_EXPLAINED = 0.5
#: |correlation| of two candidates' predicted changes above which they are indistinguishable by their fit (unless
#: one's held-out loss is significantly lower); then the simpler explanation wins if its BIC is lower by at least
#: BIC_STRONG ("very strong" evidence, Kass & Raftery 1995), else none is named.
COLLINEAR = 0.95
BIC_STRONG = 10.0
#: Held-out losses closer than this fraction of the noise floor (one unit per channel) are equivalent in practice:
#: a candidate "better" by less fits a few hundredths of the noise variance better (flexibility, not physics).
EQUIV_FRACTION = 0.02
#: Candidates whose all-cycle fit removes less than this fraction of the (training) gap are not cross-validated.
CV_MIN = 0.1
ALPHA = 0.05
#: Cycles starting this soon after a trial's first sample are not used (the initial state's transient), s.
BURN_IN_S = 0.5
#: Integration step of the fits (the trial's sample interval divided down to at most this), s.
DT_MAX_S = 0.005
N_PERM = 4096
#: back_friction's normal force comes from the trunk motion low-passed at this cut-off, Hz: the acceleration of a
#: marker-derived trunk is noisy (~1 m/s^2 at 0.5 mm and 15 Hz), and the noise inflates |F_px| (a low-biased mu).
NORMAL_CUTOFF_HZ = 6.0
#: Suspension parameters refitted by ``recalibrate`` and their reference scales.
RECAL = (("a1", 0, "a1_N_per_m", 1e3), ("a3", 2, "a3_N_per_m3", 1e5), ("b1", 3, "b1_Ns_per_m", 10.0),
         ("c1", 6, "c1_kg", 0.1))


# ------------------------------------------------------------------------------------------- parametrisation
@dataclass(frozen=True)
class Component:
    """A candidate's free parameters x (scaled to O(1)) and how they make a pack from the current one."""

    name: str
    keys: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    starts: tuple[tuple[float, ...], ...]

    @property
    def n(self) -> int:
        return len(self.keys)

    def values(self, x) -> dict:
        """Physical parameter values (units in the keys) from x."""
        x = [float(v) for v in x]
        if self.name == "tissue_compliance":
            return {"k_N_per_m": 10.0 ** x[0], "c_Ns_per_m": 100.0 * x[1]}
        if self.name == "lateral_slide":
            return {"k_N_per_m": 10.0 ** x[0], "c_Ns_per_m": 10.0 * x[1]}
        if self.name == "back_friction":
            return {"mu": x[0]}
        if self.name == "strap_preload":
            return {"F0_N": 10.0 * x[0]}
        if self.name == "bilinear_stiffness":
            return {"dk_N_per_m": 1000.0 * x[0], "knee_m": 0.01 * x[1]}
        if self.name == "mass_error":
            return {"dm_kg": x[0]}
        if self.name == "pack_roll":
            return {"k_Nm_per_rad": 10.0 ** x[0], "c_Nms_per_rad": x[1]}
        raise AssertionError(self.name)

    def apply(self, pack: Pack, x, base: Pack) -> Pack:
        if self.name == "recalibrate":
            th = _theta(base)
            for (_, i, _, sc), xi in zip(RECAL, x):
                th[i] = th[i] + float(xi) * _recal_scale(base, i, sc)
            return pack.with_suspension(a=tuple(th[0:3]), b=tuple(th[3:6]), c=tuple(th[6:9]))
        eff = tuple(e for e in pack.effects if e.name != self.name) + (make_effect(self.name, self.values(x)),)
        order = list(CATALOGUE)
        return replace(pack, effects=tuple(sorted(eff, key=lambda e: order.index(e.name))))

    def reported(self, x, base: Pack) -> dict:
        """Fitted parameters with units in the keys, prefixed by the component name."""
        if self.name == "recalibrate":
            th = _theta(self.apply(base, x, base))
            return {f"recalibrate.{k}": float(th[i]) for _, i, k, _ in RECAL}
        return {f"{self.name}.{k}": v for k, v in self.values(x).items()}


def _theta(p: Pack) -> np.ndarray:
    s = p.suspension
    return np.array([*s.a, *s.b, *s.c], dtype=float)


def _recal_scale(base: Pack, i: int, ref: float) -> float:
    v = abs(_theta(base)[i])
    return v if v > 0 else ref


def component(name: str, base: Pack, s_meas: np.ndarray) -> Component:
    """The parametrisation of a candidate for this base pack and measured slide (for the knee's starts)."""
    m, a1 = base.mass_kg, base.suspension.a[0]
    if name == "tissue_compliance":
        # up to 100 kN/m (22x the default suspension: stiffer tissue is indistinguishable from none; RK4 at
        # DT_MAX_S stays stable, h w < 2, for the contact mode)
        return Component(name, ("k_N_per_m", "c_Ns_per_m"), (2.5, 0.0), (5.0, 50.0),
                         ((3.5, 1.0), (4.0, 2.0), (4.5, 3.0), (4.9, 3.0)))
    if name == "lateral_slide":
        return Component(name, ("k_N_per_m", "c_Ns_per_m"), (1.0, 0.0), (6.0, 500.0),
                         ((2.7, 3.0), (3.3, 5.0), (3.9, 10.0)))
    if name == "back_friction":
        return Component(name, ("mu",), (0.0,), (3.0,), ((0.05,), (0.3,)))
    if name == "strap_preload":
        return Component(name, ("F0_N",), (-200.0,), (200.0,), ((0.0,),))
    if name == "bilinear_stiffness":
        q = np.quantile(s_meas, [0.2, 0.5, 0.8]) * 100.0
        starts = tuple((dk, float(k)) for k in q for dk in (0.5 * a1 / 1000.0, -0.3 * a1 / 1000.0))
        return Component(name, ("dk_N_per_m", "knee_m"), (-0.9 * a1 / 1000.0, -50.0), (50.0 * a1 / 1000.0, 50.0),
                         starts)
    if name == "mass_error":
        return Component(name, ("dm_kg",), (-0.5 * m,), (m,), ((0.0,),))
    if name == "pack_roll":  # 10 N m/rad .. 100 kN m/rad (RK4 at DT_MAX_S stays stable), damping 0-200 N m s/rad
        return Component(name, ("k_Nm_per_rad", "c_Nms_per_rad"), (1.0, 0.0), (5.0, 200.0),
                         ((1.7, 2.0), (2.3, 5.0), (3.0, 10.0)))
    if name == "recalibrate":
        th = _theta(base)
        lo, hi = [], []
        for _, i, _, sc in RECAL:
            s = _recal_scale(base, i, sc)
            floor = {0: 0.1 * th[0], 2: 0.0, 3: 0.0, 6: -0.5 * m}[i]
            lo.append((floor - th[i]) / s)
            hi.append(3.0 * max(abs(th[i]), sc) / s)
        return Component(name, tuple(k for _, _, k, _ in RECAL), tuple(lo), tuple(hi), (tuple([0.0] * len(RECAL)),))
    raise PackmjError(f"unknown candidate {name!r}; expected one of {', '.join(list(CATALOGUE) + ['recalibrate'])}")


# ------------------------------------------------------------------------------------------------- the data
@dataclass
class DTrial:
    """One trial prepared for discovery: forcing, observation kinematics, measured channels, cycles."""

    name: str
    time_s: np.ndarray
    h_s: float
    n_sub: int
    F: np.ndarray                  # (24, 2n+1) trunk kinematic rows on the half-step grid (+ low-passed, friction)
    kin: tuple                     # (a_t, w, al, g) (N,3) each at the samples, trunk axes
    d_m: np.ndarray                # the pack's d
    meas: dict                     # channel -> (N,)
    s0: tuple                      # measured (slide, its rate, z, z_dot, roll, roll rate) at the first sample
    g0: np.ndarray                 # gravity in trunk axes at the first sample
    cycles: list
    idx: list                      # per cycle: sample indices inside it
    norm: list = field(default_factory=list)        # per cycle: (window, W) of cycles.normaliser
    meas_curves: dict = field(default_factory=dict)  # channel -> (K, 101) measured cycle curves

    def curve(self, k: int, x: np.ndarray) -> np.ndarray:
        """Series x (N,) normalised over cycle k (101 points)."""
        window, W = self.norm[k]
        return W @ x[window]


def prepare(trial, pack: Pack, *, cycle_side: str = "left") -> DTrial:
    """A loaded trial (packmj.trial) with pack markers -> DTrial."""
    from scipy.interpolate import CubicSpline

    if not trial.has_pack_markers:
        raise PackmjError(f"{trial.path}: no pack markers: discovery needs measured pack motion (markers on the "
                          "pack, listed in the pack file's [pack.markers]); this trial can only be simulated")
    meas = measure_pack(pack, trial.trunk, trial.pack_markers_m(), trial.pack_labels, where=str(trial.path))
    tr = trial.trunk
    n_sub, h, tau_half = half_step_grid(tr, DT_MAX_S)
    from .chain import kinematic_rows
    from .kinematics import lowpass

    K = kinematic_rows(tr.evaluate_since_start(tau_half))
    F = np.vstack([K, lowpass(K.T, 2.0 / h, NORMAL_CUTOFF_HZ, where=str(trial.path)).T])  # + the normal force's
    ks = tr.samples
    kin = (ks.acc_trunk_mps2, ks.omega_radps, ks.alpha_radps2, gravity_pack(ks.R_trunk_to_world))
    z = meas.r_m[:, 2] - pack.d_m[2]
    cols = meas.columns()
    cols.update(z_lateral_m=z, phi_roll_rad=meas.roll_rad)
    obs = {ch: cols[ch] for ch in CHANNELS}
    zd0 = float(CubicSpline(tr.time_s, z)(tr.time_s[0], 1))
    phd0 = float(CubicSpline(tr.time_s, meas.roll_rad)(tr.time_s[0], 1))
    t = tr.time_s
    found = cyc.find_cycles(trial.events, side=cycle_side, t_start_s=t[0] - 1e-6, t_end_s=t[-1] + 1e-6)
    use = [c for c in found if c.start_s >= t[0] + BURN_IN_S and c.end_s <= t[-1] - cyc.EDGE_S]
    idx = [np.flatnonzero((t >= c.start_s - 1e-9) & (t < c.end_s - 1e-9)) for c in use]
    norm = [cyc.normaliser(t, c, cyc.N_POINTS) for c in use]
    mc = {ch: np.array([W @ obs[ch][w] for w, W in norm]).reshape(len(use), cyc.N_POINTS) for ch in CHANNELS}
    return DTrial(name=trial.name, time_s=t, h_s=h, n_sub=n_sub, F=F, kin=kin, d_m=pack.d_m, meas=obs,
                  s0=(float(meas.u_m[0]), float(meas.u_dot_mps[0]), float(z[0]), zd0, float(meas.roll_rad[0]), phd0),
                  g0=gravity_pack(ks.R_trunk_to_world[:1])[0], cycles=use, idx=idx, norm=norm, meas_curves=mc)


def predict(dt: DTrial, packs: list[Pack], stated_mass_kg: float) -> dict:
    """Predicted measured channels (P, N) of P packs of the same structure through trial dt."""
    from .chain import flags_of

    P = len(packs)
    res = [p.resolved() for p in packs]
    tissue, lateral, roll = (res[0].effect(n) is not None for n in ("tissue_compliance", "lateral_slide", "pack_roll"))
    theta = np.array([_theta(p) for p in res])
    mass = np.array([p.mass_kg for p in res])
    efx = np.array([efx_of(p.effects) for p in res])
    x0 = np.zeros((P, 8))
    s, sd, z, zd, ph, phd = dt.s0
    hps = np.zeros(P)
    for i, p in enumerate(res):
        ws = 0.0
        if tissue:
            t = p.effect("tissue_compliance")
            ws = (p.mass_kg + t["mass_kg"]) * dt.g0[1] / t["k_N_per_m"]
        if roll:
            hps[i] = p.effect("pack_roll")["pivot_above_com_m"]
        # measured CoM slide and lateral position -> joint coordinates (the roll's swing removed)
        ph0, phd0 = (ph, phd) if roll else (0.0, 0.0)
        s_j = s - hps[i] * (1 - math.cos(ph0)) - ws
        z_j = z + hps[i] * math.sin(ph0)
        x0[i] = (s_j, sd, ws, 0.0, z_j if lateral else 0.0, zd if lateral else 0.0, ph0, phd0)
    geom = np.concatenate([res[0].d_m, res[0].J_kgm2.ravel()])
    run: EffectRun = integrate_effects(theta, mass, dt.F, dt.h_s, x0, efx, geom, flags=flags_of(res[0].effects))
    sl = slice(None, None, dt.n_sub)
    S, Sd, Sdd = run.s_m[:, sl], (run.u_dot_mps + run.w_dot_mps)[:, sl], (run.u_ddot_mps2 + run.w_ddot_mps2)[:, sl]
    Z, Zd, Zdd = run.z_m[:, sl], run.z_dot_mps[:, sl], run.z_ddot_mps2[:, sl]
    Ph, Phd, Phdd = run.phi_rad[:, sl], run.phi_dot_radps[:, sl], run.phi_ddot_radps2[:, sl]
    dy, dyd, dydd, dz, dzd, dzdd = roll_swing(hps[:, None], Ph, Phd, Phdd)
    ry, ryd, rydd, rz, rzd, rzdd = S + dy, Sd + dyd, Sdd + dydd, Z + dz, Zd + dzd, Zdd + dzdd
    c, sn = np.cos(Ph), np.sin(Ph)
    a_t, w, al, g = (k[None] for k in dt.kin)
    zero = np.zeros_like(ry)
    r = dt.d_m + np.stack([zero, ry, rz], axis=-1)
    acc = (a_t + np.cross(al, r) + np.cross(w, np.cross(w, r)) + 2.0 * np.cross(w, np.stack([zero, ryd, rzd], axis=-1))
           + np.stack([zero, rydd, rzdd], axis=-1) - g)
    F = stated_mass_kg * acc  # trunk axes; the measurement gives pack axes (rolled by phi about x)
    Fy, Fz = c * F[..., 1] + sn * F[..., 2], -sn * F[..., 1] + c * F[..., 2]
    out = {"u_m": ry, "z_lateral_m": rz, "phi_roll_rad": Ph, "Fp_x_N": F[..., 0], "Fp_y_N": Fy, "Fp_z_N": Fz}
    bad = run.diverged
    if bad.any():
        for k in out:
            out[k][bad] = np.nan
    return out


# ------------------------------------------------------------------------------------------------ the model
@dataclass(frozen=True)
class Model:
    """The base pack plus components (effects found, a candidate) with their scaled parameters x."""

    base: Pack
    components: tuple = ()

    @property
    def n(self) -> int:
        return sum(c.n for c in self.components)

    def pack(self, x) -> Pack:
        p, k = self.base, 0
        for c in self.components:
            p = c.apply(p, x[k:k + c.n], self.base)
            k += c.n
        return p

    def reported(self, x) -> dict:
        out, k = {}, 0
        for c in self.components:
            out.update(c.reported(x[k:k + c.n], self.base))
            k += c.n
        return out


class Data:
    """All trials of a discovery, the channel weights and the cycle bookkeeping."""

    def __init__(self, trials: list[DTrial], stated_mass_kg: float, threads: int = 2):
        self.trials, self.m = trials, stated_mass_kg
        self.cycles = [(i, k) for i, t in enumerate(trials) for k in range(len(t.cycles))]
        self.sigma = {ch: 1.0 for ch in CHANNELS}
        self.pool = ThreadPoolExecutor(max_workers=max(1, min(threads, len(trials))))

    @property
    def n_cycles(self) -> int:
        return len(self.cycles)

    def predict(self, packs: list[Pack]) -> list[dict]:
        return list(self.pool.map(lambda t: predict(t, packs, self.m), self.trials))

    def set_sigma(self, preds: list[dict]) -> None:
        """Per channel: RMS over the cycle of the cycle-to-cycle SD of the residual within each trial, pooled over
        trials (noise and step-to-step variability; not the differences between trials, which an effect that
        depends on speed or cadence would put there): the unit of every weighted residual."""
        for ch in CHANNELS:
            sim, meas = self.curves(preds, ch, 0)
            d = meas - sim
            trial_of = np.array([i for i, _ in self.cycles])
            ss, dof = 0.0, 0
            for i in np.unique(trial_of):
                di = d[trial_of == i]
                if len(di) >= 2:
                    ss += float(np.sum((di - di.mean(axis=0)) ** 2)) / d.shape[1]
                    dof += len(di) - 1
            var = ss / dof if dof else float(np.mean(np.var(d, axis=0, ddof=1)))
            floor = 1e-5 if ch.endswith("_m") else (1e-5 if ch.endswith("_rad") else 0.05)
            self.sigma[ch] = max(math.sqrt(var), floor)

    def curves(self, preds: list[dict], ch: str, member: int = 0, cyc_ids=None):
        """(sim, meas) cycle curves (K, 101) of the cycles cyc_ids (default all)."""
        sim, meas = [], []
        for j, (i, k) in enumerate(self.cycles):
            if cyc_ids is not None and j not in cyc_ids:
                continue
            t = self.trials[i]
            sim.append(t.curve(k, preds[i][ch][member]))
            meas.append(t.meas_curves[ch][k])
        return np.array(sim), np.array(meas)

    def residuals(self, preds: list[dict], cyc_mask: np.ndarray) -> np.ndarray:
        """Weighted residuals (P, M) over the samples of the cycles selected by cyc_mask."""
        out = []
        for j, (i, k) in enumerate(self.cycles):
            if not cyc_mask[j]:
                continue
            t, ii = self.trials[i], self.trials[i].idx[k]
            for ch in CHANNELS:
                out.append((preds[i][ch][:, ii] - t.meas[ch][ii]) / self.sigma[ch])
        r = np.concatenate(out, axis=1)
        return np.where(np.isfinite(r), r, 1e3)

    def cycle_losses(self, preds: list[dict], member: int = 0) -> np.ndarray:
        """(K,) per cycle: sum over channels of the mean squared weighted residual."""
        out = np.zeros(self.n_cycles)
        for j, (i, k) in enumerate(self.cycles):
            t, ii = self.trials[i], self.trials[i].idx[k]
            out[j] = sum(float(np.mean(((preds[i][ch][member, ii] - t.meas[ch][ii]) / self.sigma[ch]) ** 2))
                         for ch in CHANNELS)
        return np.where(np.isfinite(out), out, 1e6)

    def close(self):
        self.pool.shutdown()


def _packs(model: Model, xs) -> list[Pack] | None:
    try:
        return [model.pack(x) for x in xs]
    except PackmjError:
        return None


@dataclass
class Fit:
    """A model fitted on all cycles, and its cross-validated (held-out) predictions."""

    model: Model
    x: np.ndarray
    params: dict
    train_loss: float                  # total weighted squared residual, all cycles
    heldout_losses: np.ndarray         # (K,) per-cycle held-out loss
    heldout_preds: list                # per cycle: dict channel -> (sim curve, meas curve)
    preds_full: list                   # predictions of the all-cycle fit, per trial
    corr_max: float = 0.0              # largest |correlation| between the fitted parameters
    sd_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    converged: bool = True
    failed: str = ""                   # why the fit could not be used (a diverged prediction), else ""
    cv_skipped: bool = False           # not cross-validated: its all-cycle fit removes < CV_MIN of the gap


def _fit_x(data: Data, model: Model, x0: np.ndarray, cyc_mask: np.ndarray, max_nfev: int):
    lo = np.concatenate([c.lower for c in model.components])
    hi = np.concatenate([c.upper for c in model.components])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

    def many(xs):
        packs = _packs(model, xs)
        if packs is None:  # an invalid parameter set in the batch: evaluate one by one
            rows = []
            for x in xs:
                p = _packs(model, [x])
                rows.append(None if p is None else data.residuals(data.predict(p), cyc_mask)[0])
            m = max(len(r) for r in rows if r is not None) if any(r is not None for r in rows) else 1
            return np.array([r if r is not None else np.full(m, 1e3) for r in rows])
        return data.residuals(data.predict(packs), cyc_mask)

    eps = 1e-4

    def jac(x):
        xs = [x] + [x + eps * np.eye(len(x))[i] * (1 if x[i] + eps <= hi[i] else -1) for i in range(len(x))]
        R = many(np.array(xs))
        sgn = np.array([1 if x[i] + eps <= hi[i] else -1 for i in range(len(x))])
        return ((R[1:] - R[0]) / (eps * sgn[:, None])).T

    sol = least_squares(lambda x: many(x[None])[0], x0, jac=jac, bounds=(lo, hi), max_nfev=max_nfev, xtol=1e-8,
                        ftol=1e-10, method="trf")
    return sol


def fit_model(data: Data, model: Model, x_start=None, *, folds: int = FOLDS, max_nfev: int = 30,
              cv_below: float | None = None) -> Fit:
    """Fit a model's parameters on all cycles (from the best of its components' starts or x_start), then
    cross-validate by whole cycles -- unless the all-cycle fit's loss is above ``cv_below`` (a fit that cannot
    remove a useful part of the gap even on the cycles it saw cannot on held-out ones: ``cv_skipped``)."""
    K = data.n_cycles
    allc = np.ones(K, dtype=bool)
    if model.n == 0:
        preds = data.predict([model.base])
        losses = data.cycle_losses(preds)
        held = _curves_of(data, preds)
        return Fit(model, np.zeros(0), {}, float(np.sum(data.residuals(preds, allc) ** 2)), losses, held, preds)
    starts = _starts(model, x_start)
    if len(starts) > 1:  # pick the best start by one batched evaluation
        packs = _packs(model, starts)
        if packs is not None:
            r = data.residuals(data.predict(packs), allc)
            starts = [starts[int(np.argmin(np.sum(r ** 2, axis=1)))]]
        else:
            starts = starts[:1]
    sol = _fit_x(data, model, np.asarray(starts[0], float), allc, max_nfev)
    x = sol.x
    preds = data.predict([model.pack(x)])
    if not _finite(preds):
        return _failed(model, x, "the fitted model's simulation diverges in a trial")
    if cv_below is not None and float(np.sum(sol.fun ** 2)) > cv_below:
        return Fit(model, x, model.reported(x), float(np.sum(sol.fun ** 2)), np.array([]), [], preds, cv_skipped=True)
    J = sol.jac
    corr_max, sd = 0.0, np.full(len(x), np.nan)
    try:
        cov = np.linalg.pinv(J.T @ J)
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        C = cov / np.outer(d, d)
        corr_max = float(np.max(np.abs(C - np.eye(len(x))))) if len(x) > 1 else 0.0
        sd = d
    except np.linalg.LinAlgError:
        pass
    # cross-validation by whole cycles: interleaved folds, each refitted from the all-cycle fit
    nf = min(folds, K)
    fold = np.arange(K) % nf
    losses = np.zeros(K)
    held: list = [None] * K
    for f in range(nf):
        train = fold != f
        sf = _fit_x(data, model, x, train, max(6, max_nfev // 4))
        pf = data.predict([model.pack(sf.x)])
        if not _finite(pf):
            return _failed(model, x, f"the model fitted without fold {f + 1} diverges in a trial")
        lf = data.cycle_losses(pf)
        hf = _curves_of(data, pf)
        for j in np.flatnonzero(~train):
            losses[j] = lf[j]
            held[j] = hf[j]
    return Fit(model, x, model.reported(x), float(np.sum(sol.fun ** 2)), losses, held, preds, corr_max, sd,
               bool(sol.status > 0))


def _finite(preds: list[dict]) -> bool:
    return all(np.all(np.isfinite(v)) for p in preds for v in p.values())


def _failed(model: Model, x, why: str) -> Fit:
    return Fit(model, x, model.reported(x), math.inf, np.array([]), [], [], failed=why)


def _starts(model: Model, x_start) -> list[np.ndarray]:
    """Combinations of the components' starts (the components found before start from x_start)."""
    if x_start is not None and len(x_start) == model.n:
        return [np.asarray(x_start, float)]
    prev = np.asarray(x_start if x_start is not None else [], float)
    last = model.components[-1]
    n_prev = model.n - last.n
    head = prev if len(prev) == n_prev else np.concatenate([np.asarray(c.starts[0], float)
                                                            for c in model.components[:-1]] or [np.zeros(0)])
    return [np.concatenate([head, np.asarray(s, float)]) for s in last.starts]


def _curves_of(data: Data, preds: list[dict]) -> list[dict]:
    out = []
    for i, k in data.cycles:
        t = data.trials[i]
        out.append({ch: (t.curve(k, preds[i][ch][0]), t.meas_curves[ch][k]) for ch in CHANNELS})
    return out


def _stack(held: list[dict], ch: str) -> tuple[np.ndarray, np.ndarray]:
    return np.array([h[ch][0] for h in held]), np.array([h[ch][1] for h in held])


def paired_p(d: np.ndarray, n_perm: int = N_PERM, seed: int = 0) -> float:
    """One-sided sign-flip permutation p-value of mean(d) > 0 (d: per-cycle paired differences)."""
    from .discrepancy import _sign_patterns

    signs = _sign_patterns(len(d), n_perm, seed)
    null = signs @ d / len(d)
    # the unflipped pattern is in the null: p >= 1 / patterns; the tolerance (relative) keeps it there in rounding
    return float(np.mean(null >= d.mean() - 1e-9 * float(np.max(np.abs(d)))))


def nrmse_of(held: list[dict]) -> dict:
    """Per channel: RMSE of the mean held-out curve vs the mean measured curve / range of the measured mean."""
    out = {}
    for ch in CHANNELS:
        s, m = _stack(held, ch)
        ms, mm = s.mean(axis=0), m.mean(axis=0)
        rng = float(np.ptp(mm))
        rmse = float(np.sqrt(np.mean((ms - mm) ** 2)))
        out[ch] = rmse / rng if rng > 0 else math.nan
    return out


# --------------------------------------------------------------------------------------------- the workflow
@dataclass
class Step:
    """One round: the gap of the current model, every candidate's score, the decision."""

    gaps: dict                      # channel -> ChannelGap (current model, held-out)
    ranking: list                   # dicts, best first
    winner: str | None
    reason: str


@dataclass
class Discovery:
    effect: str
    effects: list
    steps: list
    before: Fit
    after: Fit
    pack_out: Pack
    evidence: str
    engine_check: dict = field(default_factory=dict)
    n_cycles: int = 0
    trials: list = field(default_factory=list)
    phases: dict = field(default_factory=dict)
    sigma: dict = field(default_factory=dict)
    partial: list = field(default_factory=list)   # effects that explained part of an unexplained gap

    def to_json(self) -> dict:
        last = self.steps[-1].ranking if self.steps else []
        first = self.steps[0].ranking if self.steps else []
        return json_safe({
            "effect": self.effect, "effects": self.effects, "partial_effects": self.partial,
            "ranking": first,
            "params": self.after.params,
            "gap_before": nrmse_of(self.before.heldout_preds), "gap_after": nrmse_of(self.after.heldout_preds),
            "evidence": self.evidence,
            "steps": [{"winner": s.winner, "reason": s.reason, "ranking": s.ranking,
                       "gaps": {ch: {"significant": g.p_value < ALPHA / len(CHANNELS), "p_value": g.p_value,
                                     "evidence": g.evidence()} for ch, g in s.gaps.items()}} for s in self.steps],
            "last_ranking": last,
            "pack": pack_to_toml(self.pack_out),
            "cycles": self.n_cycles, "trials": self.trials, "channel_sigma": self.sigma,
            "engine_check": self.engine_check,
            "method": {"folds": FOLDS, "min_explained": MIN_EXPLAINED, "alpha": ALPHA, "collinear": COLLINEAR,
                       "channels": list(CHANNELS), "burn_in_s": BURN_IN_S, "dt_max_s": DT_MAX_S},
        })


def _gaps(fit: Fit, phases) -> dict:
    """ChannelGap per channel of a fit's held-out cycle curves."""
    return {ch: compare_cycles(ch, *_stack(fit.heldout_preds, ch), phases=phases) for ch in CHANNELS}


def _significant(gaps: dict) -> list:
    return [g for g in gaps.values() if g.p_value < ALPHA / len(gaps)]


def _bic(data: Data, fit: Fit) -> float:
    """BIC with one observation per cycle and channel: n ln(L / n) + p ln(n), L the weighted training loss
    per cycle-channel mean."""
    n = data.n_cycles * len(CHANNELS)
    samples = sum(len(ii) for t in data.trials for ii in t.idx) * len(CHANNELS)
    return n * math.log(max(fit.train_loss / samples, 1e-300)) + fit.model.n * math.log(n)


def _delta(fit: Fit, cur: Fit) -> np.ndarray:
    """Predicted change of the measured channels (weighted, all samples) from the current model."""
    return np.concatenate([np.concatenate([(a[ch] - b[ch])[0].ravel() for ch in CHANNELS])
                           for a, b in zip(fit.preds_full, cur.preds_full)])


def discover(trials: list[DTrial], pack: Pack, *, max_effects: int = 3, candidates=None, progress=None,
             phases=None, threads: int = 2) -> Discovery:
    """The discovery workflow (module docstring) on prepared trials."""
    data = Data(trials, pack.resolved().mass_kg, threads=threads)
    try:
        return _discover(data, pack, max_effects=max_effects, candidates=candidates, progress=progress,
                         phases=phases)
    finally:
        data.close()


def _discover(data: Data, pack: Pack, *, max_effects, candidates, progress, phases) -> Discovery:
    if data.n_cycles < MIN_CYCLES:
        raise PackmjError(f"{data.n_cycles} usable gait cycle(s) in the trials (cycles starting at least "
                          f"{BURN_IN_S:g} s after a trial's start); discovery needs at least {MIN_CYCLES}")
    say = progress or (lambda s: None)
    s_all = np.concatenate([t.meas["u_m"] for t in data.trials])
    names = list(candidates) if candidates is not None else list(CATALOGUE) + ["recalibrate"]
    names = [n for n in names if n == "recalibrate" or pack.effect(n) is None]
    cur = Model(pack)
    base_preds = data.predict([pack])
    data.set_sigma(base_preds)
    before = fit_model(data, cur)
    current = before
    steps, found = [], []
    answer = None
    while True:
        gaps = _gaps(current, phases)
        sig = _significant(gaps)
        if not sig:
            steps.append(Step(gaps, [], None, "no channel differs beyond cycle-to-cycle variability"))
            if not found:
                answer = "none"
            break
        if len(found) >= max_effects:
            steps.append(Step(gaps, [], None, f"stopped after {max_effects} effects"))
            break
        L_cur = current.heldout_losses
        floor = len(CHANNELS)
        gap_cur = float(np.mean(L_cur) - floor)
        rows, fits = [], {}
        for name in names:
            if name in found:
                continue
            comp = component(name, pack, s_all)
            model = replace(current.model, components=current.model.components + (comp,))
            say(f"candidate {name}")
            M = sum(len(ii) for t in data.trials for ii in t.idx) * len(CHANNELS)  # the training noise floor
            f = fit_model(data, model, current.x, cv_below=current.train_loss - CV_MIN * (current.train_loss - M))
            if f.cv_skipped:
                tr = (current.train_loss - f.train_loss) / max(current.train_loss - M, 1e-300)
                rows.append({"effect": name, "score": tr, "heldout_nrmse": {},
                             "params": {k: v for k, v in f.params.items() if k.startswith(name + ".")},
                             "p_value": 1.0, "explained": tr, "delta_bic": _bic(data, f) - _bic(data, current),
                             "n_params": comp.n, "cv": f"skipped: removes {100 * tr:.0f} % of the gap even on the "
                                                      f"cycles it was fitted to (< {100 * CV_MIN:.0f} %)"})
                continue
            if f.failed:
                rows.append({"effect": name, "score": -math.inf, "heldout_nrmse": {}, "params": {}, "p_value": 1.0,
                             "explained": -math.inf, "delta_bic": math.inf, "failed": f.failed})
                continue
            fits[name] = f
            d = L_cur - f.heldout_losses
            explained = float(np.mean(d)) / gap_cur if gap_cur > 0 else 0.0
            rows.append({"effect": name, "score": explained, "heldout_nrmse": nrmse_of(f.heldout_preds),
                         "params": {k: v for k, v in f.params.items() if k.startswith(name + ".")},
                         "p_value": paired_p(d), "explained": explained, "delta_bic": _bic(data, f) - _bic(data, current),
                         "heldout_loss": float(np.mean(f.heldout_losses)), "param_corr_max": f.corr_max,
                         "n_params": comp.n})
        rows.sort(key=lambda r: -r["score"])
        winner, reason = _decide(rows, fits, current, gap_cur)
        steps.append(Step(gaps, rows, winner, reason))
        say(f"round {len(steps)}: {winner or 'no winner'} ({reason})")
        if winner is None:
            if not found:
                answer = "unexplained"
            break
        found.append(winner)
        current = fits[winner]
    after = current
    partial = []
    if answer is None and _significant(steps[-1].gaps):
        # a significant gap is left that no candidate explains: the effects found are only part of the story,
        # so no name is given with confidence and the pack is not changed
        partial, found, answer = found, [], "unexplained"
        after = before
    effect = answer if answer is not None else found[0]
    out_pack = replace(after.model.pack(after.x) if after.model.n else pack,
                       source=f"{pack.source} + discovered {', '.join(found) or 'nothing'}")
    ev = _evidence(steps, found, before, after, effect, partial)
    return Discovery(effect=effect, effects=found, steps=steps, before=before, after=after, pack_out=out_pack,
                     evidence=ev, partial=partial, n_cycles=data.n_cycles, trials=[t.name for t in data.trials], phases=phases or {},
                     sigma=dict(data.sigma))


def _decide(rows, fits, current: Fit, gap_cur: float) -> tuple[str | None, str]:
    """The winner among the candidates (rows best first), or None with the reason (see the module docstring)."""
    ok = [r for r in rows if r["p_value"] < ALPHA and r["explained"] >= MIN_EXPLAINED and not r.get("failed")
          and not r.get("cv")]
    if not ok:
        best = rows[0] if rows else None
        if best is None:
            return None, "no candidate"
        return None, (f"best candidate {best['effect']} explains {_pct(best['explained'])} of the gap "
                      f"(p = {best['p_value']:.3f}); needs {100 * MIN_EXPLAINED:.0f} % at p < {ALPHA}")
    w = ok[0]
    fw = fits[w["effect"]]
    dw = _delta(fw, current)
    equiv = EQUIV_FRACTION * len(CHANNELS)
    tied = [w]
    for r in ok[1:]:  # candidates the data cannot tell from the best: same predicted change, same held-out loss
        f2 = fits[r["effect"]]
        d2 = _delta(f2, current)
        cos = float(dw @ d2 / max(np.linalg.norm(dw) * np.linalg.norm(d2), 1e-300))
        diff = f2.heldout_losses - fw.heldout_losses
        p_pair = paired_p(diff)
        r["collinearity_with_best"], r["p_best_is_better"] = cos, p_pair
        r["heldout_loss_above_best"] = float(np.mean(diff))
        if abs(cos) > COLLINEAR and (p_pair >= ALPHA or abs(float(np.mean(diff))) < equiv):
            tied.append(r)
    if len(tied) > 1:
        # the simpler explanation first: fewer parameters, then BIC
        tied.sort(key=lambda r: (r["n_params"], r["delta_bic"]))
        a, b = tied[0], tied[1]
        names = " and ".join(r["effect"] for r in tied)
        how = (f"predicted changes correlate > {COLLINEAR}, held-out losses equivalent (within "
               f"{100 * EQUIV_FRACTION:.0f} % of the noise floor, or not significantly different)")
        if a["n_params"] < b["n_params"]:
            why = f"{a['effect']} is the simpler explanation ({a['n_params']} parameter(s) against {b['n_params']})"
        elif b["delta_bic"] - a["delta_bic"] >= BIC_STRONG:
            why = f"{a['effect']} is preferred by BIC (lower by {b['delta_bic'] - a['delta_bic']:.1f})"
        else:
            return None, (f"{names} explain the gap alike ({how}) with as many parameters, and BIC does not "
                          f"prefer one strongly: indistinguishable with these trials")
        return a["effect"], (f"explains {_pct(a['explained'])} of the systematic held-out gap (p = "
                             f"{a['p_value']:.4f}); {names} fit alike ({how}), and {why}")
    return w["effect"], (f"explains {_pct(w['explained'])} of the systematic held-out gap (p = "
                         f"{w['p_value']:.4f})")


def _pct(x: float) -> str:
    """A fraction of the gap in words: beyond 100 % is the noise floor's estimate, said so."""
    return "all (to the noise floor)" if x >= 0.995 else f"{100 * x:.0f} %"


def _evidence(steps, found, before: Fit, after: Fit, effect: str, partial=()) -> str:
    nb, na = nrmse_of(before.heldout_preds), nrmse_of(after.heldout_preds)
    first = steps[0]
    sig = sorted(_significant(first.gaps), key=lambda g: g.p_value)
    parts = []
    if not sig:
        return ("No channel differs from the model beyond cycle-to-cycle variability "
                f"({first.gaps['u_m'].n_cycles} cycles): none of the catalogue effects is needed.")
    parts.append("Before: " + "; ".join(g.evidence() for g in sig[:2]) + ".")
    for k, s in enumerate(steps, 1):
        if s.winner:
            r = next(r for r in s.ranking if r["effect"] == s.winner)
            if partial:
                parts.append(f"Round {k}: {s.winner} {s.reason}.")
                continue
            pr = ", ".join(f"{k.split('.', 1)[1]} = {v:.4g}" for k, v in r["params"].items())
            nxt = next((x for x in s.ranking if x["effect"] != s.winner), None)
            parts.append(f"{s.winner} ({pr}) {s.reason}" + (f"; next best {nxt['effect']} explains "
                                                           f"{_pct(nxt['explained'])}" if nxt else "") + ".")
        elif s.ranking:
            parts.append(f"Then: {s.reason}.")
    if effect == "unexplained":
        if partial:
            left = sorted(_significant(steps[-1].gaps), key=lambda g: g.p_value)
            parts.append(f"With {', '.join(partial)} added a significant gap remains ({left[0].evidence()}), and "
                         "no further candidate explains it: those fits only absorb part of something else.")
        parts.append("No catalogue effect explains it: the model lacks something else (check synchronisation, "
                     "marker placement, or an effect outside the catalogue); the pack is left unchanged.")
    ch = sig[0].channel
    parts.append(f"Held-out gap on {ch}: nRMSE {nb[ch]:.3f} before, {na[ch]:.3f} after.")
    return " ".join(parts)


# ------------------------------------------------------------------------------------------------- outputs
def engine_check(trials_loaded, dtrials: list[DTrial], pack: Pack, fit: Fit, stated_mass: float) -> dict:
    """The final model re-simulated by the MuJoCo engine (1 ms steps) vs the fits' analytic prediction: the
    largest difference per channel over every trial."""
    from .engine import MujocoEngine

    out = {ch: 0.0 for ch in ("u_m", "Fp_y_N")}
    p = fit.model.pack(fit.x) if fit.model.n else pack
    from .replay import initial_state

    for tl, dt, pr in zip(trials_loaded, dtrials, fit.preds_full):
        meas = measure_pack(p, tl.trunk, tl.pack_markers_m(), tl.pack_labels, where=str(tl.path))
        x0, _ = initial_state(p, tl, meas)
        r = MujocoEngine(p, tl.trunk).run(*x0)
        acc = r.Fp_N[:, 1] / p.resolved().mass_kg * stated_mass
        out["u_m"] = max(out["u_m"], float(np.max(np.abs(r.u_m - pr["u_m"][0]))))
        out["Fp_y_N"] = max(out["Fp_y_N"], float(np.max(np.abs(acc - pr["Fp_y_N"][0]))))
    return out


def write_discovery(d: Discovery, out_dir, *, inputs=()) -> dict:
    """DIR/discovery.json, DIR/discovery.md (+ DIR/discovery_curves.png), DIR/pack_discovered.toml."""
    out = Path(out_dir)
    if not out.is_dir():
        raise PackmjError(f"{out}: output folder does not exist")
    paths = {"json": out / "discovery.json", "md": out / "discovery.md", "png": out / "discovery_curves.png",
             "pack": out / "pack_discovered.toml"}
    check_not_inputs(paths.values(), inputs)
    js = d.to_json()
    header = (f"packmj discover: {d.effect} ({', '.join(d.effects) or 'no effect added'}); evidence in discovery.md")
    write_all_atomic({
        paths["json"]: lambda tmp: Path(tmp).write_text(json.dumps(js, indent=1), encoding="utf-8"),
        paths["md"]: lambda tmp: Path(tmp).write_text(report_md(d, js), encoding="utf-8"),
        paths["png"]: lambda tmp: plot_curves(d, tmp),
        paths["pack"]: lambda tmp: Path(tmp).write_text(pack_to_toml(d.pack_out, header), encoding="utf-8"),
    })
    return paths


def plot_curves(d: Discovery, path) -> None:
    """Mean +- SD over the cycle, measured (blue) vs simulated held-out (red), before (left) and after (right),
    one channel per row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .discrepancy import display_unit

    pct = np.linspace(0, 100, cyc.N_POINTS)
    fig, axs = plt.subplots(len(CHANNELS), 2, figsize=(9.0, 2.1 * len(CHANNELS)), sharex=True, squeeze=False)
    for col, (fit, label) in enumerate(((d.before, "before"), (d.after, "after: " + (", ".join(d.effects) or d.effect)))):
        for row, ch in enumerate(CHANNELS):
            ax = axs[row, col]
            s, m = _stack(fit.heldout_preds, ch)
            sc, unit = display_unit(ch)
            for arr, colr, lab in ((m, "tab:blue", "measured"), (s, "tab:red", "simulated (held-out)")):
                mu, sd = arr.mean(axis=0) * sc, arr.std(axis=0, ddof=1) * sc
                ax.plot(pct, mu, color=colr, lw=1.5, label=lab)
                ax.fill_between(pct, mu - sd, mu + sd, color=colr, alpha=0.2, lw=0)
            ax.set_title(f"{ch} ({label})", fontsize=9)
            ax.set_ylabel(unit, fontsize=9)
            ax.tick_params(labelsize=8)
            if row == len(CHANNELS) - 1:
                ax.set_xlabel("gait cycle (%)", fontsize=9)
    axs[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)


def report_md(d: Discovery, js: dict) -> str:
    lines = [f"# packmj discover: {d.effect}", "", d.evidence, "",
             f"{d.n_cycles} gait cycles from {len(d.trials)} trial(s): {', '.join(d.trials)}. Cross-validation by "
             f"whole cycles ({FOLDS} folds); a candidate is named at p < {ALPHA} when it explains at least "
             f"{100 * MIN_EXPLAINED:.0f} % of the systematic held-out gap and is distinguishable from the next.", "",
             "## Gap before and after (held-out nRMSE of the mean curve)", "",
             "| channel | before | after |", "|---|---|---|"]
    for ch in CHANNELS:
        b, a = js["gap_before"][ch], js["gap_after"][ch]
        lines.append(f"| {ch} | {b if b is None else format(b, '.4f')} | {a if a is None else format(a, '.4f')} |")
    lines += ["", "![mean ± SD over the gait cycle, before and after](discovery_curves.png)", ""]
    for k, s in enumerate(d.steps, 1):
        lines += [f"## Round {k}: {s.winner or 'no effect added'}", "", s.reason + ".", ""]
        sig = [g for g in s.gaps.values() if g.p_value < ALPHA / len(CHANNELS)]
        for g in sig:
            lines.append(f"- {g.evidence()}")
        if s.ranking:
            lines += ["", "| candidate | explains | p | ΔBIC | parameters |", "|---|---|---|---|---|"]
            for r in s.ranking:
                if r.get("failed"):
                    lines.append(f"| {r['effect']} | — | — | — | not usable: {r['failed']} |")
                    continue
                if r.get("cv"):
                    lines.append(f"| {r['effect']} | {100 * r['explained']:.0f} % (training) | — | "
                                 f"{r['delta_bic']:.1f} | not cross-validated ({r['cv']}) |")
                    continue
                pr = ", ".join(f"{k.split('.', 1)[1]} = {v:.4g}" for k, v in r["params"].items())
                lines.append(f"| {r['effect']} | {100 * r['explained']:.0f} % | {r['p_value']:.4f} | "
                             f"{r['delta_bic']:.1f} | {pr} |")
        lines.append("")
    if d.engine_check:
        lines += ["## Engine cross-check", "", "The final model re-simulated by the MuJoCo engine (1 ms) vs the fits' "
                  "analytic twin: largest differences " + ", ".join(f"{k} {v:.3g}" for k, v in d.engine_check.items())
                  + ".", ""]
    lines += ["## The augmented pack (pack_discovered.toml)", "", "```toml", pack_to_toml(d.pack_out).rstrip(), "```", ""]
    return "\n".join(lines)


def discover_files(paths, pack: Pack, mm, *, grf=None, max_effects: int = 3, candidates=None, progress=None,
                   check_engine: bool = True) -> tuple[Discovery, list]:
    """Load the trials (packmj.trial), refuse simulate-only ones, run the workflow and the engine cross-check."""
    from .replay import pair_grf
    from .trial import load_trial

    paths = [Path(p) for p in paths]
    if len({p.resolve() for p in paths}) != len(paths):
        raise PackmjError("a trial is given twice; each trial counts once")
    if not pack.markers_m:
        raise PackmjError(f"{pack.source}: no [pack.markers]: discovery needs measured pack motion (markers on the "
                          "pack); without them a trial can only be simulated (packmj replay)")
    grf_of = pair_grf(paths, grf)
    loaded = []
    for p in paths:
        tr = load_trial(p, mm, pack=pack, grf=grf_of.get(p))
        if not tr.has_pack_markers:
            raise PackmjError(f"{p}: none of the pack markers {', '.join(pack.marker_labels)} is in the trial: "
                              "discovery needs measured pack motion; this trial can only be simulated (packmj replay)")
        loaded.append(tr)
    dts = [prepare(t, pack, cycle_side=mm.cycle_side) for t in loaded]
    phases = cyc.phase_summary([c for t in dts for c in t.cycles]) if any(t.cycles for t in dts) else None
    d = discover(dts, pack, max_effects=max_effects, candidates=candidates, progress=progress, phases=phases)
    if check_engine:
        d.engine_check = engine_check(loaded, dts, pack, d.after, pack.resolved().mass_kg)
    return d, loaded
