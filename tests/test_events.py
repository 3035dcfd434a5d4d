"""Gait events from foot forces and from foot kinematics, against synthetic signals with analytically known events."""

import numpy as np
import pytest
from scipy.signal import find_peaks

from packmj.errors import PackmjError
from packmj.lab.events import (
    GaitEvent,
    describe_events,
    events_from_forces,
    events_kinematic,
    sort_events,
)

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
THR = 20.0


def trapezoid(t, contacts, peak=700.0, ramp=0.05):
    """Vertical force: for each (t_on, t_off) a trapezoid rising from 0 at t_on to peak at t_on + ramp, falling
    from peak at t_off - ramp to 0 at t_off. Threshold crossings at t_on + ramp*THR/peak and t_off - ramp*THR/peak."""
    fy = np.zeros_like(t)
    for a, b in contacts:
        fy += np.interp(t, [a, a + ramp, b - ramp, b], [0.0, peak, peak, 0.0], left=0.0, right=0.0)
    return fy


def forces(fy):
    return np.column_stack([0.1 * fy, fy, -0.05 * fy])


def times(events, side=None, kind=None):
    return np.array([e.time_s for e in events if (side is None or e.side == side) and (kind is None or e.kind == kind)])


# ---------------------------------------------------------------------------------------------------- forces

def test_trapezoid_onsets_offsets_within_one_sample():
    t = np.arange(0.0, 3.0, DT)
    contacts = [(0.3127, 0.9441), (1.4033, 2.0519)]
    fy = trapezoid(t, contacts)
    ev = events_from_forces(t, forces(fy), None, side="left")
    hs = [a + 0.05 * THR / 700.0 for a, _ in contacts]
    to = [b - 0.05 * THR / 700.0 for _, b in contacts]
    assert [e.kind for e in ev] == ["heel_strike", "toe_off"] * 2
    assert all(e.side == "left" and e.source == "grf" for e in ev)
    np.testing.assert_allclose(times(ev, kind="heel_strike"), hs, atol=DT)
    np.testing.assert_allclose(times(ev, kind="toe_off"), to, atol=DT)


def test_sine_force_crossings():
    """Half-sine contacts F = 800 sin(pi (t - t0) / Tc): crossings at t0 + Tc/pi asin(THR/800) and symmetric."""
    rate = 200.0
    t = np.arange(0.0, 2.0, 1 / rate)
    t0, tc = 0.4173, 0.6
    fy = np.where((t > t0) & (t < t0 + tc), 800.0 * np.sin(np.pi * (t - t0) / tc), 0.0)
    ev = events_from_forces(t, forces(fy), None, side="right")
    d = tc / np.pi * np.arcsin(THR / 800.0)
    np.testing.assert_allclose(times(ev, kind="heel_strike"), [t0 + d], atol=1 / rate)
    np.testing.assert_allclose(times(ev, kind="toe_off"), [t0 + tc - d], atol=1 / rate)


def test_short_spike_ignored_and_threshold_respected():
    t = np.arange(0.0, 2.0, DT)
    fy = trapezoid(t, [(0.2, 0.8)]) + trapezoid(t, [(1.2, 1.26)], peak=300.0, ramp=0.01)  # 0.06 s spike
    fy += trapezoid(t, [(1.5, 1.9)], peak=15.0, ramp=0.1)  # below threshold: no contact
    ev = events_from_forces(t, forces(fy), None, side="left")
    assert len(ev) == 2 and ev[0].time_s < 0.3 and ev[1].time_s < 0.8
    ev = events_from_forces(t, forces(fy), None, side="left", min_contact_s=0.02)  # now the spike counts
    assert len(ev) == 4


