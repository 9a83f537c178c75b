"""Training a dataset into a run directory: the loop, evaluation and outputs.

A run directory holds::

    config.json        the resolved run and model config (what ``--resume`` reuses)
    checkpoints/       ckpt_XXXXXXXX.npz + .json (see :mod:`.checkpoint`), the last few
    log.jsonl          one line per logged step: step, loss, psnr, rays/s, seconds
    metrics.json       at the end: held-out metrics, time, throughput, calibration
    plots/             loss.png, psnr.png and contact_sheet.png

The loop itself only calls the jitted step; everything on the host (logging,
evaluation, checkpoints) happens every N steps, so the device (CPU or GPU) is
kept busy.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..dataset.format import Dataset, load_dataset
from ..rawio import RawnerfError
from .checkpoint import load_latest_checkpoint, save_checkpoint
from .field import FieldConfig
from .model import ModelConfig, TrainData, TrainState, init_state, make_image_renderer, make_train_step, mean_radiance
from .optim import OptimConfig
from .presets import fit_to_images, preset
from .rays import Intrinsics
from .render import RenderConfig, SceneSpace


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How long and how to train (the model itself comes from the preset)."""

    preset: str = "fast"
    steps: int | None = None  # None: the preset's, or what fits in ``minutes``
    minutes: float | None = None
    seed: int = 0
    log_every: int = 50
    eval_every: int = 500  # 0: only at the end
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    eval_downscale: int = 2  # periodic evaluation renders at 1/N resolution


@dataclasses.dataclass(frozen=True)
class LogLine:
    step: int
    total: int
    loss: float
    psnr: float  # raw-space PSNR of the training batch (from its MSE)
    rays_per_s: float
    elapsed_s: float
    eta_s: float
    skipped: int


def space_from_manifest(manifest: dict[str, Any], downscale: int = 1) -> SceneSpace:
    """The scene parameterisation and intrinsics (binned resolution / ``downscale``)."""
    k = manifest["intrinsics"]
    intr = Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"], width=int(k["width"]), height=int(k["height"]))
    if downscale > 1:
        intr = intr.rescaled(intr.width // downscale, intr.height // downscale)
    scene = manifest["scene"]
    return SceneSpace(
        parameterisation=scene["parameterisation"],
        near=float(scene["near"]),
        far=float(scene["far"]),
        intrinsics=intr,
        start=float(scene.get("start", 0.0)),
    )


def train_data(dataset: Dataset, indices: list[int]) -> TrainData:
    """The training frames as device arrays (float16 pixels, float32 poses)."""
    frames = dataset.frames
    return TrainData(
        images=jnp.asarray(np.asarray(dataset.images[indices])),
        world_from_cam=jnp.asarray(dataset.world_from_cam()[indices]),
        relative_exposure=jnp.asarray([frames[i]["relative_exposure"] for i in indices], jnp.float32),
        group=jnp.asarray([frames[i]["exposure_group"] for i in indices], jnp.int32),
    )


def model_to_json(cfg: ModelConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def model_from_json(d: dict[str, Any]) -> ModelConfig:
    field = dict(d["field"])
    field["resolution"] = tuple(field["resolution"])
    return ModelConfig(
        field=FieldConfig(**field),
        render=RenderConfig(**d["render"]),
        optim=OptimConfig(**d["optim"]),
        rays_per_step=int(d["rays_per_step"]),
        distortion_weight=float(d.get("distortion_weight", 0.0)),
        tv_weight=float(d.get("tv_weight", 0.0)),
    )


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=1) + "\n")
    os.replace(tmp, path)


def _steps_for_minutes(step_fn: Callable, state: TrainState, data: TrainData, key: jax.Array, minutes: float) -> int:
    """Times a few steps (after compiling) to turn a time budget into a step count."""
    s, m = step_fn(state, data, key)
    jax.block_until_ready(m["loss"])
    t0 = time.perf_counter()
    for _ in range(5):
        s, m = step_fn(s, data, key)
    jax.block_until_ready(m["loss"])
    per_step = (time.perf_counter() - t0) / 5
    return max(10, int(minutes * 60.0 / per_step))


@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    state: TrainState
    model: ModelConfig
    space: SceneSpace
    steps: int
    train_seconds: float
    rays_per_s: float
    history: tuple[LogLine, ...]


