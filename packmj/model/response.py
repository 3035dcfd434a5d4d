"""PackResponse: what an engine returns, and the simulate output table (column names are an interface)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from packmj.errors import PackmjError
from packmj.files import write_csv

#: The simulate output columns, in order (docs/formats.md#simulate-output). More may follow them.
OUTPUT_COLUMNS = (
    "time_s", "u_m", "u_dot_mps", "u_ddot_mps2",
    "Fp_x_N", "Fp_y_N", "Fp_z_N", "Mp_x_Nm", "Mp_y_Nm", "Mp_z_Nm",
    "Fpack_x_N", "Fpack_y_N", "Fpack_z_N", "Mpack_x_Nm", "Mpack_y_Nm", "Mpack_z_Nm",
)
#: Extra columns: the split of Fp_y_N into its suspension parts (they sum to Fp_y_N).
SPLIT_COLUMNS = ("Fp_y_elastic_N", "Fp_y_damping_N", "Fp_y_inertial_N")
#: Columns that follow for a pack with effects: the law effects' part of Fp_y_N (preload, friction; the
#: bilinear stiffness is in Fp_y_elastic_N), the tissue deflection w, the lateral slide z, the roll angle phi.
EFFECT_COLUMNS = ("Fp_y_effects_N", "w_tissue_m", "z_lateral_m", "phi_roll_rad")


@dataclass(frozen=True)
class PackChannels:
    """The channels a simulated and a measured pack share (the simulate output's). Every array is time-first:
    (N,) or (N, 3).

    u_m, u_dot_mps, u_ddot_mps2: slide of the pack CoM along +y_t relative to its unloaded position d.
    Fp_N, Mp_Nm: force and moment of the bearer on the pack, at the pack CoM, pack axes (eq. 9, 4b).
    Fpack_N, Mpack_Nm: force and moment of the pack on the trunk, about the trunk CoM, trunk axes (eq. 10).
    """

    time_s: np.ndarray
    u_m: np.ndarray
    u_dot_mps: np.ndarray
    u_ddot_mps2: np.ndarray
    Fp_N: np.ndarray
    Mp_Nm: np.ndarray
    Fpack_N: np.ndarray
    Mpack_Nm: np.ndarray


@dataclass(frozen=True)
class PackResponse(PackChannels):
    """Pack response to a prescribed trunk motion: the PackChannels and

    Fp_y_elastic_N, Fp_y_damping_N, Fp_y_inertial_N: -F_pe, -F_pd, -F_pi; they sum to Fp_N[:, 1].
    info: engine name, step size, steady-state statistics, tracking error, ...
    """

    Fp_y_elastic_N: np.ndarray
    Fp_y_damping_N: np.ndarray
    Fp_y_inertial_N: np.ndarray
    info: dict = field(default_factory=dict, compare=False)
    #: Packs with effects (packmj.model.effects): the engine state (N, 2 + 2 k) = (u, u_dot[, w, w_dot][, z, z_dot]),
    #: u the suspension's own slide (u_m above is the pack's whole slide s = w + u), and EFFECT_COLUMNS.
    state: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def final_state(self) -> tuple[float, ...]:
        """The engine state at the last sample: (u_m, u_dot_mps), more with effect DOF (see ``state``)."""
        if self.state is not None:
            return tuple(float(x) for x in self.state[-1])
        return float(self.u_m[-1]), float(self.u_dot_mps[-1])

    def columns(self) -> dict[str, np.ndarray]:
        """Every output column by name (OUTPUT_COLUMNS, SPLIT_COLUMNS, then any EFFECT_COLUMNS)."""
        out = channel_columns(self)
        out.update(Fp_y_elastic_N=self.Fp_y_elastic_N, Fp_y_damping_N=self.Fp_y_damping_N,
                   Fp_y_inertial_N=self.Fp_y_inertial_N)
        out.update({k: self.extra[k] for k in EFFECT_COLUMNS if k in self.extra})
        return out

    def to_frame(self) -> pd.DataFrame:
        cols = self.columns()
        return pd.DataFrame({k: cols[k] for k in OUTPUT_COLUMNS + SPLIT_COLUMNS + EFFECT_COLUMNS if k in cols})


def channel_columns(r) -> dict[str, np.ndarray]:
    """The OUTPUT_COLUMNS of anything with time_s, u_m, u_dot_mps, u_ddot_mps2, Fp_N, Mp_Nm, Fpack_N, Mpack_Nm
    (a PackResponse, a MeasuredPack), by column name."""
    out = {"time_s": r.time_s, "u_m": r.u_m, "u_dot_mps": r.u_dot_mps, "u_ddot_mps2": r.u_ddot_mps2}
    for base, arr, unit in (("Fp", r.Fp_N, "N"), ("Mp", r.Mp_Nm, "Nm"), ("Fpack", r.Fpack_N, "N"),
                            ("Mpack", r.Mpack_Nm, "Nm")):
        for i, ax in enumerate("xyz"):
            out[f"{base}_{ax}_{unit}"] = arr[:, i]
    return out


def check_finite(resp_arrays: dict[str, np.ndarray], where: str) -> None:
    """PackmjError naming the first column and sample that is NaN or infinite."""
    for k, v in resp_arrays.items():
        bad_rows = ~np.isfinite(np.asarray(v, dtype=float)).reshape(len(v), -1).all(axis=1)
        if bad_rows.any():
            raise PackmjError(f"{where}: {k} is not finite at sample {int(np.argmax(bad_rows))}: the solution diverged")


def write_response_csv(resp: PackResponse, path: str | Path) -> None:
    """Write the simulate output table, atomically. Floats with 17 significant digits (round-trip exact).

    Parameters
    ----------
    resp : PackResponse
        The response: its columns OUTPUT_COLUMNS, SPLIT_COLUMNS, then the EFFECT_COLUMNS it has
        (docs/formats.md#simulate-output), one row per sample.
    path : str or Path
        The CSV file; written to a temporary file beside it, then renamed onto it.

    Returns
    -------
    None

    Raises
    ------
    PackmjError
        The output folder does not exist, ``path`` is a folder, or the file cannot be written.
    """
    write_csv(path, resp.to_frame())


#: Channels compared over the gait cycle (simulate-output names).
CHANNELS = OUTPUT_COLUMNS[1:]
