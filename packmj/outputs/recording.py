"""rerun recording of a replay (``packmj replay ... --rrd FILE.rrd``, ``packmj view``). The only module that
imports rerun.

What is recorded, per trial, under ``/<trial>`` (the trial's file name, made path-safe):

- ``<trial>/world``: the paper frame (x forward, y up, z right; right-handed, Y up).
  - ``world/trunk``: the trunk pose (translation = trunk CoM, rotation trunk -> world) on the ``time`` timeline;
    ``world/trunk/box``: the MJCF ``trunk_box`` geom; ``world/trunk/slide``: the slide axis (y_t through d).
  - ``world/trunk/pack``: the simulated pack pose in trunk axes (d + u y_t, with the effects' lateral slide and
    roll); ``pack/box``: the MJCF ``pack_box``; ``pack/force``: F_p, the bearer's force on the pack at its CoM
    (pack axes), FORCE_SCALE_M_PER_N.
  - ``world/trunk/reaction``: F_pack, the pack's force on the trunk (trunk axes), drawn at the back (the trunk
    box's posterior face, level with the pack CoM); its moment about the trunk CoM is the ``Mpack`` series.
  - ``world/measured_pack`` (trials with pack markers): the pack pose fitted to the markers, its box and the
    measured F_p (eq. 11).
  - ``world/markers/trunk/measured`` and ``/model`` (the landmarks' mean positions in the trunk frame carried by
    the trunk pose: the rigid-thorax model), ``world/markers/pack/measured`` and ``/model`` (the pack file's
    marker coordinates carried by the simulated pack pose). Measured markers are the filtered ones the analysis used.
- ``<trial>/series/<channel>/sim`` and ``/meas``: every compared channel (``u_m``, ``Fp_*_N``, ``Mpack_*_Nm``, ...)
  per sample, on ``time`` (seconds on the trial's own clock, as timeseries.csv's time_s).
- ``cycles/<channel>/sim`` (and ``meas``): every gait cycle of every trial time-normalised, one series per cycle
  (named ``<trial> c<k>``), on the ``gait_pct`` timeline (0..100); ``cycles/<channel>/sim_ensemble`` (and
  ``meas_ensemble``): the mean, mean + SD and mean - SD over them, as cycles.csv.

The blueprint: a tab per trial (3D views of the lab and of the trunk frame, where the slide shows, beside the time
series of u, F_p and M_pack), and a ``gait cycle`` tab of the cycle curves of those channels (every channel is in
the recording), which show when the time panel's timeline is ``gait_pct``.

Quaternions: packmj and MuJoCo store (w, x, y, z), rerun (x, y, z, w); ``quat_xyzw`` is the one conversion.
"""

from __future__ import annotations

import os
import re
import shlex
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from packmj.engines.mujoco import visual_boxes
from packmj.errors import PackmjError
from packmj.files import distinct_names, write_all_atomic
from packmj.model.frames import pack_com_in_trunk
from packmj.model.response import CHANNELS
from packmj.workflows.replay import N_POINTS

#: Force arrows: metres of arrow per newton (100 N -> 0.1 m).
FORCE_SCALE_M_PER_N = 1e-3
RED, BLUE, GREY = (214, 39, 40), (31, 119, 180), (120, 120, 120)
#: Series shown in a trial tab, one plot each (channel names as the simulate output).
PLOTS = (("u_m",), ("Fp_x_N", "Fp_y_N", "Fp_z_N"), ("Mpack_x_Nm", "Mpack_y_Nm", "Mpack_z_Nm"))


def quat_xyzw(quat_wxyz) -> np.ndarray:
    """(..., 4) scalar-first (packmj, MuJoCo) -> scalar-last (rerun, scipy). The one place the order changes."""
    q = np.asarray(quat_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_wxyz_of_matrix(R) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) scalar-first unit quaternions."""

    R = np.asarray(R, dtype=float)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(R.shape[:-2] + (4,))


def entity_name(name: str) -> str:
    """A trial name as one entity-path part: letters, digits, '_' and '-' kept, anything else '_'."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", name) or "trial"


