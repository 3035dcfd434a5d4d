"""Long trials as C3D (issue 12): more than 255 gait events and more than 65535 frames write and read back.

The C3D limits (docs/c3d-long-trials.md): a parameter dimension is one byte (255 entries), the header frame fields
and POINT:FRAMES are 16-bit. ezc3d alone must read what packmj writes; packmj must read back all of it.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from packmj.cli import main as cli_main
from packmj.lab.c3d import read_c3d, write_c3d
from packmj.lab.events import GaitEvent
from packmj.lab.mocap import MarkerTrial

RATE = 100.0
#: EVENT TIMES are float32 seconds within the minute: ~4 microseconds at 60 s.
EVENT_TIME_TOL_S = 1e-5


def walker(n: int, first_frame: int = 1, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Time axis and (n, k, 3) positions in m of k markers walking along x (a person's spread), with a gap."""
    t = (first_frame - 1) / RATE + np.arange(n) / RATE
    xyz = np.stack([np.stack([1.2 * t + 0.2 * j, 0.15 * np.sin(2 * np.pi * t + j), 1.0 + 0.3 * j + 0 * t], -1)
                    for j in range(k)], axis=1)
    xyz[100:105, 1] = np.nan
    xyz[-3:, k - 1] = np.nan
    return t, xyz


