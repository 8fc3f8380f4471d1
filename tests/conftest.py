"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def _shared_dir() -> Path:
    """``shared/`` next to the repository root, or next to a folder above it (a git worktree kept in
    ``wt/NAME`` beside the main checkout); MAVDOB_SHARED_DIR overrides."""
    env = os.environ.get("MAVDOB_SHARED_DIR")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[1]
    for parent in root.parents:
        if (parent / "shared").is_dir():
            return parent / "shared"
    return root.parent / "shared"


def _published(kind: str, pattern: str) -> Path:
    folder = _shared_dir() / kind
    if not folder.is_dir() or not any(folder.glob(pattern)):
        pytest.skip(f"shared {kind} not found in {folder}")
    return folder


@pytest.fixture(scope="session")
def shared_tlogs_dir() -> Path:
    """The published captures in ``../shared/tlogs``; tests using it skip when they are absent."""
    return _published("tlogs", "*.tlog")


@pytest.fixture(scope="session")
def shared_ulogs_dir() -> Path:
    """The published PX4 flight logs in ``../shared/ulogs``; tests using it skip when they are absent."""
    return _published("ulogs", "*.ulg")