def _trial_keys(res) -> list[str]:
    """One distinct entity name per trial: the file stem, made path-safe, with _2, _3, ... where it is taken."""

    return distinct_names([entity_name(Path(r.trial.name).stem) for r in res.trials])


def _blueprint(rrb, keys: list[str], channels: list[str]):
    tabs = []
    for k in keys:
        plots = [rrb.TimeSeriesView(origin=f"/{k}/series", name=", ".join(p),
                                    contents=[f"/{k}/series/{ch}/**" for ch in p]) for p in PLOTS]
        views = rrb.Vertical(rrb.Spatial3DView(origin=f"/{k}/world", name=f"{k}: lab"),
                             rrb.Spatial3DView(origin=f"/{k}/world/trunk", name=f"{k}: trunk frame (the slide)"))
        tabs.append(rrb.Horizontal(views, rrb.Vertical(*plots), column_shares=[3, 2], name=k))
    if channels:
        shown = [ch for p in PLOTS for ch in p if ch in channels]
        tabs.append(rrb.Grid(*[rrb.TimeSeriesView(origin=f"/cycles/{ch}", name=f"{ch} over the gait cycle (%): "
                                                  "simulated red, measured blue; thin: cycles, thick: mean ± SD",
                                                  plot_legend=rrb.PlotLegend(visible=False))
                               for ch in shown], name="gait cycle (timeline gait_pct)"))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="time"), collapse_panels=False)


