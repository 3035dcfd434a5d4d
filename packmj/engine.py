"""MuJoCo engine: the MJCF trunk-pack model built from a pack file, driven by the prescribed trunk motion.

The only module that touches MuJoCo data structures. The trunk (free joint) is driven by computed torque in
a control callback so that its qacc equals the prescribed acceleration at every RK4 stage; the same callback
applies the cubic suspension (eq. 7) on the slide joint, solving the implicit c2, c3 terms exactly. The
callback is compiled C (``_native/drive.c``) where a C compiler is available, else the Python twin below.
The trunk state is integrated by MuJoCo like any other (no resets); at the end of every step it is compared
with the reference (``info["trunk_tracking_error_m"]``, ``..._rad``; measured ~1e-14 m, ~1e-12 rad over 5 s).
"""

from __future__ import annotations

import ctypes
import threading
from contextlib import contextmanager
from importlib.resources import as_file, files

import mujoco
import numpy as np

from . import native
from .analytic import DT_MAX_S, U_LIMIT_M, check_step_count, divergence_error, substeps
from .errors import PackmjError
from .pack import G_MPS2, Pack, solve_u_ddot
from .response import PackResponse, check_finite
from .trunk import TrunkMotion

MODEL_FILE = "trunk_pack.xml"
_LOCK = threading.Lock()  # mjcb_control is process-global: one drive at a time


def build_model(pack: Pack, *, timestep_s: float = DT_MAX_S, g_mps2: float = G_MPS2) -> mujoco.MjModel:
    """Compile models/trunk_pack.xml with the pack file's values written in through MjSpec."""
    with as_file(files("packmj.models") / MODEL_FILE) as path:
        spec = mujoco.MjSpec.from_file(str(path))
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = [0.0, -g_mps2, 0.0]
    body = spec.body("pack")
    body.pos = list(pack.com_offset_m)
    body.mass = pack.mass_kg
    J = pack.J_kgm2
    body.fullinertia = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
    body.ipos = [0.0, 0.0, 0.0]
    body.explicitinertial = True
    spec.joint("pack_slide").armature = pack.suspension.c[0]
    return spec.compile()


