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

Gait (in vivo): the pack slide simulated with theta, driven by the measured trunk motion of each trial (in the
frame the measured pack is expressed in) from the measured u, u_dot at the first sample, compared with the
measured u and F_py (eq. 11) after a 1 s burn-in: the stride harmonics of the mean residual cycle, weighted by
their cycle-to-cycle covariance (the noise model, measured once from a first fit; docs/identification.md), which
the forward selection's likelihood ratios and the lack-of-fit verdict (residual variance > 2x the noise model)
share.

Joint: the rig's harmonic-balance equations and the gait residuals stacked. Weights (stated): every residual is
divided by its noise SD, estimated from the data (rig: per run, from the harmonic-fit residual; gait: the noise
model above), so each block enters as in maximum likelihood.

Uncertainty: covariance s^2 (J^T J)^-1 at the solution (J over theta and the nuisance offsets; s^2 the
residual variance), correlations, and a diagnosis: a parameter is *poorly determined* when its SD exceeds
1/3 of |estimate| (so a determined one is within 10 % at 3 SD); the weakest directions of the scaled
J^T J are named by their dominant parameters; for the rig, candidate extra runs (frequency x amplitude) are
ranked by how much they would shrink the poorly determined parameters' SD (linearised, same noise).
"""

from packmj.workflows.identify.fit import FitResult
from packmj.workflows.identify.gait import GaitSeries, gait_series, identify_gait, simulate_gait
from packmj.workflows.identify.report import report_text, write_fit
from packmj.workflows.identify.rig import (
    RunSeries,
    candidate_runs,
    identify_rig_harmonic,
    identify_rig_time_domain,
    recommend_runs,
    regressors,
    rig_series,
    simulate_rig_pack_acc,
)

__all__ = [
    "FitResult", "GaitSeries", "RunSeries", "candidate_runs", "gait_series", "identify_gait", "identify_rig_harmonic",
    "identify_rig_time_domain", "recommend_runs", "regressors", "report_text", "rig_series", "simulate_gait",
    "simulate_rig_pack_acc", "write_fit",
]
