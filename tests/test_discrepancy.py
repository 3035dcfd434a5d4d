"""The discrepancy analysis: simultaneous tests over the gait cycle and over stride harmonics, by whole cycles."""

import numpy as np
import pytest

import packmj as pm
from packmj.workflows.discrepancy import compare_cycles, phase_name

P = np.linspace(0, 1, 101)


def _cycles(K, rng, extra=None, noise=1.0):
    """K cycles of a common curve with cycle-to-cycle variability (smooth random curves) and, in 'meas', an
    optional added difference."""
    base = 10 * np.sin(2 * np.pi * 2 * P)
    var = np.array([noise * sum(rng.normal() * np.cos(2 * np.pi * k * P + rng.uniform(0, 6.3)) / k
                                for k in range(1, 8)) for _ in range(K)])
    sim = np.tile(base, (K, 1)) + 0.3 * var
    meas = sim + var + (0 if extra is None else extra)
    return sim, meas


def test_no_difference_is_not_significant_at_the_nominal_rate():
    """Sign-flip max-|t| keeps the family-wise false-positive rate at ~5 %: over 60 null data sets <= 12 %."""
    rng = np.random.default_rng(0)
    hits = sum(compare_cycles("x", *_cycles(10, rng), n_perm=1024, seed=i).significant for i in range(60))
    assert hits <= 7, hits


def test_a_local_difference_is_found_where_it_is():
    """A 3-unit bump at 10-20 % of the cycle (cycle-to-cycle SD ~1): one cluster covering it, peak inside."""
    rng = np.random.default_rng(1)
    bump = 3.0 * np.exp(-0.5 * ((P - 0.15) / 0.03) ** 2)
    g = compare_cycles("Fp_y_N", *_cycles(12, rng, bump))
    assert g.significant and len(g.clusters) == 1
    c = g.clusters[0]
    assert 5 <= c.start_pct <= 15 <= c.end_pct <= 25 and 12 <= c.peak_pct <= 18 and c.peak_residual > 2.0
    assert "measured above simulated" in g.evidence() and " N at " in g.evidence()


def test_a_harmonic_difference_is_named():
    """A 6th-harmonic residual of amplitude 1.5 (spread over the whole cycle): harmonic 6 significant, others not."""
    rng = np.random.default_rng(2)
    g = compare_cycles("u_m", *_cycles(15, rng, 1.5 * np.cos(2 * np.pi * 6 * P), noise=0.5))
    sig = [h.k for h in g.harmonics if h.significant]
    assert sig == [6], sig
    assert g.harmonics[5].amp_residual == pytest.approx(1.5, rel=0.15)


def test_phase_names_follow_the_cycle_events():
    ph = {"opposite_toe_off_pct": {"mean": 10.0}, "opposite_heel_strike_pct": {"mean": 50.0},
          "toe_off_pct": {"mean": 60.0}}
    assert [phase_name(p, ph) for p in (5, 30, 55, 80)] == ["double support (loading response)", "single support",
                                                            "double support (pre-swing)", "swing"]


def test_too_few_cycles_and_bad_shapes_are_refused():
    with pytest.raises(pm.PackmjError, match="at least 5"):
        compare_cycles("u_m", np.zeros((4, 101)), np.zeros((4, 101)))
    with pytest.raises(pm.PackmjError, match="must both be"):
        compare_cycles("u_m", np.zeros((6, 101)), np.zeros((6, 100)))


def test_hidden_tissue_compliance_shows_in_the_pack_channels(tmp_path):
    """Virtual lab: truth with soft tissue in series, model without: the slide and F_py differ significantly
    (the slide by the tissue's static sag, ~11 mm, all through the cycle); the same pipeline with a tissue-free
    truth finds nothing in u at 5 %."""
    from packmj.engines.chain import Tissue
    from packmj.lab.markermap import load_marker_map
    from packmj.workflows.discrepancy import replay_gaps
    from packmj.workflows.replay import replay
    from packmj.workflows.synth import CoreTruth, SynthOptions, TissueTruth, gait_source, synthesize, write_synth

    truth = pm.default_pack()
    trunk, ev, start = gait_source(n_cycles=8)
    out = {}
    for name, tr in (("tissue", TissueTruth(truth, Tissue(10000.0, 300.0, 1.0))), ("none", CoreTruth(truth))):
        st = synthesize(trunk, ev, tr, SynthOptions(seed=3), record_from_s=start)
        d = tmp_path / name
        d.mkdir()
        p = write_synth(st, d)
        res = replay([p["c3d"]], pm.load_pack(p["pack"]), load_marker_map(p["markers"]))
        out[name] = replay_gaps(res, channels=["u_m", "Fp_y_N"])
    assert out["tissue"]["u_m"].significant and out["tissue"]["Fp_y_N"].significant
    assert out["tissue"]["u_m"].mean_residual.mean() < -0.008  # measured slide lower: the tissue's sag
    assert not out["none"]["u_m"].significant
    assert "u_m: measured below simulated" in out["tissue"]["u_m"].evidence() and " mm " in out["tissue"]["u_m"].evidence()
