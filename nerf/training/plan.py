"""Planning a run before its first step: new or resumed, one typed :class:`RunPlan`.

A new run takes its model from the preset (sized to the images, with the run's
overrides), decides each optional part from the data with its reason
(:mod:`.analysis`, :mod:`.probe`), and under ``--minutes`` times its own compiled
step to set the length of its schedule. A resumed run takes all of that from its
``config.json`` and its state from the newest valid checkpoint. Planning writes
nothing: the loop (:mod:`.loop`) starts by writing the config (new runs) or cutting
the log back to the checkpoint (resumed ones).

Under a time budget (:class:`.budget.Budget`: ``--minutes``, counted from the start of
the command) the probe gets at most :data:`PROBE_SHARE` of it, and the steps are what
fits in the time left once the final evaluation's estimated time
(:func:`evaluation_seconds`) and the checkpoints are set aside; the plan's ``deadline``
stops the loop there if the machine slows down.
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
from ..model.poserefine import AlignConfig
from ..model.transient import decide_transients
from .rundir import LogLine, RunDir, SavedRun, space_summary
from .analysis import SFM_POSE_SOURCES, analyse_dataset, appearance_evidence, transient_evidence
from .budget import Budget, Spent
from .checkpoint import latest_checkpoint, list_checkpoints
from .config import RunConfig
from .data import cfa_patterns, space_from_manifest, starting_radiance, train_data
from .devices import data_parallel_mesh, ray_sharding, replicate
from .health import Health
from .presets import fit_to_images, preset
from .step import StepFn, TrainState, init_state, make_train_step

#: The most of a time budget the analysis probe's steps may take. The probe only
#: tells a static scene from one with transients or varying brightness (its 200 steps
#: do that on the captures measured); a larger share would cost the run more
#: training than its decisions can win back. Its compilation (its first step) and
#: its 1/4-resolution renders come on top, and are counted when the run's steps are
#: sized; a share that would run out during the compilation would buy no step at all.
PROBE_SHARE = 0.10
#: No probe when its share of the budget is shorter than this: its compilation and
#: renders took 20-30 s on 2 cores at load 6-9 (the demo's 256x192 dataset), so
#: under this it would cost more than twice its share for a few dozen steps.
MIN_PROBE_SHARE_S = 20.0
#: Fewer probe steps than this tell nothing: the decisions then fall back to "no probe".
MIN_PROBE_STEPS = 10
#: A run trains at least this many steps, whatever its budget (fewer are no use to evaluate).
MIN_STEPS = 10
#: Steps timed (after the compiling one) to size a run to its budget.
TIMED_STEPS = 5
#: A held-out pixel's render costs this many times a training step's time per ray
#: (measured 0.8-1.1, see :func:`evaluation_seconds`).
RENDER_PER_TRAIN_RAY = 0.9
#: The render's jit compilation, as a share of the train step's (measured 0.12-0.21).
RENDER_COMPILE_SHARE = 0.15
#: Evaluation's seconds besides rendering: reading the clean truth, the contact
#: sheet, the two plots (matplotlib's import) and metrics.json (measured 1.9-3.9 s).
EVALUATION_FIXED_S = 3.5
#: The renderer's chunk of pixels (:func:`rawnerf.nerf.model.images.make_image_renderer`'s
#: default): an image's last chunk is padded, and rendered whole.
RENDER_CHUNK = 8192
#: Writing a checkpoint, bytes a second (42 MB in 0.3 s measured on 2 loaded cores).
CHECKPOINT_BYTES_PER_S = 140e6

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


@dataclasses.dataclass(frozen=True)
class PlanTimes:
    """What planning spent and, under a time budget, when the loop must stop and what is kept for the evaluation.

    ``spent``: the seconds planning took by stage; ``deadline``: the perf_counter time the
    loop must stop by (the budget less ``evaluation_reserved_s``, the seconds set aside for
    the final evaluation); ``timing``: the step's measured cost. Without a budget only
    ``spent`` is set.
    """

    spent: Spent
    deadline: float | None = None
    evaluation_reserved_s: float | None = None
    timing: StepTiming | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class RunPlan:
    """What the loop runs: the saved config, the frames, the step and where it starts.

    ``saved``: the run and model config (every optional part decided), the total steps
    and the decisions with their reasons, as ``config.json`` holds them. ``make_step``
    builds the compiled step of a model config (bound to this scene, reference group
    and devices). ``origin``: the :class:`StartPoint`. ``times``: what planning spent and,
    under a time ``budget``, the loop's deadline (:class:`PlanTimes`).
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
    budget: Budget | None = None
    times: PlanTimes = PlanTimes(Spent())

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
    budget: Budget | None = None,
) -> RunPlan:
    """The plan of a new run (``run``) or of resuming the one in ``run_dir``.

    ``budget``: the time budget the whole command must keep to (the steps are sized
    to it, see the module docstring); None: ``run.minutes`` from now, if given. A
    resumed run keeps its saved step count and has no budget.

    Raises:
        RawnerfError: an unusable dataset, a run directory in the way (or nothing to
            resume), an impossible device split or ``--preset auto`` without ``--minutes``.
    """
    t0 = time.perf_counter()
    if budget is None and run.minutes is not None and not resume:
        budget = Budget.of_minutes(run.minutes, t0)
    if resume:
        budget = None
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
        times = PlanTimes(Spent(load=time.perf_counter() - t0))
    else:
        saved, origin, times = _new_run(dataset, train_idx, data, space, model, reference_group, radiance, run, size_why,
                                        step_of, fresh_state, step_key, Path(dataset_dir), on_note, on_warning, budget, t0)  # fmt: skip
    return RunPlan(files=files, saved=saved, dataset=dataset, space=space, data=data, mesh=mesh, make_step=step_of,
                   base_key=step_key, origin=origin, budget=budget, times=times)  # fmt: skip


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
    on_warning: Callable[[str], None],
    budget: Budget | None,
    t0: float,
) -> tuple[SavedRun, StartPoint, PlanTimes]:
    """A new run's saved config (its parts decided, its length set), its fresh start and
    the seconds planning took (with, under a budget, the loop's deadline)."""
    total = run.steps or model.optim.total_steps
    decisions, probe_s = decide_parts(dataset, train_idx, data, space, model, reference_group, radiance, run, total,
                                      size_why, budget, on_note)  # fmt: skip
    model = with_parts(model, decisions)
    for d in decisions:
        on_note(d.line())
    state = fresh_state(model)
    spent = Spent(load=time.perf_counter() - t0 - probe_s, probe=probe_s)
    times = PlanTimes(spent)
    if budget is not None:
        t1 = time.perf_counter()
        timing = time_step(step_of(model), state, data, step_key, model.rays_per_step)
        reserve = evaluation_seconds(timing, model, dataset, space)
        left = budget.left() - reserve
        if run.steps is None:
            total = steps_for_budget(timing, left, run.checkpoint_every, _state_bytes(state))
            # Only the schedule changes (the step compiled for timing is reused, the fresh state stands).
            model = dataclasses.replace(model, optim=preset(run.preset, total).optim)
        if left < MIN_STEPS * timing.step_s:
            on_warning(f"the time budget ({budget.seconds / 60:g} min) is too short for this dataset and machine: "
                       f"{budget.seconds - budget.left():.0f} s went on loading, the probe and compiling, and the "
                       f"evaluation needs about {reserve:.0f} s; the run trains its minimum of {MIN_STEPS} steps and "
                       "may end late")  # fmt: skip
        times = PlanTimes(spent.plus(compile=time.perf_counter() - t1), budget.deadline - reserve, reserve, timing)
    saved = SavedRun(
        run=run,
        model=model,
        total_steps=total,
        dataset=dataset_dir.resolve(),
        space=space_summary(space),
        devices=tuple(str(d) for d in jax.devices()),
        analysis=tuple(decisions),
    )
    return saved, StartPoint(state), times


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


