"""One training of the speed-accuracy benchmark, in a process of its own (``bench/tradeoff.py`` starts it).

A process per training makes its peak memory its own (``VmHWM`` of this process)
and keeps one method's compiled code and caches from helping the next. It reads a
:class:`Job` from a JSON file, trains, and writes a JSON result (never pickle).

Methods (``Job.method``):

- ``preset``: a :mod:`rawnerf.nerf.training.presets` model by name, built exactly as
  :func:`rawnerf.nerf.training.loop.train` builds it (``preset(name, steps)`` capped by
  ``fit_to_images``) with the library's train step; ``calibration_lr_scale``
  replaces the preset's ``OptimConfig.calibration_lr_scale`` (0 freezes the
  per-group exposure calibration: "RawNeRF without exposure calibration").
- ``reference``: the paper's model (:mod:`bench.reference`).
- ``ldr``: "LDR NeRF", the paper's baseline: the ``fast`` field trained on the
  capture's 8-bit camera JPEG previews (resized to the binned resolution) with a
  plain L2 loss in the JPEG's sRGB space and no exposure model. Its renders are
  scored by inverting the sRGB curve (the field's linear output *is* that) and the
  develop matrix back to camera RGB, then the per-channel affine fit of every
  method: the fit absorbs the preview's unknown brightening.

The clock: with ``steps`` unset, a probe (compile + 3 steps, not counted) turns
``budget_s`` into a step count the way ``rawnerf-train --minutes`` does (compile
excluded); the lr schedule is then stretched over exactly those steps. The clock
of the real run starts before its first step, so it includes that step's jit
compilation (``compile_s`` estimates it: the first step's excess over the median
step), and it is paused while the held-out sample is scored, at
``eval_points`` steps spread geometrically over the run.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .scoring import HeldOutSet, exposed_sample, held_out_set, log, make_sample_renderer, sample_scores

from rawnerf.dataset.format import Dataset, load_dataset
from rawnerf.rawio import write_json
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.training.step import (
    TrainState,
    init_state,
    make_train_step,
    optimiser_field_groups,
)
from rawnerf.nerf.training.data import mean_radiance
from rawnerf.nerf.training.health import params_finite
from rawnerf.nerf.training.optim import make_optimizer
from rawnerf.nerf.training.presets import fit_to_images, preset
from .reference import (
    ReferenceConfig,
    init_reference,
    make_guarded_step,
    make_reference_step,
    reference_config,
    render_reference_rays,
    sample_training_rays,
)
from rawnerf.nerf.model.render import SceneSpace, proposal_penalty, render_rays
from rawnerf.nerf.training.data import space_from_manifest, train_data
from rawnerf.synth.files import capture_files

StepFn = Callable[[TrainState, TrainData, jax.Array], tuple[TrainState, dict[str, jnp.ndarray]]]


@dataclasses.dataclass(frozen=True)
class Job:
    """One training to run (see the module docstring)."""

    method: str  # "preset" | "reference" | "ldr"
    dataset: str
    budget_s: float  # seconds of steps (compile excluded) when ``steps`` is None
    preset: str = "fast"
    calibration_lr_scale: float | None = None  # None: the preset's
    steps: int | None = None
    eval_pixels: int = 2048
    eval_points: int = 7
    seed: int = 0
    reference_rays: int = 256
    reference_samples: tuple[int, int] = (64, 64)
    jax_cache: str | None = None  # a persistent compilation cache (development only: it hides compile time)

    @staticmethod
    def from_json(record: dict[str, Any]) -> Job:
        fields = {f.name for f in dataclasses.fields(Job)}
        unknown = set(record) - fields
        if unknown:
            raise SystemExit(f"unknown job fields {sorted(unknown)}")
        if "reference_samples" in record:
            record = {**record, "reference_samples": tuple(record["reference_samples"])}
        return Job(**record)


@dataclasses.dataclass(frozen=True)
class Method:
    """What a method needs to be trained and scored: built once, the step per schedule length."""

    data: TrainData
    make_step: Callable[[int], StepFn]  # total steps -> jitted step
    init: Callable[[int], TrainState]  # total steps -> fresh state
    score: Callable[[TrainState], dict[str, float]]
    rays_per_step: int
    config: Callable[[int], dict[str, Any]]  # total steps -> the resolved config, for the record
    note: str = ""


def status_mib(key: str) -> float:
    """A ``/proc/self/status`` memory line (``VmRSS``, ``VmHWM``) in MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _count(tree: Any) -> tuple[int, int]:
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if hasattr(x, "dtype")]
    return int(sum(x.size for x in leaves)), int(sum(x.size * x.dtype.itemsize for x in leaves))


