"""Issue 14's fuzz suite: property tests (hypothesis) that mutate VALID inputs and hold every reading command to
the CLI contract.

Inputs mutated (each from a valid file made once per session): trunk pose tables (CSV, Parquet) read by
``simulate``; pack files read by ``simulate``; marker maps, C3D (the virtual lab's and a copy of
``tests/data/walking2.c3d``), TRC and GRF .mot (a 100 Hz excerpt of ``tests/data/subject01_walk1_grf_4s.mot``)
read by ``inspect``; rig data read by ``identify rig``; and the option values of ``gait`` and ``simulate``.
Mutations: truncation, bit flips, byte changes, inserted binary junk, deleted spans and lines, number cells
replaced by NaN/inf/huge/tiny values or text, re-encodings (UTF-16, latin-1, BOM, CRLF), and for Parquet and
C3D also typed cells (float32 NaN/inf/huge in C3D point data, string columns in Parquet).

The contract (docs/cli.md), for one in-process ``packmj.cli.main(argv)`` run in a fresh working folder:

- it returns 0 with its outputs written (and nothing else new: no temporaries, nothing on stderr), or
- it returns 2 (argparse's usage errors: ``SystemExit(2)``) with EXACTLY ONE stderr line, starting
  ``packmj: error: ``, and no new file anywhere in the working folder (no partial output, no ``.NAME.*.tmp``);
- no exception escapes ``main`` (a traceback is a violation);
- the input files are byte-identical afterwards;
- no ``MUJOCO_LOG.TXT`` in the working folder (the run's cwd).

stderr is captured at the file-descriptor level (``capfd``: C-library output counts). Each test runs its
hypothesis loop inside the test body (fresh temporary folders per example, no function-scoped fixture reused
across examples). Default run: ``DEFAULT_EXAMPLES`` (>= 500 cases in all, well under 60 s on 2 cores); the
``slow``-marked variants run ``SLOW_FACTOR`` times as many (>= 5000). ``derandomize=True``: the same cases
every run (CI), no example database.
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import tempfile
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import packmj as pm
from packmj.cli import main

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"

DEFAULT_EXAMPLES = {  # cases per test in the default run (~0.03-0.5 s each); the slow variants run 10x
    "trunk_csv": 100,
    "trunk_parquet": 70,
    "pack": 110,
    "marker_map": 70,
    "c3d_lab": 70,
    "c3d_walking2": 5,
    "trc": 30,
    "grf_mot": 15,
    "rig": 8,
    "gait_options": 40,
    "simulate_options": 40,
}
SLOW_FACTOR = 10
assert sum(DEFAULT_EXAMPLES.values()) >= 500
assert SLOW_FACTOR * sum(DEFAULT_EXAMPLES.values()) >= 5000

MODES = ["default", pytest.param("slow", marks=pytest.mark.slow)]


# ----------------------------------------------------------------------------------------------- valid inputs
@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return make_base(tmp_path_factory.mktemp("fuzz_base"))


def make_base(d: Path) -> dict:
    """Valid inputs, made once in folder d: {name: Path}. Made with d as the cwd (nothing stray elsewhere)."""
    old = os.getcwd()
    os.chdir(d)
    try:
        shutil.copy(REPO / "models" / "default_pack.toml", d / "pack.toml")
        table = pm.walking_trunk_motion(n_cycles=1).table()
        table.to_csv(d / "trunk.csv", index=False)
        table.to_parquet(d / "trunk.parquet")
        assert main(["synth", "--pack", "pack.toml", "--out", "lab", "--cycles", "3", "--quiet"]) == 0
        assert main(["rig", "simulate", "pack.toml", "--out", "rig.csv", "--periods", "2", "--rate", "100",
                     "--runs", "1:10,2:10,4:5"]) == 0
        _write_trc(d / "lab" / "trial.c3d", d / "trial.trc")
        _write_grf_excerpt(DATA / "subject01_walk1_grf_4s.mot", d / "grf.mot")
        # the lab's map without its [events] source = "c3d" (a TRC has no EVENT group)
        text = (d / "lab" / "markers.toml").read_text(encoding="utf-8")
        (d / "trc_markers.toml").write_text(text.split("[events]")[0], encoding="utf-8")
        shutil.copy(DATA / "walking2.c3d", d / "walking2.c3d")
    finally:
        os.chdir(old)
    return {"dir": d, "pack": d / "pack.toml", "trunk_csv": d / "trunk.csv", "trunk_parquet": d / "trunk.parquet",
            "c3d": d / "lab" / "trial.c3d", "markers": d / "lab" / "markers.toml",
            "lab_pack": d / "lab" / "pack.toml", "rig": d / "rig.csv", "trc": d / "trial.trc",
            "trc_markers": d / "trc_markers.toml", "grf": d / "grf.mot", "walking2": d / "walking2.c3d",
            "table": table}


def _write_trc(c3d_path: Path, out: Path) -> None:
    import ezc3d

    c = ezc3d.c3d(str(c3d_path))
    labels = c["parameters"]["POINT"]["LABELS"]["value"]
    rate = float(c["parameters"]["POINT"]["RATE"]["value"][0])
    pts = c["data"]["points"][:3]
    k, n = pts.shape[1], pts.shape[2]
    lines = ["PathFileType\t4\t(X/Y/Z)\ttrial.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:.2f}\t{rate:.2f}\t{n}\t{k}\tmm\t{rate:.2f}\t1\t{n}",
             "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
             "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(k) for a in "XYZ"), ""]
    for i in range(n):
        cells = [str(i + 1), f"{i / rate:.3f}"] + [f"{v:.3f}" for j in range(k) for v in pts[:, j, i]]
        lines.append("\t".join(cells) + "\t")
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_grf_excerpt(mot: Path, out: Path) -> None:
    """Every 6th row (600 -> 100 Hz) of the OpenSim GRF file: the same format, a sixth of the size."""
    src = mot.read_text(encoding="utf-8").splitlines(keepends=True)
    end = next(i for i, line in enumerate(src) if line.strip() == "endheader")
    body = src[end + 2:][::6]
    head = [re.sub(r"^datarows \d+", f"datarows {len(body)}", line) for line in src[:end + 2]]
    out.write_text("".join(head + body), encoding="utf-8")


# ------------------------------------------------------------------------------------------------- mutations
NUMBER = re.compile(rb"(?<![A-Za-z_])-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")
BAD_CELLS = [b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e308", b"-1e308", b"1e400", b"1e-308",
             b"5e-324", b"1e-300", b"0", b"-0", b"0.0", b"1e300", b"-1e300", b"99999999999999999999999999",
             b"abc", b"", b" ", b"1,5", b"0x1F", b"\xc3\xa9", b"\xe9", b"\x00", b"true", b"\"3\"", b"[1, 2]",
             b"{}", b"1e", b"--1", b"1..2", b"\xff\xfe"]
JUNK = [b"\x00", b"\xff", b"\xff\xfe", b"\xfe\xff", b"\x80\x81\x82", b"\xc3\x28", b"\xed\xa0\x80", b"\x1b[31m",
        b"\r", b"\n\n\n", b"\t", b"\x00" * 64, b"\xef\xbb\xbf", b"=", b"[", b"]]", b"\"", b"'''", b"#", b","]


def _pos(n: int):
    """A position in [0, n): anywhere, or near the start (headers, parameter sections) or the end."""
    n = max(n, 1)
    return st.one_of(st.integers(0, n - 1), st.integers(0, min(n - 1, 600)),
                     st.integers(max(0, n - 64), n - 1))


@st.composite
def text_mutation(draw, data: bytes):
    """One mutation of a text file's bytes, as (description, new bytes)."""
    n = len(data)
    kind = draw(st.sampled_from(["truncate", "bitflip", "setbyte", "insert", "delete", "number", "numbers",
                                 "utf16", "latin1", "bom", "crlf", "dropline", "dupline", "swaplines", "empty",
                                 "binary"]))
    if kind == "truncate":
        i = draw(_pos(n))
        return f"truncate at {i}", data[:i]
    if kind == "bitflip":
        out = bytearray(data)
        flips = draw(st.lists(st.tuples(_pos(n), st.integers(0, 7)), min_size=1, max_size=4))
        for i, b in flips:
            out[i] ^= 1 << b
        return f"bit flips {flips}", bytes(out)
    if kind == "setbyte":
        i, v = draw(_pos(n)), draw(st.integers(0, 255))
        return f"byte {i} := {v:#04x}", data[:i] + bytes([v]) + data[i + 1:]
    if kind == "insert":
        i = draw(_pos(n))
        junk = draw(st.one_of(st.sampled_from(JUNK), st.binary(min_size=1, max_size=16)))
        return f"insert {junk!r} at {i}", data[:i] + junk + data[i:]
    if kind == "delete":
        i = draw(_pos(n))
        k = draw(st.integers(1, 64))
        return f"delete [{i}:{i + k}]", data[:i] + data[i + k:]
    if kind in ("number", "numbers"):
        matches = list(NUMBER.finditer(data))
        if not matches:
            return "unchanged", data
        picks = draw(st.lists(st.integers(0, len(matches) - 1), min_size=1,
                              max_size=1 if kind == "number" else 6, unique=True))
        cells = [draw(st.one_of(st.sampled_from(BAD_CELLS),
                                st.floats(allow_nan=True, allow_infinity=True).map(lambda x: repr(x).encode()),
                                st.floats(-1e-6, 1e-6).map(lambda x: repr(x).encode())))
                 for _ in picks]
        out = data
        for j, cell in sorted(zip(picks, cells), reverse=True):
            m = matches[j]
            out = out[:m.start()] + cell + out[m.end():]
        return f"numbers {[(matches[j].group(), c) for j, c in zip(picks, cells)]}", out
    if kind == "utf16":
        return "utf-16", data.decode("utf-8", "replace").encode(draw(st.sampled_from(["utf-16", "utf-16-be"])))
    if kind == "latin1":
        i = draw(_pos(n))
        return f"latin-1 e-acute at {i}", data[:i] + "é".encode("latin-1") + data[i:]
    if kind == "bom":
        return "utf-8 BOM", b"\xef\xbb\xbf" + data
    if kind == "crlf":
        return "CRLF", data.replace(b"\n", b"\r\n")
    lines = data.splitlines(keepends=True)
    if kind in ("dropline", "dupline", "swaplines") and len(lines) >= 2:
        i = draw(st.one_of(st.integers(0, len(lines) - 1), st.integers(0, min(len(lines) - 1, 12))))
        if kind == "dropline":
            return f"drop line {i}", b"".join(lines[:i] + lines[i + 1:])
        if kind == "dupline":
            return f"duplicate line {i}", b"".join(lines[:i + 1] + lines[i:])
        j = draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
        return f"swap lines {i}, {j}", b"".join(lines)
    if kind == "empty":
        return "empty", b""
    junk = draw(st.binary(min_size=1, max_size=256))
    return f"binary junk {junk[:32]!r}...", junk


