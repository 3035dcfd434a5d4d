"""MuJoCo engine vs the independent analytic engine, sensors vs eqs. (9)/(4b)/(10), RK4 order, tracking."""

import numpy as np
import pytest
from conftest import make_pack, multisine_trunk
from scipy.spatial.transform import Rotation

import packmj as pm
from packmj.engines.analytic import AnalyticEngine, pack_outputs
from packmj.engines.mujoco import MujocoEngine
from packmj.model.frames import gravity_pack

CHANNELS = ("u_m", "u_dot_mps", "u_ddot_mps2", "Fp_N", "Mp_Nm", "Fpack_N", "Mpack_Nm",
            "Fp_y_elastic_N", "Fp_y_damping_N", "Fp_y_inertial_N")


def rel_err_columns(a, b):
    """max |a - b| / max |b| per column of every channel."""
    out = {}
    for k in CHANNELS:
        A, B = np.atleast_2d(getattr(a, k).T).T, np.atleast_2d(getattr(b, k).T).T
        out[k] = np.max(np.abs(A - B), axis=0) / np.max(np.abs(B), axis=0)
    return out


@pytest.fixture(scope="module")
def both(pack3d, trunk3d):
    return MujocoEngine(pack3d, trunk3d).run(), AnalyticEngine(pack3d, trunk3d).run()


def gravity_pack_zxz(psi, theta, phi, g_mps2: float = pm.G_MPS2) -> np.ndarray:
    """Gravity in pack axes from ZXZ Euler angles, R = Rz(psi) Rx(theta) Rz(phi): eq. (5) with (5b) corrected (an
    independent form of packmj.model.frames.gravity_pack, which takes R^T g from the rotation matrix)."""
    sps, cps = np.sin(psi), np.cos(psi)
    sth, cth = np.sin(theta), np.cos(theta)
    sph, cph = np.sin(phi), np.cos(phi)
    gx = -g_mps2 * (sps * cph + cps * cth * sph)
    gy = -g_mps2 * (-sps * sph + cps * cth * cph)  # the print has +sin(psi) sin(phi)
    gz = -g_mps2 * (-cps * sth)
    return np.stack([gx, gy, gz], axis=-1)


def test_mujoco_matches_analytic_every_column(both):
    mj, ref = both
    # the motion really is 3D: every trunk DOF and every output column moves
    assert np.all(np.ptp(ref.Fp_N, axis=0) > 1.0) and np.all(np.ptp(ref.Mp_Nm, axis=0) > 0.01)
    for k, e in rel_err_columns(mj, ref).items():
        assert np.all(e <= 1e-6), (k, e)


def test_outputs_are_on_the_sample_times(both, trunk3d):
    mj, ref = both
    np.testing.assert_array_equal(mj.time_s, trunk3d.time_s)
    assert mj.u_m[0] == 0.0 and mj.u_dot_mps[0] == 0.0


def test_split_sums_to_Fp_y(both):
    for r in both:
        np.testing.assert_allclose(r.Fp_y_elastic_N + r.Fp_y_damping_N + r.Fp_y_inertial_N, r.Fp_N[:, 1],
                                   rtol=0, atol=1e-9 * np.max(np.abs(r.Fp_N[:, 1])))


def test_mujoco_sensors_agree_with_eq9_and_4b(both, pack3d, trunk3d):
    """Sensors at the pack CoM vs eqs. (3), (4b), (9) evaluated at MuJoCo's own pack state."""
    mj, _ = both
    ks = trunk3d.evaluate(trunk3d.t0_s + trunk3d.dt_s * np.arange(trunk3d.n))
    eq = pack_outputs(pack3d, ks, mj.u_m, mj.u_dot_mps)
    for k in ("u_ddot_mps2", "Fp_N", "Mp_Nm", "Fpack_N", "Mpack_Nm"):
        A, B = getattr(mj, k), getattr(eq, k)
        assert np.max(np.abs(A - B)) <= 1e-9 * np.max(np.abs(B)), k


