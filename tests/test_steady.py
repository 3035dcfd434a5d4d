"""Periodic steady state: the paper's method and Newton shooting agree, on both engines."""

import numpy as np
import pytest
from conftest import multisine_trunk

import packmj as pm
from packmj.engines.steady import monodromy


@pytest.fixture(scope="module")
def cycle():
    return multisine_trunk(duration_s=1.0, periodic=True)


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_methods_agree(pack3d, cycle, engine):
    paper = pm.steady_state(pack3d, cycle, engine=engine, method="paper")
    fast = pm.steady_state(pack3d, cycle, engine=engine, method="shooting")
    for s in (paper, fast):
        r = s.response
        assert s.residual < 1e-6
        assert abs(r.u_m[-1] - r.u_m[0]) < 1e-6 and abs(r.u_dot_mps[-1] - r.u_dot_mps[0]) < 1e-6
        assert (r.u_m[0], r.u_dot_mps[0]) == s.x0
    assert paper.max_state_difference(fast) < 1e-6
    assert np.max(np.abs(paper.response.Fp_N - fast.response.Fp_N)) < 1e-4  # N: 1e-6 state -> ~a1 * 1e-6
    assert fast.cycles <= 3 < paper.cycles
    assert paper.history[0] > 1e-3  # it did start far from periodic


def test_engines_agree_in_steady_state(pack3d, cycle):
    a = pm.steady_state(pack3d, cycle, engine="mujoco")
    b = pm.steady_state(pack3d, cycle, engine="analytic")
    for k in ("u_m", "Fp_N", "Mpack_Nm"):
        A, B = getattr(a.response, k), getattr(b.response, k)
        assert np.max(np.abs(A - B)) <= 1e-6 * np.max(np.abs(B)), k


def test_monodromy_matches_finite_differences(pack3d, cycle):
    eng = pm.make_engine(pack3d, cycle, "analytic")
    x0 = np.array([-0.02, 0.01])
    base = eng.run(*x0)
    J = monodromy(pack3d, cycle, base)
    eps = 1e-6
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = eps
        col = (np.array(eng.run(*(x0 + dx)).final_state) - np.array(eng.run(*(x0 - dx)).final_state)) / (2 * eps)
        # second-order product formula on the 10 ms sample grid: within 1 % (measured 0.3 %)
        np.testing.assert_allclose(J[:, j], col, rtol=1e-2, atol=1e-3 * np.max(np.abs(col)))


def test_periodic_trunk_closes(cycle):
    """A periodic cycle's splines have equal value and derivatives at its start and end."""
    a, b = cycle.evaluate([cycle.t0_s]), cycle.evaluate([cycle.t_end_s])
    for k in ("acc_mps2", "vel_mps", "omega_radps", "alpha_radps2"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-9, err_msg=k)
    np.testing.assert_allclose(a.R_trunk_to_world, b.R_trunk_to_world, atol=1e-12)


def test_undamped_suspension_never_settles(pack3d, cycle):
    from packmj.engines.steady import steady_state_paper

    undamped = pack3d.with_suspension(b=(0.0, 0.0, 0.0))
    with pytest.raises(pm.PackmjError, match="not periodic after 5 cycles"):
        steady_state_paper(pm.make_engine(undamped, cycle, "analytic"), max_cycles=5)


def test_long_progression_cycle_is_accepted(pack3d):
    """Far along the walkway, first and last x differ from the linear progression by rounding only."""
    tr = pm.walking_trunk_motion(n_cycles=20)
    s = pm.steady_state(pack3d, tr, engine="analytic")
    assert s.residual < 1e-6
