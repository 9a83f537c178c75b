"""Planning a run before its first step: new or resumed, one typed :class:`RunPlan`.

A new run takes its model from the preset (sized to the images, with the run's
overrides), decides each optional part from the data with its reason
(:mod:`.analysis`, :mod:`.probe`), and under ``--minutes`` times its own compiled
step to set the length of its schedule. A resumed run takes all of that from its
``config.json`` and its state from the newest valid checkpoint. Planning writes
nothing: the loop (:mod:`.loop`) starts by writing the config (new runs) or cutting
the log back to the checkpoint (resumed ones).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ...dataset.format import Dataset, load_dataset
from ...rawio import RawnerfError
from ..model.appearance import decide_appearance
from ..model.config import ModelConfig
from ..model.loss import TrainData
from ..model.maskhead import decide_mask
from ..model.parts import Decision, Part, with_parts
from ..model.poserefine import decide_pose_refinement
from ..model.proposal import ProposalConfig, describe_proposal
from ..model.render import SceneSpace
from ..model.sites import decide_sites
from ..model.transient import decide_transients
from .rundir import LogLine, RunDir, SavedRun, space_summary
from .analysis import analyse_dataset, appearance_evidence, transient_evidence
from .checkpoint import latest_checkpoint, list_checkpoints
from .config import RunConfig
from .data import cfa_patterns, space_from_manifest, starting_radiance, train_data
from .devices import data_parallel_mesh, ray_sharding, replicate
from .health import Health
from .presets import fit_to_images, preset
from .step import StepFn, TrainState, init_state, make_train_step

#: Builds the jitted step of a model config for a scene space and reference group
#: (:func:`.step.make_train_step`'s signature); tests pass a wrapper of the real one.
MakeStep = Callable[..., StepFn]


@dataclasses.dataclass(frozen=True, eq=False)
class StartPoint:
    """Where the loop starts: the state of step ``step``, the loop's health and progress
    lines up to it, and ``source`` saying what it came from (for people). ``log_bytes``:
    the length ``log.jsonl`` is cut back to (None for a new run, whose log starts empty)."""

    state: TrainState
    step: int = 0
    health: Health = Health()
    history: tuple[LogLine, ...] = ()
    log_bytes: int | None = None
    source: str = "a fresh state"


@dataclasses.dataclass(frozen=True, eq=False)
class RunPlan:
    """What the loop runs: the saved config, the frames, the step and where it starts.

    ``saved``: the run and model config (every optional part decided), the total steps
    and the decisions with their reasons, as ``config.json`` holds them. ``make_step``
    builds the compiled step of a model config (bound to this scene, reference group
    and devices). ``origin``: the :class:`StartPoint`.
    """

    files: RunDir
    saved: SavedRun
    dataset: Dataset
    space: SceneSpace
    data: TrainData
    mesh: Mesh | None
    make_step: Callable[[ModelConfig], StepFn]
    base_key: jax.Array
    origin: StartPoint

    @property
    def model(self) -> ModelConfig:
        return self.saved.model

    @property
    def decisions(self) -> tuple[Decision, ...]:
        """Every optional part on or off, with its reason."""
        return self.saved.analysis

    @property
    def run(self) -> RunConfig:
        return self.saved.run


def plan_run(
    dataset_dir: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    run: RunConfig = RunConfig(),
    *,
    resume: bool = False,
    on_note: Callable[[str], None] = lambda note: None,
    on_warning: Callable[[str], None] = lambda message: None,
    make_step: MakeStep = make_train_step,
) -> RunPlan:
    """The plan of a new run (``run``) or of resuming the one in ``run_dir``.

    Raises:
        RawnerfError: an unusable dataset, a run directory in the way (or nothing to
            resume), an impossible device split or ``--preset auto`` without ``--minutes``.
    """
    dataset = load_dataset(dataset_dir)
    files = RunDir(Path(run_dir))
    if run.rays_per_step is not None and run.rays_per_step < 1:
        raise RawnerfError(files.root, f"rays per step must be positive, not {run.rays_per_step}")
    train_idx = dataset.indices("train")
    if not train_idx:
        raise RawnerfError(dataset_dir, "the dataset has no posed training frame")
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, train_idx)
    num_groups = len(dataset.manifest.exposure.groups)
    reference_group = dataset.manifest.exposure.reference_group
    if resume:
        if not files.config.is_file():
            raise RawnerfError(files.root, "nothing to resume (no config.json); start without --resume")
        saved = files.read_config()
        run, model, size_why = saved.run, saved.model, ""
    else:
        if files.checkpoints.is_dir() and any(files.checkpoints.iterdir()):
            raise RawnerfError(files.root, "already holds a run; pass --resume to continue it or choose another directory")
        if run.preset == "auto":
            run = dataclasses.replace(run, preset=auto_preset(run, files.root, on_note))
        model, size_why = fit_to_images(preset(run.preset, run.steps), space.intrinsics.width)
        model = model_for_run(model, run)
    mesh = device_mesh(run, model, files.root, on_note)
    if mesh is not None:
        make_step = functools.partial(make_step, ray_sharding=ray_sharding(mesh))
        data = replicate(data, mesh)
    init_key, step_key = jax.random.split(jax.random.PRNGKey(run.seed))
    radiance = starting_radiance(dataset, train_idx, data, on_warning)

    def step_of(cfg: ModelConfig) -> StepFn:
        return make_step(cfg, space, reference_group)

    def fresh_state(cfg: ModelConfig) -> TrainState:
        return placed(init_state(init_key, cfg, num_groups, radiance, len(train_idx)), mesh)

    if resume:
        origin = _resume_point(files, fresh_state(saved.model), mesh, on_warning)
    else:
        saved, origin = _new_run(dataset, train_idx, data, space, model, reference_group, radiance, run, size_why,
                                 step_of, fresh_state, step_key, Path(dataset_dir), on_note)  # fmt: skip
    return RunPlan(files=files, saved=saved, dataset=dataset, space=space, data=data, mesh=mesh, make_step=step_of,
                   base_key=step_key, origin=origin)  # fmt: skip


def _new_run(
    dataset: Dataset,
    train_idx: list[int],
    data: TrainData,
    space: SceneSpace,
    model: ModelConfig,
    reference_group: int,
    radiance: np.ndarray,
    run: RunConfig,
    size_why: str,
    step_of: Callable[[ModelConfig], StepFn],
    fresh_state: Callable[[ModelConfig], TrainState],
    step_key: jax.Array,
    dataset_dir: Path,
    on_note: Callable[[str], None],
) -> tuple[SavedRun, StartPoint]:
    """A new run's saved config (its parts decided, its length set) and its fresh start."""
    total = run.steps or model.optim.total_steps
    decisions = decide_parts(dataset, train_idx, data, space, model, reference_group, radiance, run, total, size_why)
    model = with_parts(model, decisions)
    for d in decisions:
        on_note(d.line())
    state = fresh_state(model)
    if run.minutes is not None and run.steps is None:
        total = steps_for_minutes(step_of(model), state, data, step_key, run.minutes)
        # Only the schedule changes (the step compiled for timing is reused, the fresh state stands).
        model = dataclasses.replace(model, optim=preset(run.preset, total).optim)
    saved = SavedRun(
        run=run,
        model=model,
        total_steps=total,
        dataset=dataset_dir.resolve(),
        space=space_summary(space),
        devices=tuple(str(d) for d in jax.devices()),
        analysis=tuple(decisions),
    )
    return saved, StartPoint(state)


