"""rawnerf-train end to end on a tiny synthetic capture: resume equivalence, outputs, improvement, develop."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from rawnerf.cli.develop import main as develop_main
from rawnerf.cli.train import main as train_main
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.train import RunConfig, train
from rawnerf.rawio import RawnerfError, read_exr
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import preset_by_name


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12-view dark-room capture of 192x144 with its true poses and depth bounds as a transforms.json."""
    root = tmp_path_factory.mktemp("tiny")
    preset = dataclasses.replace(preset_by_name("dark-room"), views=12, test_views=1, width=192, height=144, jpeg=False)
    make_capture(root / "capture", preset, seed=5)
    write_true_poses(root / "capture")
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, holdout_every=6))
    return root / "dataset"


def _leaves(state) -> list[np.ndarray]:  # noqa: ANN001
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(state.params)]


def test_resume_after_interruption_matches_uninterrupted(tiny_dataset: Path, tmp_path: Path) -> None:
    run = RunConfig(preset="fast", steps=40, log_every=10, checkpoint_every=10, seed=3)
    full = train(tiny_dataset, tmp_path / "full", run)
    part = train(tiny_dataset, tmp_path / "part", run, stop_after=20)
    assert part.steps == 20
    resumed = train(tiny_dataset, tmp_path / "part", run, resume=True)
    assert resumed.steps == 40
    for a, b in zip(_leaves(full.state), _leaves(resumed.state)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    with pytest.raises(RawnerfError, match="already holds a run"):
        train(tiny_dataset, tmp_path / "full", run)


def test_train_cli_outputs_and_improves_on_noisy_input(tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        train_main([str(tiny_dataset), "-o", str(run_dir), "--steps", "300", "--log-every", "100"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "step    100/300" in out and "model: grid" in out and "rays/s" in out and "eta" in out
    metrics = json.loads((run_dir / "metrics.json").read_text())
    h = metrics["held_out"]
    # Even a seconds-long fit averages the noise of the dark, ISO 12800 frames away.
    assert h["srgb_psnr_vs_clean"] > h["input_srgb_psnr_vs_clean"] + 1.0
    assert np.isfinite(h["raw_psnr_vs_clean"]) and metrics["rays_per_s"] > 0
    assert metrics["steps"] == 300 and metrics["calibration"][0]["reference"]
    for name in ("config.json", "log.jsonl", "plots/loss.png", "plots/psnr.png", "plots/contact_sheet.png"):
        assert (run_dir / name).is_file(), name
    assert len(list((run_dir / "checkpoints").glob("ckpt_*.npz"))) == 1
    lines = (run_dir / "log.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [100, 200, 300]

    # rawnerf-develop RUN_DIR renders the held-out view and a path: EXR, PNG and depth.
    renders = tmp_path / "renders"
    with pytest.raises(SystemExit) as info:
        develop_main([str(run_dir), "-o", str(renders), "--views", "test", "--ev", "-2", "0"])
    assert info.value.code == 0
    name = json.loads((tiny_dataset / "manifest.json").read_text())["images"][0]["name"]
    for suffix in (".exr", "_ev-2.png", "_ev+0.png", "_depth.exr", "_depth.png"):
        assert (renders / f"{name}{suffix}").is_file(), suffix
    rgb, attrs = read_exr(renders / f"{name}.exr")
    assert rgb.shape == (72, 96, 3) and np.all(np.isfinite(rgb))
    path = tmp_path / "path"
    with pytest.raises(SystemExit) as info:
        develop_main([str(run_dir), "-o", str(path), "--views", "path", "--path-frames", "4"])
    assert info.value.code == 0
    assert sorted(p.name for p in path.glob("path_*.png") if "depth" not in p.name) == [f"path_{k:04d}.png" for k in range(4)]