def train(
    dataset_dir: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    run: RunConfig = RunConfig(),
    *,
    resume: bool = False,
    on_log: Callable[[LogLine], None] = lambda line: None,
    on_note: Callable[[str], None] = lambda note: None,
    stop_after: int | None = None,
) -> TrainResult:
    """Trains the dataset into ``run_dir`` (see the module docstring).

    Args:
        resume: continue from the newest valid checkpoint, with the saved config.
        on_log: called with each progress line.
        on_note: called with each model decision and its reason (for people).
        stop_after: stop (after checkpointing) at this step without finishing; for
            tests of interruption and resumption.
    """
    dataset = load_dataset(dataset_dir)
    run_dir = Path(run_dir)
    train_idx = dataset.indices("train")
    if not train_idx:
        raise RawnerfError(dataset_dir, "the dataset has no posed training frame")
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, train_idx)
    num_groups = len(dataset.manifest["exposure"]["groups"])
    reference_group = int(dataset.manifest["exposure"]["reference_group"])
    config_path = run_dir / "config.json"
    if resume:
        if not config_path.is_file():
            raise RawnerfError(run_dir, "nothing to resume (no config.json); start without --resume")
        saved = json.loads(config_path.read_text())
        model = model_from_json(saved["model"])
        run = RunConfig(**saved["run"])
        total = int(saved["total_steps"])
    else:
        if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
            raise RawnerfError(run_dir, "already holds a run; pass --resume to continue it or choose another directory")
        model, why = fit_to_images(preset(run.preset, run.steps), space.intrinsics.width)
        on_note(why)
        total = run.steps or model.optim.total_steps
    base_key = jax.random.PRNGKey(run.seed)
    init_key, step_key = jax.random.split(base_key)
    step_fn = make_train_step(model, space, reference_group)
    radiance = mean_radiance(data)
    state = init_state(init_key, model, num_groups, radiance)
    if not resume and run.minutes is not None and run.steps is None:
        total = _steps_for_minutes(step_fn, state, data, step_key, run.minutes)
        model, _ = fit_to_images(preset(run.preset, total), space.intrinsics.width)
        step_fn = make_train_step(model, space, reference_group)
        state = init_state(init_key, model, num_groups, radiance)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        _write_json(
            config_path,
            {
                "run": dataclasses.asdict(run),
                "model": model_to_json(model),
                "total_steps": total,
                "dataset": str(Path(dataset_dir).resolve()),
                "space": {"parameterisation": space.parameterisation, "near": space.near, "far": space.far},
                "devices": [str(d) for d in jax.devices()],
            },
        )
        (run_dir / "log.jsonl").write_text("")
    start = 0
    if resume:
        loaded = load_latest_checkpoint(run_dir / "checkpoints", state)
        if loaded is not None:
            state, _, start = loaded
    history: list[LogLine] = []
    t_start = time.perf_counter()
    t_last, step_last = t_start, start
    skipped = 0
    end = total if stop_after is None else min(total, stop_after)
    log_file = open(run_dir / "log.jsonl", "a")
    try:
        for step in range(start, end):
            state, metrics = step_fn(state, data, step_key)
            done = step + 1
            if done % run.log_every == 0 or done == end:
                m = jax.device_get(metrics)
                skipped += int(m["skipped"])
                now = time.perf_counter()
                rays_s = model.rays_per_step * (done - step_last) / max(now - t_last, 1e-9)
                t_last, step_last = now, done
                mse = max(float(m["mse"]), 1e-12)
                line = LogLine(
                    step=done,
                    total=total,
                    loss=float(m["loss"]),
                    psnr=float(-10 * np.log10(mse)),
                    rays_per_s=rays_s,
                    elapsed_s=now - t_start,
                    eta_s=(total - done) * model.rays_per_step / max(rays_s, 1e-9),
                    skipped=skipped,
                )
                history.append(line)
                log_file.write(json.dumps(dataclasses.asdict(line)) + "\n")
                log_file.flush()
                on_log(line)
            if done % run.checkpoint_every == 0 or done == end:
                save_checkpoint(run_dir / "checkpoints", state, step_key, done, keep=run.keep_checkpoints)
    finally:
        log_file.close()
    seconds = time.perf_counter() - t_start
    steps_run = end - start
    return TrainResult(
        run_dir=run_dir,
        state=state,
        model=model,
        space=space,
        steps=end,
        train_seconds=seconds,
        rays_per_s=model.rays_per_step * steps_run / max(seconds, 1e-9),
        history=tuple(history),
    )


def renderer_for(result: TrainResult, downscale: int = 1):
    """A full-image renderer for the trained scene at 1/``downscale`` resolution."""
    space = result.space
    if downscale > 1:
        k = space.intrinsics
        space = dataclasses.replace(space, intrinsics=k.rescaled(k.width // downscale, k.height // downscale))
    return make_image_renderer(result.model, space)