@st.composite
def binary_mutation(draw, data: bytes, float_region: tuple[int, int] | None = None):
    """One mutation of a binary file's bytes (C3D, Parquet): truncation, bit flips, bytes, junk, deleted spans,
    float32 NaN/inf/huge/tiny written into ``float_region`` (4-byte aligned)."""
    n = len(data)
    kind = draw(st.sampled_from(["truncate", "bitflip", "setbyte", "insert", "delete", "float", "zeros", "empty"]
                                + (["float", "float"] if float_region else [])))
    if kind == "truncate":
        i = draw(_pos(n))
        return f"truncate at {i}", data[:i]
    if kind == "bitflip":
        out = bytearray(data)
        flips = draw(st.lists(st.tuples(_pos(n), st.integers(0, 7)), min_size=1, max_size=8))
        for i, b in flips:
            out[i] ^= 1 << b
        return f"bit flips {flips}", bytes(out)
    if kind == "setbyte":
        changes = draw(st.lists(st.tuples(_pos(n), st.integers(0, 255)), min_size=1, max_size=4))
        out = bytearray(data)
        for i, v in changes:
            out[i] = v
        return f"bytes {changes}", bytes(out)
    if kind == "insert":
        i = draw(_pos(n))
        junk = draw(st.one_of(st.sampled_from(JUNK), st.binary(min_size=1, max_size=32)))
        return f"insert {junk!r} at {i}", data[:i] + junk + data[i:]
    if kind == "delete":
        i = draw(_pos(n))
        k = draw(st.integers(1, 512))
        return f"delete [{i}:{i + k}]", data[:i] + data[i + k:]
    if kind == "float":
        lo, hi = float_region or (0, n)
        vals = draw(st.lists(st.tuples(st.integers(lo // 4, max(lo // 4, hi // 4 - 1)),
                                       st.sampled_from([float("nan"), float("inf"), -float("inf"), 3.4e38,
                                                        -3.4e38, 1e-45, 0.0, 1e30, -1.0])),
                             min_size=1, max_size=16))
        out = bytearray(data)
        for i, v in vals:
            if 4 * i + 4 <= n:
                out[4 * i:4 * i + 4] = struct.pack("<f", v)
        return f"float32 {vals}", bytes(out)
    if kind == "zeros":
        i = draw(_pos(n))
        k = draw(st.integers(1, 4096))
        return f"zeros [{i}:{i + k}]", data[:i] + b"\x00" * min(k, n - i) + data[i + k:]
    return "empty", b""


@st.composite
def parquet_table_mutation(draw, table: pd.DataFrame):
    """A Parquet table whose cells or columns are mutated (typed: values, dtypes, names), as (description, bytes)."""
    import io

    df = table.copy()
    kind = draw(st.sampled_from(["cells", "text_column", "drop_column", "rename", "extra_column", "rows",
                                 "int_column", "reverse"]))
    cols = list(df.columns)
    desc = kind
    if kind == "cells":
        picks = draw(st.lists(st.tuples(st.integers(0, len(df) - 1), st.sampled_from(cols),
                                        st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e-308, 5e-324,
                                                         0.0, 1e300, 1e30])), min_size=1, max_size=6))
        for i, c, v in picks:
            df.loc[i, c] = v
        desc = f"cells {picks}"
    elif kind == "text_column":
        c = draw(st.sampled_from(cols))
        df[c] = df[c].astype(str)
        i = draw(st.integers(0, len(df) - 1))
        df.loc[i, c] = draw(st.sampled_from(["abc", "", "nan", "1,5", "é"]))
        desc = f"column {c} as text, row {i} changed"
    elif kind == "drop_column":
        c = draw(st.sampled_from(cols))
        df = df.drop(columns=[c])
        desc = f"drop {c}"
    elif kind == "rename":
        c = draw(st.sampled_from(cols))
        df = df.rename(columns={c: draw(st.sampled_from(["", "é", c.upper(), c + " ", "x"]))})
        desc = f"rename {c}"
    elif kind == "extra_column":
        df["extra"] = draw(st.sampled_from([np.nan, 1.0, "x"]))
    elif kind == "rows":
        k = draw(st.integers(0, len(df)))
        df = df.iloc[:k]
        desc = f"first {k} rows"
    elif kind == "int_column":
        c = draw(st.sampled_from(cols))
        df[c] = (df[c] * 1000).round().astype("int64")
        desc = f"column {c} as int64"
    else:
        df = df.iloc[::-1].reset_index(drop=True)
    buf = io.BytesIO()
    df.to_parquet(buf)
    return desc, buf.getvalue()


