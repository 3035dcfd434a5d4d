"""packmj: forces and moments a backpack puts on its bearer during walking (Ren, Jones & Howard 2013), in MuJoCo.

Data flow: trunk pose table -> TrunkMotion (C2 splines) -> engine (MuJoCo or analytic) -> PackResponse.
"""

from .analytic import static_state
from .errors import PackmjError
from .gait import WalkingGait, walking_trunk_motion
from .pack import G_MPS2, Pack, Suspension, default_pack, load_pack, pack_to_toml
from .response import OUTPUT_COLUMNS, PackResponse, write_response_csv
from .simulate import make_engine, simulate, steady_state
from .steady import SteadyState
from .trunk import TRUNK_COLUMNS, TrunkMotion, read_trunk_table

__version__ = "0.1.0"
__all__ = [
    "G_MPS2", "OUTPUT_COLUMNS", "TRUNK_COLUMNS", "Pack", "PackResponse", "PackmjError", "SteadyState", "Suspension",
    "TrunkMotion", "WalkingGait", "default_pack", "load_pack", "make_engine", "pack_to_toml", "read_trunk_table",
    "simulate", "static_state", "steady_state", "walking_trunk_motion", "write_response_csv",
]
