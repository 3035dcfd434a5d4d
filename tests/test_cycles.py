"""Gait cycles, phases, time normalisation and ensembles, against synthetic events and known functions."""

import math

import numpy as np
import pytest

from packmj.errors import PackmjError
from packmj.lab.cycles import Cycle, ensemble, find_cycles, format_phases, normalise, phase_summary
from packmj.lab.events import GaitEvent

# phase events in % of the stride (the report line's example)
TO, OTO, OHS = 60.3, 10.3, 50.0


def walking_events(starts, to=TO, oto=OTO, ohs=OHS, src="grf"):
    """Left heel strikes at starts (stride = difference to the next); in each stride the right toe off at oto %,
    the right heel strike at ohs %, the left toe off at to %."""
    ev = []
    for a, b in zip(starts[:-1], starts[1:]):
        d = b - a
        ev += [GaitEvent(a, "left", "heel_strike", src), GaitEvent(a + oto / 100 * d, "right", "toe_off", src),
               GaitEvent(a + ohs / 100 * d, "right", "heel_strike", src),
               GaitEvent(a + to / 100 * d, "left", "toe_off", src)]
    ev.append(GaitEvent(starts[-1], "left", "heel_strike", src))
    return ev


def test_phases_equal_analytic_percentages():
    starts = [0.1, 1.1, 2.15, 3.1]
    cycles = find_cycles(walking_events(starts))
    assert len(cycles) == 3
    for c, (a, b) in zip(cycles, zip(starts[:-1], starts[1:])):
        assert (c.side, c.start_s, c.end_s) == ("left", a, b)
        assert c.duration_s == pytest.approx(b - a, abs=1e-12)
        ph = c.phases
        np.testing.assert_allclose(ph["stance_pct"], [0, TO], atol=1e-9)
        np.testing.assert_allclose(ph["swing_pct"], [TO, 100], atol=1e-9)
        np.testing.assert_allclose(ph["double_support_pct"], [[0, OTO], [OHS, TO]], atol=1e-9)


def test_right_side_cycles():
    """Right cycles from the same events: right HS (50 % of left) to the next; the left TO lies at 60.3 % of the
    left stride = (60.3 - 50) / 100 of the right one when strides are all 1 s."""
    starts = [0.0, 1.0, 2.0, 3.0]
    cycles = find_cycles(walking_events(starts), side="right")
    assert [c.start_s for c in cycles] == [0.5, 1.5]
    ph = cycles[0].phases
    np.testing.assert_allclose(ph["double_support_pct"], [[0, TO - OHS], [100 - OHS, 100 + OTO - OHS]], atol=1e-9)


def test_missing_events_give_none():
    ev = [GaitEvent(0.0, "left", "heel_strike", "c3d"), GaitEvent(0.1, "right", "toe_off", "c3d"),
          GaitEvent(1.0, "left", "heel_strike", "c3d")]
    (c,) = find_cycles(ev)
    assert c.toe_off_s is None and c.opposite_heel_strike_s is None
    assert c.phases["stance_pct"] is None and c.phases["swing_pct"] is None
    assert c.phases["double_support_pct"] == [[0.0, pytest.approx(10.0)], None]
    c = Cycle("left", 0.0, 1.0)
    assert c.phases == {"stance_pct": None, "swing_pct": None, "double_support_pct": None}


def test_implausible_cycles_rejected_with_reason():
    # 1 s strides, one heel strike missed (2 s stride), one gap of 3 s, one spurious heel strike (0.45 + 0.55)
    starts = [0.0, 1.0, 2.0, 4.0, 5.0, 6.0, 9.0, 10.0, 10.45, 11.0, 12.0]
    cycles, rejected = find_cycles(walking_events(starts), return_rejected=True)
    assert [(c.start_s, c.end_s) for c in cycles] == [(0.0, 1.0), (1.0, 2.0), (4.0, 5.0), (5.0, 6.0), (9.0, 10.0),
                                                      (11.0, 12.0)]
    reasons = {r.cycle.start_s: r.reason for r in rejected}
    assert set(reasons) == {2.0, 6.0, 10.0, 10.45}
    assert "1.6 x median" in reasons[2.0]
    assert "outside the plausible 0.4-2.5 s" in reasons[6.0]
    assert "median stride" in reasons[10.0] and "/ 1.6" in reasons[10.0]
    assert find_cycles(walking_events(starts)) == cycles


def test_duplicate_and_out_of_order_events_rejected():
    ev = walking_events([0.0, 1.0, 2.0])
    ev.append(GaitEvent(0.7, "left", "toe_off", "kinematic"))  # a second left toe off in the first cycle
    cycles, rejected = find_cycles(ev, return_rejected=True)
    assert [c.start_s for c in cycles] == [1.0]
    assert "2 events for toe_off_s" in rejected[0].reason
    ev = walking_events([0.0, 1.0, 2.0], oto=55.0)  # opposite toe off after opposite heel strike
    cycles, rejected = find_cycles(ev, return_rejected=True)
    assert cycles == [] and all("out of walking order" in r.reason for r in rejected)


def test_time_window():
    ev = walking_events([0.0, 1.0, 2.0, 3.0, 4.0])
    assert [(c.start_s, c.end_s) for c in find_cycles(ev, t_start_s=0.5, t_end_s=3.5)] == [(1.0, 2.0), (2.0, 3.0)]
    assert [c.start_s for c in find_cycles(ev, t_start_s=1.0, t_end_s=3.0)] == [1.0, 2.0]  # inclusive bounds
    with pytest.raises(PackmjError, match="t_start_s < t_end_s"):
        find_cycles(ev, t_start_s=2.0, t_end_s=1.0)
    with pytest.raises(PackmjError, match="side: expected one of"):
        find_cycles(ev, side="Left")


