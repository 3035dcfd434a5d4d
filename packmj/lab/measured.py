"""The measured pack: its pose from pack markers (rigid fit), its slide u along the back, and eq. (11).

Pack pose: least-squares rigid fit (Kabsch, scipy ``Rotation.align_vectors``) of the pack markers' local
coordinates (``[pack.markers]``: pack frame, relative to the pack CoM) onto their filtered positions, frame by
frame. The pack CoM is where the fit puts the local origin.

Slide: r = R_tᵀ (p_pack - p_trunk) (pack CoM relative to the trunk CoM, trunk axes); u = r_y - d_y. u_dot,
u_ddot are derivatives of the C2 spline through u.

Eq. (11), in pack axes (the measured pack frame, R_p):
    F_pm = m R_pᵀ (a_pm - g),    M_pm = J α_pm + ω_pm × (J ω_pm)
with a_pm the pack CoM acceleration (world), ω, α the pack's angular velocity and acceleration in pack axes,
from the C2 splines of the fitted pose. These are the force and moment of the bearer on the pack, the same
quantities as the simulate output's ``Fp_*``, ``Mp_*``. The reaction on the trunk, trunk axes, about the
trunk CoM, as eq. (10): F_pack = -R_tᵀ R_p F_pm, M_pack = r × F_pack - R_tᵀ R_p M_pm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from packmj.errors import PackmjError
from packmj.lab.kinematics import body_motion
from packmj.model.pack import G_MPS2, Pack
from packmj.model.response import PackChannels, channel_columns
from packmj.model.trunk import TrunkMotion

#: Per-frame RMS residual of the rigid fit above which the pack markers do not move as one rigid body, m.
FIT_RMS_LIMIT_M = 0.01


def fit_rigid(local_m: np.ndarray, world_m: np.ndarray, *, where: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rigid pose of a marker cluster, frame by frame (Kabsch: the SVD of each frame's
    cross-covariance, all frames at once; the rotation scipy's Rotation.align_vectors gives, tested).

    local_m (K,3) body-frame coordinates; world_m (N,K,3) measured positions (NaN = missing; each frame needs
    >= 3 present). Returns R_body_to_world (N,3,3), origin_m (N,3) (where the body origin is), rms_m (N,)
    (RMS distance between fitted and measured markers).
    """
    ok_all = np.isfinite(world_m).all(axis=2)
    few = ok_all.sum(axis=1) < 3
    if few.any():
        i = int(np.argmax(few))
        raise PackmjError(f"{where}: frame {i}: only {int(ok_all[i].sum())} pack markers present; the rigid fit "
                          "needs 3")
    # Kabsch for every frame at once (the markers present weighted 1, the others 0): centroids, the
    # cross-covariance H = sum (b - cb)(a - ca)^T, its SVD, the proper rotation closest to it
    w = ok_all.astype(float)
    cnt = w.sum(axis=1)[:, None]
    a = np.where(ok_all[..., None], world_m, 0.0)
    ca = a.sum(axis=1) / cnt
    cb = w @ local_m / cnt
    da = np.where(ok_all[..., None], a - ca[:, None, :], 0.0)
    db = np.where(ok_all[..., None], local_m[None] - cb[:, None, :], 0.0)
    U, S, Vt = np.linalg.svd(np.einsum("nki,nkj->nij", db, da))
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", Vt, U)))
    R = np.einsum("nji,nj,nkj->nik", Vt, np.stack([np.ones_like(d), np.ones_like(d), d], axis=1), U)
    # a rigid pose needs the markers spread in a plane: the second singular value of each frame's centred markers
    spread = np.linalg.svd(da, compute_uv=False)[:, 1]
    min_spread = 1e-3 * np.linalg.svd(local_m - local_m.mean(axis=0), compute_uv=False)[1]
    bad = (spread < min_spread) | (S[:, 1] <= 1e-12 * np.maximum(S[:, 0], 1e-300))
    if bad.any():
        raise PackmjError(f"{where}: frame {int(np.argmax(bad))}: the pack markers present are (nearly) coincident "
                          "or collinear; the pack's pose cannot be fitted: check the pack marker data")
    origin = ca - np.einsum("nij,nj->ni", R, cb)
    fitted = origin[:, None, :] + np.einsum("nij,kj->nki", R, local_m)
    rms = np.sqrt(np.sum(np.where(ok_all, np.sum((world_m - fitted) ** 2, axis=2), 0.0), axis=1) / cnt[:, 0])
    return R, origin, rms


