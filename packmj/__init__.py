"""packmj: forces and moments a backpack puts on its bearer during walking (Ren, Jones & Howard 2013), in MuJoCo.

Data flow: trunk pose table or motion-capture trial -> TrunkMotion (C2 splines) -> engine (MuJoCo or analytic)
-> PackResponse; a replay compares it with the measured pack over gait cycles. The package's rooms, lowest first
(docs/layout.md): ``model`` <- ``engines`` and ``lab`` <- ``workflows`` <- ``outputs`` <- ``cli``. This module is
the public API: the core and the workflows the README shows, importable from ``packmj`` itself.
"""

from packmj.engines.simulate import make_engine, simulate, steady_state
from packmj.engines.steady import SteadyState
from packmj.errors import PackmjError
from packmj.lab.markermap import MarkerMap, load_marker_map
from packmj.lab.trial import Trial, load_trial, read_trial
from packmj.model.effects import make_effect
from packmj.model.gait import WalkingGait, walking_trunk_motion
from packmj.model.pack import G_MPS2, Pack, Suspension, default_pack, load_pack, pack_to_toml, static_state
from packmj.model.response import OUTPUT_COLUMNS, PackResponse, write_response_csv
from packmj.model.trunk import TRUNK_COLUMNS, TrunkMotion, read_trunk_table
from packmj.version import __version__
from packmj.workflows.discovery import discover_files, write_discovery
from packmj.workflows.identify import (
    gait_series,
    identify_gait,
    identify_rig_harmonic,
    identify_rig_time_domain,
    write_fit,
)
from packmj.workflows.replay import replay, write_replay
from packmj.workflows.rig import read_rig_data, simulate_rig
from packmj.workflows.synth import synthesize, write_synth

__all__ = [
    # the model and the engines
    "G_MPS2", "OUTPUT_COLUMNS", "TRUNK_COLUMNS", "Pack", "PackResponse", "PackmjError", "SteadyState", "Suspension",
    "TrunkMotion", "WalkingGait", "default_pack", "load_pack", "make_effect", "make_engine", "pack_to_toml",
    "read_trunk_table", "simulate", "static_state", "steady_state", "walking_trunk_motion", "write_response_csv",
    # the lab
    "MarkerMap", "Trial", "load_marker_map", "load_trial", "read_trial",
    # the workflows
    "replay", "write_replay", "discover_files", "write_discovery", "synthesize", "write_synth", "simulate_rig",
    "read_rig_data", "identify_rig_harmonic", "identify_rig_time_domain", "gait_series", "identify_gait",
    "write_fit", "__version__",
]