# -------------------------------------------------------------------------------------------------- contract
@dataclass
class Case:
    """One run: argv (relative paths inside the work folder), the input files to write there, the outputs a
    successful run must write."""
    argv: list[str]
    inputs: dict[str, bytes]
    outputs: tuple[str, ...] = ()
    desc: str = ""

    def __repr__(self):
        sizes = {k: len(v) for k, v in self.inputs.items()}
        return f"Case(packmj {' '.join(self.argv)!s}; inputs {sizes}; mutation: {self.desc[:300]})"


def _listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


def _dump_case(case: Case, d: Path) -> None:
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    for name, data in case.inputs.items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(data)
    (d / "case.txt").write_text(repr(case) + "\n", encoding="utf-8")


def violation(case: Case, capfd) -> str | None:
    """Run ``case`` in a fresh temporary work folder (the cwd); None if the contract holds, else what broke."""
    if os.environ.get("PACKMJ_FUZZ_LAST"):  # a crash (segfault) leaves its case here: PACKMJ_FUZZ_LAST=DIR
        _dump_case(case, Path(os.environ["PACKMJ_FUZZ_LAST"]))
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="packmj_fuzz_") as tmp:
        work = Path(tmp)
        (work / "out").mkdir()
        for name, data in case.inputs.items():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            (work / name).write_bytes(data)
        before = _listing(work)
        os.chdir(work)
        capfd.readouterr()
        try:
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    code = main(case.argv)
            except SystemExit as e:  # argparse's usage errors
                code = e.code
            except BaseException:  # noqa: BLE001 - any exception escaping main is the violation
                capfd.readouterr()
                return "exception escaped main:\n" + "\n".join(traceback.format_exc().splitlines()[-24:])
            err = capfd.readouterr().err
            # a Python warning that reaches warnings.showwarning is a stderr line of the real program
            err += "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)
        finally:
            os.chdir(old)
        after = _listing(work)
        new = after - before
        problems = []
        for name, data in case.inputs.items():
            if not (work / name).is_file() or (work / name).read_bytes() != data:
                problems.append(f"input {name} changed")
        if "MUJOCO_LOG.TXT" in after:
            problems.append("MUJOCO_LOG.TXT in the working folder")
        if any(re.search(r"(^|/)\..*\.tmp$", p) for p in after):
            problems.append(f"temporary files left: {sorted(p for p in after if p.endswith('.tmp'))}")
        if before - after:
            problems.append(f"files removed: {sorted(before - after)}")
        if code == 0:
            missing = [o for o in case.outputs if not (work / o).is_file()]
            if missing:
                problems.append(f"exit 0 but outputs missing: {missing}")
            extra = new - set(case.outputs)
            if extra:
                problems.append(f"exit 0 but unexpected new files: {sorted(extra)}")
            if err.strip():
                problems.append(f"exit 0 but stderr: {err!r}")
        elif code == 2:
            lines = err.strip("\n").splitlines()
            if len(lines) != 1 or not lines[0].startswith("packmj: error: "):
                problems.append(f"exit 2 but stderr is not one 'packmj: error: ' line: {err!r}")
            if new:
                problems.append(f"exit 2 but new files: {sorted(new)}")
        else:
            problems.append(f"exit code {code!r}; stderr {err!r}")
    return "; ".join(problems) or None


