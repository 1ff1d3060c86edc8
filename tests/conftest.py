"""Shared test fixtures: the real-mesh fixtures beside the clone, and small output folders."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
FIXTURES = REPO.parent / "shared" / "fixtures" / "meshes"


@pytest.fixture
def fixtures_dir() -> Path:
    """../shared/fixtures/meshes; tests that need it skip on a user's clone without it."""
    if not FIXTURES.is_dir():
        pytest.skip(f"real-mesh fixtures not found at {FIXTURES} (they sit beside the clone in CI)")
    return FIXTURES
