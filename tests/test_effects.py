"""The effect catalogue in both engines: MuJoCo (effect joints, drive law) vs the analytic twin (packmj.engines.chain),
each checked against closed forms (frequency responses, static equilibria, the friction law) and for RK4 order."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import make_pack, multisine_trunk

import packmj as pm
from packmj.cli import main
from packmj.engines.analytic import AnalyticEngine
from packmj.engines.chain import integrate_effects, kinematic_rows
from packmj.engines.mujoco import MujocoEngine, model_xml
from packmj.model.effects import CATALOGUE, EFX, FL_LATERAL, FL_ROLL, FL_TISSUE, efx_of, make_effect
from packmj.model.pack import load_pack, pack_to_toml, static_state

E = make_effect
TISSUE = E("tissue_compliance", {"k_N_per_m": 9000.0, "c_Ns_per_m": 250.0, "mass_kg": 1.5})
LATERAL = E("lateral_slide", {"k_N_per_m": 2500.0, "c_Ns_per_m": 70.0})
FRICTION = E("back_friction", {"mu": 0.4, "v_smooth_mps": 0.02})
PRELOAD = E("strap_preload", {"F0_N": 25.0})
BILINEAR = E("bilinear_stiffness", {"dk_N_per_m": 3000.0, "knee_m": -0.02})
MASS = E("mass_error", {"dm_kg": 1.5})
ROLL = E("pack_roll", {"k_Nm_per_rad": 150.0, "c_Nms_per_rad": 4.0})
ONE_EACH = {"tissue": (TISSUE,), "lateral": (LATERAL,), "friction": (FRICTION,), "preload": (PRELOAD,),
            "bilinear": (BILINEAR,), "mass": (MASS,), "roll": (ROLL,),
            "all": (TISSUE, LATERAL, FRICTION, PRELOAD, BILINEAR, MASS, ROLL)}


def with_effects(pack, effects):
    return replace(pack, effects=tuple(sorted(effects, key=lambda e: list(CATALOGUE).index(e.name))))


def columns_rel_err(a, b) -> dict:
    """max |a - b| / max |b| per column; the effects' part of Fp_y relative to max |Fp_y| (it may be ~0)."""
    ca, cb = a.columns(), b.columns()
    assert set(ca) == set(cb)
    out = {}
    for k in cb:
        scale = np.max(np.abs(cb["Fp_y_N"])) if k == "Fp_y_effects_N" else np.max(np.abs(cb[k]))
        out[k] = float(np.max(np.abs(ca[k] - cb[k])) / max(scale, 1e-300))
    return out


def start_state(pack):
    """A state off the static one in every DOF (u, u_dot, w, w_dot, z, z_dot as present)."""
    x = np.array(static_state(pack, np.array([0.0, -9.81, 0.0])))
    return tuple(x + np.where(np.arange(len(x)) % 2 == 0, 0.004, -0.02))


@pytest.mark.parametrize("case", list(ONE_EACH))
def test_mujoco_effect_joints_match_the_analytic_twin(case, pack3d, trunk3d):
    """Every output column of the MuJoCo engine (effect joints, compiled drive) within 1e-6 of the analytic
    twin, on a 3D trunk motion with all six DOF moving; measured: ~1e-8 at most."""
    pack = with_effects(pack3d, ONE_EACH[case])
    x0 = start_state(pack)
    mj, ref = MujocoEngine(pack, trunk3d).run(*x0), AnalyticEngine(pack, trunk3d).run(*x0)
    for k, e in columns_rel_err(mj, ref).items():
        assert e <= 1e-6, (case, k, e)
    if case == "mass":  # folded into the mass: the paper's model with the real mass
        assert ref.state is None and ref.Fp_N[0, 1] != AnalyticEngine(pack3d, trunk3d).run(*x0).Fp_N[0, 1]
        return
    np.testing.assert_allclose(mj.state, ref.state, rtol=0, atol=1e-9)
    split = ref.Fp_y_elastic_N + ref.Fp_y_damping_N + ref.Fp_y_inertial_N + ref.extra["Fp_y_effects_N"]
    # the parts sum to the suspension's force along y_t (= Fp_y unless the pack rolls: then -Fpack_y, trunk axes)
    np.testing.assert_allclose(split, -ref.Fpack_N[:, 1], rtol=0, atol=1e-9 * np.max(np.abs(ref.Fp_N[:, 1])))


