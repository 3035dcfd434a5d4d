"""The marker map: which labels of a trial file are the trunk landmarks, foot and pelvis markers, and lab facts.

A marker map is a TOML file (README "Marker map"); every key is optional. Without a file, or for a key the
file leaves out, labels are taken from the documented fallback lists below, first match in the trial wins,
and the map says which were used.

Trunk frame (the paper's and ISB's thorax frame, Wu et al. 2005, J. Biomech. 38:981): origin at IJ;
y_t from the midpoint of PX and T8 to the midpoint of IJ and C7 (up); z_t normal to the plane of IJ, C7 and
that lower midpoint, pointing right; x_t = y_t x z_t (forward). Supported landmark sets:

- ``isb``: C7, T8, IJ, PX, with fallbacks T10 for T8, CLAV for IJ, STRN for PX (Plug-in Gait names).
- ``isb`` without T8 (or T10): T8 is taken as PX + (C7 - IJ) (equal thorax depth at the top and bottom of the
  sternum), so y_t runs along PX -> IJ, the sternum. The sternum leans back ~10-20 deg relative to the ISB
  y axis in most subjects: trunk tilt is biased by that much (README "Limitations").
- ``shoulders``: one sternal marker for IJ, the two acromions and the sacrum (the OpenSim Gait2354 set):
  z_t from the left to the right acromion; y_t from the sacrum to the acromion midpoint, made normal to
  z_t; x_t = y_t x z_t.

Trunk CoM: ``com_offset_m`` from IJ in trunk axes. Default (-0.07, -0.23, 0.0) m from de Leva (1996,
J. Biomech. 29:1223) for males: the trunk CoM lies 44.86 % of the C7-to-mid-hip length (603.3 mm) below
C7, i.e. 0.27 m; IJ sits ~0.04 m below C7, so 0.23 m below IJ; antero-posteriorly at half the ~0.14 m
IJ-C7 depth. An anthropometric estimate: override it per subject where known.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .errors import PackmjError

#: Default trunk CoM offset from IJ, trunk axes, m (de Leva 1996; see module docstring).
DEFAULT_COM_OFFSET_M = (-0.07, -0.23, 0.0)
#: Default 2 x 2nd-order (forward-backward) Butterworth cut-off, Hz (the paper's 15 Hz).
DEFAULT_CUTOFF_HZ = 15.0
#: Second low-pass of the trunk orientation, Hz (module docstring of packmj.kinematics); 0 switches it off.
DEFAULT_ORIENTATION_CUTOFF_HZ = 8.0
#: Longest gap filled by spline interpolation, s; longer gaps inside the analysed span are refused.
DEFAULT_MAX_GAP_S = 0.1
#: Vertical ground force that marks foot contact, N.
DEFAULT_FORCE_THRESHOLD_N = 20.0

AXES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
EVENT_SOURCES = ("auto", "c3d", "forces", "kinematic")
TRUNK_SETS = ("auto", "isb", "isb_no_t8", "shoulders")

#: Fallback labels, first match wins (ISB names, Plug-in Gait names, OpenSim Gait2354 names).
FALLBACKS: dict[str, tuple[str, ...]] = {
    "C7": ("C7",),
    "T8": ("T8", "T10"),
    "IJ": ("IJ", "CLAV"),
    "PX": ("PX", "STRN"),
    "sternum": ("IJ", "CLAV", "Sternum", "STRN"),
    "right_acromion": ("RAC", "RACR", "R.Acromium", "R.Acromion", "RSHO"),
    "left_acromion": ("LAC", "LACR", "L.Acromium", "L.Acromion", "LSHO"),
    "sacrum": ("SACR", "V.Sacral", "SACRUM"),
    "left_heel": ("LHEE", "LCAL", "L.Heel"),
    "right_heel": ("RHEE", "RCAL", "R.Heel"),
    "left_toe": ("LTOE", "LMT2", "LMT1", "L.Toe.Tip"),
    "right_toe": ("RTOE", "RMT2", "RMT1", "R.Toe.Tip"),
}
#: Pelvis marker groups for the kinematic (Zeni) events, first group fully present wins.
PELVIS_FALLBACKS = (("LASI", "RASI", "LPSI", "RPSI"), ("L.ASIS", "R.ASIS", "V.Sacral"), ("SACR",), ("V.Sacral",))

_SECTIONS = {
    "lab": {"up", "forward", "units"},
    "thorax": {"set", "C7", "T8", "IJ", "PX", "right_acromion", "left_acromion", "sacrum", "com_offset_m"},
    "events": {"source", "left_heel", "right_heel", "left_toe", "right_toe", "pelvis", "force_threshold_N",
               "cycle_side"},
    "processing": {"cutoff_hz", "orientation_cutoff_hz", "max_gap_s"},
}


@dataclass(frozen=True)
class MarkerMap:
    """A marker map as written (None = not given: auto-detect or use the fallbacks)."""

    up: str = "auto"
    forward: str = "auto"
    units: str = "auto"
    trunk_set: str = "auto"
    labels: dict = field(default_factory=dict)  # role -> file label (roles: keys of FALLBACKS)
    pelvis: tuple[str, ...] | None = None
    com_offset_m: tuple[float, float, float] = DEFAULT_COM_OFFSET_M
    event_source: str = "auto"
    force_threshold_N: float = DEFAULT_FORCE_THRESHOLD_N
    cycle_side: str = "left"
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    orientation_cutoff_hz: float = DEFAULT_ORIENTATION_CUTOFF_HZ  # second low-pass of the trunk orientation (0: none)
    max_gap_s: float = DEFAULT_MAX_GAP_S
    source: str = "<default marker map>"


@dataclass(frozen=True)
class ResolvedMap:
    """A marker map resolved against one trial's labels: concrete labels for every role that is used."""

    trunk_set: str                      # 'isb' | 'isb_no_t8' | 'shoulders'
    trunk: dict                         # role -> label, the landmarks the trunk frame needs
    feet: dict                          # role -> label (heels, toes) where present
    pelvis: tuple[str, ...]             # () if none found
    notes: tuple[str, ...]              # fallbacks used, one line each

    @property
    def trunk_labels(self) -> tuple[str, ...]:
        return tuple(self.trunk.values())