def _resume_point(files: RunDir, fresh: TrainState, mesh: Mesh | None, on_warning: Callable[[str], None]) -> StartPoint:
    """Where a resumed run starts: the newest valid checkpoint's state, or a fresh one."""
    found = latest_checkpoint(files.checkpoints, fresh, on_skip=on_warning)
    if found is None:
        if list_checkpoints(files.checkpoints):
            on_warning(f"{files.checkpoints}: no usable checkpoint; training starts again from step 0")
        return StartPoint(fresh, log_bytes=0)
    # The log is cut back to its length when the checkpoint was written; checkpoints that did not
    # record it keep the lines up to their step.
    recorded = found.run.get("log_bytes")
    history, log_bytes = files.read_log(recorded, found.step if recorded is None else None)
    return StartPoint(placed(found.state, mesh), found.step, Health.from_json(found.run), history, log_bytes,
                      f"{found.path.name} (step {found.step})")  # fmt: skip


def steps_for_minutes(step_fn: StepFn, state: TrainState, data: TrainData, key: jax.Array, minutes: float) -> int:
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
) -> list[Decision]:
    """Every optional part on or off, with its reason (:mod:`rawnerf.nerf.model.parts`); probes if "auto" asks."""
    from .probe import probe_scene

    decisions = analyse_dataset(dataset, train_idx)
    decisions.append(Decision(Part.MODEL_SIZE, True, size_why))
    decisions.append(decide_sites(cfa_patterns(dataset, train_idx)))
    if model.loss.power != 2.0:
        decisions.append(Decision(Part.LOSS_WEIGHTING, True, f"pixels weigh (y + {model.loss.eps:g})^-{model.loss.power:g}, "
                                  "so the bright ones linear PSNR is made of are fitted too (RawNeRF's is ^-2)"))  # fmt: skip
    if model.far_end_weight:
        decisions.append(Decision(Part.BACKGROUND, True, f"light left on the opaque far end costs {model.far_end_weight:g} a unit "
                                  "in the loss, so the field places dark surfaces instead of leaving them to the background"))  # fmt: skip
    decisions.append(describe_proposal(model.render, run.sampler))
    decisions.append(decide_pose_refinement(run.pose_refinement))
    decisions.append(decide_mask(None if data.masks is None else float(jnp.mean(data.masks.astype(jnp.float32)))))
    fit, steps = None, 0
    if "auto" in (run.transients, run.appearance):
        # A fraction of a short run, at most probe_steps: the probe must not cost more than the run.
        steps = min(run.probe_steps, max(0, total // 5))
        if steps >= 10:
            key = jax.random.fold_in(jax.random.PRNGKey(run.seed), 7)
            fit = probe_scene(dataset, train_idx, data, space, model, reference_group, radiance, key, steps)
    names = [dataset.frames[i].name for i in train_idx]
    tr = None if fit is None else transient_evidence(fit)
    decisions.append(decide_transients(None if tr is None else tr.region_px, 0 if tr is None else tr.frame_px, names,
                                       run.transients, steps, run.lambda_u))  # fmt: skip
    app = None if fit is None else appearance_evidence(fit)
    decisions.append(decide_appearance(None if app is None else app.spread, 0.0 if app is None else app.null,
                                       run.appearance, steps))  # fmt: skip
    return decisions


def placed(state: TrainState, mesh: Mesh | None) -> TrainState:
    return state if mesh is None else replicate(state, mesh)