STRATEGIES = {}  # name -> function(base) -> strategy of Case (for running the cases outside pytest)


def fuzz(cases, n: int, capfd) -> None:
    """Run hypothesis over ``cases`` (a strategy of Case) for n examples; each must keep the contract."""

    @settings(max_examples=n, deadline=None, derandomize=True, database=None, print_blob=False,
              phases=[Phase.explicit, Phase.generate],  # no shrinking: the case says its mutation
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                     HealthCheck.data_too_large, HealthCheck.filter_too_much])
    @given(cases)
    def run(case: Case):
        v = violation(case, capfd)
        assert v is None, f"packmj {' '.join(case.argv)}  [{case.desc}]\n{v}"

    run()


def examples(name: str, mode: str) -> int:
    return DEFAULT_EXAMPLES[name] * (SLOW_FACTOR if mode == "slow" else 1)


def _case(argv, inputs, outputs=(), desc=""):
    return Case(argv=argv, inputs=inputs, outputs=tuple(outputs), desc=desc)


def _read(base, key) -> bytes:
    return base[key].read_bytes()


# ---------------------------------------------------------------------------------------------------- tests
SIM = ["--engine", "analytic", "--quiet"]


def cases_trunk_csv(base):
    pack, table = _read(base, "pack"), _read(base, "trunk_csv")
    cases = text_mutation(table).map(lambda m: _case(
        ["simulate", "trunk.csv", "--pack", "pack.toml", "--out", "out/o.csv", *SIM],
        {"trunk.csv": m[1], "pack.toml": pack}, ["out/o.csv"], m[0]))
    return cases