def _str_choice(v, where: str, choices) -> str:
    if not isinstance(v, str) or v not in choices:
        raise PackmjError(f"{where} = {v!r}: expected one of {', '.join(choices)}")
    return v


def _number(v, where: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < v < hi:
        raise PackmjError(f"{where} = {v!r}: expected a number between {lo} and {hi}")
    return float(v)


def _label(v, where: str) -> str:
    if not isinstance(v, str) or not v.strip():
        raise PackmjError(f"{where} = {v!r}: expected a marker label (string)")
    return v


def marker_map_from_dict(doc: dict, source: str = "<marker map>") -> MarkerMap:
    """Build a MarkerMap from a parsed TOML document; unknown sections and keys are errors."""
    for sec, val in doc.items():
        if sec not in _SECTIONS:
            raise PackmjError(f"{source}: unknown section [{sec}]; expected {', '.join(f'[{s}]' for s in _SECTIONS)}")
        if not isinstance(val, dict):
            raise PackmjError(f"{source}: {sec} must be a section [{sec}]")
        unknown = set(val) - _SECTIONS[sec]
        if unknown:
            raise PackmjError(f"{source}: unknown key [{sec}] {sorted(unknown)[0]!r}; expected {sorted(_SECTIONS[sec])}")
    lab, th, ev, pr = (doc.get(s, {}) for s in ("lab", "thorax", "events", "processing"))
    kw: dict = {"source": source}
    if "up" in lab:
        kw["up"] = _str_choice(lab["up"], f"{source}: [lab] up", ("auto",) + AXES)
    if "forward" in lab:
        kw["forward"] = _str_choice(lab["forward"], f"{source}: [lab] forward", ("auto",) + AXES)
    if kw.get("up", "auto") != "auto" and kw.get("forward", "auto") != "auto" and kw["up"][1] == kw["forward"][1]:
        raise PackmjError(f"{source}: [lab] up = {kw['up']!r} and forward = {kw['forward']!r} are the same axis")
    if "units" in lab:
        kw["units"] = _str_choice(lab["units"], f"{source}: [lab] units", ("auto", "mm", "cm", "m"))
    if "set" in th:
        kw["trunk_set"] = _str_choice(th["set"], f"{source}: [thorax] set", TRUNK_SETS)
    labels = {}
    for role in ("C7", "T8", "IJ", "PX", "right_acromion", "left_acromion", "sacrum"):
        if role in th:
            labels[role] = _label(th[role], f"{source}: [thorax] {role}")
    for role in ("left_heel", "right_heel", "left_toe", "right_toe"):
        if role in ev:
            labels[role] = _label(ev[role], f"{source}: [events] {role}")
    kw["labels"] = labels
    if "com_offset_m" in th:
        v = th["com_offset_m"]
        if not isinstance(v, list) or len(v) != 3:
            raise PackmjError(f"{source}: [thorax] com_offset_m = {v!r}: expected [x, y, z] in m (trunk axes, from IJ)")
        kw["com_offset_m"] = tuple(_number(x, f"{source}: [thorax] com_offset_m[{i}]", -1.0, 1.0)
                                   for i, x in enumerate(v))
    if "pelvis" in ev:
        v = ev["pelvis"]
        v = [v] if isinstance(v, str) else v
        if not isinstance(v, list) or not v:
            raise PackmjError(f"{source}: [events] pelvis = {v!r}: expected a label or a list of labels")
        kw["pelvis"] = tuple(_label(x, f"{source}: [events] pelvis") for x in v)
    if "source" in ev:
        kw["event_source"] = _str_choice(ev["source"], f"{source}: [events] source", EVENT_SOURCES)
    if "force_threshold_N" in ev:
        kw["force_threshold_N"] = _number(ev["force_threshold_N"], f"{source}: [events] force_threshold_N", 0, 1e4)
    if "cycle_side" in ev:
        kw["cycle_side"] = _str_choice(ev["cycle_side"], f"{source}: [events] cycle_side", ("left", "right"))
    if "cutoff_hz" in pr:
        kw["cutoff_hz"] = _number(pr["cutoff_hz"], f"{source}: [processing] cutoff_hz", 0.0, 1e4)
    if "orientation_cutoff_hz" in pr:
        kw["orientation_cutoff_hz"] = _number(pr["orientation_cutoff_hz"], f"{source}: [processing] orientation_cutoff_hz",
                                              -1e-12, 1e4)
    if "max_gap_s" in pr:
        kw["max_gap_s"] = _number(pr["max_gap_s"], f"{source}: [processing] max_gap_s", -1e-12, 10.0)
    return MarkerMap(**kw)


def load_marker_map(path: str | Path | None) -> MarkerMap:
    """Read a marker map TOML file; None gives the default map (everything auto / fallbacks)."""
    from .pack import read_toml

    if path is None:
        return MarkerMap()
    return marker_map_from_dict(read_toml(path, "marker map"), source=str(path))


def resolve(mm: MarkerMap, has, where: str, explain=None) -> ResolvedMap:
    """Concrete labels for a trial: ``has(label) -> bool`` tells whether the trial has a usable marker;
    ``explain(label)``, if given, raises the trial's own error for a label it lacks (computed point, ambiguous
    duplicate, close matches).

    A label given in the map must exist (error naming it); a role left out takes the first fallback present.
    The landmark set is the map's, or with ``set = "auto"`` the first complete one of isb, isb without T8,
    shoulders.
    """
    notes: list[str] = []

    def pick(role: str, required: bool):
        if role in mm.labels:
            lab = mm.labels[role]
            if not has(lab):
                if explain is not None:
                    explain(lab)
                raise PackmjError(f"{where}: marker {lab!r} ({role} in {mm.source}) is not in the trial")
            return lab
        for i, lab in enumerate(FALLBACKS[role]):
            if has(lab):
                if i > 0 or lab != role:
                    notes.append(f"{role}: using marker {lab!r}")
                return lab
        if required:
            raise KeyError(role)
        return None

    def try_set(name: str):
        try:
            if name == "isb_no_t8":
                notes.append("set isb_no_t8: T8 taken as PX + (C7 - IJ); y_t runs along the sternum")
                return "isb_no_t8", {r: pick(r, True) for r in ("C7", "IJ", "PX")}
            if name == "isb":
                roles = {r: pick(r, True) for r in ("C7", "IJ", "PX")}
                t8 = pick("T8", False)
                if t8 is None:
                    notes.append("T8 (and T10) absent: T8 taken as PX + (C7 - IJ); y_t runs along the sternum")
                    return "isb_no_t8", roles
                return "isb", {**roles, "T8": t8}
            roles = {"IJ": pick("sternum", True) if "IJ" not in mm.labels else pick("IJ", True)}
            roles.update({r: pick(r, True) for r in ("right_acromion", "left_acromion", "sacrum")})
            return "shoulders", roles
        except KeyError as e:
            return None, e.args[0]

    sets = ("isb", "shoulders") if mm.trunk_set == "auto" else (mm.trunk_set,)
    missing = []
    for name in sets:
        n0 = len(notes)
        got, roles = try_set(name)
        if got:
            break
        del notes[n0:]
        missing.append(f"{name}: no {roles} marker (tried {', '.join(FALLBACKS.get(roles, (roles,)))})")
    else:
        raise PackmjError(f"{where}: no trunk landmark set found ({'; '.join(missing)}); name the markers in a "
                          "marker map [thorax]")
    feet = {}
    for role in ("left_heel", "right_heel", "left_toe", "right_toe"):
        lab = pick(role, False)
        if lab is not None:
            feet[role] = lab
    if mm.pelvis is not None:
        for lab in mm.pelvis:
            if not has(lab):
                if explain is not None:
                    explain(lab)
                raise PackmjError(f"{where}: pelvis marker {lab!r} (in {mm.source}) is not in the trial")
        pelvis = mm.pelvis
    else:
        pelvis = next((g for g in PELVIS_FALLBACKS if all(has(x) for x in g)), ())
    return ResolvedMap(trunk_set=got, trunk=roles, feet=feet, pelvis=tuple(pelvis), notes=tuple(notes))
