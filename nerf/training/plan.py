"""Planning a run: the preset and its overrides, devices, the optional parts the data
calls for (each with its reason), and how many steps fit a time budget.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ...dataset.format import Dataset
from ...rawio import RawnerfError
from ..model.appearance import AppearanceConfig
from ..model.config import ModelConfig
from ..model.loss import TrainData
from ..model.maskhead import MaskConfig
from ..model.poserefine import PoseRefineConfig
from ..model.proposal import ProposalConfig
from ..model.render import SceneSpace
from ..model.sites import SiteLayout
from ..model.transient import TransientConfig
from .analysis import (
    Decision,
    analyse_dataset,
    decide_appearance,
    decide_pose_refinement,
    decide_transients,
)
from .config import RunConfig
from .devices import data_parallel_mesh, replicate
from .step import TrainState


def steps_for_minutes(step_fn: Callable, state: TrainState, data: TrainData, key: jax.Array, minutes: float) -> int:
    """Times a few steps (after compiling) to turn a time budget into a step count."""
    s, m = step_fn(state, data, key)
    jax.block_until_ready(m["loss"])
    t0 = time.perf_counter()
    for _ in range(5):
        s, m = step_fn(s, data, key)
    jax.block_until_ready(m["loss"])
    per_step = (time.perf_counter() - t0) / 5
    return max(10, int(minutes * 60.0 / per_step))


def model_for_run(model: ModelConfig, run: RunConfig) -> ModelConfig:
    """The preset's model with the run's overrides (rays per step, sampler)."""
    if run.rays_per_step is not None:
        model = dataclasses.replace(model, rays_per_step=int(run.rays_per_step))
    if run.sampler is not None:
        proposal = ProposalConfig() if run.sampler == "proposal" else None
        model = dataclasses.replace(model, render=dataclasses.replace(model.render, proposal=proposal))
    return model


def auto_preset(run: RunConfig, run_dir: Path, on_note: Callable[[str], None]) -> str:
    """``--preset auto``: the preset the shipped measurements say is best in ``run.minutes``."""
    from .auto import choose_preset, load_preset_table
    from .presets import PRESETS

    if run.minutes is None or run.steps is not None:
        raise RawnerfError(run_dir, "--preset auto chooses by time: give --minutes (and no --steps)")
    name, why = choose_preset(run.minutes, load_preset_table(), names=tuple(PRESETS))
    on_note(f"preset auto: {why}")
    return name


def device_mesh(run: RunConfig, model: ModelConfig, run_dir: Path, on_note: Callable[[str], None]) -> Mesh | None:
    """The data-parallel mesh of ``run.devices`` devices (this host's; every host's in a
    multi-host run), or None for one device."""
    local = jax.devices() if jax.process_count() > 1 else jax.local_devices()
    n = len(local) if run.devices == 0 else run.devices
    if not 1 <= n <= len(local):
        raise RawnerfError(run_dir, f"--devices {run.devices}: this host has {len(local)} device(s)")
    if n == 1:
        return None
    if model.rays_per_step % n:
        raise RawnerfError(run_dir, f"{model.rays_per_step} rays a step do not split over {n} devices; "
                                    f"give --rays-per-step a multiple of {n} or --devices 1")  # fmt: skip
    on_note(f"{n} devices ({local[0].platform}): each step's {model.rays_per_step} rays split over them, parameters replicated")
    return data_parallel_mesh(local[:n])


def decide_parts(
    dataset: Dataset,
    train_idx: list[int],
    data: TrainData,
    space: SceneSpace,
    model: ModelConfig,
    reference_group: int,
    radiance: np.ndarray,
    run: RunConfig,
    total: int,
    size_why: str,
    sites: tuple[SiteLayout, str],
) -> list[Decision]:
    """Every optional part on or off, with its reason (:mod:`.analysis`); probes if "auto" asks.

    ``sites``: :func:`sensor_sites` of the training frames.
    """
    from .probe import probe_scene

    decisions = analyse_dataset(dataset, train_idx)
    decisions.append(Decision("model size", True, size_why))
    decisions.append(Decision("sensor sampling", sites[0].count > 1, sites[1]))
    if model.loss.power != 2.0:
        decisions.append(Decision("loss weighting", True, f"pixels weigh (y + {model.loss.eps:g})^-{model.loss.power:g}, "
                                  "so the bright ones linear PSNR is made of are fitted too (RawNeRF's is ^-2)"))  # fmt: skip
    if model.far_end_weight:
        decisions.append(Decision("background", True, f"light left on the opaque far end costs {model.far_end_weight:g} a unit "
                                  "in the loss, so the field places dark surfaces instead of leaving them to the background"))  # fmt: skip
    proposal = model.render.proposal
    if proposal is not None:
        asked = "--sampler proposal" if run.sampler == "proposal" else "the preset's"
        why = (f"{asked}: a {proposal.resolution}^3 density grid, read at {proposal.samples} points "
               f"per ray, places the field's {model.render.samples} samples on the surfaces")
    else:
        asked = "--sampler uniform" if run.sampler == "uniform" else "the preset's"
        why = f"{asked}: {model.render.samples} stratified samples per ray (--sampler proposal draws them where surfaces are)"
    decisions.append(Decision("proposal sampling", proposal is not None, why))
    decisions.append(decide_pose_refinement(run.pose_refinement))
    if data.masks is not None:
        share = float(jnp.mean(data.masks.astype(jnp.float32)))
        decisions.append(Decision("masks", True, f"the dataset has object masks ({100 * share:.3g} % of training pixels): "
                                  "a mask channel is trained and rendered"))  # fmt: skip
    else:
        decisions.append(Decision("masks", False, "the dataset has no object masks (ingest --masks DIR adds them)"))
    names = [dataset.frames[i].name for i in train_idx]
    stats, steps = None, 0
    if "auto" in (run.transients, run.appearance):
        # A fraction of a short run, at most probe_steps: the probe must not cost more than the run.
        steps = min(run.probe_steps, max(0, total // 5))
        if steps >= 10:
            key = jax.random.fold_in(jax.random.PRNGKey(run.seed), 7)
            stats = probe_scene(dataset, train_idx, data, space, model, reference_group, radiance, key, steps)
    if stats is None and "auto" in (run.transients, run.appearance):
        why = "no probe (the run is too short for one)"
        if run.transients == "auto":
            decisions.append(Decision("transients", False, why))
        if run.appearance == "auto":
            decisions.append(Decision("appearance", False, why))
    if stats is not None or run.transients != "auto":
        decisions.append(decide_transients(stats, names, run.transients, steps))
    if stats is not None or run.appearance != "auto":
        decisions.append(decide_appearance(stats, run.appearance, steps))
    return decisions


def with_parts(
    model: ModelConfig, decisions: list[Decision], run: RunConfig, sites: SiteLayout, masks: jnp.ndarray | None
) -> ModelConfig:
    """``model`` with the optional parts ``decisions`` switched on (the rest None); ``masks``:
    the training frames' (N, H, W) masks (``TrainData.masks``), when the dataset has them."""
    on = {d.part: d.on for d in decisions}
    return dataclasses.replace(
        model,
        sites=sites if on.get("sensor sampling") else SiteLayout(),
        white=1.0 if on.get("saturation", True) else None,
        transient=TransientConfig(lambda_u=run.lambda_u) if on.get("transients") else None,
        appearance=AppearanceConfig() if on.get("appearance") else None,
        poses=PoseRefineConfig() if on.get("pose refinement") else None,
        mask=MaskConfig(mean_fraction=float(jnp.mean(masks.astype(jnp.float32)))) if masks is not None else None,
    )


def placed(state: TrainState, mesh: Mesh | None) -> TrainState:
    return state if mesh is None else replicate(state, mesh)
