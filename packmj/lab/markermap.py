"""The marker map: which labels of a trial file are the trunk landmarks, foot and pelvis markers, and lab facts.

A marker map is a TOML file (docs/formats.md#marker-map); every key is optional. Without a file, or for a key the
file leaves out, labels are matched by packmj.lab.labels (case, subject prefixes and separators ignored; each
role's synonyms in the protocols in common use, best first), and the map says which were used.

Trunk frame (the paper's and ISB's thorax frame, Wu et al. 2005, J. Biomech. 38:981): origin at IJ;
y_t from the midpoint of PX and T8 to the midpoint of IJ and C7 (up); z_t normal to the plane of IJ, C7 and
that lower midpoint, pointing right; x_t = y_t x z_t (forward). Landmark sets, the best one present is used
(``set = "auto"``), each with its expected error against the ISB thorax:

- ``isb``: C7, T8, IJ, PX (ISB/IOR names CV7, TV8, SJN, SXS too). With T10 for T8 (and CLAV, STRN for IJ,
  PX) it is the Plug-in-Gait thorax: T10 lies ~4-5 cm further down the spine than T8, which moves the lower
  midpoint mostly along y_t: a tilt of the y axis of a few degrees (the kyphosis between T8 and T10).
- ``isb_no_t8`` (no T8 or T10): T8 is taken as PX + (C7 - IJ) (equal thorax depth at the top and bottom of
  the sternum), so y_t runs along PX -> IJ, the sternum. The sternum leans back ~10-20 deg relative to the
  ISB y axis in most subjects: trunk tilt is biased by that much (docs/model.md#limitations).
- ``shoulders``: one sternal marker for IJ, the two acromions and the sacrum (the OpenSim Gait2354 set):
  z_t from the left to the right acromion; y_t from the sacrum to the acromion midpoint, made normal to
  z_t; x_t = y_t x z_t. y_t leans forward of the ISB axis by the acromions' lead over the spine (19 deg mean
  trunk tilt on the shared treadmill trial against ~4-5 deg with the ISB set on the overground C3Ds).
- ``davis`` (Davis et al. 1991, BTS: C7, both acromions, sacrum; no sternum): z_t from the left to the right
  acromion; y_t from the sacrum to C7, made normal to z_t; x_t = y_t x z_t. The sacrum-C7 chord spans the
  lumbar lordosis and thoracic kyphosis: on the three opensim-core overground C3Ds (mid-PSIS for the
  sacrum) it leans forward of the Plug-in-Gait thorax's y axis by 2.1 +- 0.4, 2.7 +- 0.5 and 3.0 +- 0.6 deg
  (one subject; tests/test_labels.py), and the sternum's PX -> IJ axis leans back by 15 deg. The acromion
  line follows shoulder protraction (a few degrees of thorax yaw in arm swing). IJ, the origin the
  CoM offset is given from, is estimated as C7 + ``C7_TO_IJ_M`` in trunk axes: 0.04 m below C7 as in the CoM
  default's derivation (below), so that the default CoM lands at de Leva's 0.27 m below C7; on the opensim-core
  subject CLAV - C7 is (0.14, -0.053..-0.059, 0) m in these axes, so IJ itself sits ~1.5 cm lower.

The trunk CoM is placed from the set's thorax landmarks (``THORAX_ROLES``: not the sacrum, which moves with the
pelvis; the acromions follow the shoulder girdle, a few mm in walking).

Trunk CoM: ``com_offset_m`` from IJ in trunk axes. Default (-0.07, -0.23, 0.0) m from de Leva (1996,
J. Biomech. 29:1223) for males: the trunk CoM lies 44.86 % of the C7-to-mid-hip length (603.3 mm) below
C7, i.e. 0.27 m; IJ sits ~0.04 m below C7, so 0.23 m below IJ; antero-posteriorly at half the ~0.14 m
IJ-C7 depth. An anthropometric estimate: override it per subject where known.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from packmj.errors import PackmjError
from packmj.files import read_toml
from packmj.lab.labels import PELVIS_GROUPS, SUBSTITUTES, SYNONYMS, label_index, normalise

#: IJ from C7 in trunk axes, m (the ~0.14 m thorax depth at the top, IJ ~0.04 m below C7: as the CoM default),
#: for the davis set, which has no sternum marker.
C7_TO_IJ_M = (0.14, -0.04, 0.0)
#: Default trunk CoM offset from IJ, trunk axes, m (de Leva 1996; see module docstring).
DEFAULT_COM_OFFSET_M = (-0.07, -0.23, 0.0)
#: The word for a cut-off chosen from the data (packmj.lab.smoothing).
AUTO = "auto"
#: Default 2 x 2nd-order (forward-backward) Butterworth cut-off of the markers: chosen per trial from the data
#: (packmj.lab.smoothing); a number in Hz (the paper's was 15) fixes it.
DEFAULT_CUTOFF_HZ = AUTO
#: Second low-pass of the trunk orientation: chosen per trial (packmj.lab.smoothing), or Hz; 0 switches it off.
DEFAULT_ORIENTATION_CUTOFF_HZ = AUTO
#: Cut-off of the foot and pelvis markers for the kinematic gait events, Hz (they are not compared with the
#: model; [processing] cutoff_hz applies to them when it is a number).
EVENT_CUTOFF_HZ = 15.0
#: Longest gap filled by spline interpolation, s; longer gaps inside the analysed span are refused.
DEFAULT_MAX_GAP_S = 0.1
#: Vertical ground force that marks foot contact, N.
DEFAULT_FORCE_THRESHOLD_N = 20.0

AXES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
EVENT_SOURCES = ("auto", "c3d", "forces", "kinematic")
TRUNK_SETS = ("auto", "isb", "isb_no_t8", "shoulders", "davis")
#: Roles of each landmark set (the set's definition: module docstring).
SET_ROLES = {"isb": ("C7", "T8", "IJ", "PX"), "isb_no_t8": ("C7", "IJ", "PX"),
             "shoulders": ("IJ", "right_acromion", "left_acromion", "sacrum"),
             "davis": ("C7", "right_acromion", "left_acromion", "sacrum")}
#: The landmarks of each set that move with the thorax (the sacrum does not: the trunk CoM is placed from these).
THORAX_ROLES = {"isb": SET_ROLES["isb"], "isb_no_t8": SET_ROLES["isb_no_t8"],
                "shoulders": ("IJ", "right_acromion", "left_acromion"),
                "davis": ("C7", "right_acromion", "left_acromion")}

_SECTIONS = {
    "lab": {"up", "forward", "units", "subject"},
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
    subject: str | None = None          # the Name: prefix of one subject's labels (files with several)
    trunk_set: str = "auto"
    labels: dict = field(default_factory=dict)  # role -> file label (roles: keys of packmj.lab.labels.SYNONYMS)
    pelvis: tuple[str, ...] | None = None
    com_offset_m: tuple[float, float, float] = DEFAULT_COM_OFFSET_M
    event_source: str = "auto"
    force_threshold_N: float = DEFAULT_FORCE_THRESHOLD_N
    cycle_side: str = "left"
    cutoff_hz: float | str = DEFAULT_CUTOFF_HZ  # Hz, or "auto"
    orientation_cutoff_hz: float | str = DEFAULT_ORIENTATION_CUTOFF_HZ  # second low-pass of the orientation (0: none)
    max_gap_s: float = DEFAULT_MAX_GAP_S
    source: str = "<default marker map>"


@dataclass(frozen=True)
class ResolvedMap:
    """A marker map resolved against one trial's labels: concrete labels for every role that is used."""

    trunk_set: str                      # 'isb' | 'isb_no_t8' | 'shoulders' | 'davis'
    trunk: dict                         # role -> label, the landmarks the trunk frame needs
    feet: dict                          # role -> label (heels, toes) where present
    pelvis: tuple[str, ...]             # () if none found
    notes: tuple[str, ...]              # fallbacks used, one line each
    subject: str | None = None          # the subject prefix chosen (None: every label)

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


