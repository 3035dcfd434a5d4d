"""Real files from other labs with no marker map (docs/corpus.md): each row of the corpus table is what replay and
inspect find, BTS replays from its plates, the files that are not walking are refused in one line with their up
axis, and a map written by inspect replays exactly as no map."""

import json
import re
from pathlib import Path

import pandas as pd
import pytest
from datafiles import ROOT, VENDORED, gait_file

from packmj.cli import main
from packmj.lab.markermap import MarkerMap
from packmj.workflows.inspection import inspect_trial

CORPUS = ROOT / "docs" / "corpus.md"
GRF_15S = "opensim_gait2354_subject01_walk1/subject01_walk1_grf_15s.mot"


def corpus_rows() -> list[dict]:
    """The corpus table of docs/corpus.md, one dict per file."""
    text = CORPUS.read_text(encoding="utf-8")
    head = "| file | vendor / protocol | trunk set | up | forward | events | cycles | replay |"
    lines = text[text.index(head):].splitlines()[2:]
    rows = []
    for line in lines:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        file, grf = cells[0].split(" + ")[0].replace(" (vendored)", ""), "--grf" in cells[0]
        rows.append(dict(file=file, vendored="(vendored)" in cells[0], grf=grf, trunk_set=cells[2], up=cells[3],
                         forward=cells[4], events=cells[5], cycles=int(cells[6]), replay=cells[7]))
    return rows


ROWS = corpus_rows()


def test_the_table_lists_every_real_file():
    """Every real trial of ../shared/data/gait (when present) and of tests/data has a row."""
    listed = {Path(r["file"]).name for r in ROWS}
    assert {p.name for p in VENDORED.glob("*.c3d")} <= listed
    for r in ROWS:
        assert r["vendored"] == (VENDORED / Path(r["file"]).name).is_file(), r["file"]
    from datafiles import SHARED_GAIT
    if SHARED_GAIT.is_dir():
        assert {p.name for p in SHARED_GAIT.glob("*/*") if p.suffix in (".c3d", ".trc")} == listed


def _marks(row):
    return [] if row["vendored"] else [pytest.mark.shared]


@pytest.mark.parametrize("row", [pytest.param(r, id=Path(r["file"]).name, marks=_marks(r)) for r in ROWS])
def test_corpus_row_is_true(row):
    path = gait_file(row["file"])
    ins = inspect_trial(path, MarkerMap(), grf=gait_file(GRF_15S) if row["grf"] else None)
    f = ins.findings
    assert f["matched"].trunk_set == row["trunk_set"]
    assert (f["lab_up"], f["lab_forward"]) == (row["up"], row["forward"])
    assert len(ins.cycles) == row["cycles"]
    if row["replay"] == "replays":
        assert ins.replayable and ins.trial.event_source == row["events"]
    elif row["replay"] == "no walking":
        assert ins.trial is None and "no walking: trunk travel" in ins.refusal and row["events"] == "-"
        assert not f["walking"].walking
    else:
        assert row["replay"] == "no full left gait cycle" and ins.trial is not None
        assert ins.trial.event_source == row["events"] and "no full left gait cycle" in ins.refusal


@pytest.mark.shared
def test_bts_replays_a_cycle_from_its_plates_without_a_map(tmp_path, capsys):
    out = tmp_path / "bts"
    pack = ROOT / "models" / "default_pack.toml"
    assert main(["replay", str(gait_file("ezc3d_testfiles/BTS.c3d")), "--pack", str(pack), "--out", str(out),
                 "--quiet"]) == 0
    t = json.loads((out / "summary.json").read_text())["trials"][0]
    assert t["trunk_set"] == "davis" and (t["lab"]["up"], t["lab"]["forward"]) == ("+Y", "+X")
    assert t["event_source"] == "forceplate" and len(t["cycles"]) >= 1
    c = t["cycles"][0]
    hs = [e for e in t["events"] if e["kind"] == "heel_strike" and e["side"] == "left"]
    # the cycle runs from one plate's heel strike to another's
    assert {e["source"] for e in hs} == {"forceplate"}
    assert [round(e["time_s"], 6) for e in hs][:2] == [round(c["start_s"], 6), round(c["end_s"], 6)]
    assert 0.8 < c["duration_s"] < 1.3
    assert "trunk davis" in capsys.readouterr().out


@pytest.mark.shared
@pytest.mark.parametrize("name,up", [("FP_Type1.c3d", "+Y"), ("Vicon.c3d", "+Z"), ("read_NOTworking2.c3d", "+Z")])
def test_not_walking_is_refused_in_one_line_with_its_up_axis(name, up, tmp_path, capsys):
    out = tmp_path / "out"
    pack = ROOT / "models" / "default_pack.toml"
    assert main(["replay", str(gait_file(f"ezc3d_testfiles/{name}")), "--pack", str(pack), "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    m = re.search(r"no walking: trunk travel (\d+\.\d+) m in (\d+\.\d) s", err)
    assert m and float(m.group(1)) < 0.1
    assert f"up {up} (" in err
    assert not out.exists()


@pytest.mark.parametrize("row", [pytest.param(r, id=Path(r["file"]).name, marks=_marks(r))
                                 for r in ROWS if r["replay"] != "no walking"])
def test_the_written_map_replays_exactly_as_no_map(row, tmp_path, capsys):
    trial = str(gait_file(row["file"]))
    grf = ["--grf", str(gait_file(GRF_15S))] if row["grf"] else []
    pack = str(ROOT / "models" / "default_pack.toml")
    mp = tmp_path / "map.toml"
    assert main(["inspect", trial, *grf, "--write-map", str(mp)]) == 0
    printed = capsys.readouterr().out
    assert "trunk set:" in printed and "lab axes:" in printed and f"wrote {mp}" in printed
    assert main(["replay", trial, *grf, "--pack", pack, "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert main(["replay", trial, *grf, "--pack", pack, "--markers", str(mp), "--out", str(tmp_path / "b"),
                 "--quiet"]) == 0
    for name in ("timeseries.csv", "cycles.csv"):
        a, b = (pd.read_csv(tmp_path / d / name) for d in "ab")
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    sa, sb = (json.loads((tmp_path / d / "summary.json").read_text())["trials"][0] for d in "ab")
    for key in ("trunk_set", "trunk_markers", "event_source", "events", "cycles", "span_s"):
        assert sa[key] == sb[key], key
    assert (sa["lab"]["up"], sa["lab"]["forward"]) == (sb["lab"]["up"], sb["lab"]["forward"])


@pytest.mark.parametrize("row", [pytest.param(r, id=Path(r["file"]).name, marks=_marks(r)) for r in ROWS])
def test_inspect_prints_its_findings_for_every_corpus_file(row, capsys):
    grf = ["--grf", str(gait_file(GRF_15S))] if row["grf"] else []
    assert main(["inspect", str(gait_file(row["file"])), *grf]) == 0
    out = capsys.readouterr().out
    assert f"trunk set:  {row['trunk_set']}:" in out and f"up {row['up']}, forward {row['forward']}" in out
    assert out.rstrip().splitlines()[-1].startswith("replay: ")
    if row["replay"] == "no walking":
        assert "walking:    no:" in out and "no walking: trunk travel" in out