class MujocoEngine:
    """Pack response to a prescribed trunk motion, simulated by MuJoCo (RK4, computed-torque trunk drive).

    Parameters
    ----------
    native_drive : use the compiled callback (default: if it builds); False forces the Python callback,
        True requires the compiled one.
    """

    name = "mujoco"

    def __init__(self, pack: Pack, trunk: TrunkMotion, *, dt_max_s: float = DT_MAX_S, native_drive: bool | None = None,
                 g_mps2: float = G_MPS2):
        self.pack, self.trunk, self.g = pack, trunk, g_mps2
        self.n_sub = substeps(trunk.dt_s, dt_max_s)
        self.h_s = trunk.dt_s / self.n_sub
        self.nstep = check_step_count(trunk.n - 1, self.n_sub, dt_max_s)
        self.model = build_model(pack, timestep_s=self.h_s, g_mps2=g_mps2)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jt, js = m.joint("trunk_free"), m.joint("pack_slide")
        self.trunk_qpos, self.trunk_dof = int(jt.qposadr[0]), int(jt.dofadr[0])
        self.pack_qpos, self.pack_dof = int(js.qposadr[0]), int(js.dofadr[0])
        self.lib = native.load() if native_drive in (None, True) else None
        if native_drive is True and self.lib is None:
            raise PackmjError("mujoco engine: the compiled drive is not available on this machine")

        # MuJoCo's clock runs from 0 at the first sample (d.time = step index * h, set before every step).
        ks = trunk.evaluate_since_start(self.h_s * np.arange(self.nstep + 1))
        self.qpos_ref = np.ascontiguousarray(np.column_stack([ks.pos_m, ks.quat_wxyz]))
        self.qvel_ref = np.ascontiguousarray(np.column_stack([ks.vel_mps, ks.omega_radps]))
        kh = trunk.evaluate_since_start(0.5 * self.h_s * np.arange(2 * self.nstep + 1))
        self.qacc_ref = np.ascontiguousarray(np.column_stack([kh.acc_mps2, kh.alpha_radps2]))
        self._M = np.zeros((m.nv, m.nv))
        s = pack.suspension
        self._ctx = native.DriveCtx(
            h=0.5 * self.h_s, nref=len(self.qacc_ref), trunk_dof=self.trunk_dof, pack_qpos=self.pack_qpos,
            pack_dof=self.pack_dof, qacc_ref=self.qacc_ref.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
            a=(ctypes.c_double * 3)(*s.a), b=(ctypes.c_double * 3)(*s.b), c=(ctypes.c_double * 3)(*s.c),
            M=self._M.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), status=0, u_ddot=0.0,
        )

    # ------------------------------------------------------------------ the callback, Python twin of drive.c
    def _py_control(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        c = self._ctx
        kf = d.time / c.h
        k = int(round(kf))
        if k < 0 or k >= c.nref or abs(kf - k) > 1e-6:
            c.status = 1
            k = min(max(k, 0), c.nref - 1)
        qa = self.qacc_ref[k]
        M = self._M
        mujoco.mj_fullM(m, d, M)
        p, t = self.pack_dof, self.trunk_dof
        s = self.pack.suspension
        u, ud = d.qpos[self.pack_qpos], d.qvel[p]
        Fe, Fd = s.elastic_N(float(u)), s.damping_N(float(ud))
        h = d.qfrc_bias - d.qfrc_passive
        R = -Fe - Fd - h[p] - M[p, t:t + 6] @ qa
        x = solve_u_ddot(float(R), float(M[p, p]), s.c[1], s.c[2])
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[p] = -(Fe + Fd + x * (s.c[1] * abs(x) + s.c[2] * x * x))
        d.qfrc_applied[t:t + 6] = h[t:t + 6] + M[t:t + 6, p] * x + M[t:t + 6, t:t + 6] @ qa
        c.u_ddot = x

    @contextmanager
    def _drive(self):
        with _LOCK:
            self._ctx.status = 0
            if self.lib is not None:
                self.lib.packmj_install(ctypes.byref(self._ctx))
            else:
                prev = mujoco.get_mjcb_control()
                mujoco.set_mjcb_control(self._py_control)
            try:
                yield
            finally:
                if self.lib is not None:
                    self.lib.packmj_uninstall()
                else:
                    mujoco.set_mjcb_control(prev)

    def _set_state(self, i_step: int, u: float, ud: float) -> None:
        d = self.data
        d.time = i_step * self.h_s
        d.qpos[self.trunk_qpos:self.trunk_qpos + 7] = self.qpos_ref[i_step]
        d.qvel[self.trunk_dof:self.trunk_dof + 6] = self.qvel_ref[i_step]
        d.qpos[self.pack_qpos] = u
        d.qvel[self.pack_dof] = ud

    def _integrate(self, u0: float, ud0: float) -> tuple[np.ndarray, tuple[float, float]]:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._set_state(0, u0, ud0)
        nrec = self.trunk.n
        rec = np.zeros((nrec, 2))
        track = np.zeros(2)
        if self.lib is not None:
            dp = ctypes.POINTER(ctypes.c_double)
            ret = self.lib.packmj_run(
                ctypes.c_void_p(m._address), ctypes.c_void_p(d._address), ctypes.byref(self._ctx), self.nstep,
                self.n_sub, self.qpos_ref.ctypes.data_as(dp), self.trunk_qpos, U_LIMIT_M, rec.ctypes.data_as(dp), track.ctypes.data_as(dp))
        else:
            ret = self._py_run(rec, track)
        if ret == -1:
            raise PackmjError("mujoco engine: the callback was called off the RK4 reference grid (integrator "
                              "is not RK4?)")
        if ret > 0:
            raise divergence_error(self.name, self.trunk.t0_s + ret * self.h_s, float(d.qpos[self.pack_qpos]))
        return rec, (float(track[0]), float(track[1]))

    def _py_run(self, rec: np.ndarray, track: np.ndarray) -> int:
        m, d = self.model, self.data
        tq, pq, pd = self.trunk_qpos, self.pack_qpos, self.pack_dof
        rec[0] = d.qpos[pq], d.qvel[pd]
        qe = np.zeros(4)
        r = 1
        for i in range(self.nstep):
            d.time = i * self.h_s  # no accumulated rounding in the clock
            mujoco.mj_step(m, d)
            if self._ctx.status:
                return -1
            qr = self.qpos_ref[i + 1]
            q = d.qpos[tq:tq + 7]
            mujoco.mju_mulQuat(qe, qr[3:] * np.array([1.0, -1.0, -1.0, -1.0]), q[3:])
            track[0] = max(track[0], float(np.linalg.norm(q[:3] - qr[:3])))
            track[1] = max(track[1], 2.0 * float(np.linalg.norm(qe[1:])))
            if not abs(d.qpos[pq]) <= U_LIMIT_M:
                return i + 1
            if (i + 1) % self.n_sub == 0:
                rec[r] = d.qpos[pq], d.qvel[pd]
                r += 1
        return 0

    def run(self, u0_m: float = 0.0, udot0_mps: float = 0.0) -> PackResponse:
        """Simulate from (u0, u_dot0) at the first sample; the response at every trunk sample.

        Outputs are read from MuJoCo at each sample state: u_ddot = qacc of the slide; F_p, M_p from the
        force/torque sensors at the pack CoM (site frame = pack axes); F_pack = -F_p and M_pack = r x (-F_p) - M_p
        with r from MuJoCo's body positions. ``info`` also holds the pack's action on the trunk recovered from
        the drive wrench (drive minus the trunk's own Newton-Euler), an independent check of eq. (10).
        """
        with self._drive():
            rec, track = self._integrate(float(u0_m), float(udot0_mps))
            out = self._read_samples(rec)
        self._check_warnings()
        out["info"].update(trunk_tracking_error_m=track[0], trunk_tracking_error_rad=track[1])
        resp = PackResponse(**out)
        check_finite(resp.columns(), "mujoco engine")
        return resp

    def _read_samples(self, rec: np.ndarray) -> dict:
        m, d = self.model, self.data
        n = self.trunk.n
        s = self.pack.suspension
        udd = np.zeros(n)
        Fp, Mp, r = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        F_drive, M_drive, qacc_err = np.zeros((n, 3)), np.zeros((n, 3)), 0.0
        fs, ts = m.sensor("pack_force"), m.sensor("pack_torque")
        fa, ta = int(fs.adr[0]), int(ts.adr[0])
        bt, bp = m.body("trunk").id, m.body("pack").id
        mt = float(m.body_mass[bt])
        It = np.diag(m.body_inertia[bt])
        g = np.array(m.opt.gravity)
        td = self.trunk_dof
        for j in range(n):
            i = j * self.n_sub
            self._set_state(i, rec[j, 0], rec[j, 1])
            mujoco.mj_forward(m, d)
            udd[j] = d.qacc[self.pack_dof]
            qa = self.qacc_ref[2 * i]
            qacc_err = max(qacc_err, float(np.max(np.abs(d.qacc[td:td + 6] - qa))))
            Fp[j] = d.sensordata[fa:fa + 3]
            Mp[j] = d.sensordata[ta:ta + 3]
            Rt = d.xmat[bt].reshape(3, 3)
            r[j] = Rt.T @ (d.xipos[bp] - d.xipos[bt])
            # Pack on trunk from the drive: trunk Newton-Euler minus the drive wrench (free joint: world force
            # at the body origin = trunk CoM, torque in trunk axes).
            w = d.qvel[td + 3:td + 6]
            F_drive[j] = Rt.T @ (mt * (qa[:3] - g) - d.qfrc_applied[td:td + 3])
            M_drive[j] = It @ qa[3:] + np.cross(w, It @ w) - d.qfrc_applied[td + 3:td + 6]
        u, ud = rec[:, 0].copy(), rec[:, 1].copy()
        Fpack = -Fp
        Mpack = np.cross(r, -Fp) - Mp
        info = {"engine": self.name, "dt_s": self.h_s, "native_drive": self.lib is not None,
                "trunk_qacc_error": qacc_err, "Fpack_drive_N": F_drive, "Mpack_drive_Nm": M_drive,
                "r_pack_m": r}
        return dict(time_s=self.trunk.time_s.copy(), u_m=u, u_dot_mps=ud, u_ddot_mps2=udd, Fp_N=Fp, Mp_Nm=Mp,
                    Fpack_N=Fpack, Mpack_Nm=Mpack, Fp_y_elastic_N=-s.elastic_N(u), Fp_y_damping_N=-s.damping_N(ud),
                    Fp_y_inertial_N=-s.inertial_N(udd), info=info)

    def _check_warnings(self) -> None:
        for i, w in enumerate(self.data.warning):
            if w.number > 0:
                name = mujoco.mjtWarning(i).name
                raise PackmjError(f"mujoco engine: MuJoCo warning {name} ({w.number} times) during the simulation")
