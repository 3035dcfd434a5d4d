"""A walking trunk-motion generator with literature-based defaults (used by ``packmj demo`` and the tests).

The trunk CoM and orientation are sums of stride harmonics, phased so that t = 0 is left heel strike:

- vertical CoM: peak-to-peak ``vertical_excursion_m`` at 2x stride frequency, lowest in double support
  (~5 % and ~55 % of the cycle), highest in mid-stance. 4.8 +- 0.9 cm at 1.6 m/s (Orendurff et al. 2004).
- forward speed: mean ``speed_mps`` with a +-``speed_fluctuation_mps`` swing at 2x, fastest in double support
  (kinetic/potential energy exchange of the inverted pendulum, Cavagna et al. 1977).
- mediolateral CoM: peak-to-peak ``lateral_excursion_m`` at 1x, over the stance limb (left = -z at ~30 %).
  About 3-4 cm at 1.6 m/s (Orendurff et al. 2004).
- trunk angles: axial rotation (about y) +-``axial_rotation_deg`` at 1x, lateral lean (about x) towards the
  stance limb +-``lateral_lean_deg`` at 1x, sagittal tilt (about z) +-``sagittal_tilt_deg`` at 2x about a
  mean forward lean ``forward_lean_deg``. Ranges in walking: axial 3-6 deg, lateral 1-3 deg, sagittal 1-2 deg;
  a backpack adds forward lean (a few degrees at 11.5 kg, more with heavier loads).
- step frequency: 2.0 Hz at 1.6 m/s (1.9 Hz at 1.33 m/s, 2.2-2.3 Hz at 1.9 m/s).

Orientation: R = Ry(axial) Rz(-(lean + tilt)) Rx(lateral), intrinsic, trunk -> world; a positive forward
lean tips y_t towards +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from packmj.model.trunk import TrunkMotion


@dataclass(frozen=True)
class WalkingGait:
    """Parameters of the generated gait; defaults are literature values for normal walking at 1.6 m/s."""

    speed_mps: float = 1.6
    step_frequency_hz: float = 2.0
    vertical_excursion_m: float = 0.048
    speed_fluctuation_mps: float = 0.06
    lateral_excursion_m: float = 0.035
    axial_rotation_deg: float = 4.0
    lateral_lean_deg: float = 2.0
    sagittal_tilt_deg: float = 1.5
    forward_lean_deg: float = 5.0
    com_height_m: float = 1.25

    @property
    def stride_period_s(self) -> float:
        return 2.0 / self.step_frequency_hz


def walking_trunk_motion(
    gait: WalkingGait = WalkingGait(), *, n_cycles: int = 1, sample_rate_hz: float = 100.0, periodic: bool = False
) -> TrunkMotion:
    """Trunk motion of ``n_cycles`` strides sampled at ``sample_rate_hz``, last sample = first + n periods.

    With ``periodic=True`` (and n_cycles = 1) the result is one exact cycle for steady-state analysis.

    Parameters
    ----------
    gait : WalkingGait, optional
        The gait's parameters (default ``WalkingGait()``: normal walking at 1.6 m/s, 2.0 Hz step frequency,
        a 1 s stride).
    n_cycles : int, optional
        Strides generated (default 1); t = 0 is a left heel strike.
    sample_rate_hz : float, optional
        Sample rate, Hz (default 100). The samples span exactly ``n_cycles`` strides in
        n = round(n_cycles x stride period x sample_rate_hz) intervals, so the rate is that nearest a whole n.
    periodic : bool, optional
        Build periodic splines (``TrunkMotion(periodic=True)``; default False).

    Returns
    -------
    TrunkMotion
        n + 1 samples from t = 0 s to n_cycles stride periods: trunk CoM (N, 3) in the paper frame, m (mean
        height ``com_height_m``, progressing along +x), orientation quaternions (N, 4); ``source`` is
        "walking generator".

    Raises
    ------
    PackmjError
        Fewer than 4 samples (n < 3: e.g. n_cycles = 0 or sample_rate_hz = 0).
    ValueError
        From numpy.linspace when a negative n_cycles or sample_rate_hz makes n < -1 (inputs are not checked).
    """
    T = gait.stride_period_s
    n = int(round(n_cycles * T * sample_rate_hz))
    t = np.linspace(0.0, n_cycles * T, n + 1)
    w = 2 * np.pi / T
    ph = t / T  # stride phase, cycles
    # vertical: minimum at 5 % (and 55 %) of the stride
    y = gait.com_height_m - 0.5 * gait.vertical_excursion_m * np.cos(2 * w * (t - 0.05 * T))
    # forward: speed peaks at double support (in phase with the height minimum)
    x = gait.speed_mps * t + gait.speed_fluctuation_mps / (2 * w) * np.sin(2 * w * (t - 0.05 * T))
    # lateral: over the left (-z) stance limb at ~30 %, right at ~80 %
    z = -0.5 * gait.lateral_excursion_m * np.cos(w * (t - 0.30 * T))
    deg = np.pi / 180
    axial = gait.axial_rotation_deg * deg * np.cos(2 * np.pi * ph)
    lateral = -gait.lateral_lean_deg * deg * np.cos(w * (t - 0.30 * T))  # lean towards the stance side
    sagittal = gait.forward_lean_deg * deg + gait.sagittal_tilt_deg * deg * np.cos(2 * w * (t - 0.10 * T))
    rot = Rotation.from_euler("YZX", np.column_stack([axial, -sagittal, lateral]))
    q = rot.as_quat(scalar_first=True)
    q *= np.sign(q[:, :1])  # w > 0 for these small rotations: sign-continuous
    return TrunkMotion(t, np.column_stack([x, y, z]), q, periodic=periodic, source="walking generator")