def gait_events(t: np.ndarray, n_events: int) -> tuple[GaitEvent, ...]:
    """n_events alternating left/right heel strikes and toe offs spread over the trial, on frame times."""
    frames = np.linspace(10, len(t) - 10, n_events).round().astype(int)
    return tuple(GaitEvent(time_s=float(t[f]), side=("left", "right")[i % 2],
                           kind=("heel_strike", "toe_off")[(i // 2) % 2], source="c3d")
                 for i, f in enumerate(frames))


def trial(n: int, n_events: int = 0, first_frame: int = 1) -> MarkerTrial:
    t, xyz = walker(n, first_frame)
    return MarkerTrial(path=Path("long.c3d"), rate_hz=RATE, time_s=t, first_frame=first_frame,
                       labels=("M1", "M2", "M3"), xyz_m=xyz, units="m", events=gait_events(t, n_events))


def assert_same_events(got, want):
    assert len(got) == len(want)
    assert [(e.side, e.kind, e.source) for e in got] == [(e.side, e.kind, "c3d") for e in want]
    dt = np.abs(np.array([e.time_s for e in got]) - np.array([e.time_s for e in want]))
    assert dt.max() < EVENT_TIME_TOL_S
    # each event on the same frame
    assert [round(e.time_s * RATE) for e in got] == [round(e.time_s * RATE) for e in want]


def raw_header_frames(path: Path) -> tuple[int, int]:
    return struct.unpack_from("<HH", path.read_bytes(), 6)


def test_more_than_255_events_round_trip_and_ezc3d_reads_them(tmp_path):
    import ezc3d

    mt = trial(3000, n_events=700)  # 255 + 255 + 190: EVENT:TIMES, TIMES2, TIMES3
    path = tmp_path / "ev.c3d"
    write_c3d(path, mt)
    back = read_c3d(path)
    assert back.warnings == ()
    assert back.n_frames == 3000
    assert_same_events(back.events, mt.events)

    c = ezc3d.c3d(str(path))  # the file is well-formed C3D: ezc3d alone reads it
    ev = c["parameters"]["EVENT"]
    assert int(ev["USED"]["value"][0]) == 700
    assert np.asarray(ev["TIMES"]["value"]).shape == (2, 255)
    assert np.asarray(ev["TIMES2"]["value"]).shape == (2, 255)
    assert np.asarray(ev["TIMES3"]["value"]).shape == (2, 190)
    assert len(ev["LABELS3"]["value"]) == len(ev["CONTEXTS3"]["value"]) == 190
    assert "TIMES4" not in ev
    assert c["data"]["points"].shape == (4, 3, 3000)


def test_255_events_or_fewer_stay_in_the_event_group(tmp_path):
    import ezc3d

    mt = trial(1000, n_events=255)
    write_c3d(tmp_path / "e255.c3d", mt)
    ev = ezc3d.c3d(str(tmp_path / "e255.c3d"))["parameters"]["EVENT"]
    assert np.asarray(ev["TIMES"]["value"]).shape == (2, 255) and "TIMES2" not in ev
    assert_same_events(read_c3d(tmp_path / "e255.c3d").events, mt.events)


def test_more_than_65535_frames_round_trip_with_exact_count_and_time_axis(tmp_path):
    import ezc3d

    n = 70_000
    mt = trial(n, n_events=300)
    path = tmp_path / "long.c3d"
    write_c3d(path, mt)
    assert raw_header_frames(path) == (1, 65535)  # 16-bit header: last frame clipped, as vendors do

    back = read_c3d(path)
    assert back.warnings == ()  # a correctly written long file: no disagreeing counts
    assert back.n_frames == n and back.first_frame == 1
    np.testing.assert_array_equal(back.time_s, mt.time_s)
    assert back.time_s[-1] == pytest.approx((n - 1) / RATE)
    np.testing.assert_allclose(back.xyz_m, mt.xyz_m, atol=1e-6)  # float32 mm; the gaps (NaN) where they were
    assert np.isnan(back.xyz_m[-1, 2]).all() and np.isfinite(back.xyz_m[-4, 2]).all()
    assert_same_events(back.events, mt.events)

    c = ezc3d.c3d(str(path))  # ezc3d reads the file, the first 65535 frames (its 16-bit frame count)
    assert c["data"]["points"].shape[2] == 65535
    np.testing.assert_allclose(c["data"]["points"][:3, :, :65535].transpose(2, 1, 0)[:200],
                               mt.xyz_m[:200] * 1000, atol=1e-3)
    p = c["parameters"]
    assert float(p["POINT"]["LONG_FRAMES"]["value"][0]) == n
    assert list(p["TRIAL"]["ACTUAL_START_FIELD"]["value"]) == [1, 0]
    assert [int(v) & 0xFFFF for v in p["TRIAL"]["ACTUAL_END_FIELD"]["value"]] == [n & 0xFFFF, n >> 16]


def test_long_trial_starting_past_frame_65535_keeps_its_time_axis(tmp_path):
    mt = trial(2000, n_events=4, first_frame=70_001)  # starts at 700 s: beyond the header's 16-bit first frame
    write_c3d(tmp_path / "late.c3d", mt)
    back = read_c3d(tmp_path / "late.c3d")
    assert back.warnings == ()
    assert back.first_frame == 70_001 and back.n_frames == 2000
    np.testing.assert_allclose(back.time_s, mt.time_s, rtol=0, atol=1e-9)
    assert_same_events(back.events, mt.events)


def test_long_file_cut_short_says_so(tmp_path):
    n = 70_000
    path = tmp_path / "cut.c3d"
    write_c3d(path, trial(n))
    whole = path.read_bytes()
    path.write_bytes(whole[:-100 * 48 - 512])  # 48 bytes a frame (3 points): > 100 frames lost
    back = read_c3d(path)
    assert 65535 < back.n_frames < n - 100
    assert len(back.warnings) == 1
    assert back.warnings[0].startswith(f"cut.c3d: POINT:LONG_FRAMES says {n} and TRIAL:ACTUAL_START_FIELD/"
                                       f"ACTUAL_END_FIELD say frames 1-{n} ({n} frames) but the file holds "
                                       f"{back.n_frames} frames of point data")


def test_ezc3d_alone_long_file_is_read_from_the_data_present(tmp_path):
    """ezc3d writes a long file with POINT:FRAMES 65535 and no LONG_FRAMES/TRIAL: the data present is read, and
    the reader says where the count came from."""
    import ezc3d

    n = 66_000
    t, xyz = walker(n)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [RATE]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["M1", "M2", "M3"]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    pts = np.ones((4, 3, n))
    pts[:3] = np.nan_to_num(xyz).transpose(2, 1, 0)
    c["data"]["points"] = pts
    c.write(str(tmp_path / "ez.c3d"))
    back = read_c3d(tmp_path / "ez.c3d")
    assert back.n_frames == n
    assert any("POINT:FRAMES is 65535 (the 16-bit limit) with neither POINT:LONG_FRAMES nor TRIAL" in w
               and f"holds {n} frames" in w for w in back.warnings)
    np.testing.assert_allclose(back.xyz_m[-1, 0], xyz[-1, 0], atol=1e-6)


ROOT = Path(__file__).resolve().parents[1]
PACK = ROOT / "models" / "default_pack.toml"


def replay_synth(tmp_path: Path, out: Path):
    """read_c3d and `packmj replay` of a synth folder: (synth.json, the trial read, replay's summary.json)."""
    info = json.loads((out / "synth.json").read_text())
    trial_c3d = out / "trial.c3d"
    back = read_c3d(trial_c3d)
    assert back.n_frames == info["frames"]
    assert back.warnings == ()
    assert len(back.events) == len(info["events"])
    rep = tmp_path / "replay"
    assert cli_main(["replay", str(trial_c3d), "--pack", str(out / "pack.toml"), "--markers",
                     str(out / "markers.toml"), "--out", str(rep), "--engine", "analytic", "--quiet"]) == 0
    summary = json.loads((rep / "summary.json").read_text())
    return info, back, summary


def test_synth_300_cycles_writes_a_c3d_that_ezc3d_reads_and_replay_replays(tmp_path):
    import ezc3d

    cycles = 300
    out = tmp_path / "lab"
    assert cli_main(["synth", "--pack", str(PACK), "--out", str(out), "--cycles", str(cycles),
                     "--rate", "50"]) == 0  # 50 Hz keeps it quick
    info, back, summary = replay_synth(tmp_path, out)
    assert len(info["events"]) > 4 * 255  # EVENT:TIMES .. TIMES5
    c = ezc3d.c3d(str(tmp_path / "lab" / "trial.c3d"))
    assert c["data"]["points"].shape[2] == info["frames"]
    assert int(c["parameters"]["EVENT"]["USED"]["value"][0]) == len(info["events"])
    assert "TIMES5" in c["parameters"]["EVENT"]
    # The recorded strides are all whole left cycles (the warm-up and tail strides lie outside the recording);
    # replay may reject a cycle at each edge of the trial.
    assert cycles - 2 <= summary["cycles_total"] <= cycles


@pytest.mark.slow
def test_30_minute_synth_reads_back_exactly_and_replays(tmp_path):
    """30 min of walking at 100 Hz (~180,000 frames, ~7200 events), from the command line as a user would."""
    from packmj.cli import main
    from packmj.lab.events import GaitEvent

    cycles = 1800  # 1.0 s strides at 1.6 m/s: 30 min, ~180,000 frames at 100 Hz
    out = tmp_path / "lab"
    assert main(["synth", "--pack", str(PACK), "--out", str(out), "--cycles", str(cycles), "--speed", "1.6",
                 "--rate", "100"]) == 0
    truth_t = pd.read_csv(out / "truth.csv")["time_s"].to_numpy()  # the synthesised frame times
    info, back, summary = replay_synth(tmp_path, out)
    assert info["rate_hz"] == 100.0 and info["frames"] >= 180_000
    assert back.n_frames == info["frames"] == len(truth_t)
    np.testing.assert_allclose(back.time_s, truth_t, rtol=0, atol=1e-6)
    assert_same_events(back.events, [GaitEvent(**e) for e in info["events"]])
    assert raw_header_frames(out / "trial.c3d") == (1, 65535)
    assert cycles - 2 <= summary["cycles_total"] <= cycles
