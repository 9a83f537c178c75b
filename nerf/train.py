"""Training a dataset into a run directory: the loop, evaluation and outputs.

A run directory holds::

    config.json        the resolved run and model config (what ``--resume`` reuses)
    checkpoints/       ckpt_XXXXXXXX.npz + .json (see :mod:`.checkpoint`), the last few
    log.jsonl          one line per logged step: step, loss, psnr, rays/s, seconds;
                       and one per event ({"event": "skipped" | "restore", "step": ...})
    metrics.json       at the end: held-out metrics, time, throughput, calibration
    plots/             loss.png, psnr.png and contact_sheet.png

The loop itself only calls the jitted step; everything on the host (logging,
evaluation, checkpoints, health checks) happens every N steps, so the device
(CPU or GPU) is kept busy.

Crash safety: every file is replaced atomically, and each checkpoint's sidecar
records the loop's host-side state at that step (:class:`Health`, the length of
``log.jsonl``), so ``resume`` after a ``kill -9`` anywhere continues with the
exact state, rays (step ``k`` draws with ``fold_in(base, k)``) and learning rate
an uninterrupted run has at that step, and the log is cut back to that step.

Numerical health: the train step skips a step whose loss or gradients are not
finite. The loop reads those flags at each health check (every
``min(log_every, max_consecutive_skips)`` steps), logs the skipped steps, and
after ``max_consecutive_skips`` in a row (or non-finite parameters, which the
step should never produce) goes back to the last good state, rebuilds the step
with both learning rates cut by ``lr_cut`` and goes on; after ``max_restores``
such restores it stops with an error. No checkpoint, and no finished run, has
non-finite parameters.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ..dataset.format import Dataset, load_dataset
from ..poses.conventions import rotation_angle_deg
from ..rawio import RawnerfError
from .checkpoint import latest_checkpoint, list_checkpoints, save_checkpoint
from .devices import data_parallel_mesh, ray_sharding, replicate
from .analysis import SFM_POSE_SOURCES, Choice, Decision, analyse_dataset, decide_appearance, decide_pose_refinement, decide_transients
from .appearance import AppearanceConfig
from .field import FieldConfig
from .model import (
    MaskConfig,
    ModelConfig,
    SiteLayout,
    TrainData,
    TrainState,
    align_frames,
    init_state,
    make_image_renderer,
    make_train_step,
    mean_radiance,
)
from .optim import OptimConfig
from .presets import fit_to_images, preset
from .rawloss import LossWeighting
from .poserefine import AlignConfig, PoseRefineConfig, refine_poses
from .proposal import ProposalConfig
from .rays import Intrinsics
from .render import CONTRACT_RADIUS, RenderConfig, SceneSpace
from .transient import TransientConfig


Sampler = Literal["uniform", "proposal"]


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
    rays_per_step: int | None = None  # None: the preset's
    sampler: Sampler | None = None  # where samples go along rays: uniform, proposal (a grid learns it); None: the preset's
    devices: int = 0  # devices each step's rays are split over (0: all local ones)
    max_consecutive_skips: int = 20  # non-finite steps in a row before the last good state is restored
    lr_cut: float = 0.5  # learning-rate multiplier applied at each restore
    max_restores: int = 3  # restores allowed before training gives up with an error
    transients: Choice = "auto"  # NeRF-W transient head: auto (from the probe), on, off
    appearance: Choice = "auto"  # per-image colour gains: auto (from the probe), on, off
    pose_refinement: Choice = "auto"  # learned camera corrections: on, off, auto (off: analysis.decide_pose_refinement)
    lambda_u: float = 0.01  # transient density regulariser, when the head is on
    probe_steps: int = 200  # steps of the static probe behind the "auto" decisions (0: no probe, both off)


@dataclasses.dataclass(frozen=True)
class LogLine:
    step: int
    total: int
    loss: float
    psnr: float  # raw-space PSNR of the training batch (from its MSE)
    rays_per_s: float
    elapsed_s: float
    eta_s: float
    skipped: int  # steps skipped so far (non-finite loss or gradients)

    @staticmethod
    def from_json(record: dict[str, Any]) -> LogLine:
        return LogLine(**{f.name: record[f.name] for f in dataclasses.fields(LogLine)})


@dataclasses.dataclass(frozen=True)
class Health:
    """The loop's numerical-health state at a step (saved in each checkpoint's sidecar).

    ``lr_scale`` multiplies both learning rates of the model's schedule (1 until a
    restore); ``consecutive`` counts the steps skipped in a row up to this one.
    """

    lr_scale: float = 1.0
    restores: int = 0
    skipped: int = 0
    consecutive: int = 0

    @staticmethod
    def from_json(record: dict[str, Any]) -> Health:
        return Health(**{f.name: record[f.name] for f in dataclasses.fields(Health) if f.name in record})


StepFn = Callable[[TrainState, TrainData, jax.Array], tuple[TrainState, dict[str, jnp.ndarray]]]
#: Builds the jitted step of a model config (``make_train_step``'s signature); a parameter of
#: :func:`train` so tests can wrap the real step (e.g. to feed it NaNs).
MakeStep = Callable[[ModelConfig, SceneSpace, int], StepFn]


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
        # Datasets ingested before 360 scenes were sized by their content have no "inner".
        inner=float(scene.get("inner", CONTRACT_RADIUS)),
    )


def train_data(dataset: Dataset, indices: list[int]) -> TrainData:
    """The training frames as device arrays (float16 pixels and masks, float32 poses)."""
    frames = dataset.frames
    masks = dataset.masks
    return TrainData(
        images=jnp.asarray(np.asarray(dataset.images[indices])),
        world_from_cam=jnp.asarray(dataset.world_from_cam()[indices]),
        relative_exposure=jnp.asarray([frames[i]["relative_exposure"] for i in indices], jnp.float32),
        group=jnp.asarray([frames[i]["exposure_group"] for i in indices], jnp.int32),
        masks=None if masks is None else jnp.asarray(np.asarray(masks[indices])),
        noise=noise_profiles([frames[i] for i in indices]),
    )


def noise_profiles(frames: list[dict[str, Any]]) -> jnp.ndarray | None:
    """(N, 3, 2) float32 each frame's DNG NoiseProfile (S, O) per R, G, B; None unless every frame has one.

    A NoiseProfile holds one pair for all planes or one per CFA plane colour (R, G, B).
    """
    out = []
    for f in frames:
        pairs = (f.get("metadata") or {}).get("noise_profile")
        if not pairs or len(pairs) not in (1, 3):
            return None
        out.append(np.broadcast_to(np.asarray(pairs, np.float32).reshape(-1, 2), (3, 2)))
    return jnp.asarray(np.stack(out)) if out else None


def model_to_json(cfg: ModelConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def model_from_json(d: dict[str, Any]) -> ModelConfig:
    field = dict(d["field"])
    field["resolution"] = tuple(field["resolution"])
    # Every other (scalar) field the saved config has, so a resumed run keeps settings added later;
    # ones an older config lacks keep their defaults.
    nested = {"field", "render", "optim", "sites", "transient", "appearance", "mask", "loss", "poses"}
    scalars = {f.name: d[f.name] for f in dataclasses.fields(ModelConfig) if f.name not in nested and f.name in d}
    return ModelConfig(
        field=FieldConfig(**field),
        render=render_config_from_json(d["render"]),
        optim=OptimConfig(**d["optim"]),
        sites=site_layout_from_json(d.get("sites")),
        transient=None if d.get("transient") is None else TransientConfig(**d["transient"]),
        appearance=None if d.get("appearance") is None else AppearanceConfig(**d["appearance"]),
        mask=None if d.get("mask") is None else MaskConfig(**d["mask"]),
        poses=None if d.get("poses") is None else PoseRefineConfig(**d["poses"]),
        # Configs saved before the loss weighting was a setting trained with RawNeRF's.
        loss=LossWeighting(**d.get("loss", {})),
        **scalars,
    )


def render_config_from_json(d: dict[str, Any]) -> RenderConfig:
    """A saved :class:`RenderConfig`; configs saved before proposal sampling used uniform samples,
    and those saved before the opaque far interval let rays leave the scene."""
    proposal = d.get("proposal")
    return RenderConfig(**{"far": "open", **d, "proposal": None if proposal is None else ProposalConfig(**proposal)})


def site_layout_from_json(d: dict[str, Any] | None) -> SiteLayout:
    """A saved :class:`SiteLayout`; configs saved before layouts existed used the pixel centre."""
    if d is None:
        return SiteLayout()
    return SiteLayout(
        offsets=tuple(tuple(float(x) for x in o) for o in d["offsets"]),  # type: ignore[arg-type]
        weights=tuple(tuple(float(x) for x in w) for w in d["weights"]),  # type: ignore[arg-type]
        label=str(d.get("label", "")),
    )


def sensor_sites(dataset: Dataset, indices: list[int]) -> tuple[SiteLayout, str]:
    """The :class:`SiteLayout` of the training frames' CFA, with the reason (for people)."""
    patterns = {str(dataset.frames[i].get("cfa_pattern") or "") for i in indices}
    if len(patterns) > 1:
        return SiteLayout(), "one ray per pixel centre (frames have different CFA patterns)"
    (pattern,) = patterns
    try:
        sites = SiteLayout.from_cfa(pattern)
    except ValueError:
        return SiteLayout(), "one ray per pixel centre (the frames were not binned from a Bayer mosaic)"
    return sites, (f"one ray per CFA site ({pattern}): a binned pixel's R, G and B were measured "
                   "a quarter pixel apart, each clipped at white on its own")  # fmt: skip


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