STRATEGIES["trunk_csv"] = cases_trunk_csv


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_trunk_table_csv(base, capfd, mode):
    fuzz(cases_trunk_csv(base), examples("trunk_csv", mode), capfd)


def cases_trunk_parquet(base):
    pack, table = _read(base, "pack"), _read(base, "trunk_parquet")
    muts = st.one_of(binary_mutation(table), parquet_table_mutation(base["table"]))
    cases = muts.map(lambda m: _case(
        ["simulate", "trunk.parquet", "--pack", "pack.toml", "--out", "out/o.csv", *SIM],
        {"trunk.parquet": m[1], "pack.toml": pack}, ["out/o.csv"], m[0]))
    return cases


STRATEGIES["trunk_parquet"] = cases_trunk_parquet


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_trunk_table_parquet(base, capfd, mode):
    fuzz(cases_trunk_parquet(base), examples("trunk_parquet", mode), capfd)


def cases_pack(base):
    pack, table = _read(base, "pack"), _read(base, "trunk_csv")
    cases = text_mutation(pack).map(lambda m: _case(
        ["simulate", "trunk.csv", "--pack", "pack.toml", "--out", "out/o.csv", *SIM],
        {"trunk.csv": table, "pack.toml": m[1]}, ["out/o.csv"], m[0]))
    return cases