def test_pack_on_trunk_from_drive_wrench_agrees_with_eq10(both):
    """F_pack, M_pack recovered from MuJoCo's drive (trunk Newton-Euler minus drive wrench) vs eq. (10)."""
    mj, ref = both
    for key, name in (("Fpack_drive_N", "Fpack_N"), ("Mpack_drive_Nm", "Mpack_Nm")):
        A, B = mj.info[key], getattr(ref, name)
        assert np.max(np.abs(A - B)) <= 1e-6 * np.max(np.abs(B)), key


def test_trunk_reproduced_exactly(both):
    mj, _ = both
    assert mj.info["trunk_tracking_error_m"] <= 1e-9
    assert mj.info["trunk_tracking_error_rad"] <= 1e-9
    assert mj.info["trunk_qacc_error"] <= 1e-9


def test_python_callback_matches_compiled(pack3d):
    tr = multisine_trunk(duration_s=0.5)
    a = MujocoEngine(pack3d, tr, native_drive=False).run()
    b = MujocoEngine(pack3d, tr).run()
    if not b.info["native_drive"]:
        pytest.skip("no C compiler: compiled drive unavailable")
    for k, e in rel_err_columns(a, b).items():
        assert np.all(e <= 1e-12), (k, e)


def test_gravity_zxz_matches_rotation_matrix():
    rng = np.random.default_rng(1)
    R = Rotation.random(200, random_state=rng)
    psi, theta, phi = R.as_euler("ZXZ").T  # intrinsic: R = Rz(psi) Rx(theta) Rz(phi)
    np.testing.assert_allclose(gravity_pack_zxz(psi, theta, phi), gravity_pack(R.as_matrix()), atol=1e-12)
    # the print's (5b) sign (+sin psi sin phi) is wrong wherever sin psi sin phi != 0
    printed_y = -pm.G_MPS2 * (np.sin(psi) * np.sin(phi) + np.cos(psi) * np.cos(theta) * np.cos(phi))
    assert np.max(np.abs(printed_y - gravity_pack(R.as_matrix())[:, 1])) > 1.0


def _rk4_errors(pack, dts):
    tr = multisine_trunk(duration_s=1.0, rate_hz=50.0, scale=2.0)
    ref = AnalyticEngine(pack, tr, method="dop853", rtol=1e-13).run()
    return [float(np.max(np.abs(MujocoEngine(pack, tr, dt_max_s=dt).run().u_m - ref.u_m))) for dt in dts], tr, ref


def test_rk4_fourth_order():
    """Smooth suspension law (a2 = b2 = c2 = 0): the MuJoCo drive's error against a tight DOP853 solution falls
    16x per halving of dt (measured 16.2, 16.1, 16.1)."""
    pack = make_pack(a=(5000.0, 0.0, 4e5), b=(120.0, 0.0, 10.0), c=(0.8, 0.0, 0.001))
    errs, tr, ref = _rk4_errors(pack, (5e-3, 2.5e-3, 1.25e-3, 0.625e-3))
    ratios = [errs[i] / errs[i + 1] for i in range(3)]
    assert all(15.0 < q < 17.5 for q in ratios), (errs, ratios)
    # the analytic RK4 (same scheme, independent code) has the same error within 2 % (MuJoCo also integrates
    # the trunk state through the RK4 stages)
    ra = AnalyticEngine(pack, tr, dt_max_s=2.5e-3).run()
    assert abs(np.max(np.abs(ra.u_m - ref.u_m)) - errs[1]) <= 0.02 * errs[1]