@dataclasses.dataclass(frozen=True)
class StepTiming:
    """A compiled step's cost: ``compile_s``, the first step's excess over a timed one;
    ``step_s``, seconds a step (the mean of :data:`TIMED_STEPS`); its ``rays_per_step``."""

    compile_s: float
    step_s: float
    rays_per_step: int


def time_step(step_fn: StepFn, state: TrainState, data: TrainData, key: jax.Array, rays_per_step: int) -> StepTiming:
    """Compiles the step and times :data:`TIMED_STEPS` more (their state is thrown away)."""
    t0 = time.perf_counter()
    s, m = step_fn(state, data, key)
    jax.block_until_ready(m["loss"])
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(TIMED_STEPS):
        s, m = step_fn(s, data, key)
    jax.block_until_ready(m["loss"])
    per_step = (time.perf_counter() - t0) / TIMED_STEPS
    return StepTiming(max(0.0, first - per_step), per_step, rays_per_step)


def steps_for_budget(timing: StepTiming, seconds: float, checkpoint_every: int, state_bytes: int) -> int:
    """The steps that fit in ``seconds`` of training, checkpoints included (one every
    ``checkpoint_every`` steps and one at the end, each ``state_bytes`` to write); at least :data:`MIN_STEPS`."""
    checkpoint_s = state_bytes / CHECKPOINT_BYTES_PER_S
    per_step = timing.step_s + checkpoint_s / max(checkpoint_every, 1)
    return max(MIN_STEPS, int((seconds - checkpoint_s) / per_step))