def test_contacts_at_record_edges():
    """In progress at the start: no heel strike (toe off kept); unfinished at the end: no toe off (HS kept)."""
    t = np.arange(0.0, 3.0, DT)
    fy = trapezoid(t, [(-0.5, 0.41), (1.0, 1.7), (2.6, 3.6)])
    ev = events_from_forces(t, forces(fy), None, side="left")
    assert [e.kind for e in ev] == ["toe_off", "heel_strike", "toe_off", "heel_strike"]
    np.testing.assert_allclose([e.time_s for e in ev],
                               [0.41 - 0.05 * THR / 700, 1.0 + 0.05 * THR / 700, 1.7 - 0.05 * THR / 700,
                                2.6 + 0.05 * THR / 700], atol=DT)
    # an in-progress contact whose observed part is shorter than min_contact_s gives nothing
    fy = trapezoid(t, [(-0.5, 0.06), (1.0, 1.7), (2.95, 3.6)])
    ev = events_from_forces(t, forces(fy), None, side="left")
    assert [e.kind for e in ev] == ["heel_strike", "toe_off"]


def two_foot_plate():
    """Left foot lands on the plate at ~0.3 s (COP near x = 0.50), right foot at ~1.5 s (COP near x = 1.20).
    Heel markers at 100 Hz: each heel sits under its COP while that foot is on the plate, the other heel 0.6 m
    away (ahead or behind) and 0.2 m to the side."""
    t = np.arange(0.0, 2.4, DT)
    contacts = [(0.3, 0.95), (1.5, 2.15)]
    fy = trapezoid(t, contacts)
    cop = np.full((t.size, 3), np.nan)
    for (a, b), x in zip(contacts, (0.50, 1.20)):
        on = (t >= a) & (t <= b)
        cop[on] = np.column_stack([x + 0.2 * (t[on] - a) / (b - a), np.zeros(on.sum()), np.zeros(on.sum())])
    mt = np.arange(0.0, 2.4, 0.01)
    hl = np.column_stack([np.where(mt < 1.2, 0.48, 1.8), np.full(mt.size, 0.05), np.full(mt.size, -0.1)])
    hr = np.column_stack([np.where(mt < 1.2, -0.1, 1.18), np.full(mt.size, 0.05), np.full(mt.size, 0.1)])
    return t, forces(fy), cop, mt, hl, hr


def test_side_inferred_from_heel_markers():
    t, f, cop, mt, hl, hr = two_foot_plate()
    ev = events_from_forces(t, f, cop, heel_left_m=hl, heel_right_m=hr, marker_time_s=mt)
    assert [(e.side, e.kind) for e in ev] == [("left", "heel_strike"), ("left", "toe_off"),
                                              ("right", "heel_strike"), ("right", "toe_off")]
    assert all(e.source == "forceplate" for e in ev)
    # swap the markers: the sides swap
    ev = events_from_forces(t, f, cop, heel_left_m=hr, heel_right_m=hl, marker_time_s=mt)
    assert [e.side for e in ev] == ["right", "right", "left", "left"]


def test_missing_heel_marker_skips_contact():
    t, f, cop, mt, hl, hr = two_foot_plate()
    hr = hr.copy()
    hr[(mt > 1.45) & (mt < 1.7)] = np.nan  # right heel lost around the second landing (its first 100 ms)
    ev = events_from_forces(t, f, cop, heel_left_m=hl, heel_right_m=hr, marker_time_s=mt)
    assert [(e.side, e.kind) for e in ev] == [("left", "heel_strike"), ("left", "toe_off")]
    # markers ending before the second contact: also missing there
    keep = mt < 1.0
    ev = events_from_forces(t, f, cop, heel_left_m=hl[keep], heel_right_m=hr[keep], marker_time_s=mt[keep])
    assert len(ev) == 2


def test_force_input_errors():
    t = np.arange(0.0, 1.0, DT)
    f = forces(trapezoid(t, [(0.2, 0.8)]))
    with pytest.raises(PackmjError, match="heel_left_m"):
        events_from_forces(t, f, np.zeros((t.size, 3)))
    with pytest.raises(PackmjError, match=r"force_N: expected shape \(1000, 3\)"):
        events_from_forces(t, f[:, :2], None, side="left")
    with pytest.raises(PackmjError, match="side: expected one of"):
        events_from_forces(t, f, None, side="both")
    bad = f.copy()
    bad[10, 1] = np.nan
    with pytest.raises(PackmjError, match="force_N: expected finite"):
        events_from_forces(t, bad, None, side="left")
    with pytest.raises(PackmjError, match="strictly increasing"):
        events_from_forces(t[::-1], f, None, side="left")