def model_for_run(model: ModelConfig, run: RunConfig) -> ModelConfig:
    """The preset's model with the run's overrides (rays per step, sampler)."""
    if run.rays_per_step is not None:
        model = dataclasses.replace(model, rays_per_step=int(run.rays_per_step))
    if run.sampler is not None:
        proposal = ProposalConfig() if run.sampler == "proposal" else None
        model = dataclasses.replace(model, render=dataclasses.replace(model.render, proposal=proposal))
    return model


def with_lr_scale(model: ModelConfig, scale: float) -> ModelConfig:
    """``model`` with both ends of its learning-rate schedule multiplied by ``scale``.

    The optimiser's state has the same structure at any scale, so a state trained
    at one scale goes on at another (a restore rebuilds the step this way).
    """
    if scale == 1.0:
        return model
    optim = dataclasses.replace(model.optim, lr_init=model.optim.lr_init * scale, lr_final=model.optim.lr_final * scale)
    return dataclasses.replace(model, optim=optim)


@jax.jit
def _finite(tree: Any) -> jnp.ndarray:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def params_finite(params: Any) -> bool:
    """True when every parameter is finite (no NaN, no Inf)."""
    return bool(_finite(params))


def skip_runs(flags: np.ndarray, consecutive: int) -> tuple[int, int]:
    """(skipped steps ending the sequence, longest run of skipped steps) after ``flags``.

    ``flags`` (n,) bool, one per step in order; ``consecutive``: the run already
    going on before the first of them.
    """
    longest = run = consecutive
    for skipped in flags:
        run = run + 1 if skipped else 0
        longest = max(longest, run)
    return run, longest


