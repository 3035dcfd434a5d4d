"""The compiled libraries agree with the Python definitions they mirror: every field of the drive context (name,
order, byte offset, size), the effect-parameter enum (names, order, count), the DOF flags, the divergence limit and
the one ABI number. Each fact is defined once in Python (packmj.model.effects, packmj.model.pack,
packmj.engines.native) and once in the C headers; these tests hold the two together."""

from __future__ import annotations

import ctypes
import re
from importlib.resources import files

import pytest

from packmj.engines import native
from packmj.model import effects
from packmj.model.pack import U_LIMIT_M

SRC = files("packmj.engines._native")


def c_source(name: str) -> str:
    text = (SRC / name).read_text(encoding="utf-8")
    return re.sub(r"/\*.*?\*/", "", text, flags=re.S)  # comments out


def c_enum(text: str, first: str) -> list[tuple[str, int | None]]:
    """The members of the C enum whose first member is ``first``: (name, explicit value or None)."""
    body = re.search(r"enum\s*\{\s*(" + first + r"\b[^}]*)\}", text).group(1)
    out = []
    for item in (x.strip() for x in body.split(",") if x.strip()):
        name, _, value = item.partition("=")
        out.append((name.strip(), int(value) if value.strip() else None))
    return out


def ctx_fields(text: str) -> list[str]:
    """Field names of ``packmj_ctx`` in declaration order."""
    body = re.search(r"typedef struct \{(.*?)\}\s*packmj_ctx;", text, flags=re.S).group(1)
    names = []
    for decl in (d.strip() for d in body.split(";") if d.strip()):
        decl = re.sub(r"\[[^]]*\]", "", decl)  # array sizes
        head, *rest = decl.split(",")
        names += [head.split()[-1].lstrip("*")] + [r.strip().lstrip("*") for r in rest]
    return names


def test_effect_enum_is_the_python_layout():
    members = c_enum(c_source("suspension.h"), "PACKMJ_KT")
    assert [n for n, _ in members] == [f"PACKMJ_{k.upper()}" for k in effects.EFX] + ["PACKMJ_NEFX"]
    assert all(v is None for _, v in members)  # implicit 0, 1, 2, ...: the index in EFX


def test_dof_flags_are_the_python_flags():
    members = dict(c_enum(c_source("suspension.h"), "PACKMJ_FL_TISSUE"))
    assert members == {"PACKMJ_FL_TISSUE": effects.FL_TISSUE, "PACKMJ_FL_LATERAL": effects.FL_LATERAL,
                       "PACKMJ_FL_ROLL": effects.FL_ROLL}


def test_one_abi_number_and_one_limit_in_the_headers():
    h = c_source("suspension.h")
    assert int(re.search(r"#define PACKMJ_ABI (\d+)", h).group(1)) == native.ABI
    assert float(re.search(r"#define PACKMJ_U_LIMIT_M ([\d.eE+-]+)", h).group(1)) == U_LIMIT_M
    for name in ("drive.c", "chain.c"):  # no second ABI number or limit written in a source
        src = c_source(name)
        assert not re.search(r"abi\(void\)\s*\{\s*return\s+\d", src), name
        assert not re.search(r"#define\s+\w*LIMIT\w*\s+[\d.]", src), name


def test_drive_context_fields_in_python_order():
    assert ctx_fields(c_source("drive.c")) == [f for f, _ in native.DriveCtx._fields_]


def test_compiled_drive_layout_matches_ctypes():
    lib = native.load()
    if lib is None:
        pytest.skip("the compiled drive could not be built here (no C compiler): the Python callback is used")
    lib.packmj_ctx_offset.argtypes = [ctypes.c_int]
    assert lib.packmj_abi() == native.ABI
    assert lib.packmj_ctx_size() == ctypes.sizeof(native.DriveCtx)
    assert lib.packmj_ctx_nfields() == len(native.DriveCtx._fields_)
    offsets = [lib.packmj_ctx_offset(i) for i in range(len(native.DriveCtx._fields_))]
    assert offsets == [getattr(native.DriveCtx, f).offset for f, _ in native.DriveCtx._fields_]
    assert lib.packmj_nefx() == len(effects.EFX)


def test_compiled_chain_constants():
    lib = native.load_chain()
    if lib is None:
        pytest.skip("the compiled chain could not be built here (no C compiler): numpy is used")
    assert lib.packmj_chain_abi() == native.ABI
    assert lib.packmj_chain_u_limit() == U_LIMIT_M
    assert lib.packmj_chain_nefx() == len(effects.EFX)


def test_the_parsers_see_a_mismatch():
    """The text checks can fail: a struct with a field missing, an enum out of order."""
    text = "typedef struct { double h; int nref, trunk_dof; double a[3]; } packmj_ctx;"
    assert ctx_fields(text) == ["h", "nref", "trunk_dof", "a"]
    assert c_enum("enum { PACKMJ_KT, PACKMJ_MC, PACKMJ_CT };", "PACKMJ_KT") != \
        [(f"PACKMJ_{k.upper()}", None) for k in effects.EFX[:3]]