# --- the three kinds of method ------------------------------------------------------------------


def preset_method(job: Job, dataset: Dataset, space: SceneSpace, held: HeldOutSet, key: jax.Array) -> Method:
    data = train_data(dataset, dataset.indices("train"))
    ref_group = dataset.manifest.exposure.reference_group
    groups = len(dataset.manifest.exposure.groups)
    radiance = mean_radiance(data)

    def model(total: int) -> ModelConfig:
        m, _ = fit_to_images(preset(job.preset, total), space.intrinsics.width)
        if job.calibration_lr_scale is not None:
            m = dataclasses.replace(m, optim=dataclasses.replace(m.optim, calibration_lr_scale=job.calibration_lr_scale))
        return m

    first = model(1000)
    render = make_sample_renderer(
        lambda p, o, d: render_rays(p, first.field, space, first.render, o, d, None)["rgb"], held, space.intrinsics, 4096
    )

    def score(state: TrainState) -> dict[str, float]:
        rgb = render(state.params["field"])
        return sample_scores(exposed_sample(rgb, held, np.asarray(state.params["calibration"]), ref_group), held)

    return Method(
        data=data,
        make_step=lambda total: make_train_step(model(total), space, ref_group),
        init=lambda total: init_state(key, model(total), groups, radiance),
        score=score,
        rays_per_step=first.rays_per_step,
        config=lambda total: dataclasses.asdict(model(total)),
        note=fit_to_images(preset(job.preset), space.intrinsics.width)[1],
    )


def reference_method(job: Job, dataset: Dataset, space: SceneSpace, held: HeldOutSet, key: jax.Array) -> Method:
    data = train_data(dataset, dataset.indices("train"))
    ref_group = dataset.manifest.exposure.reference_group
    groups = len(dataset.manifest.exposure.groups)
    radiance = mean_radiance(data)
    base = ReferenceConfig(
        rays_per_step=job.reference_rays, coarse_samples=job.reference_samples[0], fine_samples=job.reference_samples[1]
    )
    render = make_sample_renderer(
        lambda p, o, d: render_reference_rays(p, base, space, o, d, None)["fine"]["rgb"], held, space.intrinsics, 512
    )

    def score(state: TrainState) -> dict[str, float]:
        rgb = render(state.params["field"])
        return sample_scores(exposed_sample(rgb, held, np.asarray(state.params["calibration"]), ref_group), held)

    return Method(
        data=data,
        make_step=lambda total: make_reference_step(reference_config(total, base), space, ref_group),
        init=lambda total: init_reference(key, reference_config(total, base), groups, radiance),
        score=score,
        rays_per_step=base.rays_per_step,
        config=lambda total: dataclasses.asdict(reference_config(total, base)),
    )


def srgb_encode(x: jnp.ndarray) -> jnp.ndarray:
    """IEC 61966-2-1 on [0, 1] (clipped), with finite gradients at 0 (the power's branch never sees x < its knee)."""
    x = jnp.clip(x, 0.0, 1.0)
    knee = jnp.float32(0.0031308)
    curve = 1.055 * jnp.power(jnp.maximum(x, knee), 1.0 / 2.4) - 0.055
    return jnp.where(x <= knee, 12.92 * x, curve)


def srgb_decode(y: np.ndarray) -> np.ndarray:
    """The inverse of :func:`srgb_encode` on [0, 1], float32."""
    y = np.clip(y.astype(np.float32), 0.0, 1.0)
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4)).astype(np.float32)


def jpeg_previews(dataset: Dataset, indices: list[int]) -> np.ndarray:
    """(N, H, W, 3) float32 sRGB values in [0, 1] of the frames' camera JPEGs, at the binned resolution."""
    from PIL import Image

    files = capture_files(dataset.manifest.capture)
    h, w = dataset.images.shape[1:3]
    out = []
    for i in indices:
        path = files.jpeg(dataset.frames[i].name)
        if not path.is_file():
            raise SystemExit(f"{path}: no camera JPEG preview (make the capture with jpeg=True)")
        with Image.open(path) as img:
            rgb = img.convert("RGB")
            if rgb.size != (w, h):
                rgb = rgb.resize((w, h), Image.Resampling.BILINEAR)
            out.append(np.asarray(rgb, np.float32) / 255.0)
    return np.stack(out)


