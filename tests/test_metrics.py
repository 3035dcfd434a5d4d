"""Agreement metrics between gait-normalised curves, against curves built from known harmonics."""

import json
import math

import numpy as np
import pytest

from packmj.errors import PackmjError
from packmj.workflows.metrics import _wrap, compare, harmonics

P = np.arange(101.0)  # % of the stride


def curve(mean=3.0, parts=((1, 2.0, 0.4), (3, 0.5, -1.0))):
    """mean + sum A cos(2 pi k p / 100 + phi) over (k, A, phi)."""
    x = np.full(P.size, mean)
    for k, a, phi in parts:
        x += a * np.cos(2 * np.pi * k * P / 100 + phi)
    return x


def row(res, k):
    (r,) = [h for h in res["harmonics"] if h["k"] == k]
    return r


def test_harmonics_recover_known_coefficients():
    h = harmonics(curve(), 5)
    assert h.mean == pytest.approx(3.0, abs=1e-12)
    np.testing.assert_allclose(h.amplitude, [2.0, 0, 0.5, 0, 0], atol=1e-12)
    assert h.phase_rad[0] == pytest.approx(0.4, abs=1e-12) and h.phase_rad[2] == pytest.approx(-1.0, abs=1e-12)
    assert np.isnan(h.phase_rad[1]) and np.isnan(h.phase_rad[3])  # absent harmonics
    np.testing.assert_array_equal(h.k, [1, 2, 3, 4, 5])


def test_identical_curves():
    m = curve()
    res = compare(m, m.copy())
    assert res["rmse"] == 0.0 and res["nrmse"] == 0.0
    assert res["r"] == pytest.approx(1.0, abs=1e-12)
    assert res["mean_difference"] == 0.0
    for k in (1, 3):
        assert row(res, k)["amplitude_ratio"] == pytest.approx(1.0, abs=1e-12)
        assert row(res, k)["phase_error_rad"] == pytest.approx(0.0, abs=1e-12)
    assert len(res["harmonics"]) == 8


def test_doubled_harmonic_ratio_2():
    m = curve()
    s = curve(parts=((1, 2.0, 0.4), (3, 1.0, -1.0)))
    res = compare(s, m)
    assert row(res, 3)["amplitude_ratio"] == pytest.approx(2.0, abs=1e-12)
    assert row(res, 1)["amplitude_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert row(res, 3)["phase_error_rad"] == pytest.approx(0.0, abs=1e-12)
    # rmse of 0.5 cos(...) over the 101 points, computed independently
    assert res["rmse"] == pytest.approx(np.sqrt(np.mean((0.5 * np.cos(6 * np.pi * P / 100 - 1.0)) ** 2)), abs=1e-14)


@pytest.mark.parametrize("phi", [0.7, -2.9, 3.0])
def test_phase_shift_of_one_harmonic(phi):
    m = curve()
    s = curve(parts=((1, 2.0, 0.4), (3, 0.5, -1.0 + phi)))
    res = compare(s, m)
    assert row(res, 3)["phase_error_rad"] == pytest.approx(phi, abs=1e-12)
    assert row(res, 1)["phase_error_rad"] == pytest.approx(0.0, abs=1e-12)
    assert row(res, 3)["amplitude_ratio"] == pytest.approx(1.0, abs=1e-12)


def test_phase_error_wraps():
    m = curve(parts=((2, 1.0, -2.5),))
    s = curve(parts=((2, 1.0, 2.5),))  # raw difference 5.0 rad -> 5.0 - 2 pi
    assert row(compare(s, m), 2)["phase_error_rad"] == pytest.approx(5.0 - 2 * np.pi, abs=1e-12)
    w = _wrap(np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi + 1e-3, 0.0]))
    np.testing.assert_allclose(w, [np.pi, np.pi, np.pi, -np.pi + 1e-3, 0.0], atol=1e-12)


def test_time_delay_lowers_phase_by_2pi_k_delta():
    """sim(p) = meas(p - delta): phase error of harmonic k = -2 pi k delta / 100 (module convention)."""
    delta = 4.0
    m = curve(parts=((1, 1.0, 0.2), (2, 0.4, 1.1)))
    s = curve(parts=((1, 1.0, 0.2 - 2 * np.pi * delta / 100), (2, 0.4, 1.1 - 4 * np.pi * delta / 100)))
    res = compare(s, m)
    for k in (1, 2):
        assert row(res, k)["phase_error_rad"] == pytest.approx(-2 * np.pi * k * delta / 100, abs=1e-12)


def test_nrmse_definition():
    m = np.cos(2 * np.pi * P / 100)  # max 1 at 0 %, min -1 at 50 %: range 2
    res = compare(m + 0.1, m)
    assert res["rmse"] == pytest.approx(0.1, abs=1e-14)
    assert res["nrmse"] == pytest.approx(0.05, abs=1e-14)
    assert res["mean_difference"] == pytest.approx(0.1, abs=1e-14)
    assert res["r"] == pytest.approx(1.0, abs=1e-12)
    res = compare(2.0 * m, m)  # normalised by the *measured* range (2), not the simulated one (4)
    assert res["nrmse"] == pytest.approx(np.sqrt(np.mean(m ** 2)) / 2.0, abs=1e-14)
    res = compare(-m, m)
    assert res["r"] == pytest.approx(-1.0, abs=1e-12)
    assert row(res, 1)["phase_error_rad"] == pytest.approx(np.pi, abs=1e-9)


def test_constant_curves():
    m = np.full(101, 5.0)
    s = curve()
    res = compare(s, m)
    assert res["nrmse"] == math.inf and math.isnan(res["r"])
    assert math.isnan(row(res, 1)["phase_error_rad"]) and row(res, 1)["amplitude_ratio"] == math.inf
    assert any(n.startswith("nrmse: measured curve is constant") for n in res["notes"])
    assert any(n.startswith("r: meas constant") for n in res["notes"])
    res = compare(m.copy(), m)
    assert math.isnan(res["nrmse"]) and res["rmse"] == 0.0 and math.isnan(res["r"])
    assert math.isnan(row(res, 1)["amplitude_ratio"])
    # ordinary curves: notes only for the absent harmonics (here 2, 4..8), one line each
    notes = compare(curve(), curve())["notes"]
    assert [int(n.split()[1].rstrip(":")) for n in notes] == [2, 4, 5, 6, 7, 8]
    assert all("absent in sim and meas" in n and "phase_error_rad = nan" in n for n in notes)


def test_json_ready():
    res = compare(curve() + 0.01 * np.sin(P), curve(), n_harmonics=4)

    def plain(x):
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, list):
            return all(plain(v) for v in x)
        return type(x) in (float, int, str)

    assert plain(res)
    assert set(res) == {"n_points", "rmse", "nrmse", "r", "mean_sim", "mean_meas", "mean_difference", "harmonics",
                        "notes"}
    assert set(res["harmonics"][0]) == {"k", "amp_sim", "amp_meas", "amplitude_ratio", "phase_sim_rad",
                                        "phase_meas_rad", "phase_error_rad"}
    json.loads(json.dumps(res))


def test_input_errors():
    m = curve()
    with pytest.raises(PackmjError, match="equal length"):
        compare(m[:-1], m)
    bad = m.copy()
    bad[50] = np.nan
    with pytest.raises(PackmjError, match=r"meas: NaN/inf at 50.0 %"):
        compare(m, bad)
    with pytest.raises(PackmjError, match=r"n_harmonics: expected an integer 1..49"):
        compare(m, m, n_harmonics=50)
    with pytest.raises(PackmjError, match="n_harmonics"):
        harmonics(m, 0)