STRATEGIES["pack"] = cases_pack


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_pack_file(base, capfd, mode):
    fuzz(cases_pack(base), examples("pack", mode), capfd)


def cases_marker_map(base):
    c3d, mm, pack = _read(base, "c3d"), _read(base, "markers"), _read(base, "lab_pack")
    cases = text_mutation(mm).map(lambda m: _case(
        ["inspect", "trial.c3d", "--markers", "markers.toml", "--pack", "pack.toml"],
        {"trial.c3d": c3d, "markers.toml": m[1], "pack.toml": pack}, (), m[0]))
    return cases


STRATEGIES["marker_map"] = cases_marker_map


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_marker_map(base, capfd, mode):
    fuzz(cases_marker_map(base), examples("marker_map", mode), capfd)


def _c3d_data_region(path: Path) -> tuple[int, int]:
    """The point data block of a C3D (header word 1: first parameter block; word 9: first data block)."""
    head = path.read_bytes()[:512]
    data_block = struct.unpack("<H", head[16:18])[0]
    return 512 * (data_block - 1), path.stat().st_size


def cases_c3d_lab(base):
    c3d, mm = _read(base, "c3d"), _read(base, "markers")
    cases = binary_mutation(c3d, _c3d_data_region(base["c3d"])).map(lambda m: _case(
        ["inspect", "trial.c3d", "--markers", "markers.toml"], {"trial.c3d": m[1], "markers.toml": mm}, (), m[0]))
    return cases


STRATEGIES["c3d_lab"] = cases_c3d_lab


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_c3d_virtual_lab(base, capfd, mode):
    fuzz(cases_c3d_lab(base), examples("c3d_lab", mode), capfd)


def cases_c3d_walking2(base):
    c3d = _read(base, "walking2")
    cases = binary_mutation(c3d, _c3d_data_region(base["walking2"])).map(lambda m: _case(
        ["inspect", "walking2.c3d"], {"walking2.c3d": m[1]}, (), m[0]))
    return cases


STRATEGIES["c3d_walking2"] = cases_c3d_walking2


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_c3d_walking2(base, capfd, mode):
    fuzz(cases_c3d_walking2(base), examples("c3d_walking2", mode), capfd)


def cases_trc(base):
    trc, mm = _read(base, "trc"), _read(base, "trc_markers")
    cases = text_mutation(trc).map(lambda m: _case(
        ["inspect", "trial.trc", "--markers", "markers.toml"], {"trial.trc": m[1], "markers.toml": mm}, (), m[0]))
    return cases


STRATEGIES["trc"] = cases_trc


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_trc(base, capfd, mode):
    fuzz(cases_trc(base), examples("trc", mode), capfd)


def cases_grf_mot(base):
    trc, mm, grf = _read(base, "trc"), _read(base, "trc_markers"), _read(base, "grf")
    cases = text_mutation(grf).map(lambda m: _case(
        ["inspect", "trial.trc", "--markers", "markers.toml", "--grf", "grf.mot"],
        {"trial.trc": trc, "markers.toml": mm, "grf.mot": m[1]}, (), m[0]))
    return cases


STRATEGIES["grf_mot"] = cases_grf_mot


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_grf_mot(base, capfd, mode):
    fuzz(cases_grf_mot(base), examples("grf_mot", mode), capfd)


