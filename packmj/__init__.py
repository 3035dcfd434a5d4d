"""packmj: forces and moments a backpack puts on its bearer during walking (Ren, Jones & Howard 2013), in MuJoCo.

Data flow: trunk pose table or motion-capture trial -> TrunkMotion (C2 splines) -> engine (MuJoCo or analytic)
-> PackResponse; a replay compares it with the measured pack over gait cycles. The package's rooms, lowest first
(docs/layout.md): ``model`` <- ``engines`` and ``lab`` <- ``workflows`` <- ``outputs`` <- ``cli``. This module is
the public API: the core and the workflows the README shows, importable from ``packmj`` itself.

The names load on first use (PEP 562): ``import packmj`` and the command line, which imports only the
command it runs, start without loading the engines and SciPy's integrators they do not need.
"""

from __future__ import annotations

import importlib

#: The public API: each module and the names it defines that ``packmj`` offers.
_SOURCES = {
    "packmj.engines.simulate": ("make_engine", "simulate", "steady_state"),
    "packmj.engines.steady": ("SteadyState",),
    "packmj.errors": ("PackmjError",),
    "packmj.lab.markermap": ("MarkerMap", "load_marker_map"),
    "packmj.lab.trial": ("Trial", "load_trial", "read_trial"),
    "packmj.model.effects": ("make_effect",),
    "packmj.model.gait": ("WalkingGait", "walking_trunk_motion"),
    "packmj.model.pack": ("G_MPS2", "Pack", "Suspension", "default_pack", "load_pack", "pack_to_toml", "static_state"),
    "packmj.model.response": ("OUTPUT_COLUMNS", "PackResponse", "write_response_csv"),
    "packmj.model.trunk": ("TRUNK_COLUMNS", "TrunkMotion", "read_trunk_table"),
    "packmj.version": ("__version__",),
    "packmj.workflows.discovery": ("discover_files", "write_discovery"),
    "packmj.workflows.identify": ("gait_series", "identify_gait", "identify_rig_harmonic", "identify_rig_time_domain",
                                  "write_fit"),
    "packmj.workflows.replay": ("replay", "write_replay"),
    "packmj.workflows.rig": ("read_rig_data", "simulate_rig"),
    "packmj.workflows.synth": ("synthesize", "write_synth"),
}
_MODULE_OF = {name: module for module, names in _SOURCES.items() for name in names}

__all__ = [name for names in _SOURCES.values() for name in names]


def __getattr__(name: str):
    """``packmj.NAME``: import the module that defines the public NAME on first use (PEP 562)."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'packmj' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