# ---------------------------------------------------------------------------------------------------- kinematic

T_STRIDE = 1.1
A_HEEL, A_TOE = 0.35, 0.30
HS_LEFT = 0.237
TO_FRACTION = 0.6


def walking_markers(t, drift, noise_m=0.0, seed=0):
    """heel x - pelvis x = A cos(2 pi (t - t_hs) / T): maxima at t_hs + n T; toe x - pelvis x =
    -B cos(2 pi (t - t_to) / T): minima at t_to + n T (t_to = t_hs + 0.6 T). Right foot half a stride later.
    drift (common to every marker) is the pelvis' forward motion."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi / T_STRIDE
    pelvis = np.column_stack([drift, 0.95 + 0.02 * np.cos(2 * w * t), 0.01 * np.sin(w * t)])
    out = {}
    for side, t_hs in (("left", HS_LEFT), ("right", HS_LEFT + T_STRIDE / 2)):
        t_to = t_hs + TO_FRACTION * T_STRIDE
        zs = -0.1 if side == "left" else 0.1
        heel = np.column_stack([drift + A_HEEL * np.cos(w * (t - t_hs)), 0.05 + 0.03 * np.sin(w * t),
                                np.full(t.size, zs)])
        toe = np.column_stack([drift + 0.2 - A_TOE * np.cos(w * (t - t_to)), 0.03 + 0.0 * t, np.full(t.size, zs)])
        heel[:, 0] += noise_m * rng.standard_normal(t.size)
        toe[:, 0] += noise_m * rng.standard_normal(t.size)
        out[side] = (heel, toe)
    return out["left"][0], out["right"][0], out["left"][1], out["right"][1], pelvis


def truth(t, first, period=T_STRIDE):
    return np.arange(first - 10 * period, t[-1] + period, period)


def expected_interior(t, true_times):
    """True extrema at least 0.2 stride from both record edges: the ones the prominence rule must find."""
    return true_times[(true_times > t[0] + 0.2 * T_STRIDE) & (true_times < t[-1] - 0.2 * T_STRIDE)]


# record from 0.25 to 5.75 s at 100 Hz: the left heel maxima at 0.237 (before the start: the first sample is an edge
# maximum) and 5.737 (1.3 samples before the end) must not be reported.
RATE_KIN = 100.0
T_KIN = np.round(np.arange(0.25, 5.75 + 1e-9, 1 / RATE_KIN), 10)


@pytest.mark.parametrize("mode", ["overground", "treadmill"])
def test_zeni_events_match_analytic_extrema(mode):
    t = T_KIN
    w = 2 * np.pi / T_STRIDE
    drift = 1.5 * t + 0.01 * np.sin(2 * w * t) if mode == "overground" else 0.004 * np.sin(2 * w * t)
    ev = events_kinematic(t, *walking_markers(t, drift))
    assert all(e.source == "kinematic" for e in ev)
    for side, t_hs in (("left", HS_LEFT), ("right", HS_LEFT + T_STRIDE / 2)):
        want_hs = expected_interior(t, truth(t, t_hs))
        want_to = expected_interior(t, truth(t, t_hs + TO_FRACTION * T_STRIDE))
        got_hs, got_to = times(ev, side, "heel_strike"), times(ev, side, "toe_off")
        assert got_hs.size == want_hs.size and got_to.size == want_to.size, (side, got_hs, want_hs, got_to, want_to)
        # within one sample (the requirement); the parabolic vertex refinement actually gives ~0.05 sample
        np.testing.assert_allclose(got_hs, want_hs, atol=0.2 / RATE_KIN)
        np.testing.assert_allclose(got_to, want_to, atol=0.2 / RATE_KIN)
    lhs = times(ev, "left", "heel_strike")
    np.testing.assert_allclose(lhs, [1.337, 2.437, 3.537, 4.637], atol=1 / RATE_KIN)  # not 0.237 / 5.737
    # nothing within 0.1 stride of the record edges
    assert np.all((times(ev) > t[0] + 0.1 * T_STRIDE) & (times(ev) < t[-1] - 0.1 * T_STRIDE))


def test_zeni_noise_gap_and_heel_only():
    t = T_KIN
    drift = 1.5 * t
    hl, hr, tl, tr, pel = walking_markers(t, drift, noise_m=1e-4, seed=3)
    want = expected_interior(t, truth(t, HS_LEFT))
    ev = events_kinematic(t, hl, hr, tl, tr, pel)
    np.testing.assert_allclose(times(ev, "left", "heel_strike"), want, atol=1 / RATE_KIN)
    # a marker gap far from the maxima: same heel strikes (the gap acts as an edge)
    hl = hl.copy()
    hl[(t > 1.95) & (t < 2.15)] = np.nan
    ev = events_kinematic(t, hl, hr, None, None, pel)
    assert {e.kind for e in ev} == {"heel_strike"}
    np.testing.assert_allclose(times(ev, "left", "heel_strike"), want, atol=1 / RATE_KIN)


def test_zeni_small_bumps_and_min_distance():
    """Small bumps (below the prominence) change nothing; a deep notch splitting each maximum into two prominent
    peaks ~0.1 s apart gives one heel strike per stride (the 0.35 s same-side distance rule)."""
    t = T_KIN
    w = 2 * np.pi / T_STRIDE
    hl, hr, tl, tr, pel = walking_markers(t, 0 * t)
    want = expected_interior(t, truth(t, HS_LEFT))
    bumpy = hl.copy()
    bumpy[:, 0] += 0.02 * np.cos(w * 10 * (t - HS_LEFT) + 1.0)
    got = times(events_kinematic(t, bumpy, hr, tl, tr, pel), "left", "heel_strike")
    np.testing.assert_allclose(got, want, atol=0.05)
    notched = hl.copy()
    for th in want:
        notched[:, 0] -= 0.25 * np.exp(-(((t - th) / 0.03) ** 2))
    s = notched[:, 0] - pel[:, 0]
    n_prominent = find_peaks(s, prominence=0.2 * np.ptp(s))[0].size
    got = times(events_kinematic(t, notched, hr, tl, tr, pel), "left", "heel_strike")
    assert n_prominent >= 2 * want.size - 1  # without the distance rule: two per stride
    assert got.size == want.size and np.all(np.diff(got) > 0.35)
    np.testing.assert_allclose(got, want, atol=0.12)


def test_kinematic_errors():
    t = T_KIN
    hl, hr, tl, tr, pel = walking_markers(t, 1.5 * t)
    with pytest.raises(PackmjError, match="toe_left_m, toe_right_m"):
        events_kinematic(t, hl, hr, tl, None, pel)
    with pytest.raises(PackmjError, match="pelvis_m: expected shape"):
        events_kinematic(t, hl, hr, tl, tr, pel[:-1])


# ---------------------------------------------------------------------------------------------------- helpers

def test_merge_sort_describe():
    a = [GaitEvent(1.0, "left", "heel_strike", "grf"), GaitEvent(0.5, "right", "toe_off", "grf")]
    b = [GaitEvent(1.0, "left", "heel_strike", "grf"), GaitEvent(0.7, "left", "toe_off", "kinematic")]
    m = sort_events(set(a + b))  # exact duplicates dropped, sorted by time
    assert [e.time_s for e in m] == [0.5, 0.7, 1.0]
    assert sort_events(a)[0].time_s == 0.5
    d = describe_events(m)
    assert "left: 1 heel_strike, 1 toe_off" in d and "right: 0 heel_strike, 1 toe_off" in d
    with pytest.raises(PackmjError, match=r"events\[0\].kind"):
        sort_events([GaitEvent(0.1, "left", "heelstrike", "grf")])
