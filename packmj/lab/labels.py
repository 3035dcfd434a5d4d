"""Marker labels as gait labs write them: normalised matching, subject prefixes, synonym lists of the protocols.

Two labels name the same marker when they are equal after :func:`normalise`: the subject prefix
(``Name:LABEL``, Vicon Nexus) removed, case ignored, and spaces, underscores, dots and hyphens dropped — so
``r should`` = ``R_Should`` = ``R.SHOULD`` = ``rshould``, and ``Daphnee:STER`` = ``STER``.

A *role* (a landmark the model needs: C7, IJ, left_heel, ...) has a synonym list, best first (``SYNONYMS``):
the first synonym that the trial has wins, and every synonym other than the role's own name is reported in a
note. A synonym that matches two different labels of the trial (``C7`` and ``c7``, or ``A:C7`` and ``B:C7``)
is ambiguous and refused, naming both; two different synonyms of one role both present (``IJ`` and ``CLAV``)
are reported, the better one used.

Protocols covered (label spellings as published; the side may be a prefix or a suffix letter):

- Vicon Plug-in-Gait: C7, T10, CLAV, STRN, RBAK, LSHO/RSHO, SACR, LASI/RASI, LPSI/RPSI, LHEE/RHEE, LTOE/RTOE;
- ISB / IOR / CAST (Cappozzo et al. 1995, Leardini et al. 2007): CV7, TV2, TV8, TV10, IJ, SJN/SNJ, PX, SXS,
  AA (acromial angle), IAS/IPS (LIAS, RIPS), CA/FCC (calcaneus), FM1/FM2/FM5 (metatarsal heads);
- suffix sides (``HEEL_r``, ``TOE_l``, ``ACR_r``, ``ASISr``) for the stems that cannot read as a word;
- Davis / BTS (Davis et al. 1991): ``c7``, ``r should``/``l should``, ``sacrum``, ``r asis``, ``r heel``,
  ``r met``;
- Helen Hayes: SACR/SACRUM, RASI, RHEE, RTOE (a lower-body set: its files need trunk markers besides);
- Qualisys PAF gait/running and sports sets: CV7, TV2, TV10, SJN, SXS, L_SAE/R_SAE (acromion), L_IAS/R_IAS,
  L_IPS/R_IPS, SACR, L_HEE/R_HEE, L_HeelBack, L_FCC, L_FM1/L_FM2/L_FM5;
- Vicon upper body / shoulder protocols: STER (jugular notch), XIPH (xiphoid), T1 (for C7), T10,
  ASISr/ASISl, PSISr/PSISl (side as a suffix);
- OpenSim gait models (Gait2354/2392): Sternum, R.Acromium/L.Acromium, V.Sacral, R.ASIS/L.ASIS, R.Heel,
  R.Toe.Tip; OptiTrack biomechanics: CV7, TV2, TV7, SJN, SXS.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from packmj.errors import PackmjError

_SEPARATORS = re.compile(r"[\s_.\-]+")


def subject_of(label: str) -> str | None:
    """The subject prefix of ``Name:LABEL`` (None without a prefix)."""
    head, sep, _ = str(label).rpartition(":")
    return head.strip() if sep and head.strip() else None


def normalise(label: str) -> str:
    """Matching key of a label: subject prefix removed, lower case, no spaces/underscores/dots/hyphens."""
    return _SEPARATORS.sub("", str(label).rpartition(":")[2].lower())


def _sided(side: str, *stems: str, suffix: bool = False) -> tuple[str, ...]:
    """A side's spellings of each stem: 'L' + stem ('LASI', 'L.ASIS', 'l asis'), 'Left' + stem, and with
    ``suffix`` stem + 'l' ('ASISl', Vicon shoulder protocols; only for stems that cannot read as a word)."""
    s = side[0].upper()
    out = [f"{s}{x}" for x in stems] + [f"{side.capitalize()}{x}" for x in stems]
    if suffix:
        out += [f"{x}{s.lower()}" for x in stems]
    return tuple(dict.fromkeys(out))


#: Synonyms per role, best first (module docstring). Roles: the trunk landmarks, feet, pelvis.
SYNONYMS: dict[str, tuple[str, ...]] = {
    "C7": ("C7", "CV7", "VC7", "T1", "TV1"),
    "T8": ("T8", "TV8", "TV7", "T7", "T10", "TV10"),
    "IJ": ("IJ", "SJN", "SNJ", "CLAV", "STER", "IncisuraJugularis", "JugularNotch"),
    "PX": ("PX", "SXS", "XIPH", "XP", "STRN", "ProcessusXiphoideus", "Xiphoid"),
    # sternum: a marker at the top of the sternum (the shoulders set's IJ); xiphoid names (STRN, SXS, XIPH) are not
    "sternum": ("IJ", "SJN", "SNJ", "CLAV", "STER", "Sternum", "Chest"),
    "right_acromion": _sided("right", "AC", "ACR", "ACRO", "AA", "SAE", "Acromium", "Acromion") +
                      _sided("right", "ACR", "ACRO", "Acromion", suffix=True) +
                      _sided("right", "SHO", "SHOULD", "Shoulder"),
    "left_acromion": _sided("left", "AC", "ACR", "ACRO", "AA", "SAE", "Acromium", "Acromion") +
                     _sided("left", "ACR", "ACRO", "Acromion", suffix=True) +
                     _sided("left", "SHO", "SHOULD", "Shoulder"),
    "sacrum": ("SACR", "SACRUM", "VSAC", "V.Sacral", "Sacral", "S2"),
    "left_heel": _sided("left", "HEE", "Heel", "CAL", "CA", "FCC", "HEEL", "HeelBack") +
                 _sided("left", "HEEL", "CAL", "FCC", suffix=True),
    "right_heel": _sided("right", "HEE", "Heel", "CAL", "CA", "FCC", "HEEL", "HeelBack") +
                 _sided("right", "HEEL", "CAL", "FCC", suffix=True),
    "left_toe": _sided("left", "TOE", "Toe.Tip", "MT2", "FM2", "MT1", "FM1", "MET", "MH1", "MT5", "FM5", "MH5") +
                _sided("left", "TOE", "MT2", "FM2", "MT1", "FM1", "MT5", "FM5", suffix=True),
    "right_toe": _sided("right", "TOE", "Toe.Tip", "MT2", "FM2", "MT1", "FM1", "MET", "MH1", "MT5", "FM5", "MH5") +
                _sided("right", "TOE", "MT2", "FM2", "MT1", "FM1", "MT5", "FM5", suffix=True),
    "left_asis": _sided("left", "ASI", "ASIS", "IAS") + _sided("left", "ASIS", suffix=True),
    "right_asis": _sided("right", "ASI", "ASIS", "IAS") + _sided("right", "ASIS", suffix=True),
    "left_psis": _sided("left", "PSI", "PSIS", "IPS") + _sided("left", "PSIS", suffix=True),
    "right_psis": _sided("right", "PSI", "PSIS", "IPS") + _sided("right", "PSIS", suffix=True),
}

#: Synonyms that are another landmark standing in for the role, and what that means (said in the note).
SUBSTITUTES: dict[tuple[str, str], str] = {
    ("C7", "t1"): "T1 for C7: one vertebra lower", ("C7", "tv1"): "T1 for C7: one vertebra lower",
    ("T8", "t10"): "T10 for T8: two vertebrae lower, the Plug-in-Gait thorax",
    ("T8", "tv10"): "T10 for T8: two vertebrae lower, the Plug-in-Gait thorax",
    ("T8", "t7"): "T7 for T8: one vertebra higher", ("T8", "tv7"): "T7 for T8: one vertebra higher",
}

#: Pelvis marker groups for the kinematic (Zeni) events and the lab's up axis, first complete group wins;
#: the pelvis point is the mean of the group (a constant offset from the pelvis centre does not move the
#: heel-minus-pelvis extrema).
PELVIS_GROUPS: tuple[tuple[str, ...], ...] = (
    ("left_asis", "right_asis", "left_psis", "right_psis"),
    ("left_asis", "right_asis", "sacrum"),
    ("left_psis", "right_psis"),
    ("sacrum",),
    ("left_asis", "right_asis"),
)


@dataclass(frozen=True)
class LabelIndex:
    """The trial's labels by matching key, restricted to one subject's prefix where the file has several.

    labels: the trial's usable labels (file spelling); subject: the chosen prefix (None: every label).
    """

    labels: tuple[str, ...]
    subject: str | None
    by_key: dict
    where: str = ""
    prefer: str | None = None  # of two labels with one key, the one with this prefix

    def find(self, name: str, *, exact_first: bool = True) -> str | None:
        """The trial's label for ``name``: its exact spelling (if ``exact_first``; a map's label), else the one
        label with its key; None if absent. Raises PackmjError when the key matches two labels."""
        if exact_first and name in self.labels:
            return name
        got = self.by_key.get(normalise(name), ())
        if len(got) > 1 and self.prefer is not None:
            got = tuple(x for x in got if subject_of(x) == self.prefer) or got
        if len(got) > 1:
            raise PackmjError(f"{self.where}: marker {name!r} matches {len(got)} labels of the trial "
                              f"({', '.join(map(repr, got))}); name the one to use in a marker map")
        return got[0] if got else None

    def candidates(self, role: str) -> list[tuple[str, str]]:
        """(synonym, label) for every synonym of ``role`` present, best first; a synonym matching two labels
        (``C7`` and ``c7``) raises: two candidates for one landmark are never guessed between."""
        out, seen = [], set()
        for syn in SYNONYMS[role]:
            lab = self.find(syn, exact_first=False)
            if lab is not None and lab not in seen:
                seen.add(lab)
                out.append((syn, lab))
        return out


def subjects(labels) -> list[str]:
    """The distinct subject prefixes of a label list, in order of appearance."""
    return list(dict.fromkeys(s for s in map(subject_of, labels) if s))


def _landmark_keys() -> set[str]:
    return {normalise(s) for role in ("C7", "T8", "IJ", "PX", "sternum", "right_acromion", "left_acromion",
                                      "sacrum") for s in SYNONYMS[role]}


def label_index(labels, subject: str | None = None, *, where: str = "", every_subject: bool = False) -> LabelIndex:
    """Index a trial's labels; choose the subject whose prefixed labels hold trunk landmarks.

    ``subject`` given: that prefix's labels (and unprefixed ones); refused if the file has no such prefix.
    Not given: a file whose trunk landmarks carry two or more prefixes (several subjects) is refused, listing
    them; otherwise every label is used. ``every_subject``: every label is used whatever ``subject`` says (a pack
    labelled as a subject of its own, ``Pack:PK1``), ``subject``'s labels winning a tie.
    """
    labels = tuple(labels)
    subs = subjects(labels)
    if every_subject:
        use = labels
    elif subject is not None:
        if subject not in subs:
            raise PackmjError(f"{where}: --subject {subject!r} is not in the file (subjects: "
                              f"{', '.join(subs) if subs else 'none, the labels have no Name: prefix'})")
        use = tuple(x for x in labels if subject_of(x) in (None, subject))
    else:
        keys = _landmark_keys()
        with_trunk = list(dict.fromkeys(subject_of(x) for x in labels if subject_of(x) and normalise(x) in keys))
        if len(with_trunk) > 1:
            raise PackmjError(f"{where}: the file holds several subjects' markers ({', '.join(with_trunk)}); "
                              "choose one with --subject NAME")
        use = labels
    by_key: dict[str, tuple[str, ...]] = {}
    for x in use:
        by_key[normalise(x)] = by_key.get(normalise(x), ()) + (x,)
    return LabelIndex(labels=use, subject=None if every_subject else subject, by_key=by_key, where=where,
                      prefer=subject if every_subject else None)