def _cutoff(v, where: str) -> float | str:
    """A cut-off: a number of Hz (0: no filter) or "auto" (chosen from the data: packmj.lab.smoothing)."""
    if v == AUTO:
        return AUTO
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not -1e-12 < v < 1e4:
        raise PackmjError(f"{where} = {v!r}: expected \"auto\" or a number of Hz between 0 and 1e4")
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
    if "subject" in lab:
        kw["subject"] = _label(lab["subject"], f"{source}: [lab] subject")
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
    for key in ("cutoff_hz", "orientation_cutoff_hz"):
        if key in pr:
            kw[key] = _cutoff(pr[key], f"{source}: [processing] {key}")
    if "max_gap_s" in pr:
        kw["max_gap_s"] = _number(pr["max_gap_s"], f"{source}: [processing] max_gap_s", -1e-12, 10.0)
    return MarkerMap(**kw)


def load_marker_map(path: str | Path | None) -> MarkerMap:
    """Read a marker map TOML file; None gives the default map (everything auto / fallbacks).

    Parameters
    ----------
    path : str, Path or None
        The marker map (docs/formats.md#marker-map): optional sections [lab], [thorax], [events], [processing],
        every key optional; None for the default map.

    Returns
    -------
    MarkerMap
        The map as written, every key left out at its default; its ``source`` is ``str(path)`` (the default
        map's: "<default marker map>").

    Raises
    ------
    PackmjError
        A file that cannot be read or is not valid TOML; an unknown section or key; a value of the wrong type or
        outside its choices or range (e.g. [lab] up not one of auto, +X, -X, +Y, -Y, +Z, -Z; up and forward on
        the same axis; a negative [processing] cutoff_hz; a com_offset_m that is not 3 numbers within 1 m).
    """

    if path is None:
        return MarkerMap()
    return marker_map_from_dict(read_toml(path, "marker map"), source=str(path))