def make_ldr_step(model: ModelConfig, space: SceneSpace) -> StepFn:
    """LDR NeRF's guarded step: plain L2 between the sRGB-encoded render and the JPEG values, no exposure."""

    def loss_fn(params: dict[str, Any], data: TrainData, key: jax.Array) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
        k_rays, k_samples = jax.random.split(key)
        _, origins, directions, target = sample_training_rays(data, space, k_rays, model.rays_per_step)
        out = render_rays(params["field"], model.field, space, model.render, origins, directions, k_samples)
        loss = jnp.mean(jnp.square(srgb_encode(out["rgb"]) - target))
        return loss + proposal_penalty(model.render, out), {"mse": loss}

    return make_guarded_step(loss_fn, make_optimizer(model.optim, optimiser_field_groups(model)))


def ldr_method(job: Job, dataset: Dataset, space: SceneSpace, held: HeldOutSet, key: jax.Array) -> Method:
    idx = dataset.indices("train")
    jpeg = jpeg_previews(dataset, idx)
    data = TrainData(
        images=jnp.asarray(jpeg.astype(np.float16)),
        world_from_cam=jnp.asarray(dataset.world_from_cam()[idx]),
        relative_exposure=jnp.ones((len(idx),), jnp.float32),
        group=jnp.zeros((len(idx),), jnp.int32),
    )
    # The field starts at the previews' mean linear value, as the raw models start at theirs.
    radiance = np.mean(srgb_decode(jpeg), axis=(0, 1, 2))

    def model(total: int) -> ModelConfig:
        return fit_to_images(preset("fast", total), space.intrinsics.width)[0]

    first = model(1000)
    render = make_sample_renderer(
        lambda p, o, d: render_rays(p, first.field, space, first.render, o, d, None)["rgb"], held, space.intrinsics, 4096
    )
    # Back from the preview's display-linear Rec.709 to camera RGB, per sampled pixel's view.
    camera_from_rec709 = np.linalg.inv(held.rec709.astype(np.float64)).astype(np.float32)[held.view]

    def score(state: TrainState) -> dict[str, float]:
        lin = np.clip(render(state.params["field"]), 0.0, 1.0)
        return sample_scores(np.einsum("nij,nj->ni", camera_from_rec709, lin), held)

    return Method(
        data=data,
        make_step=lambda total: make_ldr_step(model(total), space),
        init=lambda total: init_state(key, model(total), 1, radiance),
        score=score,
        rays_per_step=first.rays_per_step,
        config=lambda total: dataclasses.asdict(model(total)),
        note="fast field on the 8-bit camera JPEGs, L2 in sRGB, no exposure model",
    )


def jpeg_input_scores(dataset: Dataset, held: HeldOutSet) -> dict[str, float]:
    """The held-out camera JPEGs themselves, scored like LDR NeRF's renders (the LDR input baseline)."""
    lin = srgb_decode(jpeg_previews(dataset, list(held.indices)))
    camera_from_rec709 = np.linalg.inv(held.rec709.astype(np.float64)).astype(np.float32)[held.view]
    return sample_scores(np.einsum("nij,nj->ni", camera_from_rec709, held.sample(lin)), held)


METHODS = {"preset": preset_method, "reference": reference_method, "ldr": ldr_method}


# --- the clocked run ----------------------------------------------------------------------------


def eval_steps(total: int, points: int) -> list[int]:
    """Steps at which to score: about ``points`` of them, geometric from ~total/64 to ``total``."""
    ks = np.geomspace(max(1.0, total / 64.0), float(total), max(points, 1))
    return sorted({int(round(k)) for k in ks} | {total})


