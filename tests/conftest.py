"""Test-wide settings and shared fixtures.

JAX's strict dtype promotion and rank promotion are on for every test (as in
equinox's suite): an accidental float64 or an implicit broadcast between arrays of
different rank raises instead of passing silently.

The synthetic datasets and the one trained run that several test files read are made
once a session in each of the suite's two processes (the trained run in one only: see
:func:`pytest_collection_modifyitems`), and tests only read them: the suite's time goes on
simulation, ingest, compilation and training, and each of these is paid once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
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
    if "RAWNERF_TEST_JAX_CACHE" in os.environ:  # an xdist worker: the main process made it
        cache = Path(os.environ["RAWNERF_TEST_JAX_CACHE"])
    else:
        cache = Path(tempfile.mkdtemp(prefix="rawnerf-test-jax-cache-"))
        os.environ["RAWNERF_TEST_JAX_CACHE"] = str(cache)
        config.add_cleanup(lambda: shutil.rmtree(cache, ignore_errors=True))
    settings = {"JAX_COMPILATION_CACHE_DIR": str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}  # fmt: skip
    os.environ.update(settings)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # The suite runs in two processes (pytest-xdist, --dist loadgroup: pyproject.toml). Each file's
    # tests stay in one process, so a module's fixtures are made once; so do all the tests that read
    # the session's trained run or its dataset, so the run is trained once and its compiled step
    # serves them all.
    for item in items:
        shared = {"tiny_run", "tiny_dataset"} & set(getattr(item, "fixturenames", ()))
        item.add_marker(pytest.mark.xdist_group("tiny_run" if shared else item.path.stem))


#: The real camera file shared with the project (a Sony ILCE-7RM3 ARW).
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def sony_arw() -> Path:
    path = Path(os.environ.get("RAWNERF_SHARED_DATA", SHARED_DATA)) / "sony_ilce7rm3.arw"
    if not path.is_file():
        pytest.fail(f"the shared camera file {path} is missing (expected ../shared/data beside the checkout)")
    return path


def posed_dark_room(root: Path, *, views: int, width: int, height: int, seed: int, holdout_every: int) -> Path:
    """A dark-room capture (mosaic ``width`` x ``height``) ingested with its true poses; the dataset path."""
    from rawnerf.dataset.ingest import IngestConfig, ingest
    from rawnerf.synth.capture import make_capture, write_true_poses
    from rawnerf.synth.presets import preset_by_name

    preset = dataclasses.replace(preset_by_name("dark-room"), views=views, test_views=1, width=width, height=height, jpeg=False)
    make_capture(root / "capture", preset, seed=seed)
    write_true_poses(root / "capture")
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, holdout_every=holdout_every))
    return root / "dataset"


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12-view dark-room capture of 192x144 (96x72 binned) with its true poses, 2 held out."""
    return posed_dark_room(tmp_path_factory.mktemp("tiny"), views=12, width=192, height=144, seed=5, holdout_every=6)


@pytest.fixture(scope="session")
def nano_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 dark-room views of 32x24 binned pixels (2 held out) with their true poses: for quick runs."""
    return posed_dark_room(tmp_path_factory.mktemp("nano"), views=10, width=64, height=48, seed=2, holdout_every=5)


@dataclasses.dataclass(frozen=True)
class TrainedRun:
    """What ``rawnerf-train`` wrote and printed: the run directory, its exit status and stdout."""

    run_dir: Path
    code: int
    out: str


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> TrainedRun:
    """``rawnerf-train`` on :func:`tiny_dataset` as a user runs it (the default probe and
    decisions), 300 steps of 1024 rays: the run that the train, develop, defocus and viewer
    tests read. Nothing may write into its directory."""
    from rawnerf.cli.train import main as train_main

    run_dir = tmp_path_factory.mktemp("tiny-run") / "run"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            train_main([str(tiny_dataset), "-o", str(run_dir), "--steps", "300", "--log-every", "100", "--rays-per-step", "1024"])
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
    return TrainedRun(run_dir, code, out.getvalue())
