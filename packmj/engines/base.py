"""The engine contract: the step grid, the step-count and divergence limits every engine shares."""

from __future__ import annotations

import math

import numpy as np

from packmj.errors import PackmjError
from packmj.model.pack import U_LIMIT_M
from packmj.model.trunk import TrunkMotion

#: Default largest integration step, s.
DT_MAX_S = 1e-3


#: Most integration steps one run may take (the MuJoCo engine's reference tables need ~200 bytes a step).
MAX_STEPS = 10_000_000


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