def evaluation_seconds(timing: StepTiming, model: ModelConfig, dataset: Dataset, space: SceneSpace) -> float:
    """Estimated seconds of :func:`rawnerf.nerf.outputs.evaluate.evaluate_run` for this run.

    Rendering every held-out pixel (each image padded to whole chunks of
    :data:`RENDER_CHUNK`) at :data:`RENDER_PER_TRAIN_RAY` times the measured step's
    time per ray, plus the renderer's compilation (:data:`RENDER_COMPILE_SHARE` of the
    step's), plus aligning the held-out cameras where evaluation does (SfM poses or
    refined cameras: :class:`AlignConfig`'s steps of its rays, at the train step's
    cost per ray, and a compilation like the step's), plus the transient masks'
    renders of the training views with a transient head, plus
    :data:`EVALUATION_FIXED_S`.

    Measured on 2 cores shared with other work (load average 5-9), the render of a
    full image against the train step (per padded pixel / per training ray; render
    compile / step compile): fast 1.02 / 0.21 on 21 training views of 256x192 and
    0.88 / 0.20 on 8 of 32x24, balanced 1.09 / 0.12 on 32x24; in ``--minutes 3``
    commands on 14 views of 256x192 the whole evaluation took 22.7 s (fast) and
    20.5 s (balanced), which these constants estimate as 24.1 and 22.9 s. Alignment
    is costed like training steps (not measured apart). ``bench/minutes.py``
    records estimate and actual for each of its runs.
    """
    k = space.intrinsics
    padded = -(-k.width * k.height // RENDER_CHUNK) * RENDER_CHUNK
    per_ray = timing.step_s / max(timing.rays_per_step, 1)
    views = len(dataset.indices("test"))
    if model.transient is not None:
        views += len(dataset.indices("train"))
    seconds = views * padded * per_ray * RENDER_PER_TRAIN_RAY + RENDER_COMPILE_SHARE * timing.compile_s if views else 0.0
    if views and (dataset.manifest.pose_source in SFM_POSE_SOURCES or model.poses is not None):
        align = AlignConfig()
        seconds += align.steps * align.rays * per_ray + timing.compile_s
    return seconds + EVALUATION_FIXED_S


def _state_bytes(state: TrainState) -> int:
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(state) if hasattr(x, "dtype")))


def model_for_run(model: ModelConfig, run: RunConfig) -> ModelConfig:
    """The preset's model with the run's overrides (rays per step, sampler)."""
    if run.rays_per_step is not None:
        model = dataclasses.replace(model, rays_per_step=int(run.rays_per_step))
    if run.sampler is not None:
        proposal = ProposalConfig() if run.sampler == "proposal" else None
        model = dataclasses.replace(model, render=dataclasses.replace(model.render, proposal=proposal))
    return model


def auto_preset(run: RunConfig, run_dir: Path, on_note: Callable[[str], None]) -> str:
    """``--preset auto``: the preset the shipped measurements say is best for ``run.minutes``
    of the whole command (the table's points are on the command's clock, :mod:`.auto`)."""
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
    budget: Budget | None = None,
    on_note: Callable[[str], None] = lambda note: None,
) -> tuple[list[Decision], float]:
    """Every optional part on or off, with its reason (:mod:`rawnerf.nerf.model.parts`), and the
    seconds the probe took; probes if "auto" asks (under a ``budget``, for at most
    :data:`PROBE_SHARE` of it)."""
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
    fit, steps, probe_s = None, 0, 0.0
    if "auto" in (run.transients, run.appearance):
        # A fraction of a short run, at most probe_steps: the probe must not cost more than the run.
        # Under a budget sizing the run, its length is not known yet: a share of the time bounds it instead.
        steps = run.probe_steps if budget is not None and run.steps is None else min(run.probe_steps, max(0, total // 5))
        if budget is not None and run.steps is None and PROBE_SHARE * budget.seconds < MIN_PROBE_SHARE_S and steps:
            on_note(f"probe: none, its share of the time budget ({100 * PROBE_SHARE:.0f} %, {PROBE_SHARE * budget.seconds:.0f} s) "
                    f"would not pay for its compilation and renders (under {MIN_PROBE_SHARE_S:.0f} s)")  # fmt: skip
            steps = 0
        if steps >= MIN_PROBE_STEPS:
            key = jax.random.fold_in(jax.random.PRNGKey(run.seed), 7)
            t0 = time.perf_counter()
            share = None if budget is None else PROBE_SHARE * budget.seconds
            found = probe_scene(dataset, train_idx, data, space, model, reference_group, radiance, key, steps, seconds=share)
            probe_s = time.perf_counter() - t0
            ran = found.steps
            if ran < steps:
                on_note(f"probe: stopped after {ran} of {steps} steps, its steps' share of the time budget "
                        f"({100 * PROBE_SHARE:.0f} %, {PROBE_SHARE * budget.seconds:.0f} s) spent"  # type: ignore[union-attr]
                        + ("" if ran >= MIN_PROBE_STEPS else f"; too few to judge by (under {MIN_PROBE_STEPS})"))  # fmt: skip
            fit, steps = (found, ran) if ran >= MIN_PROBE_STEPS else (None, ran)
    names = [dataset.frames[i].name for i in train_idx]
    tr = None if fit is None else transient_evidence(fit)
    decisions.append(decide_transients(None if tr is None else tr.region_px, 0 if tr is None else tr.frame_px, names,
                                       run.transients, steps, run.lambda_u))  # fmt: skip
    app = None if fit is None else appearance_evidence(fit)
    decisions.append(decide_appearance(None if app is None else app.spread, 0.0 if app is None else app.null,
                                       run.appearance, steps))  # fmt: skip
    return decisions, probe_s


def placed(state: TrainState, mesh: Mesh | None) -> TrainState:
    return state if mesh is None else replicate(state, mesh)