def test_phase_summary_and_caption():
    # three strides with different durations and phase percentages: check mean and SD (ddof=1) independently
    tos, otos, ohss = [59.3, 60.3, 61.3], [9.8, 10.3, 10.8], [49.0, 50.0, 51.0]
    starts = [0.0, 1.0, 2.1, 3.05]
    ev = []
    for i in range(3):
        ev += walking_events(starts[i:i + 2], to=tos[i], oto=otos[i], ohs=ohss[i])
    cycles = find_cycles(ev)
    s = phase_summary(cycles)
    assert s["n_cycles"] == 3 and s["side"] == "left"
    assert s["toe_off_pct"]["mean"] == pytest.approx(60.3) and s["toe_off_pct"]["sd"] == pytest.approx(1.0)
    assert s["opposite_toe_off_pct"]["sd"] == pytest.approx(0.5)
    assert s["duration_s"]["mean"] == pytest.approx(3.05 / 3)
    assert s["duration_s"]["sd"] == pytest.approx(np.std([1.0, 1.1, 0.95], ddof=1))
    np.testing.assert_allclose(s["double_support_pct"], [[0, 10.3], [50.0, 60.3]])
    assert format_phases(s) == "stance 0–60.3 %, swing 60.3–100 %, double support 0–10.3 % and 50–60.3 %"
    assert format_phases(s, with_sd=True).startswith("stance 0–60.3 ± 1.0 %, swing 60.3–100 %")
    one = phase_summary(cycles[:1])
    assert math.isnan(one["toe_off_pct"]["sd"])
    with pytest.raises(PackmjError, match="at least one Cycle"):
        phase_summary([])


# ---------------------------------------------------------------------------------------------------- normalise

def test_normalise_known_function_1e6():
    t = np.arange(0.0, 3.0, 0.01)
    c = Cycle("left", 0.734, 1.871)
    p = np.linspace(0.0, 1.0, 101)
    f = np.sin(2 * np.pi * (t - c.start_s) / c.duration_s)
    np.testing.assert_allclose(normalise(t, f, c), np.sin(2 * np.pi * p), atol=1e-6)
    # (N, C): a second column t^2, evaluated at the cycle's instants
    y = np.column_stack([f, t ** 2])
    out = normalise(t, y, c)
    assert out.shape == (101, 2)
    np.testing.assert_allclose(out[:, 1], (c.start_s + p * c.duration_s) ** 2, atol=1e-6)
    assert normalise(t, f, c, n_points=51).shape == (51,)


def test_normalise_coverage_and_nan():
    t = np.arange(0.0, 3.0, 0.01)
    f = np.cos(t)
    with pytest.raises(PackmjError, match="not covered by time_s"):
        normalise(t, f, Cycle("left", 2.5, 3.5))
    bad = f.copy()
    bad[150] = np.nan
    with pytest.raises(PackmjError, match="NaN/inf at t = 1.5 s inside cycle"):
        normalise(t, bad, Cycle("left", 1.0, 2.0))
    # NaN outside the cycle (beyond the neighbouring samples) is fine
    np.testing.assert_allclose(normalise(t, bad, Cycle("left", 0.2, 1.2)), np.cos(np.linspace(0.2, 1.2, 101)),
                               atol=1e-7)
    # a cycle on the record's exact edges is covered
    assert normalise(t, f, Cycle("left", 0.0, t[-1])).shape == (101,)
    with pytest.raises(PackmjError, match="values: expected shape"):
        normalise(t, f[:-1], Cycle("left", 0.2, 1.2))


def test_ensemble_against_numpy():
    rng = np.random.default_rng(1)
    curves = rng.normal(size=(5, 101, 2))
    mean, sd = ensemble(curves)
    np.testing.assert_allclose(mean, curves.mean(axis=0), rtol=0, atol=1e-14)
    np.testing.assert_allclose(sd, curves.std(axis=0, ddof=1), rtol=0, atol=1e-14)
    # known curves: a, a + 2 -> mean a + 1, sd sqrt(2)
    a = np.sin(np.linspace(0, 2 * np.pi, 101))
    m, s = ensemble([a, a + 2.0])
    np.testing.assert_allclose(m, a + 1.0, atol=1e-15)
    np.testing.assert_allclose(s, np.sqrt(2.0), atol=1e-14)
    m, s = ensemble([a])
    np.testing.assert_array_equal(m, a)
    assert s.shape == (101,) and np.all(np.isnan(s))
    with pytest.raises(PackmjError, match="curves"):
        ensemble([a, a[:50]])
    with pytest.raises(PackmjError, match="NaN/inf in curve 1"):
        ensemble([a, a * np.nan])


def test_normaliser_is_the_linear_map_of_normalise():
    from packmj.lab.cycles import Cycle, normalise, normaliser

    t = np.linspace(0.0, 3.0, 301)
    rng = np.random.default_rng(0)
    y = np.sin(3 * t) + 0.1 * rng.normal(size=t.size)
    for c in (Cycle("left", 0.0, 1.03), Cycle("left", 1.234, 2.3456), Cycle("left", 2.1, 3.0)):
        window, W = normaliser(t, c)
        np.testing.assert_allclose(W @ y[window], normalise(t, y, c), rtol=0, atol=1e-12)