def test_python_drive_twin_matches_the_compiled_one(pack3d):
    tr = multisine_trunk(duration_s=0.4)
    pack = with_effects(pack3d, ONE_EACH["all"])
    x0 = start_state(pack)
    a, b = MujocoEngine(pack, tr, native_drive=False).run(*x0), MujocoEngine(pack, tr).run(*x0)
    for k, e in columns_rel_err(a, b).items():
        assert e <= 1e-9, (k, e)


def test_chain_numpy_twin_equals_the_c_kernel(pack3d, trunk3d):
    pack = with_effects(pack3d, ONE_EACH["all"]).resolved()
    h = 1e-3
    n = 400
    K = kinematic_rows(trunk3d.evaluate_since_start(0.5 * h * np.arange(2 * n + 1)))
    K = np.vstack([K, 0.9 * K])  # a different set for the friction's normal force
    th = np.array([[*pack.suspension.a, *pack.suspension.b, *pack.suspension.c]] * 3) * [[1.0], [1.1], [0.9]]
    ef = np.array([efx_of(pack.effects)] * 3)
    ef[1, EFX.index("mu")] = 0.0
    x0 = np.array([[-0.02, 0.01, -0.012, 0.0, 0.003, 0.0, 0.02, -0.1]] * 3)
    geom = np.concatenate([pack.d_m, pack.J_kgm2.ravel()])
    flags = FL_TISSUE | FL_LATERAL | FL_ROLL
    a = integrate_effects(th, pack.mass_kg, K, h, x0, ef, geom, flags=flags, native=True)
    b = integrate_effects(th, pack.mass_kg, K, h, x0, ef, geom, flags=flags, native=False)
    for k in ("u_m", "u_ddot_mps2", "w_m", "z_m", "z_ddot_mps2", "phi_rad", "phi_ddot_radps2", "F_s_N"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-12 * np.max(np.abs(getattr(b, k))))


