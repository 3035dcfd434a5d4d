"""The catalogue of effects beyond the paper's model, and the pack file's ``[effects]`` section.

Each effect is physical, has at most 3 parameters with units in their names, and exists in both engines
(docs/model.md#effects): the extra degrees of freedom as real MJCF joints (MuJoCo engine) and as extra states of
the analytic twin (``packmj.engines.chain``); the others in the suspension law (``_native/suspension.h`` and its numpy
twin). Names are part of the interface.

- ``tissue_compliance``: torso soft tissue in series with the suspension. A contact of mass ``mass_kg`` at d
  slides along y_t on a spring-damper (``k_N_per_m``, ``c_Ns_per_m``); the suspension acts between it and the
  pack (MJCF: body ``tissue`` with slide joint ``tissue_slide``). The pack's slide is then s = w + u.
- ``lateral_slide``: the pack translates along z_t on a spring-damper (``k_N_per_m``, ``c_Ns_per_m``)
  (MJCF: slide joint ``lateral_slide`` on the pack).
- ``back_friction``: Coulomb friction between pack and back, -mu N tanh(u_dot / ``v_smooth_mps``) along y_t,
  N = sqrt(F_px^2 + (1 N)^2) the magnitude of the pack's force normal to the back (``mu``).
- ``strap_preload``: a constant force ``F0_N`` on the pack along +y_t (strap preload or an offset of the
  suspension's rest length, F0 = a1 x offset for a linear spring).
- ``bilinear_stiffness``: extra stiffness ``dk_N_per_m`` for u above ``knee_m``: F_pe += dk max(0, u - knee)
  (``knee_m`` = 0: different stiffness for u > 0 and u < 0, as the catalogue names it).
- ``mass_error``: the pack's real mass is the stated one plus ``dm_kg`` (inertia about the CoM unchanged).
  Both engines simulate with the real mass; the measured forces of eq. (11) use it too.
- ``pack_roll``: the pack rotates in the plane of the back, about x_t (normal to the back) through a pivot
  ``pivot_above_com_m`` above its CoM (the shoulder straps' anchor), on a rotational spring-damper
  (``k_Nm_per_rad``, ``c_Nms_per_rad``) (MJCF: hinge joint ``pack_roll`` on the pack).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from packmj.errors import PackmjError


@dataclass(frozen=True)
class Param:
    name: str           # key in the pack file, units in the name
    default: float      # used when the key is absent (only for parameters that are not fitted)
    lower: float        # physical bounds (inclusive unless open)
    upper: float
    fitted: bool = True
    doc: str = ""
    lower_open: bool = False


@dataclass(frozen=True)
class EffectSpec:
    name: str
    params: tuple[Param, ...]
    doc: str

    @property
    def fitted(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params if p.fitted)


CATALOGUE: dict[str, EffectSpec] = {s.name: s for s in (
    EffectSpec("tissue_compliance", (
        Param("k_N_per_m", math.nan, 0.0, 1e7, doc="tissue stiffness", lower_open=True),
        Param("c_Ns_per_m", math.nan, 0.0, 1e5, doc="tissue damping"),
        Param("mass_kg", 1.0, 0.0, 20.0, fitted=False, doc="effective contact mass", lower_open=True)),
        "torso soft tissue in series with the suspension"),
    EffectSpec("lateral_slide", (
        Param("k_N_per_m", math.nan, 0.0, 1e7, doc="lateral stiffness", lower_open=True),
        Param("c_Ns_per_m", math.nan, 0.0, 1e5, doc="lateral damping")),
        "pack translation along z_t on a spring-damper"),
    EffectSpec("back_friction", (
        Param("mu", math.nan, 0.0, 3.0, doc="friction coefficient"),
        Param("v_smooth_mps", 0.01, 0.0, 1.0, fitted=False, doc="sign smoothing speed", lower_open=True)),
        "Coulomb friction between pack and back"),
    EffectSpec("strap_preload", (
        Param("F0_N", math.nan, -1e4, 1e4, doc="constant force on the pack along +y_t"),),
        "a preload/offset in the suspension"),
    EffectSpec("bilinear_stiffness", (
        Param("dk_N_per_m", math.nan, -1e6, 1e7, doc="extra stiffness above the knee"),
        Param("knee_m", 0.0, -0.5, 0.5, doc="where the stiffness changes (u)")),
        "different elastic stiffness above and below a knee"),
    EffectSpec("mass_error", (
        Param("dm_kg", math.nan, -1e3, 1e3, doc="real minus stated pack mass"),),
        "pack mass differs from the stated one"),
    EffectSpec("pack_roll", (
        Param("k_Nm_per_rad", math.nan, 0.0, 1e6, doc="rotational stiffness", lower_open=True),
        Param("c_Nms_per_rad", math.nan, 0.0, 1e4, doc="rotational damping"),
        Param("pivot_above_com_m", 0.25, -1.0, 1.0, fitted=False, doc="pivot height above the pack CoM")),
        "pack rotation in the plane of the back (about x_t) on a rotational spring-damper"),
)}
#: Unit suffixes of parameter keys (longest first), as displayed.
_UNIT_SUFFIXES = (("_Nms_per_rad", "N m s/rad"), ("_Nm_per_rad", "N m/rad"), ("_Ns_per_m", "N s/m"),
                  ("_N_per_m", "N/m"), ("_mps", "m/s"), ("_kg", "kg"), ("_N", "N"), ("_m", "m"), ("_rad", "rad"))


def unit_of(key: str) -> str:
    """The unit a parameter key states in its name (``k_N_per_m`` -> ``N/m``); '' for a dimensionless one."""
    for suffix, unit in _UNIT_SUFFIXES:
        if key.endswith(suffix):
            return unit
    return ""


#: Effects with their own degrees of freedom (MJCF joints), in state order after (u, u_dot).
DOF_EFFECTS = ("tissue_compliance", "lateral_slide", "pack_roll")


@dataclass(frozen=True)
class Effect:
    """One catalogue effect with its parameter values (``values``: name -> float, every parameter present)."""

    name: str
    values: tuple[tuple[str, float], ...]

    def __getitem__(self, key: str) -> float:
        return dict(self.values)[key]


def make_effect(name: str, values: dict, source: str = "<effects>") -> Effect:
    """An Effect from a name and parameter values; PackmjError naming the key and the expected range otherwise.

    Parameters
    ----------
    name : str
        A catalogue effect (``CATALOGUE``): tissue_compliance, lateral_slide, back_friction, strap_preload,
        bilinear_stiffness, mass_error or pack_roll.
    values : dict
        Parameter key (units in the name, e.g. ``k_N_per_m``) -> number. Keys with a default may be left out:
        tissue_compliance ``mass_kg`` (1 kg), back_friction ``v_smooth_mps`` (0.01 m/s), bilinear_stiffness
        ``knee_m`` (0 m), pack_roll ``pivot_above_com_m`` (0.25 m).
    source : str, optional
        Prefix of the error messages, e.g. the pack file's name (default "<effects>").

    Returns
    -------
    Effect
        The effect's ``name`` and ``values``: a (key, float) pair for every parameter, in catalogue order.

    Raises
    ------
    PackmjError
        An unknown effect or parameter key; a value that is not a number (a bool included); a parameter without
        a default left out (or NaN); a value outside the parameter's physical range (stated in the message).
    """
    spec = CATALOGUE.get(name)
    if spec is None:
        raise PackmjError(f"{source}: unknown effect [effects.{name}]; expected one of {', '.join(CATALOGUE)}")
    names = {p.name for p in spec.params}
    unknown = set(values) - names
    if unknown:
        raise PackmjError(f"{source}: unknown key [effects.{name}] {sorted(unknown)[0]!r}; expected "
                          f"{', '.join(p.name for p in spec.params)}")
    out = []
    for p in spec.params:
        v = values.get(p.name, p.default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise PackmjError(f"{source}: [effects.{name}] {p.name} = {v!r}: expected a number")
        v = float(v)
        if math.isnan(v) and p.name not in values:  # a NaN default marks a value the file must give
            raise PackmjError(f"{source}: [effects.{name}] {p.name} is missing ({p.doc})")
        if math.isnan(v):
            raise PackmjError(f"{source}: [effects.{name}] {p.name} = nan: expected a number ({p.doc})")
        ok = (v > p.lower if p.lower_open else v >= p.lower) and v <= p.upper
        if not (math.isfinite(v) and ok):
            lo = "(" if p.lower_open else "["
            raise PackmjError(f"{source}: [effects.{name}] {p.name} = {v!r}: expected a value in "
                              f"{lo}{p.lower:g}, {p.upper:g}] ({p.doc})")
        out.append((p.name, v))
    return Effect(name, tuple(out))


def effects_from_dict(doc, source: str = "<pack>") -> tuple[Effect, ...]:
    """The [effects] section: a table of tables, one per effect, in catalogue order."""
    if not isinstance(doc, dict):
        raise PackmjError(f"{source}: [effects]: expected tables [effects.<name>] of parameter = value")
    out = []
    for name, vals in doc.items():
        if not isinstance(vals, dict):
            raise PackmjError(f"{source}: [effects] {name} = {vals!r}: expected a table [effects.{name}]")
        out.append(make_effect(name, vals, source))
    order = list(CATALOGUE)
    return tuple(sorted(out, key=lambda e: order.index(e.name)))


def effects_to_toml(effects) -> list[str]:
    lines = []
    for e in effects:
        spec = CATALOGUE[e.name]
        lines += ["", f"[effects.{e.name}]  # {spec.doc}"]
        for p in spec.params:
            lines.append(f"{p.name} = {e[p.name]!r}  # {p.doc}")
    return lines


def find(effects, name: str) -> Effect | None:
    return next((e for e in effects if e.name == name), None)


def state_size(effects) -> int:
    """Length of the engine state (u, u_dot, then w, w_dot for tissue, z, z_dot for the lateral slide, phi, phi_dot
    for the roll)."""
    return 2 + 2 * sum(1 for e in effects if e.name in DOF_EFFECTS)


#: Layout of the effect parameter vector (suspension.h enum): tissue k, c, m; lateral k, c; friction mu, v_s;
#: preload F0; bilinear dk, knee; roll k, c, pivot height.
EFX = ("kt", "ct", "mc", "kz", "cz", "mu", "vs", "F0", "dk", "knee", "kr", "cr", "hroll")


_EFX_OF = {("tissue_compliance", "k_N_per_m"): "kt", ("tissue_compliance", "c_Ns_per_m"): "ct",
           ("tissue_compliance", "mass_kg"): "mc", ("lateral_slide", "k_N_per_m"): "kz",
           ("lateral_slide", "c_Ns_per_m"): "cz", ("back_friction", "mu"): "mu",
           ("back_friction", "v_smooth_mps"): "vs", ("strap_preload", "F0_N"): "F0",
           ("bilinear_stiffness", "dk_N_per_m"): "dk", ("bilinear_stiffness", "knee_m"): "knee",
           ("pack_roll", "k_Nm_per_rad"): "kr", ("pack_roll", "c_Nms_per_rad"): "cr",
           ("pack_roll", "pivot_above_com_m"): "hroll"}


def efx_of(effects) -> np.ndarray:
    """(13,) effect parameter vector (EFX layout) of a pack's effects; absent effects are zero (v_s = 1)."""
    v = dict.fromkeys(EFX, 0.0)
    v["vs"] = 1.0
    for e in effects:
        for k, x in e.values:
            key = _EFX_OF.get((e.name, k))
            if key is not None:
                v[key] = x
    return np.array([v[k] for k in EFX])


#: Bits of the DOF present in a pack (suspension.h PACKMJ_FL_*): tissue, lateral slide, roll.
FL_TISSUE, FL_LATERAL, FL_ROLL = 1, 2, 4


def flags_of(effects) -> int:
    names = {e.name for e in effects}
    return ((FL_TISSUE if "tissue_compliance" in names else 0) | (FL_LATERAL if "lateral_slide" in names else 0)
            | (FL_ROLL if "pack_roll" in names else 0))


def law_extra(e, u, v, Fx):
    """numpy twin of suspension.h packmj_law_extra; e: (..., 13) effect vectors (EFX layout)."""
    F0, dk, knee, mu, vs = (e[..., EFX.index(k)] for k in ("F0", "dk", "knee", "mu", "vs"))
    f = F0 - dk * np.maximum(u - knee, 0.0)
    return f - mu * np.sqrt(Fx * Fx + 1.0) * np.tanh(v / vs)