def _step_ranges(steps: list[int]) -> str:
    """[3, 4, 5, 9] -> "3-5, 9"."""
    runs: list[list[int]] = []
    for s in steps:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _resumed_log(path: Path, log_bytes: int | None, start: int) -> list[LogLine]:
    """Cuts ``log.jsonl`` back to the checkpoint resumed from; returns its progress lines.

    ``log_bytes``: the log's length when that checkpoint was written (None for
    checkpoints that did not record it: lines after ``start`` are dropped).
    """
    if not path.is_file():
        return []
    data = path.read_bytes()
    if log_bytes is not None:
        data = data[:log_bytes]
    kept, history = 0, []
    for raw in data.splitlines(keepends=True):
        try:
            record = json.loads(raw)
        except ValueError:
            break  # a line cut short by the interruption
        if not raw.endswith(b"\n") or (log_bytes is None and int(record.get("step", 0)) > start):
            break
        kept += len(raw)
        if "event" not in record:
            history.append(LogLine.from_json(record))
    os.truncate(path, kept)
    return history


def starting_radiance(dataset: Dataset, indices: list[int], data: TrainData, on_warning: Callable[[str], None]) -> np.ndarray:
    """(3,) the field's starting radiance: :func:`mean_radiance`, over finite pixels only if some are not.

    Frames with NaN/Inf pixels are reported: every step that samples one is skipped.
    """
    radiance = mean_radiance(data)
    if np.all(np.isfinite(radiance)):
        return radiance
    bad = {}
    sums = np.zeros(3)
    for k, i in enumerate(indices):
        img = np.asarray(dataset.images[i], np.float32)
        ok = np.all(np.isfinite(img), axis=-1)
        if not ok.all():
            bad[dataset.frames[i]["name"]] = int((~ok).sum())
        sums += img[ok].mean(axis=0) / float(dataset.frames[i]["relative_exposure"]) if ok.any() else 0.0
    listed = ", ".join(f"{n} ({c} px)" for n, c in list(bad.items())[:5]) + (", ..." if len(bad) > 5 else "")
    on_warning(f"{dataset.root}: training frames with NaN/Inf pixels: {listed}; steps that sample them are skipped")
    return (sums / len(indices)).astype(np.float32)


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=2)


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
    health: Health = Health()