def _sine_trunk(Y_m, Z_m, f_hz, duration_s=3.0, rate_hz=400.0):
    t = np.arange(int(duration_s * rate_hz) + 1) / rate_hz
    w = 2 * np.pi * f_hz
    pos = np.column_stack([np.zeros_like(t), 1.2 + Y_m * np.sin(w * t), Z_m * np.sin(w * t)])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    return pm.TrunkMotion(t, pos, q, source="sine")


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_tissue_and_lateral_slide_follow_their_linear_frequency_responses(engine):
    """Upright trunk oscillating vertically and sideways, linear suspension: the tissue-pack chain is a linear
    2-DOF system and the lateral slide a base-excited oscillator. Started on the periodic solution, the simulated
    s = w + u, w and z equal the closed-form phasors to 2e-5 of their amplitudes (RK4 at 1 ms, spline trunk)."""
    m, c1, a1, b1 = 11.5, 0.8, 4500.0, 120.0
    kt, ct, mc = TISSUE["k_N_per_m"], TISSUE["c_Ns_per_m"], TISSUE["mass_kg"]
    kz, cz = LATERAL["k_N_per_m"], LATERAL["c_Ns_per_m"]
    pack = with_effects(pm.Pack(11.5, ((0.3, 0, 0), (0, 0.2, 0), (0, 0, 0.25)), (-0.22, 0.05, 0.0),
                                pm.Suspension((a1, 0, 0), (b1, 0, 0), (c1, 0, 0))), (TISSUE, LATERAL))
    f, Y, Z = 1.9, 0.02, 0.015
    w = 2 * np.pi * f
    A_y, A_z = -Y * w * w, -Z * w * w  # base accelerations: Im(A e^{i w t})
    K = np.array([[-w * w * m, -w * w * (m + c1) + 1j * w * b1 + a1],
                  [-w * w * mc + 1j * w * ct + kt, -(a1 + 1j * w * b1 - w * w * c1)]])
    W, U = np.linalg.solve(K, [-m * A_y, -mc * A_y])
    Zp = -m * A_z / (kz - m * w * w + 1j * w * cz)
    g = 9.81
    u_s, w_s = -m * g / a1, -(m + mc) * g / kt
    tr = _sine_trunk(Y, Z, f)
    x0 = (u_s + U.imag, (1j * w * U).imag, w_s + W.imag, (1j * w * W).imag, Zp.imag, (1j * w * Zp).imag)
    r = (MujocoEngine if engine == "mujoco" else AnalyticEngine)(pack, tr).run(*x0)
    ph = np.exp(1j * w * tr.time_s)
    for sim, ref, amp in ((r.u_m, u_s + w_s + ((U + W) * ph).imag, abs(U + W)),
                          (r.extra["w_tissue_m"], w_s + (W * ph).imag, abs(W)),
                          (r.extra["z_lateral_m"], (Zp * ph).imag, abs(Zp))):
        assert np.max(np.abs(sim - ref)) <= 2e-5 * amp, np.max(np.abs(sim - ref)) / amp


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_roll_and_lateral_slide_follow_their_linear_frequency_response(engine):
    """Upright trunk oscillating sideways: the lateral slide z and the roll phi about a pivot h above the CoM form a
    linear 2-DOF system at small angles (the pendulum's gravity stiffness m g h adds to k_r):
      z:   (k_z + i w c_z - m w^2) Z + m h w^2 Phi = -m A
      phi: m h w^2 Z + (k_r + i w c_r + m g h - (J_xx + m h^2) w^2) Phi = m h A.
    Started on the periodic solution, z and phi equal the phasors to 1e-3 of their amplitudes (phi ~ 0.01 rad:
    the sin/cos terms are second order)."""
    m, hp, Jxx, g = 11.5, 0.25, 0.3, 9.81
    kz, cz = LATERAL["k_N_per_m"], LATERAL["c_Ns_per_m"]
    kr, cr = ROLL["k_Nm_per_rad"], ROLL["c_Nms_per_rad"]
    pack = with_effects(pm.Pack(m, ((Jxx, 0, 0), (0, 0.2, 0), (0, 0, 0.25)), (-0.22, 0.05, 0.0),
                                pm.Suspension((4500.0, 0, 0), (120.0, 0, 0), (0.8, 0, 0))), (LATERAL, ROLL))
    f, Zb = 1.0, 0.015
    w = 2 * np.pi * f
    A = -Zb * w * w
    K = np.array([[kz + 1j * w * cz - m * w * w, m * hp * w * w],
                  [m * hp * w * w, kr + 1j * w * cr + m * g * hp - (Jxx + m * hp * hp) * w * w]])
    Zp, Pp = np.linalg.solve(K, [-m * A, m * hp * A])
    u_s = -m * g / 4500.0
    tr = _sine_trunk(0.0, Zb, f)
    x0 = (u_s, 0.0, Zp.imag, (1j * w * Zp).imag, Pp.imag, (1j * w * Pp).imag)
    r = (MujocoEngine if engine == "mujoco" else AnalyticEngine)(pack, tr).run(*x0)
    ph = np.exp(1j * w * tr.time_s)
    assert 0.005 < abs(Pp) < 0.05
    for sim, ref, amp in ((r.extra["z_lateral_m"], (Zp * ph).imag, abs(Zp)), (r.extra["phi_roll_rad"], (Pp * ph).imag, abs(Pp))):
        assert np.max(np.abs(sim - ref)) <= 1e-3 * amp, np.max(np.abs(sim - ref)) / amp


def _rest_trunk(tilt_rad=0.0, duration_s=6.0):
    from scipy.spatial.transform import Rotation

    t = np.linspace(0.0, duration_s, int(duration_s * 100) + 1)
    q = np.tile(Rotation.from_rotvec([0.0, 0.0, -tilt_rad]).as_quat(scalar_first=True), (len(t), 1))
    return pm.TrunkMotion(t, np.tile([0.0, 1.2, 0.0], (len(t), 1)), q, source="rest")


