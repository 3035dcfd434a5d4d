"""Shared fixtures: a pack with every parameter non-zero and 3D trunk motions with all six DOF moving."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import packmj as pm


def make_pack(**susp) -> pm.Pack:
    """All nine suspension parameters non-zero, a full (non-diagonal) inertia and d off every axis."""
    s = dict(a=(5000.0, 2.0e4, 4.0e5), b=(120.0, 40.0, 10.0), c=(0.8, 0.05, 0.001))
    s.update(susp)
    return pm.Pack(mass_kg=11.5, inertia_kgm2=((0.35, 0.02, -0.01), (0.02, 0.25, 0.03), (-0.01, 0.03, 0.2)),
                   com_offset_m=(-0.22, 0.05, 0.03), suspension=pm.Suspension(**s), source="test pack")


def multisine_trunk(duration_s=2.0, rate_hz=100.0, scale=1.0, periodic=False) -> pm.TrunkMotion:
    """All six trunk DOF moving with several incommensurate harmonics (period 1 s if periodic)."""
    t = np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)) + 1)
    w = 2 * np.pi * (1.0 if periodic else 1.13)
    x = 1.5 * t + scale * 0.02 * np.sin(2 * w * t + 0.3)
    y = 1.2 + scale * (0.025 * np.cos(2 * w * t) + 0.006 * np.sin(4 * w * t + 1.0))
    z = scale * 0.018 * np.sin(w * t + 0.7)
    rv = scale * np.column_stack([0.05 * np.sin(w * t + 0.2) + 0.02 * np.cos(3 * w * t),
                                  0.08 * np.sin(w * t - 0.4),
                                  -0.09 + 0.03 * np.cos(2 * w * t + 0.5)])
    q = Rotation.from_rotvec(rv).as_quat(scalar_first=True)
    return pm.TrunkMotion(t, np.column_stack([x, y, z]), q, periodic=periodic, source="multisine")


@pytest.fixture(scope="session")
def pack3d():
    return make_pack()


@pytest.fixture(scope="session")
def trunk3d():
    return multisine_trunk()


# ------------------------------------------------------------------------------------- real data (../shared)
def pytest_configure(config):
    config.addinivalue_line("markers", "shared: needs ../shared beside the clone (skipped, saying why, without it)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test skipped for want of real data (tests/datafiles.py) must be marked ``shared``: an unmarked test is
    one a fresh clone (no ../shared beside it) is meant to run, so its skip is a failure (``-m 'not shared'``
    selects what a fresh clone runs; ``-m shared`` what only ../shared makes possible)."""
    rep = (yield).get_result()
    if rep.skipped and item.get_closest_marker("shared") is None and isinstance(rep.longrepr, tuple):
        from datafiles import SKIP_PREFIX

        if SKIP_PREFIX in str(rep.longrepr[2]):
            rep.outcome = "failed"
            rep.longrepr = (f"{item.nodeid} reads ../shared but is not marked @pytest.mark.shared: "
                            f"{rep.longrepr[2]}")
