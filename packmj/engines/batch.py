"""One pack through many trunk motions at once, on packmj's batched C kernel (packmj.engines.chain).

The analytic engine's model and step grid (RK4 at steps <= dt_max_s on the half-step forcing grid), run in
lock-step for every trunk motion of a batch: what a parametric bootstrap (packmj.workflows.uncertainty) needs,
B noisy copies of one trial. The trunk motions share their time axis. Packs with [effects] run the analytic engine
(itself on the C kernel) per trunk. Checked against AnalyticEngine in
tests/test_uncertainty.py.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from packmj.engines.analytic import AnalyticEngine, pack_outputs
from packmj.engines.base import DT_MAX_S, check_step_count, divergence_error, substeps
from packmj.engines.chain import integrate
from packmj.errors import PackmjError
from packmj.model.frames import forcing_terms
from packmj.model.pack import G_MPS2, Pack, theta_of
from packmj.model.response import PackResponse
from packmj.model.trunk import TrunkMotion


def simulate_trunks(pack: Pack, trunks: list[TrunkMotion], x0, *, times_s=None, dt_max_s: float = DT_MAX_S,
                    g_mps2: float = G_MPS2) -> list[PackResponse]:
    """The pack's response to each trunk motion, from the same initial state.

    Parameters
    ----------
    pack : Pack
        The pack (its [effects] too).
    trunks : list of TrunkMotion
        On one time axis (the same samples), non-periodic.
    x0 : sequence of float, or array (len(trunks), 2)
        The initial state at the first sample, as ``AnalyticEngine.run`` takes it: (u, u_dot[, effect DOF]); or
        one (u, u_dot) per trunk motion (packs without [effects]).
    times_s : array, optional
        Uniform samples inside the trunk motions' span to simulate on (default: the trunk motions' own); the
        motions are evaluated there (no new spline). Packs with [effects] take the trunks' own samples only.
    dt_max_s : float, optional
        Largest integration step.
    g_mps2 : float, optional
        Gravity.

    Returns
    -------
    list of PackResponse
        One per trunk motion, at its samples.

    Raises
    ------
    PackmjError
        Trunk motions on different time axes; a run that diverges.
    """
    if not trunks:
        return []
    t = trunks[0].time_s
    if any(len(tr.time_s) != len(t) or not np.allclose(tr.time_s, t, rtol=0, atol=1e-9) for tr in trunks):
        raise PackmjError("batch simulation: the trunk motions must share one time axis")
    pack = pack.resolved()
    if pack.effects:  # the effects kernel takes one kinematic table per call: the analytic engine's, per trunk
        if times_s is not None:
            raise PackmjError("batch simulation: a pack with [effects] runs on the trunk motions' own samples")
        if np.ndim(x0) != 1:
            raise PackmjError("batch simulation: a pack with [effects] takes one initial state for all")
        return [AnalyticEngine(pack, tr, dt_max_s=dt_max_s, g_mps2=g_mps2).run(*x0) for tr in trunks]
    t = t if times_s is None else np.asarray(times_s, dtype=float)
    n_sub = substeps(float(t[1] - t[0]), dt_max_s)
    h = float(t[1] - t[0]) / n_sub
    tau_half = 0.5 * h * np.arange(2 * (len(t) - 1) * n_sub + 1)
    check_step_count(len(t) - 1, n_sub, dt_max_s)
    info = {"engine": "analytic (batch, packmj.engines.chain)", "method": "rk4", "dt_s": h}
    at = (lambda tr: tr.evaluate_since_start(tau_half)) if times_s is None else (lambda tr: tr.evaluate(t[0] + tau_half))
    forcing = [forcing_terms(pack, at(tr), g_mps2) for tr in trunks]
    A0 = np.array([f[0] for f in forcing])
    kw = np.array([f[1] for f in forcing])
    B = len(trunks)
    run = integrate(np.tile(theta_of(pack.suspension), (B, 1)), pack.mass_kg, A0, kw, h,
                    np.broadcast_to(np.asarray(x0, dtype=float)[..., :2], (B, 2)), where="batch simulation")
    sl = slice(None, None, n_sub)
    out = []
    for b, tr in enumerate(trunks):
        if run.diverged[b]:
            raise divergence_error("batch simulation", tr.t0_s, float("nan"))
        ks = tr.samples if times_s is None else tr.evaluate(t)
        resp = pack_outputs(pack, ks, run.u_m[b, sl], run.u_dot_mps[b, sl], g_mps2=g_mps2, info=info)
        out.append(replace(resp, time_s=t.copy()))
    return out

