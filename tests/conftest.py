"""Test-wide settings and shared fixtures.

JAX's strict dtype promotion and rank promotion are on for every test (as in
equinox's suite): an accidental float64 or an implicit broadcast between arrays of
different rank raises instead of passing silently.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")


def pytest_configure(config: pytest.Config) -> None:
    # One persistent compilation cache for the session, this process and the commands the tests
    # start: many tests compile the same step or renderer for the same tiny shapes, and a cache hit
    # returns the same executable, so results do not change. It starts empty each session.
    if os.environ.get("RAWNERF_TEST_NO_CACHE"):
        return
    cache = Path(tempfile.mkdtemp(prefix="rawnerf-test-jax-cache-"))
    config.add_cleanup(lambda: shutil.rmtree(cache, ignore_errors=True))
    settings = {"JAX_COMPILATION_CACHE_DIR": str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}  # fmt: skip
    os.environ.update(settings)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

#: The real camera file shared with the project (a Sony ILCE-7RM3 ARW).
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def sony_arw() -> Path:
    path = Path(os.environ.get("RAWNERF_SHARED_DATA", SHARED_DATA)) / "sony_ilce7rm3.arw"
    if not path.is_file():
        pytest.fail(f"the shared camera file {path} is missing (expected ../shared/data beside the checkout)")
    return path
