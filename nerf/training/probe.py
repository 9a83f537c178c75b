"""The analysis probe: a short static fit of the training views, to see what it cannot explain.

:func:`probe_scene` trains a plain copy of the run's model (no optional parts, one
ray per pixel, fewer rays a step) for a few hundred steps, renders every training
view at 1/``downscale`` resolution and returns them with the training frames
block-averaged to that size (which also averages their noise down) and the noise
the sensor alone gives those block means (:class:`ProbeFit`), for
:mod:`rawnerf.nerf.training.analysis` to test against. Its parameters are then
discarded: the run itself starts from scratch with the parts the probe called for,
so a resumed run never depends on the probe.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import jax
import numpy as np

from ..model.camera import expose
from ..model.config import ModelConfig
from ..model.images import make_image_renderer
from ..model.loss import TrainData
from ..model.render import SceneSpace
from ..model.sites import SiteLayout
from .analysis import ProbeFit, downscale_frames
from .step import init_state, make_train_step

PROBE_RAYS = 2048


def probe_model(model: ModelConfig, steps: int) -> ModelConfig:
    """The run's model stripped to its static core, scheduled for ``steps``."""
    optim = dataclasses.replace(model.optim, total_steps=steps, warmup_steps=max(1, min(model.optim.warmup_steps, steps // 10)))
    return dataclasses.replace(
        model,
        transient=None,
        appearance=None,
        sites=SiteLayout(),
        rays_per_step=min(model.rays_per_step, PROBE_RAYS),
        optim=optim,
    )


def probe_scene(
    dataset: object,
    indices: Sequence[int],
    data: TrainData,
    space: SceneSpace,
    model: ModelConfig,
    reference_group: int,
    radiance: np.ndarray,
    key: jax.Array,
    steps: int,
    downscale: int = 4,
    *,
    seconds: float | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> ProbeFit:
    """A static fit of up to ``steps`` steps and its renders of the training views (see the module
    docstring); fewer steps (``ProbeFit.steps`` says how many ran) when they take more than
    ``seconds`` on ``clock()``, counted from the end of the first step (which compiles)."""
    cfg = probe_model(model, steps)
    frames = [dataset.frames[i] for i in indices]  # type: ignore[attr-defined]
    num_groups = len(dataset.manifest.exposure.groups)  # type: ignore[attr-defined]
    step = make_train_step(cfg, space, reference_group)
    state = init_state(key, cfg, num_groups, radiance)
    ran, until = 0, None
    while ran < steps and (until is None or clock() < until):
        state, metrics = step(state, data, key)
        if seconds is not None:
            jax.block_until_ready(metrics["loss"])  # the clock must see the step done, not just queued
            until = clock() + seconds if ran == 0 else until
        ran += 1
    k = space.intrinsics
    # Block means of f x f pixels, the remainder cropped: the grid shares the top-left corner.
    f = downscale
    small = dataclasses.replace(space, intrinsics=k.scaled(1.0 / f, 1.0 / f, max(1, k.width // f), max(1, k.height // f)))
    render = make_image_renderer(cfg, small)
    params = state.params
    calibration = np.asarray(jax.device_get(params["calibration"]))
    poses = np.asarray(jax.device_get(data.world_from_cam))
    renders = np.stack(
        [expose(render(params["field"], poses[n])["rgb"], np.float32(f.relative_exposure), calibration, f.exposure_group,
                reference_group) for n, f in enumerate(frames)]  # fmt: skip
    ).astype(np.float32)
    images, saturated = downscale_frames(
        np.asarray(dataset.images[list(indices)]), np.asarray(dataset.saturated[list(indices)]), downscale  # type: ignore[attr-defined]
    )
    h, w = renders.shape[1:3]
    noise_var = None
    if data.noise is not None:
        # A binned pixel is one R site, the mean of two G sites and one B site; a block mean averages f^2 of them.
        sites = np.array([1.0, 2.0, 1.0], np.float32) * f * f
        profile = np.asarray(jax.device_get(data.noise), np.float32)  # (N, 3, 2) S, O per channel
        level = np.maximum(renders, 0.0)
        noise_var = (profile[:, None, None, :, 0] * level + profile[:, None, None, :, 1]) / sites
    groups = np.array([f.exposure_group for f in frames])
    return ProbeFit(images[:, :h, :w], renders, saturated[:, :h, :w], groups, noise_var, poses[:, :4, :4], ran)
