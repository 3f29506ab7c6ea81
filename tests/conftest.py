"""Shared fixtures: paths to the real data and models in ../shared (tests skip where absent)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("FLYCAMD_SHARED", REPO.parent / "shared"))
DATA = Path(os.environ.get("FLYCAMD_DATA", SHARED / "data"))
MODELS = Path(os.environ.get("FLYCAMD_MODELS", str(SHARED / "models")).split(":")[0])

# The benchmark remembers file facts (frame counts, hashes) across runs; keep the tests' out of ~/.cache.
os.environ.setdefault("FLYCAMD_CACHE_DIR", tempfile.mkdtemp(prefix="flycamd-test-cache-"))

# Model lookups in the code under test go through FLYCAMD_MODELS; point it at ../shared/models.
if MODELS.is_dir():
    os.environ.setdefault("FLYCAMD_MODELS", str(MODELS))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """../shared/data, or skip."""
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA} (set FLYCAMD_DATA)")
    return DATA


@pytest.fixture(scope="session")
def models_dir() -> Path:
    """../shared/models, or skip."""
    if not MODELS.is_dir():
        pytest.skip(f"models not found at {MODELS} (set FLYCAMD_MODELS)")
    return MODELS