def _try_set(name: str, mm: MarkerMap, pick, notes: list):
    """(set name, roles -> labels) of a trunk landmark set, or (None, the first role missing)."""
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
        if name == "shoulders":
            roles = {"IJ": pick("sternum", True) if "IJ" not in mm.labels else pick("IJ", True)}
            roles.update({r: pick(r, True) for r in ("right_acromion", "left_acromion", "sacrum")})
            return "shoulders", roles
        notes.append("set davis: no sternum marker; IJ estimated from C7 (module packmj.lab.markermap)")
        return "davis", {r: pick(r, True) for r in SET_ROLES["davis"]}
    except KeyError as e:
        return None, e.args[0]


def _feet_and_pelvis(mm: MarkerMap, idx, pick, given) -> tuple[dict, tuple]:
    """The heel and toe labels found, and the pelvis labels (the map's, else the first complete group)."""
    feet = {}
    for role in ("left_heel", "right_heel", "left_toe", "right_toe"):
        lab = pick(role, False)
        if lab is not None:
            feet[role] = lab
    if mm.pelvis is not None:
        pelvis = tuple(given("pelvis", lab, "[events] pelvis") for lab in mm.pelvis)
    else:
        pelvis = ()
        for group in PELVIS_GROUPS:
            labs = [mm.labels.get(r) or next((x for _, x in idx.candidates(r)), None) for r in group]
            if all(labs):
                pelvis = tuple(labs)
                break
    return feet, pelvis


def resolve(mm: MarkerMap, labels, where: str, explain=None) -> ResolvedMap:
    """Concrete labels for a trial whose usable labels are ``labels``; ``explain(label)``, if given, raises the
    trial's own error for a label it lacks (computed point, ambiguous duplicate, close matches).

    Labels match as packmj.lab.labels says (case, subject prefix, separators). A label given in the map must be in
    the trial (error naming it); a role left out takes the best synonym present. The landmark set is the
    map's, or with ``set = "auto"`` the first complete one of isb (isb without T8 when T8/T10 are absent),
    shoulders, davis.
    """
    idx = label_index(labels, mm.subject, where=where)
    notes: list[str] = []

    def given(role: str, lab: str, what: str) -> str:
        got = idx.find(lab)
        if got is None:
            if explain is not None:
                explain(lab)
            raise PackmjError(f"{where}: marker {lab!r} ({what} in {mm.source}) is not in the trial")
        if got != lab:
            notes.append(f"{role}: marker {lab!r} of {mm.source} is {got!r} in the trial")
        return got

    def pick(role: str, required: bool):
        if role in mm.labels:
            return given(role, mm.labels[role], role)
        found = idx.candidates(role)
        if not found:
            if required:
                raise KeyError(role)
            return None
        syn, lab = found[0]
        also = f" (also in the trial: {', '.join(repr(x) for _, x in found[1:])})" if len(found) > 1 else ""
        if lab != role or also:
            other = SUBSTITUTES.get((role, normalise(syn)))
            notes.append(f"{role}: using marker {lab!r}" + (f" ({other})" if other else "") + also)
        return lab

    sets = ("isb", "shoulders", "davis") if mm.trunk_set == "auto" else (mm.trunk_set,)
    missing = []
    for name in sets:
        n0 = len(notes)
        got, roles = _try_set(name, mm, pick, notes)
        if got:
            break
        del notes[n0:]
        missing.append(f"{name}: no {roles} marker (tried {', '.join(SYNONYMS.get(roles, (roles,))[:6])}, ...)")
    else:
        raise PackmjError(f"{where}: no trunk landmark set found ({'; '.join(missing)}); name the markers in a "
                          "marker map [thorax]")
    feet, pelvis = _feet_and_pelvis(mm, idx, pick, given)
    return ResolvedMap(trunk_set=got, trunk=roles, feet=feet, pelvis=pelvis, notes=tuple(notes), subject=idx.subject)
