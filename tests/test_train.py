"""rawnerf-train end to end on a tiny synthetic capture: resume equivalence, outputs, improvement, develop."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.cli.develop import main as develop_main
from rawnerf.cli.train import main as train_main
from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.training.checkpoint import list_checkpoints
from rawnerf.nerf.model.images import align_frames
from rawnerf.nerf.training.step import make_train_step
from rawnerf.nerf.model.poserefine import AlignConfig, refine_poses
from rawnerf.nerf.training.presets import preset
from rawnerf.nerf.training.health import Health, params_finite
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.loop import train
from rawnerf.nerf.training.data import train_data
from rawnerf.nerf.outputs import views as views_module
from rawnerf.nerf.outputs.views import view_list
from rawnerf.nerf.training.rundir import load_run
from rawnerf.poses import rotation_angle_deg
from rawnerf.rawio import RawnerfError, read_exr

from conftest import TrainedRun


def _leaves(state) -> list[np.ndarray]:  # noqa: ANN001
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(state.params)]


def test_resume_after_interruption_matches_uninterrupted(tiny_dataset: Path, tmp_path: Path) -> None:
    # The rays of the session's 300-step run (tests/conftest.py:tiny_run) on the same dataset: its compiled step serves.
    run = RunConfig(preset="fast", steps=40, log_every=10, checkpoint_every=10, rays_per_step=1024, seed=3)
    full = train(tiny_dataset, tmp_path / "full", run)
    part = train(tiny_dataset, tmp_path / "part", run, stop_after=20)
    assert part.step == 20
    resumed = train(tiny_dataset, tmp_path / "part", run, resume=True)
    assert resumed.step == 40
    for a, b in zip(_leaves(full.state), _leaves(resumed.state)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    with pytest.raises(RawnerfError, match="already holds a run"):
        train(tiny_dataset, tmp_path / "full", run)


def test_train_cli_outputs_and_improves_on_noisy_input(tiny_dataset: Path, tiny_run: TrainedRun, tmp_path: Path) -> None:
    run_dir = tiny_run.run_dir
    assert tiny_run.code == 0
    out = tiny_run.out
    assert "step    100/300" in out and "model: model size: on (grid" in out and "rays/s" in out and "eta" in out
    # True poses, imported: used as given, not refined and not aligned.
    assert "model: pose refinement: off" in out and "aligned" not in out
    # Every optional part is printed with its reason; this capture needs none of the per-image ones.
    for part in ("exposure calibration: off", "saturation: on", "sensor sampling: on", "background: on", "masks: off", "transients: off"):
        assert f"model: {part}" in out, part
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert {d["part"] for d in metrics["analysis"]} >= {"transients", "appearance", "masks", "saturation"}
    h = metrics["held_out"]
    # Even a seconds-long fit averages the noise of the dark, ISO 12800 frames away.
    assert h["srgb_psnr_vs_clean"] > h["input_srgb_psnr_vs_clean"] + 1.0
    # Rays end in the scene, not in a translucent haze: every ray is opaque (its far end is),
    # and, the far end's light being priced, the surfaces in front of it hold nearly all of
    # the light (0.99 measured; 0.86 with the far end free; the field as it was, with open
    # rays and no grid TV, had an opacity of 0.3).
    assert h["opacity"] > 0.99 and h["scene_opacity"] > 0.9
    assert "held-out opacity 1.000, of which surfaces in front of the far end" in out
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

    # A held-out camera knocked 1.5 degrees off its (true) pose is turned most of the way back
    # by the alignment (measured: to 0.29 and 0.37 degrees with these 1024-ray steps, 0.22 and
    # 0.25 with evaluation's 4096; what is left it takes partly as a sideways shift, which a
    # forward-facing view barely tells from a turn).
    loaded = load_run(run_dir)
    test = loaded.dataset.indices("test")
    data = train_data(loaded.dataset, test)
    truth = np.asarray(data.world_from_cam)
    knocked = np.asarray(refine_poses(jnp.asarray(truth), jnp.asarray([[0.0, np.radians(1.5), 0.0, 0, 0, 0]] * len(test), jnp.float32)))
    ref_group = loaded.dataset.manifest.exposure.reference_group
    aligned = align_frames(loaded.model, loaded.space, loaded.params, data._replace(world_from_cam=jnp.asarray(knocked)), ref_group,
                           jax.random.PRNGKey(0), AlignConfig(steps=150, rays=1024))  # fmt: skip
    angle = rotation_angle_deg(truth[:, :3, :3], aligned[:, :3, :3])
    assert np.all(angle < 0.6), angle


def test_refined_cameras_train_align_and_render(
    nano_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """--pose-refinement on: the corrections train and checkpoint, evaluation aligns the held-out
    cameras and saves them, and rawnerf-develop renders the held-out views there."""
    # How well alignment converges is test_poserefine's; here a short one stands in for the
    # default 150 steps of 4096 rays, which took most of this test's time.
    monkeypatch.setattr(views_module, "AlignConfig", lambda: AlignConfig(steps=30, rays=1024))
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        # Stratified samples compile faster; where the samples go is not what this tests.
        train_main([str(nano_dataset), "-o", str(run_dir), "--steps", "40", "--probe-steps", "0", "--pose-refinement", "on",
                    "--sampler", "uniform"])  # fmt: skip
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "model: pose refinement: on" in out and "held-out camera(s) aligned to their noisy frames" in out
    loaded = load_run(run_dir)
    delta = np.asarray(loaded.params["pose"]["delta"])
    assert delta.shape == (len(loaded.dataset.indices("train")), 6) and np.all(np.isfinite(delta)) and np.any(delta != 0)
    saved = json.loads((run_dir / "metrics.json").read_text())["held_out_poses"]["world_from_cam"]
    test = loaded.dataset.indices("test")
    assert sorted(saved) == sorted(loaded.dataset.frames[i].name for i in test)
    views = view_list(loaded, "test")
    np.testing.assert_allclose(np.stack([v[1] for v in views]), np.asarray([saved[v[0]] for v in views]), atol=1e-6)
    trained = view_list(loaded, "train")  # at their corrected poses, not as ingested
    as_ingested = loaded.dataset.world_from_cam()[loaded.dataset.indices("train")]
    assert not np.allclose(np.stack([v[1] for v in trained]), as_ingested, atol=1e-7)


# --- numerical health: non-finite steps are skipped and logged; runs of them restore with a lower learning rate ---


#: The fast preset's initial learning rate: the poisoned steps below are the ones built with it.
FULL_LR = preset("fast").optim.lr_init


def _nan_images(real, state, data, key):  # noqa: ANN001, ANN202
    """The real step on NaN images: the guarded step must skip it."""
    return real(state, data._replace(images=jnp.full_like(data.images, jnp.nan)), key)


def _nan_params(real, state, data, key):  # noqa: ANN001, ANN202
    """A broken step that silently returns NaN parameters: only the loop's health check can catch it."""
    new, metrics = real(state, data, key)
    return new._replace(params=jax.tree_util.tree_map(lambda x: x * jnp.nan, new.params)), metrics