@dataclass(frozen=True)
class MeasuredPack(PackChannels):
    """Pack motion and eqs. (11)/(10) from markers: the PackChannels (names as the simulate output) and

    r_m (N,3) pack CoM rel. trunk CoM, trunk axes; tilt_rad (N,) angle between the pack and trunk frames;
    fit_rms_m (N,).
    """

    r_m: np.ndarray
    tilt_rad: np.ndarray
    fit_rms_m: np.ndarray
    roll_rad: np.ndarray     # rotation of the pack relative to the trunk about x_t (the pack_roll angle)
    pack_motion: TrunkMotion = field(repr=False, compare=False)

    def columns(self) -> dict[str, np.ndarray]:
        """Channels by simulate-output column name (no suspension split: that is model-only)."""
        return channel_columns(self)


def measure_pack(pack: Pack, trunk: TrunkMotion, marker_world_m: np.ndarray, labels: tuple[str, ...], *,
                 where: str = "") -> MeasuredPack:
    """Measured pack channels from filtered pack marker positions marker_world_m (N,K,3), paper frame.

    labels: the K marker labels, each in ``pack.markers_m``. trunk: the measured trunk motion on the same
    sample times. A pack with ``mass_error`` is measured with its real mass (Pack.resolved).
    """
    pack = pack.resolved()
    local = dict(pack.markers_m)
    try:
        local_m = np.array([local[k] for k in labels], dtype=float)
    except KeyError as e:
        raise PackmjError(f"{where}: marker {e.args[0]!r} is not in the pack file's [pack.markers]") from None
    R_p, p_p, rms = fit_rigid(local_m, marker_world_m, where=where)
    bad = rms > FIT_RMS_LIMIT_M
    if bad.any():
        i = int(np.argmax(rms))
        raise PackmjError(f"{where}: the pack markers do not move rigidly: fit residual {rms[i] * 1e3:.1f} mm RMS at "
                          f"sample {i} (limit {FIT_RMS_LIMIT_M * 1e3:.0f} mm); check [pack.markers] coordinates and labels")
    t = trunk.samples
    if len(t.t_s) != len(p_p):
        raise PackmjError(f"{where}: {len(p_p)} pack samples but {len(t.t_s)} trunk samples")
    pm = body_motion(trunk.time_s, p_p, R_p, source=f"{where} pack")
    ps = pm.samples
    m, J = pack.mass_kg, pack.J_kgm2
    g = np.array([0.0, -G_MPS2, 0.0])
    Fp = m * np.einsum("nji,nj->ni", ps.R_trunk_to_world, ps.acc_mps2 - g)
    w, al = ps.omega_radps, ps.alpha_radps2
    Mp = al @ J.T + np.cross(w, w @ J.T)
    Rt = t.R_trunk_to_world
    r = np.einsum("nji,nj->ni", Rt, ps.pos_m - t.pos_m)
    R_pt = np.einsum("nji,njk->nik", Rt, ps.R_trunk_to_world)  # pack axes -> trunk axes
    Fpack = -np.einsum("nij,nj->ni", R_pt, Fp)
    Mpack = np.cross(r, Fpack) - np.einsum("nij,nj->ni", R_pt, Mp)
    tilt = Rotation.from_matrix(R_pt).magnitude()
    roll = np.arctan2(R_pt[:, 2, 1], R_pt[:, 1, 1])
    u = r[:, 1] - pack.d_m[1]
    sp = CubicSpline(trunk.time_s - trunk.t0_s, u)
    tau = trunk.time_s - trunk.t0_s
    return MeasuredPack(time_s=trunk.time_s, u_m=u, u_dot_mps=sp(tau, 1), u_ddot_mps2=sp(tau, 2), Fp_N=Fp,
                        Mp_Nm=Mp, Fpack_N=Fpack, Mpack_Nm=Mpack, r_m=r, tilt_rad=tilt, fit_rms_m=rms, roll_rad=roll, pack_motion=pm)


def measure_trial_pack(trial, pack: Pack, *, needed_by: str) -> MeasuredPack:
    """The measured pack (eq. 11) of a loaded trial (packmj.lab.trial.Trial); a trial without pack markers is a
    PackmjError saying that ``needed_by`` (e.g. "discovery") needs them."""
    if not trial.has_pack_markers:
        raise PackmjError(f"{trial.path}: no pack markers: {needed_by} needs measured pack motion (markers on the "
                          "pack, listed in the pack file's [pack.markers]); this trial can only be simulated")
    return measure_pack(pack, trial.measuring_trunk or trial.trunk, trial.pack_markers_m(), trial.pack_labels,
                        where=str(trial.path))