@pytest.mark.parametrize("knee_m,engine", [(-0.01, "mujoco"), (-0.04, "mujoco"), (-0.04, "analytic")])
def test_static_equilibrium_with_preload_bilinear_tissue_and_mass_error(knee_m, engine):
    """Trunk at rest, tilted 15 deg forward: from a perturbed state the pack settles (1e-7 m) where the closed
    form puts it. Linear suspension: a1 u + dk max(0, u - knee) = (m + dm) g_y + F0; the tissue carries pack and
    contact, w = (m + dm + m_c) g_y / k_t; the lateral slide sees no lateral gravity."""
    tilt = np.radians(15.0)
    a1, F0, dk, dm = 4500.0, 25.0, 3000.0, 1.5
    base = pm.Pack(11.5, ((0.3, 0, 0), (0, 0.2, 0), (0, 0, 0.25)), (-0.22, 0.05, 0.0),
                   pm.Suspension((a1, 0, 0), (300.0, 0, 0), (0.8, 0, 0)))
    pack = with_effects(base, (TISSUE, LATERAL, PRELOAD, MASS,
                               E("bilinear_stiffness", {"dk_N_per_m": dk, "knee_m": knee_m})))
    gy = -9.81 * np.cos(tilt)
    m = 11.5 + dm
    u_lin = (m * gy + F0) / a1
    u_exp = u_lin if u_lin <= knee_m else (m * gy + F0 + dk * knee_m) / (a1 + dk)
    w_exp = (m + TISSUE["mass_kg"]) * gy / TISSUE["k_N_per_m"]
    tr = _rest_trunk(tilt)
    x0 = (u_exp + 0.01, 0.0, w_exp - 0.003, 0.0, 0.002, 0.0)
    r = (MujocoEngine if engine == "mujoco" else AnalyticEngine)(pack, tr).run(*x0)
    assert abs(r.state[-1, 0] - u_exp) <= 1e-7 and abs(r.state[-1, 2] - w_exp) <= 1e-7 and abs(r.state[-1, 4]) <= 1e-7
    np.testing.assert_allclose(static_state(pack, np.array([9.81 * np.sin(tilt), gy, 0.0])),
                               (u_exp, 0.0, w_exp, 0.0, 0.0, 0.0), atol=1e-12)
    assert r.Fp_N[-1, 1] == pytest.approx(-m * gy, abs=1e-5)  # the real mass rests on the suspension


def test_friction_force_is_mu_times_the_normal_force_the_sensor_reads(pack3d, trunk3d):
    """MuJoCo's own force sensor gives F_px; the effects' part of F_py is -mu sqrt(F_px^2 + 1) tanh(u_dot / v_s),
    u_dot the pack's slide rate relative to the back (+ the preload F0)."""
    pack = with_effects(pack3d, (FRICTION, PRELOAD))
    r = MujocoEngine(pack, trunk3d).run(*start_state(pack))
    ud = r.state[:, 1]
    law = PRELOAD["F0_N"] - FRICTION["mu"] * np.sqrt(r.Fp_N[:, 0] ** 2 + 1.0) * np.tanh(ud / FRICTION["v_smooth_mps"])
    np.testing.assert_allclose(r.extra["Fp_y_effects_N"], law, rtol=0, atol=1e-8 * np.max(np.abs(r.Fp_N[:, 1])))
    assert np.ptp(r.extra["Fp_y_effects_N"]) > 5.0  # friction really acts


@pytest.mark.parametrize("effects", [(TISSUE, LATERAL, PRELOAD), (FRICTION,), (TISSUE, LATERAL, PRELOAD, FRICTION)])
def test_rk4_order_with_effect_dof(effects):
    """Smooth law (no sign terms, no kink): the error falls ~16x per halving of the step (fourth order), at
    steps of 0.6-0.16 ms. (The tissue mode, ~80 rad/s, and the friction's tanh at v_s = 0.02 m/s are only in
    the asymptotic range there: at 5 ms the ratios are 20-40.) Measured: 16.5/16.2, 15.1/15.6, 17.7/16.8."""
    pack = with_effects(make_pack(a=(5000.0, 0.0, 4.0e5), b=(120.0, 0.0, 10.0), c=(0.8, 0.0, 0.001)), effects)
    tr = multisine_trunk(duration_s=1.0, rate_hz=50.0)
    x0 = start_state(pack)
    ref = AnalyticEngine(pack, tr, dt_max_s=0.02 / 1024).run(*x0).state
    errs = [np.max(np.abs(AnalyticEngine(pack, tr, dt_max_s=0.02 / k).run(*x0).state - ref)) for k in (32, 64, 128)]
    ratios = [errs[i] / errs[i + 1] for i in range(2)]
    assert all(14.0 <= q <= 19.0 for q in ratios), ratios


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_steady_state_with_effects(engine):
    from packmj.engines.simulate import as_cycle, steady_state
    from packmj.model.gait import WalkingGait, walking_trunk_motion

    pack = with_effects(pm.default_pack(), (TISSUE, LATERAL, FRICTION, PRELOAD, ROLL))
    tr = walking_trunk_motion(WalkingGait(), n_cycles=1, sample_rate_hz=200.0)
    ss = steady_state(pack, tr, engine=engine)
    assert ss.residual < 1e-6 and len(ss.x0) == 8
    again = (MujocoEngine if engine == "mujoco" else AnalyticEngine)(pack, as_cycle(tr)).run(*ss.x0)
    assert np.max(np.abs(np.array(again.final_state) - ss.x0)) < 1e-6


