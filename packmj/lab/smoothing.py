"""How much to smooth a trial's markers before they are differentiated: Winter's residual analysis, per trial.

The pack's simulated forces come from the trunk's acceleration and angular acceleration, that is from second
derivatives of markers; marker noise is amplified by (2 pi f)^2 at frequency f, so a fixed cut-off cannot suit
every lab, rate and marker set (in the virtual lab at 0.5 mm noise and 100 Hz the paper's 15 Hz left the
simulated F_px and F_pz cycle curves 12-14 % of their range from the truth). ``[processing] cutoff_hz = "auto"``
and ``orientation_cutoff_hz = "auto"`` (the defaults) choose the two cut-offs of the zero-lag Butterworth
low-pass (packmj.lab.kinematics.lowpass) from the trial itself:

**Residual analysis** (Winter, Biomechanics and Motor Control of Human Movement, 4th ed., 2009, sec. 3.4.4.3).
For cut-offs fc on a grid, the RMS residual R(fc) between a raw signal and its low-passed version is computed.
Above the signal's band R falls only by the noise the filter lets through, a straight line in fc; that line
extrapolated to fc = 0 estimates the noise's RMS (for white noise of SD sigma it gives sigma within ~10 %).
The cut-off is where R(fc) comes down to that level: below it, the filter removes signal as well as noise.

- Positions: every coordinate (paper frame) of every trunk landmark, raw. Per paper axis the median over the
  landmarks (they share the thorax's motion), and the trial's position cut-off is the highest of the three axes
  (the least smoothing any axis needs: no axis loses signal). The noise estimate is the median over coordinates.
- Orientation: the rotation vectors of the raw landmarks' thorax frame relative to its mean orientation, three
  components; the highest of their cut-offs. Used as today's second low-pass of the orientation only where it is
  below the position cut-off.
- Bounds: the grid runs from ``MIN_CUTOFF_HZ`` to ``GRID_TOP`` of the highest cut-off the filter allows at the
  trial's rate; a cut-off that would be below ``MIN_CUTOFF_HZ`` (a very noisy trial) is raised to it, with a
  warning. The analysis uses at most ``MAX_ANALYSIS_S`` of the trial (its middle), so that it costs a bounded
  time on long trials.

Pack markers get the trial's position cut-off too, so that a filter difference between the simulated (trunk) and
the measured (pack) side can never look like a missing effect. A number in the marker map keeps that number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from packmj.errors import PackmjError
from packmj.lab.kinematics import highest_cutoff_hz, lowpass
from packmj.lab.markermap import AUTO

#: Lowest cut-off the analysis chooses, Hz: walking's stride harmonics reach ~5 Hz at least (step frequency ~2 Hz).
MIN_CUTOFF_HZ = 2.0
#: The grid's spacing, Hz (the crossing is interpolated between grid points).
GRID_STEP_HZ = 0.5
#: The grid's top, as a fraction of the highest cut-off the filter allows at the trial's rate.
GRID_TOP = 0.8
#: The upper part of the grid, as a fraction of its top, through which the noise line is fitted.
NOISE_TAIL = 0.5
#: Longest stretch of a trial the analysis looks at, s (the middle of longer trials).
MAX_ANALYSIS_S = 60.0


@dataclass(frozen=True)
class ResidualAnalysis:
    """Winter's residual analysis of signals (N, C): the grid, the residual RMS per grid point and signal, and
    per signal the noise line (intercept = noise RMS, slope) and the cut-off where the residual meets the noise."""

    grid_hz: np.ndarray
    residual_rms: np.ndarray  # (G, C)
    noise_rms: np.ndarray     # (C,)
    slope: np.ndarray         # (C,) per Hz
    cutoff_hz: np.ndarray     # (C,)


def residual_analysis(x: np.ndarray, rate_hz: float, *, where: str = "") -> ResidualAnalysis:
    """Winter's residual analysis of each column of x (N, C) sampled at rate_hz (module docstring).

    Parameters
    ----------
    x : ndarray, shape (N, C)
        Raw signals, time first, finite.
    rate_hz : float
        Sample rate.
    where : str, optional
        Named in errors (the trial).

    Returns
    -------
    ResidualAnalysis
        The residual curves, noise lines and cut-offs; a signal whose residual never meets its noise line (no
        noise: a noise-free or already smoothed signal) has the grid's top as its cut-off.
    """
    x = np.asarray(x, dtype=float)
    n_max = int(MAX_ANALYSIS_S * rate_hz)
    if len(x) > n_max:
        a = (len(x) - n_max) // 2
        x = x[a:a + n_max]
    top = GRID_TOP * highest_cutoff_hz(rate_hz)
    if top <= MIN_CUTOFF_HZ + 4 * GRID_STEP_HZ:
        raise PackmjError(f"{where}: {rate_hz:g} Hz is too slow a sample rate for the residual analysis of the "
                          f"smoothing; set [processing] cutoff_hz to a number")
    grid = np.arange(MIN_CUTOFF_HZ, top + 1e-9, GRID_STEP_HZ)
    res = np.array([np.sqrt(np.mean((x - lowpass(x, rate_hz, f, where=where)) ** 2, axis=0)) for f in grid])
    tail = grid >= NOISE_TAIL * grid[-1]
    slope, noise = np.polynomial.polynomial.polyfit(grid[tail], res[tail], 1)[::-1]
    cut = np.array([_crossing(grid, res[:, c], noise[c]) for c in range(res.shape[1])])
    return ResidualAnalysis(grid_hz=grid, residual_rms=res, noise_rms=np.maximum(noise, 0.0), slope=slope,
                            cutoff_hz=cut)


def _crossing(grid: np.ndarray, r: np.ndarray, level: float) -> float:
    """The first cut-off at which r comes down to level (linear between grid points); the grid's top if never,
    its bottom if already there."""
    below = np.flatnonzero(r <= level)
    if not below.size:
        return float(grid[-1])
    i = int(below[0])
    if i == 0:
        return float(grid[0])
    f0, f1, r0, r1 = grid[i - 1], grid[i], r[i - 1], r[i]
    return float(f0 + (f1 - f0) * (r0 - level) / (r0 - r1))


@dataclass(frozen=True)
class Smoothing:
    """The low-pass a trial's markers got: the position and orientation cut-offs, how each was chosen, the
    estimated marker noise and, when chosen from the data, the residual analyses behind them."""

    position_cutoff_hz: float
    orientation_cutoff_hz: float
    position_how: str
    orientation_how: str
    noise_m: float | None = None       # marker noise, RMS per coordinate (residual analysis)
    noise_rad: float | None = None     # thorax orientation noise, RMS per rotation-vector component
    analyses: dict = field(default_factory=dict)  # "position" / "orientation": (ResidualAnalysis, axis labels)

    @property
    def orientation_filtered(self) -> bool:
        """Whether the orientation gets its second low-pass (only below the position cut-off)."""
        return 0 < self.orientation_cutoff_hz < self.position_cutoff_hz

    @property
    def rule(self) -> tuple:
        """The (position, orientation) cut-offs as the marker map gave them: AUTO, or the number used."""
        return (AUTO if self.position_how.startswith(AUTO) else self.position_cutoff_hz,
                AUTO if self.orientation_how.startswith(AUTO) else self.orientation_cutoff_hz)

    @property
    def pack_frame_filtered(self) -> bool:
        """Whether the measured pack is expressed in the trunk frame with the orientation's second low-pass.

        Chosen from the data (``auto``), it is not: the pack markers get the markers' low-pass only, and a trunk
        frame smoothed more than they are shows as a false slide (virtual lab, model = truth, 0.5 mm: the cycle
        mean of the measured u 0.30 mm RMS from the truth in the 3.1 Hz frame, a significant gap; 0.11 mm in the
        4.8 Hz one). A number keeps what packmj did before (the frame with the second low-pass: at 15 / 8 Hz
        its noise is the larger error)."""
        return self.orientation_filtered and self.rule[1] != AUTO

    def text(self) -> str:
        """One line: the cut-offs, how they were chosen, the noise found."""
        orient = (f"{self.orientation_cutoff_hz:.2f} Hz" if self.orientation_filtered else "no second low-pass")
        line = (f"low-pass: markers {self.position_cutoff_hz:.2f} Hz ({self.position_how.split(':')[0]}), "
                f"orientation {orient} ({self.orientation_how.split(':')[0]})")
        if self.noise_m is not None:
            line += f"; marker noise {self.noise_m * 1e3:.2f} mm RMS"
        if self.noise_rad is not None:
            line += f", orientation noise {self.noise_rad * 1e3:.2f} mrad"
        return line

    def to_json(self) -> dict:
        """The smoothing as summary.json gives it (docs/formats.md#smoothing)."""
        out = {"position_cutoff_hz": self.position_cutoff_hz, "position_how": self.position_how,
               "orientation_cutoff_hz": self.orientation_cutoff_hz if self.orientation_filtered else None,
               "orientation_how": self.orientation_how, "marker_noise_m": self.noise_m,
               "orientation_noise_rad": self.noise_rad, "residual_analysis": {}}
        for name, (ra, axes) in self.analyses.items():
            out["residual_analysis"][name] = {
                "grid_hz": ra.grid_hz, "axes": list(axes), "residual_rms": ra.residual_rms.T,
                "noise_rms": ra.noise_rms, "noise_slope_per_hz": ra.slope, "cutoff_hz": ra.cutoff_hz}
        return out


def _per_axis(ra: ResidualAnalysis, n_axes: int) -> ResidualAnalysis:
    """Columns (landmark-major, axis-minor) reduced to one per axis: the median over landmarks."""
    def med(a):
        return np.median(a.reshape(*a.shape[:-1], -1, n_axes), axis=-2)
    return ResidualAnalysis(grid_hz=ra.grid_hz, residual_rms=med(ra.residual_rms), noise_rms=med(ra.noise_rms),
                            slope=med(ra.slope), cutoff_hz=med(ra.cutoff_hz))


def choose_smoothing(landmarks_m: dict, thorax_R: np.ndarray | None, rate_hz: float, cutoff_hz, orientation_cutoff_hz,
                     *, where: str, warnings: list) -> Smoothing:
    """The trial's smoothing: each cut-off as the marker map gives it, or ``"auto"`` from the residual analysis of
    the raw trunk landmarks (module docstring).

    Parameters
    ----------
    landmarks_m : dict of str to ndarray
        Raw trunk landmark tracks (N, 3), paper frame, m.
    thorax_R : ndarray, shape (N, 3, 3), or None
        The thorax frame of the raw landmarks (needed for an automatic orientation cut-off).
    rate_hz : float
        Sample rate.
    cutoff_hz, orientation_cutoff_hz : float or "auto"
        The marker map's ``[processing]`` values.
    where : str
        The trial, for messages.
    warnings : list of str
        Appended to when a chosen cut-off had to be raised to ``MIN_CUTOFF_HZ``.

    Returns
    -------
    Smoothing
    """
    analyses, noise_rad = {}, None
    # the marker noise always (the uncertainty bands need it), the cut-offs where "auto"
    ra = residual_analysis(np.concatenate(list(landmarks_m.values()), axis=1), rate_hz, where=where)
    noise_m = float(np.median(ra.noise_rms))
    analyses["position"] = (_per_axis(ra, 3), ("x", "y", "z"))
    if cutoff_hz == AUTO:
        cutoff_hz = _chosen(analyses["position"][0], "position", where, warnings)
        position_how = "auto: residual analysis (Winter), the highest of the paper axes' cut-offs"
    else:
        position_how = "marker map / --cutoff"
    if orientation_cutoff_hz == AUTO:
        ref = Rotation.from_matrix(thorax_R).mean()
        rv = (ref.inv() * Rotation.from_matrix(thorax_R)).as_rotvec()
        ra_r = residual_analysis(rv, rate_hz, where=where)
        noise_rad = float(np.median(ra_r.noise_rms))
        analyses["orientation"] = (ra_r, ("rx", "ry", "rz"))
        orientation_cutoff_hz = _chosen(ra_r, "orientation", where, warnings)
        orientation_how = "auto: residual analysis (Winter) of the thorax rotation vector"
    else:
        orientation_how = "marker map"
    return Smoothing(position_cutoff_hz=float(cutoff_hz), orientation_cutoff_hz=float(orientation_cutoff_hz),
                     position_how=position_how, orientation_how=orientation_how, noise_m=noise_m,
                     noise_rad=noise_rad, analyses=analyses)


def _chosen(ra: ResidualAnalysis, what: str, where: str, warnings: list) -> float:
    fc = float(np.max(ra.cutoff_hz))
    if fc <= MIN_CUTOFF_HZ:
        warnings.append(f"{where}: the residual analysis of the {what} asks for a cut-off at or below "
                        f"{MIN_CUTOFF_HZ:g} Hz (very noisy markers); {MIN_CUTOFF_HZ:g} Hz used: set [processing] "
                        "cutoff_hz if that removes walking")
    return max(fc, MIN_CUTOFF_HZ)