def test_rk4_order_with_sign_terms(pack3d):
    """The printed law's sign(x) x^2 terms make the right-hand side only C1 at zero crossings of u_dot, u_ddot:
    RK4 drops towards third order once those steps dominate (measured ratios 12.1, 15.5, 8.9). The error
    at the default 1 ms step stays far below the 1e-6 cross-check tolerance."""
    errs, _, ref = _rk4_errors(pack3d, (5e-3, 2.5e-3, 1.25e-3, 0.625e-3))
    ratios = [errs[i] / errs[i + 1] for i in range(3)]
    assert all(q > 7.0 for q in ratios), (errs, ratios)
    assert errs[2] <= 1e-7 * np.max(np.abs(ref.u_m))


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0])
@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_static_sag_solves_the_cubic(pack3d, engine, tilt_deg):
    """No trunk motion: the pack settles at u with F_pe(u) = m g_y (upright: u = -sag, a3 u^3 - a2 u^2 ...)."""
    t = np.linspace(0.0, 12.0, 1201)
    q = Rotation.from_euler("z", -tilt_deg, degrees=True).as_quat(scalar_first=True)
    tr = pm.TrunkMotion(t, np.tile([0.0, 1.2, 0.0], (len(t), 1)), np.tile(q, (len(t), 1)))
    r = pm.make_engine(pack3d, tr, engine).run()
    g_y = -pm.G_MPS2 * np.cos(np.radians(tilt_deg))
    u_eq = pack3d.static_sag_m(g_y)
    a1, a2, a3 = pack3d.suspension.a
    assert abs(a3 * u_eq**3 - a2 * u_eq**2 + a1 * u_eq - pack3d.mass_kg * g_y) < 1e-9  # u < 0: sign(u) = -1
    assert u_eq < 0
    assert abs(r.u_m[-1] - u_eq) <= 1e-9 and abs(r.u_dot_mps[-1]) <= 1e-8
    np.testing.assert_allclose(r.Fp_N[-1, 1], -pack3d.mass_kg * g_y, rtol=1e-9)


@pytest.mark.parametrize("native_drive", [None, False])
def test_trunk_qacc_is_prescribed_at_any_stage_state(pack3d, trunk3d, native_drive):
    """The callback's computed torque gives the prescribed trunk qacc for any pack state at any RK4 stage time
    (full and half steps), not only along the simulated trajectory."""
    import mujoco

    eng = MujocoEngine(pack3d, trunk3d, native_drive=native_drive)
    m, d = eng.model, eng.data
    rng = np.random.default_rng(0)
    with eng._drive():
        for k in rng.integers(0, len(eng.qacc_ref), 40):
            d.time = 0.5 * eng.h_s * k  # the engine's clock runs from 0 at the first sample
            d.qpos[:7] = eng.qpos_ref[k // 2]
            d.qvel[:6] = eng.qvel_ref[k // 2] + rng.normal(0, 0.1, 6)  # an RK4 stage state is off the reference
            d.qpos[7], d.qvel[6] = rng.normal(0, 0.02), rng.normal(0, 0.2)
            mujoco.mj_forward(m, d)
            np.testing.assert_allclose(d.qacc[:6], eng.qacc_ref[k], rtol=0, atol=1e-10)
            s = pack3d.suspension
            x = d.qacc[6]  # the slide's qacc solves the implicit suspension law with MuJoCo's own dynamics
            assert abs(d.qfrc_applied[6] + s.elastic_N(d.qpos[7]) + s.damping_N(d.qvel[6]) + s.inertial_N(x)
                       - s.c[0] * x) < 1e-9


def test_epoch_timestamps(pack3d):
    """A table stamped in Unix-epoch seconds: same response (to the ~2e-7 s rounding of the stamps, which
    changes the mean interval by ~2e-7 relative), reported at the table's own times."""
    tr = multisine_trunk(duration_s=1.0)
    t = tr.time_s + 1.7e9
    shifted = pm.TrunkMotion(t, tr.pos_m, tr.quat_wxyz)
    for engine in ("mujoco", "analytic"):
        a, b = pm.make_engine(pack3d, tr, engine).run(), pm.make_engine(pack3d, shifted, engine).run()
        np.testing.assert_array_equal(b.time_s, t)
        for k, e in rel_err_columns(b, a).items():
            assert np.all(e <= 1e-5), (engine, k, e)


def test_output_times_are_the_tables_even_with_jitter(pack3d):
    tr = multisine_trunk(duration_s=0.5)
    t = tr.time_s + np.random.default_rng(2).uniform(-4e-6, 4e-6, tr.n)  # within the uniformity tolerance
    jittered = pm.TrunkMotion(t, tr.pos_m, tr.quat_wxyz)
    for engine in ("mujoco", "analytic"):
        np.testing.assert_array_equal(pm.make_engine(pack3d, jittered, engine).run().time_s, t)