def test_effect_joints_are_mjcf_joints():
    pack = with_effects(pm.default_pack(), (TISSUE, LATERAL))
    xml = model_xml(pack)
    assert 'name="tissue_slide"' in xml and 'name="lateral_slide"' in xml
    import mujoco

    m = MujocoEngine(pack, multisine_trunk(0.2)).model
    assert m.nv == 9 and m.joint("tissue_slide").type == mujoco.mjtJoint.mjJNT_SLIDE
    assert m.jnt_stiffness[m.joint("tissue_slide").id] == TISSUE["k_N_per_m"]
    assert m.body("pack").parentid == m.body("tissue").id
    assert model_xml(pm.default_pack()) == model_xml(pm.default_pack().without_effects())


# -------------------------------------------------------------------------------------------- the pack file
def test_effects_round_trip_through_the_pack_file(tmp_path):
    pack = with_effects(pm.default_pack(), ONE_EACH["all"])
    p = tmp_path / "p.toml"
    p.write_text(pack_to_toml(pack))
    back = load_pack(p)
    assert back.effects == pack.effects and back == replace(pack, source=str(p))
    assert back.resolved().mass_kg == pytest.approx(11.5 + 1.5) and back.resolved().effect("mass_error") is None


@pytest.mark.parametrize("text,msg", [
    ("[effects.pack_wobble]\nk = 1\n", "unknown effect [effects.pack_wobble]"),
    ("[effects.lateral_slide]\nk_N_per_m = 100.0\n", "c_Ns_per_m is missing"),
    ("[effects.lateral_slide]\nk_N_per_m = -5.0\nc_Ns_per_m = 1.0\n", "k_N_per_m = -5.0: expected a value in (0"),
    ("[effects.strap_preload]\nF0_N = 'a lot'\n", "F0_N = 'a lot': expected a number"),
    ("[effects.strap_preload]\nF0 = 3.0\n", "unknown key [effects.strap_preload] 'F0'"),
    ("[effects.mass_error]\ndm_kg = -20.0\n", "the real mass"),
    ("[effects]\nstrap_preload = 3.0\n", "expected a table [effects.strap_preload]"),
])
def test_bad_effects_give_one_line_errors(tmp_path, text, msg):
    p = tmp_path / "p.toml"
    p.write_text(pack_to_toml(pm.default_pack()) + "\n" + text)
    with pytest.raises(pm.PackmjError) as e:
        load_pack(p)
    assert msg in str(e.value) and str(p) in str(e.value) and "\n" not in str(e.value)


def test_rig_and_identify_refuse_packs_with_effects(tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text(pack_to_toml(with_effects(pm.default_pack(), (TISSUE,))))
    assert main(["rig", "simulate", str(p), "--out", str(tmp_path / "rig.csv")]) == 2
    err = capsys.readouterr().err
    assert "[effects.tissue_compliance]" in err and "packmj rig simulate" in err
    assert not (tmp_path / "rig.csv").exists()


def test_cli_simulate_and_synth_with_effects(tmp_path, capsys):
    """simulate writes the effect columns; synth with a truth pack that has effects writes the stated pack
    (no [effects]) as pack.toml and the truth as truth_pack.toml."""
    import pandas as pd

    pack = tmp_path / "wet.toml"
    pack.write_text(pack_to_toml(with_effects(pm.default_pack(), (TISSUE, ROLL, PRELOAD))))
    trunk = tmp_path / "trunk.csv"
    assert main(["gait", str(trunk), "--cycles", "2"]) == 0
    out = tmp_path / "sim.csv"
    assert main(["simulate", str(trunk), "--pack", str(pack), "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert {"Fp_y_effects_N", "w_tissue_m", "phi_roll_rad"} <= set(df.columns) and "z_lateral_m" not in df.columns
    np.testing.assert_allclose(df.Fp_y_effects_N, PRELOAD["F0_N"], atol=1e-6)  # no friction: the preload alone
    d = tmp_path / "lab"
    assert main(["synth", "--pack", str(pack), "--out", str(d), "--cycles", "3"]) == 0
    assert load_pack(d / "pack.toml").effects == () and load_pack(d / "truth_pack.toml").effects == load_pack(pack).effects
