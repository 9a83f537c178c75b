"""Test-wide settings and shared fixtures.

JAX's strict dtype promotion and rank promotion are on for every test (as in
equinox's suite): an accidental float64 or an implicit broadcast between arrays of
different rank raises instead of passing silently.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

#: The real camera file shared with the project (a Sony ILCE-7RM3 ARW).
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def sony_arw() -> Path:
    path = Path(os.environ.get("RAWNERF_SHARED_DATA", SHARED_DATA)) / "sony_ilce7rm3.arw"
    if not path.is_file():
        pytest.fail(f"the shared camera file {path} is missing (expected ../shared/data beside the checkout)")
    return path