def cases_rig(base):
    rig = _read(base, "rig")
    zeroed = _zero_rig_channels(rig)
    muts = st.one_of(text_mutation(rig), st.just(("accelerations and forces all zero", zeroed)))
    cases = muts.map(lambda m: _case(
        ["identify", "rig", "rig.csv", "--out", "out/id.toml"], {"rig.csv": m[1]},
        ["out/id.toml", "out/id.json", "out/id.txt"], m[0]))
    return cases


STRATEGIES["rig"] = cases_rig


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_rig_data(base, capfd, mode):
    fuzz(cases_rig(base), examples("rig", mode), capfd)


def _zero_rig_channels(rig: bytes) -> bytes:
    """The rig file with acc_mannequin, acc_pack and load_cell all 0 (header kept)."""
    out = []
    for line in rig.decode().splitlines(keepends=True):
        if line.startswith(("#", "run,")):
            out.append(line)
        else:
            cells = line.rstrip("\n").split(",")
            out.append(",".join(cells[:5] + ["0", "0", "0"]) + "\n")
    return "".join(out).encode()


# option values: the edge cases that are cheap to run (a valid but large value, e.g. 20000 strides, would write
# a million rows: that is the 'huge input' benchmark's job, not the fuzz suite's)
OPTION_VALUES = st.one_of(
    st.sampled_from(["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e400", "1e-308", "5e-324", "0", "-0", "-1",
                     "-5", "1e9", "1e100", "abc", "", " ", "1,5", "0x10", "é", "\x00", "1e", "--", "-x", "2.5.1",
                     "1_000", "+3", " 2 ", "١", "½"]),
    st.integers(-3, 6).map(str),
    st.floats(0.0, 6.0).map(repr),
    st.floats(1e-12, 1e-3).map(repr),
    st.text(max_size=8))

GAIT_OPTIONS = {"--cycles": st.integers(1, 3).map(str), "--speed": st.floats(0.2, 3.0).map(repr),
                "--step-frequency": st.floats(1.0, 3.5).map(repr),
                "--vertical-excursion": st.floats(0.0, 0.1).map(repr), "--rate": st.floats(1.0, 300.0).map(repr)}


@st.composite
def gait_argv(draw):
    argv = ["gait", "out/g.csv"]
    for opt, valid in GAIT_OPTIONS.items():
        choice = draw(st.sampled_from(["omit", "valid", "weird"]))
        if choice != "omit":
            argv += [opt, draw(valid if choice == "valid" else OPTION_VALUES)]
    return argv


def cases_gait_options(base):
    cases = gait_argv().map(lambda a: _case(a, {}, ["out/g.csv"], "options"))
    return cases


STRATEGIES["gait_options"] = cases_gait_options


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_gait_options(base, capfd, mode):
    fuzz(cases_gait_options(base), examples("gait_options", mode), capfd)


@st.composite
def simulate_argv(draw):
    argv = ["simulate", "trunk.csv", "--pack", "pack.toml", "--out", "out/o.csv", "--quiet"]
    argv += ["--engine", draw(st.one_of(st.sampled_from(["analytic", "analytic", "mujoco"]), OPTION_VALUES))]
    if draw(st.booleans()):
        argv += ["--dt-max", draw(st.one_of(st.sampled_from(["0.001", "0.01", "0.005"]), OPTION_VALUES))]
    if draw(st.booleans()):
        argv += ["--steady-state"]
        if draw(st.booleans()):
            argv += ["--steady-method", draw(st.one_of(st.sampled_from(["shooting", "paper"]), OPTION_VALUES))]
    return argv


def cases_simulate_options(base):
    pack, table = _read(base, "pack"), _read(base, "trunk_csv")
    cases = simulate_argv().map(lambda a: _case(a, {"trunk.csv": table, "pack.toml": pack}, ["out/o.csv"],
                                                "options"))
    return cases


STRATEGIES["simulate_options"] = cases_simulate_options


@pytest.mark.parametrize("mode", MODES)
def test_fuzz_simulate_options(base, capfd, mode):
    fuzz(cases_simulate_options(base), examples("simulate_options", mode), capfd)
