"""Where the tests find real mocap data: vendored copies in ``tests/data`` first, else the ``../shared`` folder
beside the clone; a test whose file is in neither is skipped, saying which file and why.

``tests/data`` holds only Apache-2.0 files of opensim-core (see ``tests/data/SOURCE.md``); everything else
(opensim-models' TRC files, which have no licence, and the GPL ezc3d test files) is read from ``../shared`` only,
by tests marked ``@pytest.mark.shared``. ``PACKMJ_SHARED`` points at another shared folder (or at a missing one,
to run the suite as a fresh clone would). Nothing here touches the file system at import time.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENDORED = ROOT / "tests" / "data"
SHARED = Path(os.environ["PACKMJ_SHARED"]) if os.environ.get("PACKMJ_SHARED") else ROOT.parent / "shared"
SHARED_GAIT = SHARED / "data" / "gait"
#: Every skip reason of this module starts with this (conftest.py checks that such tests are marked ``shared``).
SKIP_PREFIX = "real data not available: "


def _skip(rel: str) -> None:
    if SHARED.is_dir():
        why = f"{rel} is neither in tests/data nor in {SHARED_GAIT}"
    else:
        why = f"{rel} is not in tests/data and ../shared is absent ({SHARED} not found: a fresh clone)"
    pytest.skip(SKIP_PREFIX + why)


def shared_file(rel: str) -> Path:
    """``SHARED_GAIT/rel`` (a file that must not be vendored), or skip naming it."""
    p = SHARED_GAIT / rel
    if not p.is_file():
        _skip(rel)
    return p


def gait_file(rel: str) -> Path:
    """The vendored copy ``tests/data/<basename of rel>`` if there is one, else ``SHARED_GAIT/rel``, or skip."""
    v = VENDORED / Path(rel).name
    return v if v.is_file() else shared_file(rel)