def _poisoned(from_call: int, built: list[float], spoil=_nan_images, bad_rate=lambda lr: lr == FULL_LR):  # noqa: ANN001, ANN202
    """A ``make_step`` whose steps, at the learning rates ``bad_rate`` picks, go bad from their ``from_call``-th call on.

    ``spoil(real_step, state, data, key)`` is what a bad call does; ``built``
    records the initial learning rate of every step built.
    """

    def make(model, space, reference_group):  # noqa: ANN001, ANN202
        real = make_train_step(model, space, reference_group)
        built.append(model.optim.lr_init)
        bad, calls = bad_rate(model.optim.lr_init), [0]

        def step(state, data, key):  # noqa: ANN001, ANN202
            calls[0] += 1
            return spoil(real, state, data, key) if bad and calls[0] > from_call else real(state, data, key)

        return step

    return make


def _events(run_dir: Path) -> list[dict]:
    return [r for r in map(json.loads, (run_dir / "log.jsonl").read_text().splitlines()) if "event" in r]


def test_consecutive_non_finite_steps_restore_the_last_good_state_at_half_the_rate(nano_dataset: Path, tmp_path: Path) -> None:
    # 256 rays of the default model on the session's nano dataset and no probe, as every short run on it
    # here (the probe and the sampler are not what they test): one compiled step serves them all.
    run = RunConfig(steps=80, log_every=10, checkpoint_every=20, rays_per_step=256, seed=1, max_consecutive_skips=10, probe_steps=0)
    built: list[float] = []
    warnings: list[str] = []
    result = train(nano_dataset, tmp_path / "run", run, make_step=_poisoned(30, built), on_warning=warnings.append)
    # Steps 31-40 got NaN losses and were skipped; at the check after step 40 the state of step 30
    # came back with a step rebuilt at half the learning rate, which trained on to the end.
    assert built == [FULL_LR, FULL_LR * 0.5]
    assert result.health == Health(lr_scale=0.5, restores=1, skipped=10, consecutive=0)
    events = _events(tmp_path / "run")
    assert events[0] == {"event": "skipped", "step": 40, "steps": list(range(31, 41)), "skipped_total": 10}
    assert {k: events[1][k] for k in ("event", "step", "to_step", "lr_scale", "restores")} == {
        "event": "restore", "step": 40, "to_step": 30, "lr_scale": 0.5, "restores": 1}  # fmt: skip
    assert len(events) == 2
    assert "step 31-40: non-finite loss or gradients, skipped (10 so far)" in warnings[0]
    assert "restored the state of step 30 and cut the learning rate to 0.5x (restore 1 of at most 3)" in warnings[1]
    assert [h.step for h in result.history] == [10, 20, 30, 40, 50, 60, 70, 80]
    assert result.history[-1].skipped == 10 and result.step == 80
    assert params_finite(result.state.params)
    sidecar = json.loads((tmp_path / "run" / "checkpoints" / "ckpt_00000080.json").read_text())
    assert {k: sidecar["run"][k] for k in ("lr_scale", "restores", "skipped")} == {"lr_scale": 0.5, "restores": 1, "skipped": 10}

    # Cut back to its checkpoint of step 60 (after the restore), the run resumes with its step built
    # at the recorded rate (only at it): the same result.
    (tmp_path / "run" / "checkpoints" / "ckpt_00000080.npz").unlink()
    built.clear()
    resumed = train(nano_dataset, tmp_path / "run", run, resume=True, make_step=_poisoned(30, built))
    assert built == [FULL_LR * 0.5] and resumed.health == result.health
    for a, b in zip(jax.tree_util.tree_leaves(result.state), jax.tree_util.tree_leaves(resumed.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [h.step for h in resumed.history] == [10, 20, 30, 40, 50, 60, 70, 80]


def test_non_finite_parameters_are_never_checkpointed_and_a_hopeless_run_gives_up(nano_dataset: Path, tmp_path: Path) -> None:
    run = RunConfig(steps=60, log_every=5, checkpoint_every=10, rays_per_step=256, seed=1, max_consecutive_skips=5, max_restores=1,
                    probe_steps=0)
    built: list[float] = []
    # A step that silently returns NaN parameters from its 13th call on, at every rate: the check after
    # step 15 catches it (nothing was checkpointed since step 10) and goes back to step 10 at half the
    # rate; the rebuilt step fails the same way at step 23, and one restore is all this run allows.
    with pytest.raises(RawnerfError, match=r"training failed at step 25: the parameters became non-finite, "
                                           r"after 1 restore with the learning rate cut to 0.5x"):  # fmt: skip
        train(nano_dataset, tmp_path / "run", run, make_step=_poisoned(12, built, _nan_params, lambda lr: True), on_warning=lambda m: None)
    assert built == [FULL_LR, FULL_LR * 0.5]
    events = _events(tmp_path / "run")
    # (Steps that start from NaN parameters have NaN losses too: the guarded step skips them.)
    assert [(e["event"], e["step"], e.get("steps"), e.get("to_step")) for e in events] == [
        ("skipped", 15, [14, 15], None), ("restore", 15, None, 10), ("skipped", 25, [24, 25], None)]  # fmt: skip
    assert events[1]["reason"] == "the parameters became non-finite"
    paths = list_checkpoints(tmp_path / "run" / "checkpoints")
    assert [p.name for p in paths] == ["ckpt_00000010.npz", "ckpt_00000020.npz"]
    for path in paths:
        with np.load(path, allow_pickle=False) as data:
            assert all(np.all(np.isfinite(data[k])) for k in data.files if data[k].dtype.kind == "f"), path


def test_nan_pixels_in_the_dataset_skip_only_the_steps_that_sample_them(nano_dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "dataset"
    shutil.copytree(nano_dataset, copy)
    images = np.load(copy / "images.npy", mmap_mode="r+", allow_pickle=False)
    frame = load_dataset(copy).indices("train")[0]
    images[frame, 4:8, 4:8] = np.nan  # 16 of the 6144 training pixels
    images.flush()
    del images
    warnings: list[str] = []
    # 256 rays = 64 pixels a step (one ray per CFA site of each); the same model as the tests
    # above, so the step they compiled is reused.
    run = RunConfig(steps=80, log_every=10, checkpoint_every=80, rays_per_step=256, seed=2, probe_steps=0)
    result = train(copy, tmp_path / "run", run, on_warning=warnings.append)
    assert result.model.sites.count == 4
    name = load_dataset(copy).frames[frame].name
    assert f"training frames with NaN/Inf pixels: {name} (16 px)" in warnings[0]
    skipped = [s for e in _events(tmp_path / "run") for s in e["steps"]]
    # A step draws 64 of 6144 pixels: 1 - (1 - 16/6144)^64 = 15 % of the steps sample the NaN patch
    # (12 of 80 expected); never 20 in a row here.
    assert 4 < len(skipped) < 24 and result.health.skipped == len(skipped) and result.health.restores == 0
    assert all(e["event"] == "skipped" for e in _events(tmp_path / "run"))
    assert result.history[-1].skipped == len(skipped)
    assert params_finite(result.state.params)


def test_auto_preset_needs_minutes_and_says_why(nano_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(RawnerfError, match="give --minutes"):
        train(nano_dataset, tmp_path / "a", RunConfig(preset="auto", steps=5))
    notes: list[str] = []
    result = train(nano_dataset, tmp_path / "b", RunConfig(preset="auto", minutes=0.05, log_every=5, rays_per_step=256), on_note=notes.append)
    chosen = json.loads((tmp_path / "b" / "config.json").read_text())["run"]["preset"]
    assert chosen in ("fast", "balanced", "quality") and result.step >= 10
    # The reason cites the shipped measurements, and the resolved preset is what --resume reuses.
    assert any(n.startswith("preset auto: ") and "dB" in n for n in notes), notes


def test_more_devices_than_the_host_has_is_a_clear_error(nano_dataset: Path, tmp_path: Path) -> None:
    n = len(jax.local_devices())
    with pytest.raises(RawnerfError, match=f"this host has {n} device"):
        train(nano_dataset, tmp_path / "r", RunConfig(steps=5, devices=n + 1))
