"""Where simulation and measurement disagree: per channel, over the gait cycle and per stride harmonic.

The first step of the discovery workflow (issue 5). Units of evidence are whole gait cycles: residuals within a
cycle are autocorrelated, cycles are (nearly) independent repetitions. For each channel the per-cycle residual
d_k(p) = measured_k(p) - simulated_k(p) (paired: same cycle, 101 points) is tested against zero:

- **Where in the cycle**: a one-sample sign-flip permutation test with the maximum-|t| statistic over the
  101 points (the non-parametric SPM{t} of Nichols & Holmes 2002; Pataky et al. 2015 for gait curves):
  under "no mean difference" each cycle's residual is as likely negated, so random sign flips give the null
  distribution of max_p |t(p)|; its 95 % quantile t* is a threshold valid simultaneously for every point.
  Points with |t(p)| > t* form supra-threshold clusters, reported with their gait-% range, peak, and the
  gait phase (double support, single support, swing) of the cycle's events.
- **Which harmonics**: the residual's stride-harmonic coefficients per cycle (packmj.workflows.metrics.harmonics), each
  harmonic tested with the same sign-flip scheme on the 2D coefficient (Hotelling-like statistic
  |mean| / se), the maximum over harmonics again for simultaneity.

With K cycles there are 2^K sign patterns: all of them are used up to ``n_perm`` (default 4096), else a random
subset. With fewer than 5 cycles no test can reach 5 % (2^K / 2 < 20 patterns): refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product

import numpy as np

from packmj.errors import PackmjError
from packmj.model.response import CHANNELS
from packmj.workflows.metrics import harmonics

#: Fewest cycles a permutation test at 5 % needs (2^5 = 32 sign patterns, 16 distinct |t|).
MIN_CYCLES = 5
N_PERM = 4096
N_HARMONICS = 10
#: The main channels (the paper's: u, the pack force, the moment on the trunk) and the family-wise error rate
#: over them with which a model is said to differ from the measurement (``packmj report``, the replay summary).
MAIN_CHANNELS = ("u_m", "Fp_x_N", "Fp_y_N", "Fp_z_N", "Mpack_x_Nm", "Mpack_y_Nm", "Mpack_z_Nm")
FAMILY_ALPHA = 0.05
P_DIFFERS = FAMILY_ALPHA / len(MAIN_CHANNELS)


def smallest_p(n_cycles: int) -> float:
    """The smallest p the sign-flip test can give with n_cycles: 2 / 2^K with every pattern (a pattern and its
    mirror give the same |t|), 1 / N_PERM with random ones."""
    return 2.0 / 2 ** n_cycles if 2 ** n_cycles <= N_PERM else 1.0 / N_PERM


@dataclass(frozen=True)
class Cluster:
    start_pct: float
    end_pct: float
    peak_pct: float
    peak_residual: float          # measured - simulated at the peak, channel units
    phase: str                    # gait phase at the peak, e.g. "double support (loading)"


@dataclass(frozen=True)
class HarmonicGap:
    k: int
    amp_residual: float           # amplitude of the mean residual's k-th harmonic
    stat: float                   # |mean coefficient| / its standard error
    p_value: float                # simultaneous over harmonics (max statistic)
    significant: bool


@dataclass(frozen=True)
class ChannelGap:
    """The disagreement of one channel. Curves (101,) over 0-100 % of the cycle."""

    channel: str
    n_cycles: int
    mean_residual: np.ndarray
    t: np.ndarray
    t_threshold: float
    p_value: float                # of the whole curve (max |t|)
    clusters: tuple = ()
    harmonics: tuple = ()
    rms_residual: float = 0.0     # RMS of the mean residual curve
    rms_variability: float = 0.0  # RMS over the cycle of the cycle-to-cycle SD of the measured channel
    info: dict = field(default_factory=dict)

    @property
    def significant(self) -> bool:
        return self.p_value < 0.05

    def evidence(self) -> str:
        """One sentence a biomechanist reads: which channel, which phase of gait, which harmonic (the three
        largest regions of difference)."""
        scale, unit = display_unit(self.channel)
        if not self.significant:
            return (f"{self.channel}: no difference beyond cycle-to-cycle variability ({self.n_cycles} cycles, "
                    f"p = {self.p_value:.2f})")
        parts = []
        for c in sorted(self.clusters, key=lambda c: -abs(c.peak_residual))[:3]:
            sign = "above" if c.peak_residual > 0 else "below"
            peak = f"{abs(c.peak_residual) * scale:.3g} {unit}"
            if c.end_pct - c.start_pct >= 99.0:  # an offset: the phase is the peak's, not the region's
                parts.append(f"measured {sign} simulated throughout the cycle, by up to {peak} (at {c.peak_pct:.0f} %, "
                             f"{c.phase})")
                continue
            where = (f"{c.start_pct:.0f} %" if c.end_pct - c.start_pct < 1.5
                     else f"{c.start_pct:.0f}-{c.end_pct:.0f} %")
            parts.append(f"measured {sign} simulated by up to {peak} at {where} of the cycle (peak in {c.phase})")
        harm = [h for h in self.harmonics if h.significant]
        text = f"{self.channel}: " + ("; ".join(parts) if parts else "a difference")
        text += f" (p = {self.p_value:.2g}, {self.n_cycles} cycles)"
        if harm:
            text += "; in stride harmonic(s) " + ", ".join(f"{h.k} ({h.amp_residual * scale:.3g} {unit})" for h in harm)
        return text


def display_unit(channel: str) -> tuple[float, str]:
    """(scale, unit) for reporting a channel named with its unit suffix (u_m in mm, angles in degrees)."""
    for suffix, scale, unit in (("_mps2", 1.0, "m/s^2"), ("_mps", 1.0, "m/s"), ("_Nm", 1.0, "N m"), ("_N", 1.0, "N"),
                                ("_m", 1e3, "mm"), ("_rad", 180.0 / 3.141592653589793, "deg")):
        if channel.endswith(suffix):
            return scale, unit
    return 1.0, ""


def _sign_patterns(K: int, n_perm: int, seed: int) -> np.ndarray:
    """(P, K) sign flips: all 2^K where that is at most n_perm, else random (the identity first)."""
    if 2 ** K <= n_perm:
        return np.array(list(product((1.0, -1.0), repeat=K)))
    rng = np.random.default_rng(seed)
    s = rng.choice((1.0, -1.0), size=(n_perm, K))
    s[0] = 1.0
    return s


def _t_curve(d: np.ndarray) -> np.ndarray:
    """One-sample t over cycles at every point; d (..., K, P)."""
    K = d.shape[-2]
    m = d.mean(axis=-2)
    sd = d.std(axis=-2, ddof=1)
    return m / np.maximum(sd / np.sqrt(K), 1e-300)


def phase_name(pct: float, phases: dict | None) -> str:
    """The gait phase at pct % of the cycle, from a cycles.phase_summary dict (its mean event percentages)."""
    if not phases:
        return "no events"

    def mean(key):
        v = phases.get(key)
        return v.get("mean") if isinstance(v, dict) else None

    oto, ohs, to = mean("opposite_toe_off_pct"), mean("opposite_heel_strike_pct"), mean("toe_off_pct")
    if oto is not None and pct <= oto:
        return "double support (loading response)"
    if ohs is not None and to is not None and ohs <= pct <= to:
        return "double support (pre-swing)"
    if to is not None and pct > to:
        return "swing"
    return "single support"


def compare_cycles(channel: str, sim: np.ndarray, meas: np.ndarray, *, phases: dict | None = None,
                   n_perm: int = N_PERM, n_harmonics: int = N_HARMONICS, seed: int = 0) -> ChannelGap:
    """Test measured - simulated cycle curves (K, 101) against zero (module docstring)."""

    sim, meas = np.asarray(sim, float), np.asarray(meas, float)
    if sim.shape != meas.shape or sim.ndim != 2:
        raise PackmjError(f"{channel}: simulated {sim.shape} and measured {meas.shape} cycle curves must both be "
                          "(cycles, points)")
    K = sim.shape[0]
    if K < MIN_CYCLES:
        raise PackmjError(f"{channel}: {K} gait cycles; a test against cycle-to-cycle variability needs at least "
                          f"{MIN_CYCLES} (record more strides)")
    d = meas - sim
    signs = _sign_patterns(K, n_perm, seed)
    t_obs = _t_curve(d)
    null = np.concatenate([np.abs(_t_curve(signs[i:i + 512, :, None] * d[None])).max(axis=1)
                           for i in range(0, len(signs), 512)])
    t_star = float(np.quantile(null, 0.95))
    p = float(np.mean(null >= np.abs(t_obs).max() - 1e-12))
    sig = np.abs(t_obs) > t_star
    clusters = []
    pct = np.linspace(0.0, 100.0, d.shape[1])
    if p < 0.05:
        idx = np.flatnonzero(sig)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
        m = d.mean(axis=0)
        for r in runs:
            j = r[np.argmax(np.abs(m[r]))]
            clusters.append(Cluster(float(pct[r[0]]), float(pct[r[-1]]), float(pct[j]), float(m[j]),
                                    phase_name(float(pct[j]), phases)))
    # harmonics of each cycle's residual
    n_h = min(n_harmonics, (d.shape[1] - 1) // 2)
    coef = np.array([harmonics(x, n_h).coefficients for x in d])  # (K, n_h) complex

    def stat(c):  # (..., K, H) complex -> (..., H)
        mc = c.mean(axis=-2)
        se = np.sqrt((np.abs(c - mc[..., None, :]) ** 2).sum(axis=-2) / (K - 1) / K)
        return np.abs(mc) / np.maximum(se, 1e-300)

    mean_amp = np.abs(coef.mean(axis=0)) * 2.0 / (d.shape[1] - 1)
    floor = 1e-6 * float(np.max(np.abs(d)))  # rounding-level coefficients are not evidence
    active = np.abs(coef).max(axis=0) * 2.0 / (d.shape[1] - 1) > floor
    s_obs = np.where(active, stat(coef), 0.0)
    s_null = np.concatenate([np.where(active, stat(signs[i:i + 512, :, None] * coef[None]), 0.0).max(axis=1)
                             for i in range(0, len(signs), 512)])
    pv = [float(np.mean(s_null >= s_obs[i] - 1e-12)) if active[i] else 1.0 for i in range(n_h)]
    harm = tuple(HarmonicGap(k=i + 1, amp_residual=float(mean_amp[i]), stat=float(s_obs[i]), p_value=pv[i],
                             significant=bool(pv[i] < 0.05 and mean_amp[i] > floor))
                 for i in range(n_h))
    m = d.mean(axis=0)
    return ChannelGap(channel=channel, n_cycles=K, mean_residual=m, t=t_obs, t_threshold=t_star, p_value=p,
                      clusters=tuple(clusters), harmonics=harm, rms_residual=float(np.sqrt(np.mean(m ** 2))),
                      rms_variability=float(np.sqrt(np.mean(meas.std(axis=0, ddof=1) ** 2))),
                      info={"permutations": int(len(signs)), "exact": bool(2 ** K <= n_perm)})


def gaps_of(results, phases: dict | None, channels, **kw) -> dict:
    """ChannelGap per channel over the cycles of the replay TrialResults that have pack markers."""
    out = {}
    for ch in channels:
        sim = np.concatenate([r.curves_sim[ch] for r in results if r.meas is not None and len(r.cycles)])
        meas = np.concatenate([r.curves_meas[ch] for r in results if r.meas is not None and len(r.cycles)])
        out[ch] = compare_cycles(ch, sim, meas, phases=phases, **kw)
    return out


def replay_gaps(res, channels=None, **kw) -> dict:
    """ChannelGap per channel of a compare-mode ReplayResult (all its cycles of the trials with pack markers)."""

    if not res.compared:
        raise PackmjError("the discrepancy analysis needs measured pack motion: the trials have no pack markers "
                          "(simulate-only)")
    return gaps_of(res.trials, res.phases, channels or CHANNELS, **kw)