def _auto_preset(run: RunConfig, run_dir: Path, on_note: Callable[[str], None]) -> str:
    """``--preset auto``: the preset the shipped measurements say is best in ``run.minutes``."""
    from .auto import choose_preset, load_preset_table
    from .presets import PRESETS

    if run.minutes is None or run.steps is not None:
        raise RawnerfError(run_dir, "--preset auto chooses by time: give --minutes (and no --steps)")
    name, why = choose_preset(run.minutes, load_preset_table(), names=tuple(PRESETS))
    on_note(f"preset auto: {why}")
    return name


def _device_mesh(run: RunConfig, model: ModelConfig, run_dir: Path, on_note: Callable[[str], None]) -> Mesh | None:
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


def _decide_parts(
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
    names = [dataset.frames[i]["name"] for i in train_idx]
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


def _with_parts(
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


def _placed(state: TrainState, mesh: Mesh | None) -> TrainState:
    return state if mesh is None else replicate(state, mesh)


def train(
    dataset_dir: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    run: RunConfig = RunConfig(),
    *,
    resume: bool = False,
    on_log: Callable[[LogLine], None] = lambda line: None,
    on_note: Callable[[str], None] = lambda note: None,
    on_warning: Callable[[str], None] = _warn,
    stop_after: int | None = None,
    make_step: MakeStep = make_train_step,
) -> TrainResult:
    """Trains the dataset into ``run_dir`` (see the module docstring).

    Args:
        resume: continue from the newest valid checkpoint, with the saved config.
        on_log: called with each progress line.
        on_note: called with each model decision and its reason (for people).
        on_warning: called with each problem the run recovers from: an unusable
            checkpoint, skipped steps, a restore (a ``UserWarning`` by default).
        stop_after: stop (after checkpointing) at this step without finishing; for
            tests of interruption and resumption.
        make_step: builds the jitted train step of a model config; the default is
            the real one (tests wrap it).

    Raises:
        RawnerfError: an unusable dataset, a run directory in the way (or nothing
            to resume), or a run that keeps producing non-finite steps after
            ``run.max_restores`` restores.
    """
    dataset = load_dataset(dataset_dir)
    run_dir = Path(run_dir)
    if run.rays_per_step is not None and run.rays_per_step < 1:
        raise RawnerfError(run_dir, f"rays per step must be positive, not {run.rays_per_step}")
    train_idx = dataset.indices("train")
    if not train_idx:
        raise RawnerfError(dataset_dir, "the dataset has no posed training frame")
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, train_idx)
    num_groups = len(dataset.manifest["exposure"]["groups"])
    reference_group = int(dataset.manifest["exposure"]["reference_group"])
    config_path = run_dir / "config.json"
    ckpt_dir = run_dir / "checkpoints"
    log_path = run_dir / "log.jsonl"
    if resume:
        if not config_path.is_file():
            raise RawnerfError(run_dir, "nothing to resume (no config.json); start without --resume")
        saved = json.loads(config_path.read_text())
        model = model_from_json(saved["model"])
        run = RunConfig(**saved["run"])
        total = int(saved["total_steps"])
    else:
        if ckpt_dir.is_dir() and any(ckpt_dir.iterdir()):
            raise RawnerfError(run_dir, "already holds a run; pass --resume to continue it or choose another directory")
        if run.preset == "auto":
            run = dataclasses.replace(run, preset=_auto_preset(run, run_dir, on_note))
        model, size_why = fit_to_images(preset(run.preset, run.steps), space.intrinsics.width)
        model = model_for_run(model, run)
        total = run.steps or model.optim.total_steps
    mesh = _device_mesh(run, model, run_dir, on_note)
    if mesh is not None:
        make_step = functools.partial(make_step, ray_sharding=ray_sharding(mesh))
        data = replicate(data, mesh)
    base_key = jax.random.PRNGKey(run.seed)
    init_key, step_key = jax.random.split(base_key)
    radiance = starting_radiance(dataset, train_idx, data, on_warning)
    n_frames = len(train_idx)
    decisions: list[Decision] = []
    if not resume:
        site_choice = sensor_sites(dataset, train_idx)
        sites = site_choice[0]
        decisions = _decide_parts(dataset, train_idx, data, space, model, reference_group, radiance, run, total, size_why,
                                  site_choice)  # fmt: skip
        model = _with_parts(model, decisions, run, sites, data.masks)
        for d in decisions:
            on_note(d.line())
    step_fn = make_step(model, space, reference_group)
    state = _placed(init_state(init_key, model, num_groups, radiance, n_frames), mesh)
    if not resume and run.minutes is not None and run.steps is None:
        total = _steps_for_minutes(step_fn, state, data, step_key, run.minutes)
        model, _ = fit_to_images(preset(run.preset, total), space.intrinsics.width)
        model = _with_parts(model_for_run(model, run), decisions, run, sites, data.masks)
        # Only the schedule changed: the compiled step is reused and the fresh state stands.
        step_fn = make_step(model, space, reference_group)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        _write_json(
            config_path,
            {
                "run": dataclasses.asdict(run),
                "model": model_to_json(model),
                "total_steps": total,
                "dataset": str(Path(dataset_dir).resolve()),
                "space": {"parameterisation": space.parameterisation, "near": space.near, "far": space.far, "inner": space.inner},
                "devices": [str(d) for d in jax.devices()],
                "analysis": [d.to_json() for d in decisions],
            },
        )
        log_path.write_text("")
    start, health, history = 0, Health(), []
    if resume:
        found = latest_checkpoint(ckpt_dir, state, on_skip=on_warning)
        if found is not None:
            state, start, health = _placed(found.state, mesh), found.step, Health.from_json(found.run)
            if health.lr_scale != 1.0:
                step_fn = make_step(with_lr_scale(model, health.lr_scale), space, reference_group)
        elif list_checkpoints(ckpt_dir):
            on_warning(f"{ckpt_dir}: no usable checkpoint; training starts again from step 0")
        history = _resumed_log(log_path, found.run.get("log_bytes") if found else 0, start)
    if not params_finite(state.params):
        raise RawnerfError(ckpt_dir, f"the checkpoint of step {start} holds non-finite parameters")
    end = total if stop_after is None else min(total, stop_after)
    check_every = max(1, min(run.log_every, run.max_consecutive_skips))
    t_start = time.perf_counter()
    elapsed0 = history[-1].elapsed_s if history else 0.0
    t_last, step_last = t_start, start
    good = (state, start)  # the newest state that passed a health check with its last step applied
    pending: list[jax.Array] = []  # skip flags of the steps since the last health check
    step, steps_run = start, 0
    with open(log_path, "ab") as log_file:

        def log_record(record: dict[str, Any]) -> None:
            log_file.write((json.dumps(record) + "\n").encode())
            log_file.flush()

        while step < end:
            state, metrics = step_fn(state, data, step_key)
            pending.append(metrics["skipped"])
            step += 1
            steps_run += 1
            if step % check_every and step % run.log_every and step % run.checkpoint_every and step != end:
                continue
            flags = np.asarray(jax.device_get(pending), dtype=bool)
            pending = []
            consecutive, longest = skip_runs(flags, health.consecutive)
            health = dataclasses.replace(health, skipped=health.skipped + int(flags.sum()), consecutive=consecutive)
            if flags.any():
                steps = [step - len(flags) + 1 + int(i) for i in np.flatnonzero(flags)]
                log_record({"event": "skipped", "step": step, "steps": steps, "skipped_total": health.skipped})
                on_warning(f"step {_step_ranges(steps)}: non-finite loss or gradients, skipped ({health.skipped} so far)")
            finite = params_finite(state.params)
            if longest >= run.max_consecutive_skips or not finite:
                reason = (f"{longest} consecutive steps had a non-finite loss or gradients" if finite
                          else "the parameters became non-finite")  # fmt: skip
                if health.restores >= run.max_restores:
                    raise RawnerfError(
                        run_dir,
                        f"training failed at step {step}: {reason}, after {health.restores} "
                        f"restore{'' if health.restores == 1 else 's'} with the learning "
                        f"rate cut to {health.lr_scale:g}x; check the dataset for NaN/Inf pixels or lower the learning "
                        f"rate (the checkpoints written so far are kept)",
                    )
                health = Health(lr_scale=health.lr_scale * run.lr_cut, restores=health.restores + 1, skipped=health.skipped)
                failed, (state, step) = step, good
                step_fn = make_step(with_lr_scale(model, health.lr_scale), space, reference_group)
                log_record({"event": "restore", "step": failed, "to_step": step, "lr_scale": health.lr_scale,
                            "restores": health.restores, "reason": reason})  # fmt: skip
                on_warning(f"step {failed}: {reason}; restored the state of step {step} and cut the learning rate to "
                           f"{health.lr_scale:g}x (restore {health.restores} of at most {run.max_restores})")  # fmt: skip
                t_last, step_last = time.perf_counter(), step
                continue
            if consecutive == 0:
                good = (state, step)
            if step % run.log_every == 0 or step == end:
                now = time.perf_counter()
                rays_s = model.rays_per_step * (step - step_last) / max(now - t_last, 1e-9)
                t_last, step_last = now, step
                mse = max(float(metrics["mse"]), 1e-12)
                line = LogLine(
                    step=step,
                    total=total,
                    loss=float(metrics["loss"]),
                    psnr=float(-10 * np.log10(mse)),
                    rays_per_s=rays_s,
                    elapsed_s=elapsed0 + now - t_start,
                    eta_s=(total - step) * model.rays_per_step / max(rays_s, 1e-9),
                    skipped=health.skipped,
                )
                history.append(line)
                log_record(dataclasses.asdict(line))
                on_log(line)
            if step % run.checkpoint_every == 0 or step == end:
                sidecar = {**dataclasses.asdict(health), "log_bytes": log_file.tell()}
                save_checkpoint(ckpt_dir, state, step_key, step, keep=run.keep_checkpoints, run=sidecar)
    if not params_finite(state.params):  # the loop restores before this could happen; never hand one out
        raise RawnerfError(run_dir, "training ended with non-finite parameters")
    seconds = time.perf_counter() - t_start
    return TrainResult(
        run_dir=run_dir,
        state=state,
        model=model,
        space=space,
        steps=end,
        train_seconds=seconds,
        rays_per_s=model.rays_per_step * steps_run / max(seconds, 1e-9),
        history=tuple(history),
        health=health,
    )


def renderer_for(result: TrainResult, downscale: int = 1):
    """A full-image renderer for the trained scene at 1/``downscale`` resolution."""
    space = result.space
    if downscale > 1:
        k = space.intrinsics
        space = dataclasses.replace(space, intrinsics=k.rescaled(k.width // downscale, k.height // downscale))
    return make_image_renderer(result.model, space)


def view_poses(
    model: ModelConfig, space: SceneSpace, params: dict[str, Any], dataset: Dataset, indices: list[int]
) -> tuple[np.ndarray, str | None]:
    """(K, 4, 4) float32 poses to render the frames ``indices`` at, and a note on how they were found.

    - A training frame: as ingested, or at its corrected pose when the run refined
      its cameras (:mod:`.poserefine`), since the field is registered to those.
    - A held-out frame: as ingested when the poses are exact or imported as such.
      When they are SfM estimates (:data:`.analysis.SFM_POSE_SOURCES`), or the run
      refined its cameras, a held-out camera is off the field's frame by its own
      SfM error, a pixel or two, and a render there is misregistered against the
      view's image whatever the field: it is first aligned to its own noisy frame,
      the field fixed (:func:`.model.align_frames`).
    """
    poses = dataset.world_from_cam()[indices]
    if not indices:
        return poses, None
    row = {i: k for k, i in enumerate(dataset.indices("train"))}
    out = poses.copy()
    trained = [k for k, i in enumerate(indices) if i in row]
    if trained and model.poses is not None:
        delta = np.asarray(jax.device_get(params["pose"]["delta"]))[[row[indices[k]] for k in trained]]
        out[trained] = np.asarray(refine_poses(jnp.asarray(poses[trained]), jnp.asarray(delta)))
    others = [k for k, i in enumerate(indices) if i not in row]
    estimated = dataset.manifest.get("pose_source") in SFM_POSE_SOURCES
    if not others or not (estimated or model.poses is not None):
        return out, None
    t0 = time.perf_counter()
    align = AlignConfig()
    ref_group = int(dataset.manifest["exposure"]["reference_group"])
    data = train_data(dataset, [indices[k] for k in others])
    out[others] = align_frames(model, space, params, data, ref_group, jax.random.PRNGKey(0), align)
    turned, moved = _pose_change(poses[others], out[others])
    note = (f"{len(others)} held-out camera(s) aligned to their noisy frames ({align.steps} steps, "
            f"{time.perf_counter() - t0:.1f} s): turned {turned:.3f} degrees and moved {moved:.4f} units (medians)")  # fmt: skip
    return out, note


def _pose_change(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """Median rotation (degrees) and centre shift (world units) between two (K, 4, 4) pose sets."""
    angle = rotation_angle_deg(before[:, :3, :3], after[:, :3, :3])
    shift = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=-1)
    return float(np.median(angle)), float(np.median(shift))
