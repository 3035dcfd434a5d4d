"""The Python API of ``packmj simulate``: pick an engine, run from rest or find the periodic steady state."""

from __future__ import annotations

from .analytic import DT_MAX_S, AnalyticEngine
from .engine import MujocoEngine
from .errors import PackmjError
from .pack import Pack
from .response import PackResponse
from .steady import STEADY_TOL, SteadyState, steady_state_paper, steady_state_shooting
from .trunk import TrunkMotion

ENGINES = {"mujoco": MujocoEngine, "analytic": AnalyticEngine}
STEADY_METHODS = {"shooting": steady_state_shooting, "paper": steady_state_paper}


def make_engine(pack: Pack, trunk: TrunkMotion, engine: str = "mujoco", *, dt_max_s: float = DT_MAX_S, **kw):
    """An engine handle; ``run(u0_m, udot0_mps) -> PackResponse`` simulates over the whole trunk motion."""
    try:
        cls = ENGINES[engine]
    except KeyError:
        raise PackmjError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}") from None
    return cls(pack, trunk, dt_max_s=dt_max_s, **kw)


def as_cycle(trunk: TrunkMotion) -> TrunkMotion:
    """The same samples taken as exactly one cycle (periodic splines)."""
    if trunk.periodic:
        return trunk
    return TrunkMotion(trunk.time_s, trunk.pos_m, trunk.quat_wxyz, periodic=True, source=trunk.source)


def steady_state(pack: Pack, trunk: TrunkMotion, *, engine: str = "mujoco", method: str = "shooting",
                 tol: float = STEADY_TOL, dt_max_s: float = DT_MAX_S, progress=None) -> SteadyState:
    """Periodic pack response to ``trunk`` taken as one gait cycle repeated (last sample = first + period)."""
    if method not in STEADY_METHODS:
        raise PackmjError(f"unknown steady-state method {method!r}; expected one of {', '.join(STEADY_METHODS)}")
    eng = make_engine(pack, as_cycle(trunk), engine, dt_max_s=dt_max_s)
    return STEADY_METHODS[method](eng, tol=tol, progress=progress)


def simulate(pack: Pack, trunk: TrunkMotion, *, engine: str = "mujoco", steady: bool = False,
             steady_method: str = "shooting", dt_max_s: float = DT_MAX_S, progress=None) -> PackResponse:
    """Pack response to a prescribed trunk motion at the trunk's sample times.

    From u = u_dot = 0 at the first sample, or with ``steady=True`` the periodic solution over the trunk
    motion taken as one cycle (``info`` then holds the method, cycles simulated and residual; ``progress`` is
    called per cycle of the search).
    """
    if steady:
        return steady_state(pack, trunk, engine=engine, method=steady_method, dt_max_s=dt_max_s,
                            progress=progress).response
    return make_engine(pack, trunk, engine, dt_max_s=dt_max_s).run(0.0, 0.0)


def cycle_steady_state(pack: Pack, trunk: TrunkMotion, start_s: float, end_s: float, *, rate_hz: float,
                       engine: str = "mujoco"):
    """Periodic steady state of one measured cycle [start_s, end_s] of ``trunk``, closed into a periodic motion
    (``TrunkMotion(periodic=True)``) on max(50, duration x rate_hz) intervals: (sample times, SteadyState)."""
    import numpy as np

    from .kinematics import continuous_quat_wxyz

    n = max(int(round((end_s - start_s) * rate_hz)), 50) + 1
    t = np.linspace(start_s, end_s, n)
    s = trunk.evaluate(t)
    tm = TrunkMotion(t, s.pos_m, continuous_quat_wxyz(s.R_trunk_to_world), periodic=True,
                     source=f"{trunk.source} cycle {start_s:.3f}-{end_s:.3f} s")
    return t, steady_state(pack, tm, engine=engine, method="shooting")
