"""Shared fixtures. Tests that need the real test plants (``$PLANTBAKE_LIBRARY``, else ../shared/plants
beside the checkout) use ``shared_plants`` and skip when absent."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# Tests mirror the package layout (tests/load, tests/transfer, ...); the shared helper modules
# (hardcases, jobs_fixtures, asset_artifacts, transfer_scenes) live here, one level up.
sys.path.insert(0, str(Path(__file__).resolve().parent))

REPO = Path(__file__).resolve().parents[1]
SHARED_PLANTS = Path(os.environ.get("PLANTBAKE_LIBRARY") or REPO.parent / "shared" / "plants")


@pytest.fixture(scope="session")
def shared_plants() -> Path:
    if not SHARED_PLANTS.is_dir():
        pytest.skip(f"{SHARED_PLANTS} is absent")
    return SHARED_PLANTS


@pytest.fixture(scope="module")
def renderer():
    """One headless GL renderer per test module (imported here only when a test asks for it)."""
    from renderer.render import Renderer

    r = Renderer()
    yield r
    r.release()
