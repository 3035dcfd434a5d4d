"""Model lint: the MJCF compiles, every name the code uses exists, pack values are written in, 1 s runs clean."""

import mujoco
import numpy as np

import packmj as pm
from packmj.engines.mujoco import MujocoEngine, build_model


def test_model_names_and_values(pack3d):
    m = build_model(pack3d)
    for kind, names in (("body", ("trunk", "pack")), ("joint", ("trunk_free", "pack_slide")),
                        ("site", ("trunk_com", "pack_com")),
                        ("sensor", ("pack_force", "pack_torque", "pack_u", "pack_u_dot"))):
        for n in names:
            assert getattr(m, kind)(n).name == n
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_allclose(m.opt.gravity, [0, -pm.G_MPS2, 0])
    assert m.jnt_type[m.joint("pack_slide").id] == mujoco.mjtJoint.mjJNT_SLIDE
    np.testing.assert_allclose(m.jnt_axis[m.joint("pack_slide").id], [0, 1, 0])
    assert m.jnt_type[m.joint("trunk_free").id] == mujoco.mjtJoint.mjJNT_FREE
    b = m.body("pack")
    assert b.mass[0] == pack3d.mass_kg
    np.testing.assert_allclose(b.pos, pack3d.d_m)
    np.testing.assert_allclose(b.ipos, 0, atol=1e-15)
    np.testing.assert_allclose(m.dof_armature[m.joint("pack_slide").dofadr[0]], pack3d.suspension.c[0])
    # full inertia: principal moments and frame reproduce J
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, b.iquat)
    R = R.reshape(3, 3)
    np.testing.assert_allclose(R @ np.diag(b.inertia) @ R.T, pack3d.J_kgm2, atol=1e-12)


def test_one_second_of_walking_without_warnings(pack3d):
    tr = pm.walking_trunk_motion(n_cycles=1)
    eng = MujocoEngine(pack3d, tr)
    eng.run()
    assert all(w.number == 0 for w in eng.data.warning)