def _log_trial(rec, rr, key: str, r, pack, boxes: dict) -> None:

    t = r.trial.time_s
    n = len(t)
    time = [rr.TimeColumn("time", duration=t)]
    ks = r.trial.trunk.samples
    w = f"/{key}/world"
    rec.log(w, rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    rec.send_columns(f"{w}/trunk", indexes=time,
                     columns=rr.Transform3D.columns(translation=ks.pos_m, quaternion=quat_xyzw(ks.quat_wxyz)))
    tb, pb = boxes["trunk_box"], boxes["pack_box"]
    for path, b, color in ((f"{w}/trunk/box", tb, None), (f"{w}/trunk/pack/box", pb, RED)):
        rgba = np.round(np.array(b.rgba) * 255).astype(int)
        rec.log(path, rr.Boxes3D(centers=[b.pos_m], half_sizes=[b.half_size_m], quaternions=[quat_xyzw(b.quat_wxyz)],
                                 colors=[rgba if color is None else (*color, 150)], fill_mode=rr.components.FillMode.TransparentFillMajorWireframe),
                static=True)
    d = np.array(pack.d_m)
    rec.log(f"{w}/trunk/slide", rr.LineStrips3D([[d - [0, tb.half_size_m[1], 0], d + [0, tb.half_size_m[1], 0]]],
                                                colors=[GREY], radii=0.002), static=True)
    sim = r.sim
    rp, R_pt = pack_com_in_trunk(pack, sim)
    rec.send_columns(f"{w}/trunk/pack", indexes=time,
                     columns=rr.Transform3D.columns(translation=rp, quaternion=quat_xyzw(quat_wxyz_of_matrix(R_pt))))
    zeros = np.zeros((n, 3))
    rec.log(f"{w}/trunk/pack/force", rr.Arrows3D.from_fields(colors=[RED], radii=0.004), static=True)
    rec.send_columns(f"{w}/trunk/pack/force", indexes=time,
                     columns=rr.Arrows3D.columns(origins=zeros, vectors=sim.Fp_N * FORCE_SCALE_M_PER_N))
    back = rp.copy()
    back[:, 0] = tb.pos_m[0] - tb.half_size_m[0]
    rec.log(f"{w}/trunk/reaction", rr.Arrows3D.from_fields(colors=[(255, 140, 0)], radii=0.004), static=True)
    rec.send_columns(f"{w}/trunk/reaction", indexes=time,
                     columns=rr.Arrows3D.columns(origins=back, vectors=sim.Fpack_N * FORCE_SCALE_M_PER_N))
    # markers: measured (filtered) and model
    labels = list(r.trial.resolved.trunk_labels)
    M = np.stack([r.trial.markers[k] for k in labels], axis=1)                     # (N, K, 3) world
    R = ks.R_trunk_to_world
    local = np.einsum("nji,nkj->nki", R, M - ks.pos_m[:, None, :]).mean(axis=0)   # (K, 3) trunk frame
    model = ks.pos_m[:, None, :] + np.einsum("nij,kj->nki", R, local)
    _points(rec, rr, f"{w}/markers/trunk/measured", time, M, labels, BLUE)
    _points(rec, rr, f"{w}/markers/trunk/model", time, model, labels, RED)
    if pack.markers_m:
        loc = pack.marker_local_m
        pm_trunk = rp[:, None, :] + np.einsum("nij,kj->nki", R_pt, loc)
        pm_world = ks.pos_m[:, None, :] + np.einsum("nij,nkj->nki", R, pm_trunk)
        _points(rec, rr, f"{w}/markers/pack/model", time, pm_world, list(pack.marker_labels), RED)
    if r.meas is not None:
        _points(rec, rr, f"{w}/markers/pack/measured", time, r.trial.pack_markers_m(), list(r.trial.pack_labels),
                BLUE)
        ms = r.meas.pack_motion.samples
        rec.send_columns(f"{w}/measured_pack", indexes=time,
                         columns=rr.Transform3D.columns(translation=ms.pos_m, quaternion=quat_xyzw(ms.quat_wxyz)))
        rec.log(f"{w}/measured_pack/box", rr.Boxes3D(centers=[pb.pos_m], half_sizes=[pb.half_size_m],
                                                     quaternions=[quat_xyzw(pb.quat_wxyz)], colors=[(*BLUE, 90)],
                                                     fill_mode=rr.components.FillMode.MajorWireframe), static=True)
        rec.log(f"{w}/measured_pack/force", rr.Arrows3D.from_fields(colors=[BLUE], radii=0.004), static=True)
        rec.send_columns(f"{w}/measured_pack/force", indexes=time,
                         columns=rr.Arrows3D.columns(origins=zeros, vectors=r.meas.Fp_N * FORCE_SCALE_M_PER_N))
    # time series

    cols = {"sim": sim.columns(), "meas": r.meas.columns() if r.meas is not None else None}
    for ch in CHANNELS:
        for kind, color in (("sim", RED), ("meas", BLUE)):
            if cols[kind] is None:
                continue
            e = f"/{key}/series/{ch}/{kind}"
            rec.log(e, rr.SeriesLines(colors=[color], names=[f"{ch} {'simulated' if kind == 'sim' else 'measured'}"]),
                    static=True)
            rec.send_columns(e, indexes=time, columns=rr.Scalars.columns(scalars=np.asarray(cols[kind][ch], float)))


def _points(rec, rr, path, time, X, labels, color) -> None:
    """(N, K, 3) positions as one Points3D per sample, each point with its label; unseen markers (NaN) are left
    out of their sample, their labels with them."""
    n, k, _ = X.shape
    ok = np.isfinite(X).all(axis=2)
    lab = np.broadcast_to(np.array(labels, dtype=object), (n, k))[ok]
    rec.log(path, rr.Points3D.from_fields(colors=[color], radii=0.008, show_labels=False), static=True)
    rec.send_columns(path, indexes=time,
                     columns=rr.Points3D.columns(positions=X[ok], labels=list(lab)).partition(ok.sum(axis=1).tolist()))


def _log_cycles(rec, rr, res, keys) -> list[str]:
    """Per channel and kind (sim, meas): one entity holding every cycle (one series per cycle, named
    <trial> c<k>) and one holding the ensemble (mean, mean + SD, mean - SD), on the gait_pct timeline."""

    pct = [rr.TimeColumn("gait_pct", sequence=np.arange(N_POINTS))]
    channels = [ch for ch in CHANNELS if ch in res.mean_sim]
    for ch in channels:
        for kind, color, curves, mean, sd in (("sim", RED, "curves_sim", res.mean_sim, res.sd_sim),
                                              ("meas", BLUE, "curves_meas", res.mean_meas, res.sd_meas)):
            if ch not in mean:
                continue
            ys, names = [], []
            for key, r in zip(keys, res.trials):
                for j, y in enumerate(getattr(r, curves).get(ch, [])):
                    ys.append(y)
                    names.append(f"{key} c{j:02d}")
            Y = np.array(ys).T                                                      # (101, K)
            e = f"/cycles/{ch}/{kind}"
            rec.log(e, rr.SeriesLines(colors=[(*color, 70)] * Y.shape[1], widths=[0.5] * Y.shape[1], names=names),
                    static=True)
            rec.send_columns(e, indexes=pct, columns=rr.Scalars.columns(scalars=Y))
            E = np.stack([mean[ch], mean[ch] + sd[ch], mean[ch] - sd[ch]], axis=1)  # (101, 3)
            if not np.all(np.isfinite(E)):  # one cycle: no SD
                E = E[:, :1]
            e = f"/cycles/{ch}/{kind}_ensemble"
            label = "simulated" if kind == "sim" else "measured"
            rec.log(e, rr.SeriesLines(colors=[color] * E.shape[1], widths=[2.5, 1.0, 1.0][:E.shape[1]],
                                      names=[f"{label} mean", f"{label} mean + SD", f"{label} mean - SD"][:E.shape[1]]),
                    static=True)
            rec.send_columns(e, indexes=pct, columns=rr.Scalars.columns(scalars=E))
    return channels


def write_recording(res, path) -> Path:
    """Write a ReplayResult as a rerun recording FILE.rrd (with its blueprint), atomically; returns the path."""

    writers, paths = recording_outputs(res, path)
    write_all_atomic(writers)
    return paths["recording"]


def recording_outputs(res, path) -> tuple[dict, dict]:
    """({path: writer(tmp)}, {"recording": path}) of write_recording, for an all-or-nothing write with others."""
    import rerun as rr
    import rerun.blueprint as rrb


    path = Path(path)
    if path.suffix.lower() != ".rrd":
        raise PackmjError(f"{path}: a rerun recording is written as FILE.rrd; expected an .rrd name")
    keys = _trial_keys(res)
    boxes = visual_boxes(res.pack)

    def write(tmp):
        strict = rr.strict_mode()
        rr.set_strict_mode(True)  # a malformed log call raises instead of being dropped with a warning
        try:
            _write(tmp)
        finally:
            rr.set_strict_mode(strict)

    def _write(tmp):
        rec = rr.RecordingStream("packmj", recording_id=None)
        rec.save(tmp)
        rec.send_recording_name(f"packmj replay: {', '.join(r.trial.name for r in res.trials)}")
        for key, r in zip(keys, res.trials):
            _log_trial(rec, rr, key, r, res.pack, boxes)
        channels = _log_cycles(rec, rr, res, keys) if res.n_cycles else []
        rec.send_blueprint(_blueprint(rrb, keys, channels))
        rec.flush()
        rec.disconnect()

    return {path: write}, {"recording": path}


def read_summary(path) -> dict[str, int]:
    """{entity path: rows on the ``time`` or ``gait_pct`` timeline (static rows not counted)} of FILE.rrd, read
    with rerun's own reader; a file that is not a rerun recording is a PackmjError."""
    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.is_file():
        raise PackmjError(f"{p}: no such recording file")

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # rerun warns (several lines) on a file without footer, then reads on
            chunks = RrdReader(p).stream().to_chunks()
    except Exception as e:  # rerun raises its own exception types for a foreign or truncated file
        raise PackmjError(f"{p}: not a rerun recording ({str(e).splitlines()[0] if str(e) else type(e).__name__})") \
            from None
    rows: dict[str, int] = {}
    for c in chunks:
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows


def display_available() -> bool:
    """A screen for the native viewer: always on macOS and Windows, DISPLAY or WAYLAND_DISPLAY on Linux."""

    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(path, *, web: bool = False, program: str | None = None) -> list[str]:
    """The command that opens FILE.rrd: ``program`` (split as a shell would) or rerun-sdk's own viewer
    (``python -m rerun_cli``); ``web``: rerun's web viewer served on localhost instead of a window."""

    cmd = shlex.split(program) if program else [sys.executable, "-m", "rerun_cli"]
    return cmd + (["--web-viewer", "--bind", "127.0.0.1"] if web else []) + [str(path)]
