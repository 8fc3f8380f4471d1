"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def shared_tlogs_dir() -> Path:
    """The published captures in ``../shared/tlogs`` next to the repository root.

    Override with MAVDOB_SHARED_DIR pointing at the ``shared/`` directory.  Tests using this
    fixture are skipped when the directory or its ``.tlog`` files are absent.
    """
    env = os.environ.get("MAVDOB_SHARED_DIR")
    shared = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"
    tlogs = shared / "tlogs"
    if not tlogs.is_dir() or not any(tlogs.glob("*.tlog")):
        pytest.skip(f"shared captures not found in {tlogs}")
    return tlogs
