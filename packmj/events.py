"""Gait events: heel strikes and toe-offs, from the trial file, from foot forces, or from foot kinematics."""

from __future__ import annotations

from dataclasses import dataclass

SIDES = ("left", "right")
KINDS = ("heel_strike", "toe_off")


@dataclass(frozen=True)
class GaitEvent:
    """One gait event. time_s on the trial's time axis; source: 'c3d', 'forceplate', 'grf' or 'kinematic'."""

    time_s: float
    side: str  # 'left' | 'right'
    kind: str  # 'heel_strike' | 'toe_off'
    source: str
