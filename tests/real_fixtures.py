"""Where the real recordings of ``../shared/fixtures/real/`` are (see its SOURCES.md).

``TERRAINRISK_REAL_FIXTURES`` names the folder (CI sets it; a relative path is taken from the
repository root). With the variable set, a missing file is a test failure; without it, the default
folder beside the repository is used and, where it is absent, the tests are skipped with a reason.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ENV = "TERRAINRISK_REAL_FIXTURES"
DEFAULT = ROOT.parent / "shared" / "fixtures" / "real"


def real_fixtures_dir() -> Path:
    """The fixtures folder; skips the test when it is absent and the variable is not set."""
    env = os.environ.get(ENV)
    if env:
        base = Path(env)
        return base if base.is_absolute() else ROOT / base
    if not DEFAULT.is_dir():
        pytest.skip(f"real fixtures folder {DEFAULT} is absent (set {ENV} to run these tests)")
    return DEFAULT


def real_fixture(rel: str) -> Path:
    """Path of one fixture file/folder; a failure when it is missing."""
    p = real_fixtures_dir() / rel
    if not p.exists():
        pytest.fail(
            f"real fixture {p} is missing ({ENV}={os.environ.get(ENV, '(unset)')}); see SOURCES.md"
        )
    return p