def probe_step_seconds(method: Method, key: jax.Array, steps: int = 3) -> tuple[float, float]:
    """(compile + first step s, median step s) of a throwaway schedule (not counted)."""
    step = method.make_step(1000)
    state = method.init(1000)
    t0 = time.perf_counter()
    state, m = step(state, method.data, key)
    jax.block_until_ready(m["loss"])
    first = time.perf_counter() - t0
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        state, m = step(state, method.data, key)
        jax.block_until_ready(m["loss"])
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def run(job: Job) -> dict[str, Any]:
    """Trains ``job`` on the clock (see the module docstring); returns the record for the JSON result."""
    if job.method not in METHODS:
        raise SystemExit(f"unknown method {job.method!r}; choose one of {', '.join(METHODS)}")
    if job.jax_cache:
        jax.config.update("jax_compilation_cache_dir", job.jax_cache)
    rss_imports = status_mib("VmRSS")
    dataset = load_dataset(job.dataset)
    space = space_from_manifest(dataset.manifest)
    held = held_out_set(dataset, job.eval_pixels, job.seed)
    init_key, step_key = jax.random.split(jax.random.PRNGKey(job.seed))
    method = METHODS[job.method](job, dataset, space, held, init_key)
    rss_data = status_mib("VmRSS")
    probe: dict[str, float] | None = None
    total = job.steps
    if total is None:
        first, per_step = probe_step_seconds(method, step_key)
        total = max(10, int(job.budget_s / per_step))
        probe = {"compile_and_first_s": first, "step_s": per_step}
        log(f"{job.method} {job.preset}: probe {per_step * 1e3:.0f} ms a step; {total} steps fit in {job.budget_s:.0f} s")
    step_fn = method.make_step(total)
    state = method.init(total)
    marks = set(eval_steps(total, job.eval_points))
    t0 = time.perf_counter()
    start = method.score(state)
    init_score_s = time.perf_counter() - t0
    curve: list[dict[str, Any]] = [{"step": 0, "seconds": 0.0, "train_s": 0.0, **start}]
    clock, step_s, losses, skipped, score_s = 0.0, [], [], 0, [init_score_s]
    for k in range(1, total + 1):
        t0 = time.perf_counter()
        state, m = step_fn(state, method.data, step_key)
        loss = float(m["loss"])  # waits for the step: the step's own time, not the dispatch
        dt = time.perf_counter() - t0
        clock += dt
        step_s.append(dt)
        losses.append(loss)
        skipped += int(m["skipped"])
        if k in marks:
            t0 = time.perf_counter()
            point = {"step": k, "seconds": clock, "loss": loss, **method.score(state)}
            score_s.append(time.perf_counter() - t0)
            curve.append(point)
            log(f"{job.method} {job.preset}: step {k}/{total}, {clock:.1f} s, raw {point['raw_psnr']:.2f} dB, sRGB {point['srgb_psnr']:.2f} dB")
    typical = float(np.median(step_s[1:] if len(step_s) > 1 else step_s))
    compile_s = max(0.0, step_s[0] - typical)
    for point in curve[1:]:
        point["train_s"] = point["seconds"] - compile_s  # the steps alone, as --minutes counts them
    field_params, field_bytes = _count(state.params["field"])
    all_params, all_bytes = _count(state.params)
    _, opt_bytes = _count(state.opt_state)
    finite_losses = bool(np.all(np.isfinite(losses)))
    return {
        "job": dataclasses.asdict(job),
        "note": method.note,
        "config": method.config(total),
        "steps": total,
        "rays_per_step": method.rays_per_step,
        "probe": probe,
        "train_seconds": clock,
        "compile_s": compile_s,
        "step_s_median": typical,
        "rays_per_s": method.rays_per_step / typical,
        "score_seconds": float(np.sum(score_s)),
        "curve": curve,
        "final": curve[-1],
        "best": max(curve, key=lambda p: p["raw_psnr"]),
        "skipped_steps": skipped,
        "losses_finite": finite_losses,
        "params_finite": params_finite(state.params),
        "loss_first_last": [losses[0], losses[-1]],
        "calibration": np.asarray(state.params["calibration"]).tolist(),  # (G, 3) learned deltas
        "model": {
            "field_parameters": field_params,
            "field_bytes": field_bytes,
            "parameters": all_params,
            "bytes": all_bytes,
            "optimizer_state_bytes": opt_bytes,
        },
        "memory_mib": {"rss_after_imports": rss_imports, "rss_after_data": rss_data, "peak_rss": status_mib("VmHWM")},
        "held_out_views": [f.name for f in held.frames],
        "devices": [str(d) for d in jax.devices()],
    }


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: trade_worker.py JOB.json RESULT.json", file=sys.stderr)
        return 2
    job_path, out_path = Path(argv[0]), Path(argv[1])
    try:
        job = Job.from_json(json.loads(job_path.read_text()))
    except (OSError, ValueError, TypeError) as exc:
        print(f"{job_path}: not a readable job: {exc}", file=sys.stderr)
        return 2
    result = run(job)
    write_json(out_path, result, allow_nan=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
