"""Benchmark: how training and ingest costs grow with the size of the problem.

Each sweep varies one factor and fits a power law ``cost ~ x^k`` (least squares in
log-log); ``k`` says how the cost grows: about 0 flat, below ~0.85 sub-linear,
~1 linear, above ~1.15 super-linear (below ~-0.15: falling).

- **Cost per train step** against (a) the number of training images, 10 to 200,
  (b) the image resolution (the preset's grid is capped at half a cell per pixel,
  as ``rawnerf-train`` does, so the grid grows with it), (c) samples per ray and
  (d) the grid size (cells a side of the preset's finest level; the coarser level
  follows). The steps run on *synthetic arrays* (random pixel values, poses
  jittered about a forward-facing rig, dark-room's NDC scene space): making 200
  real frames costs minutes and the step does not look at pixel values. Steps
  of the variants are timed interleaved (several rounds, the median), since this
  machine's speed swings. For the image count the resident memory the training
  data adds (VmRSS before and after) is measured too: the step cost should be
  independent of it, the memory linear.
- **Full-image render** time of one view against the resolution.
- **Time to a fixed quality** against the number of images: real ``dark-room``
  captures of a few sizes, the ``fast`` preset for a fixed number of steps,
  scored on the capture's *test views* (the same poses whatever the count; they
  are never trained on), the level being the lowest best PSNR of the runs minus
  0.5 dB, so every run reaches it.
- **Ingest time** against the capture size (frames of a fixed mosaic size, true
  poses imported, one process), with the raw bytes.

Run: ``.venv/bin/python -m bench.scaling`` (``--quick`` for a few minutes);
``bench/tradeoff.py`` calls :func:`measure`. Writes ``bench/results/scaling.json``
(``scaling_quick.json``).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from .common import print_table, time_interleaved, write_json
from .scoring import HeldOutSet, exposed_sample, log, make_dataset, make_sample_renderer, sample_scores
from .trade_worker import status_mib

from rawnerf.dataset.format import Dataset, load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.outputs.evaluate import read_clean_truth
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.model.images import make_image_renderer
from rawnerf.nerf.training.data import mean_radiance
from rawnerf.nerf.training.presets import fit_to_images, preset
from rawnerf.nerf.model.field import level_resolutions
from rawnerf.nerf.model.render import SceneSpace, render_rays
from rawnerf.nerf.outputs.report import rec709_from_raw
from rawnerf.nerf.training.data import space_from_manifest, train_data
from rawnerf.poses.cameras import Intrinsics, Similarity
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import preset_by_name
from rawnerf.synth.files import capture_files
from rawnerf.synth.capture import read_true_cameras


@dataclasses.dataclass(frozen=True)
class ScalingConfig:
    quick: bool = False
    """Fewer, smaller points (a few minutes)."""
    preset: str = "fast"
    """The model whose step is timed."""
    images: tuple[int, ...] | None = None
    """Training image counts (default 10 25 50 100 200; quick 10 50 200)."""
    image_width: int | None = None
    """Binned width of the synthetic images of the image-count sweep (default 256; quick 64)."""
    widths: tuple[int, ...] | None = None
    """Binned widths of the resolution sweep (default 64 128 256 512; quick 32 128)."""
    samples: tuple[int, ...] | None = None
    """Samples per ray (default 16 32 64 128; quick 16 64)."""
    grids: tuple[int, ...] | None = None
    """Cells a side of the finest grid level (default 32 64 128 256; quick 32 128)."""
    quality_views: tuple[int, ...] | None = None
    """Real capture sizes for the time to a fixed quality (default 12 24 48; quick 8 16)."""
    quality_steps: int | None = None
    """Steps of each of those runs (default 600; quick 120)."""
    quality_width: int | None = None
    """Their mosaic width (default 256; quick 128)."""
    ingest_views: tuple[int, ...] | None = None
    """Capture sizes (frames) for the ingest sweep (default 25 50 100 200; quick 8 32)."""
    ingest_width: int | None = None
    """Their mosaic width (default 512; quick 128)."""
    rounds: int | None = None
    """Interleaved timing rounds (default 5; quick 3)."""
    steps_per_round: int = 3
    seed: int = 0
    workdir: Path | None = None
    """Keep the captures here (default: a temporary folder, removed)."""


@dataclasses.dataclass(frozen=True)
class Settings:
    """A :class:`ScalingConfig` with every default resolved."""

    preset: str
    images: tuple[int, ...]
    image_width: int
    widths: tuple[int, ...]
    samples: tuple[int, ...]
    grids: tuple[int, ...]
    quality_views: tuple[int, ...]
    quality_steps: int
    quality_width: int
    ingest_views: tuple[int, ...]
    ingest_width: int
    rounds: int
    steps_per_round: int
    seed: int


def resolve(cfg: ScalingConfig) -> Settings:
    q = cfg.quick
    pick = lambda v, quick, full: v if v is not None else (quick if q else full)  # noqa: E731
    return Settings(
        preset=cfg.preset,
        images=pick(cfg.images, (10, 50, 200), (10, 25, 50, 100, 200)),
        image_width=pick(cfg.image_width, 64, 256),
        widths=pick(cfg.widths, (32, 128), (64, 128, 256, 512)),
        samples=pick(cfg.samples, (16, 64), (16, 32, 64, 128)),
        grids=pick(cfg.grids, (32, 128), (32, 64, 128, 256)),
        quality_views=pick(cfg.quality_views, (8, 16), (12, 24, 48)),
        quality_steps=pick(cfg.quality_steps, 120, 600),
        quality_width=pick(cfg.quality_width, 128, 256),
        ingest_views=pick(cfg.ingest_views, (8, 32), (25, 50, 100, 200)),
        ingest_width=pick(cfg.ingest_width, 128, 512),
        rounds=pick(cfg.rounds, 3, 5),
        steps_per_round=cfg.steps_per_round,
        seed=cfg.seed,
    )


# --- power laws ---------------------------------------------------------------------------------


def power_law(x: Sequence[float], y: Sequence[float]) -> dict[str, float]:
    """``y ~ c x^k`` by least squares in log-log: k, c and the worst relative residual."""
    lx, ly = np.log(np.asarray(x, np.float64)), np.log(np.asarray(y, np.float64))
    k, logc = np.polyfit(lx, ly, 1)
    resid = np.exp(ly - (k * lx + logc)) - 1.0
    return {"k": float(k), "c": float(np.exp(logc)), "max_rel_residual": float(np.max(np.abs(resid)))}


def growth(k: float) -> str:
    """Words for an exponent (see the module docstring)."""
    if k < -0.15:
        return "falling"
    if k < 0.15:
        return "flat"
    if k < 0.85:
        return "sub-linear"
    if k <= 1.15:
        return "linear"
    return "super-linear"


def sweep_record(factor: str, unit: str, x: Sequence[float], cost: Sequence[float], cost_name: str, **extra: Any) -> dict[str, Any]:
    fit = power_law(x, cost)
    return {"factor": factor, "unit": unit, "x": list(x), "cost_name": cost_name, "cost": list(cost), **fit, "growth": growth(fit["k"]), **extra}


# --- step cost on synthetic arrays --------------------------------------------------------------


def synthetic_space(width: int) -> SceneSpace:
    """Dark-room's forward-facing NDC scene space (near 1, scene from 1.2 to 24) for ``width``-pixel images, 4:3, 60 degree hfov."""
    height = width * 3 // 4
    f = 0.5 * width / math.tan(math.radians(30.0))
    k = Intrinsics(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=width, height=height)
    return SceneSpace(parameterisation="ndc", near=1.0, far=24.0, intrinsics=k, start=1.2)


def synthetic_data(n: int, width: int, seed: int) -> TrainData:
    """``n`` (H, W, 3) float16 random images, dim like a dark capture, with poses on a small disc."""
    height = width * 3 // 4
    rng = np.random.default_rng(seed)
    # Made on the host, frame by frame: no jit, and no temporary larger than a frame, so the
    # resident memory added is the data's own.
    images = np.empty((n, height, width, 3), np.float16)
    for i in range(n):
        images[i] = rng.uniform(0.0, 0.1, (height, width, 3)).astype(np.float16)
    poses = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    poses[:, :2, 3] = rng.uniform(-0.1, 0.1, (n, 2))
    return TrainData(
        images=jnp.asarray(images), world_from_cam=jnp.asarray(poses), relative_exposure=jnp.ones((n,), jnp.float32),
        group=jnp.zeros((n,), jnp.int32),
    )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Variant:
    model: ModelConfig
    space: SceneSpace
    data: TrainData


def _stepper(v: Variant, steps: int) -> Callable[[], None]:
    """A closure running ``steps`` compiled steps of ``v`` (compiled here, before any timing)."""
    step = make_train_step(v.model, v.space, 0)
    key = jax.random.PRNGKey(0)
    holder = [init_state(key, v.model, 1, mean_radiance(v.data))]
    s, m = step(holder[0], v.data, key)
    jax.block_until_ready(m["loss"])
    holder[0] = s

    def run() -> None:
        s = holder[0]
        for _ in range(steps):
            s, m = step(s, v.data, key)
        jax.block_until_ready(m["loss"])
        holder[0] = s

    return run


def time_steps(variants: dict[str, Variant], s: Settings) -> dict[str, dict[str, float]]:
    """Median seconds a step of each variant, interleaved over rounds."""
    runners = {name: _stepper(v, s.steps_per_round) for name, v in variants.items()}
    timed = time_interleaved(runners, rounds=s.rounds, warmup=1)
    return {name: {k: (v / s.steps_per_round if k.endswith("_s") else v) for k, v in t.items()} for name, t in timed.items()}


def base_model(s: Settings, width: int) -> ModelConfig:
    return fit_to_images(preset(s.preset, 1000), width)[0]


def with_grid(model: ModelConfig, cells: int) -> ModelConfig:
    """The model with its finest level at ``cells`` a side (coarser levels follow the level scale)."""
    return dataclasses.replace(model, field=dataclasses.replace(model.field, resolution=(cells, cells, cells)))


def with_samples(model: ModelConfig, samples: int) -> ModelConfig:
    return dataclasses.replace(model, render=dataclasses.replace(model.render, samples=samples))


def step_sweeps(s: Settings) -> dict[str, dict[str, Any]]:
    """Cost per step against image count, resolution, samples per ray and grid size (see the module docstring)."""
    out: dict[str, dict[str, Any]] = {}
    # (a) image count: the data's resident memory, then the interleaved step time.
    w = s.image_width
    model, space = base_model(s, w), synthetic_space(w)
    variants, memory = {}, {}
    synthetic_data(2, w, s.seed)  # the first device arrays initialise the backend: not the data's memory
    for n in s.images:
        before = status_mib("VmRSS")
        data = synthetic_data(n, w, s.seed)
        jax.block_until_ready(data.images)
        memory[n] = status_mib("VmRSS") - before
        variants[str(n)] = Variant(model, space, data)
    log(f"scaling: step cost against {len(s.images)} image counts ({w} px wide)")
    t = time_steps(variants, s)
    cost = [t[str(n)]["median_s"] for n in s.images]
    data_mib = [n * (w * 3 // 4) * w * 3 * 2 / 2**20 for n in s.images]
    out["images"] = sweep_record(
        "training images", "images", s.images, cost, "s/step",
        data_mib=data_mib, rss_added_mib=[memory[n] for n in s.images], memory_fit=power_law(s.images, data_mib),
        note=f"synthetic arrays, {w}x{w * 3 // 4} px, {model.rays_per_step} rays a step",
    )  # fmt: skip
    del variants
    # (b) resolution: the preset as rawnerf-train sizes it for each width; and a full-image render.
    variants, grids, renders = {}, {}, {}
    for width in s.widths:
        m = base_model(s, width)
        grids[width] = list(m.field.resolution)
        variants[str(width)] = Variant(m, synthetic_space(width), synthetic_data(10, width, s.seed))
    log(f"scaling: step cost against {len(s.widths)} resolutions")
    t = time_steps(variants, s)
    for width in s.widths:
        v = variants[str(width)]
        render = make_image_renderer(v.model, v.space)
        state = init_state(jax.random.PRNGKey(0), v.model, 1, mean_radiance(v.data))
        pose = np.asarray(v.data.world_from_cam[0])
        render(state.params["field"], pose)  # compiles
        times = []
        for _ in range(max(2, s.rounds // 2)):
            t0 = time.perf_counter()
            render(state.params["field"], pose)
            times.append(time.perf_counter() - t0)
        renders[width] = float(np.median(times))
    pixels = [w_ * (w_ * 3 // 4) for w_ in s.widths]
    out["resolution"] = sweep_record(
        "image resolution (pixels)", "pixels", pixels, [t[str(w_)]["median_s"] for w_ in s.widths], "s/step",
        widths=list(s.widths), grids=[grids[w_] for w_ in s.widths],
        note="the preset's grid capped at half a cell per pixel, as rawnerf-train does",
    )  # fmt: skip
    out["render"] = sweep_record(
        "full-image render (pixels)", "pixels", pixels, [renders[w_] for w_ in s.widths], "s/view", widths=list(s.widths),
        note="rendered in fixed chunks of 8192 rays (the last one padded), so an image under 8192 pixels costs a whole chunk",
    )
    del variants
    # (c) samples per ray and (d) grid size, on one synthetic data set.
    w = max(s.grids) * 2  # wide enough that no grid of the sweep is capped
    data = synthetic_data(10, w, s.seed)
    space = synthetic_space(w)
    model = base_model(s, w)
    log(f"scaling: step cost against {len(s.samples)} sample counts and {len(s.grids)} grid sizes")
    t = time_steps({str(n): Variant(with_samples(model, n), space, data) for n in s.samples}, s)
    out["samples"] = sweep_record("samples per ray", "samples", s.samples, [t[str(n)]["median_s"] for n in s.samples], "s/step",
                                  note=f"grid {list(model.field.resolution)}")  # fmt: skip
    t = time_steps({str(g): Variant(with_grid(model, g), space, data) for g in s.grids}, s)
    cells = [table_entries(with_grid(model, g)) for g in s.grids]
    out["grid"] = sweep_record("grid size (cells a side, finest level)", "cells", s.grids, [t[str(g)]["median_s"] for g in s.grids], "s/step",
                               table_entries=cells, note=f"{model.field.levels} levels, {model.render.samples} samples per ray")  # fmt: skip
    return out


def table_entries(model: ModelConfig) -> int:
    """Feature vectors in all the field's tables (hashed levels hold at most ``hash_size``)."""
    return sum(min(r[0] * r[1] * r[2], model.field.hash_size) for r in level_resolutions(model.field))


# --- time to a fixed quality against the number of images ---------------------------------------


def test_view_set(dataset: Dataset, pixels: int, seed: int) -> HeldOutSet:
    """The capture's test views (never trained on) as a :class:`HeldOutSet`, poses moved into the dataset's frame.

    The normalisation the ingest applied (manifest ``scene.normalisation``) is
    checked on the train frames first: their true poses must land on the dataset's.
    """
    files = capture_files(dataset.manifest.capture)
    cams = read_true_cameras(files.root)
    sim: Similarity | None = dataset.manifest.scene.normalisation
    if sim is None:
        raise SystemExit(f"{dataset.root}: the manifest records no scene normalisation (re-run the ingest)")
    by_name = {f.name: i for i, f in enumerate(dataset.frames)}
    ours = dataset.world_from_cam()
    moved = sim.apply_to_poses(np.stack([v.world_from_cam for v in cams.frames]))
    err = max(float(np.max(np.abs(moved[k] - ours[by_name[v.name]]))) for k, v in enumerate(cams.frames))
    if err > 1e-3:
        raise SystemExit(f"{dataset.root}: the manifest's normalisation does not map the true poses onto the dataset's (error {err:.2g})")
    tests = cams.test_frames
    if not tests:
        raise SystemExit(f"{files.root}: the capture has no test views")
    poses = sim.apply_to_poses(np.stack([v.world_from_cam for v in tests])).astype(np.float32)
    clean = np.stack([read_clean_truth(files.view(v.name, "test")) for v in tests])
    # Test views are rendered at the reference exposure, with frame 0's develop.
    ref = dataset.manifest.exposure.reference_group
    frames = tuple(dataclasses.replace(dataset.frames[0], name=v.name, relative_exposure=1.0, exposure_group=ref) for v in tests)
    rec709 = np.stack([rec709_from_raw(f) for f in frames])
    gains = np.array([1.0 / np.percentile(c @ m.T, 97.0) for c, m in zip(clean, rec709)], np.float32)
    k, h, w = clean.shape[:3]
    rng = np.random.default_rng(seed)
    return HeldOutSet(
        indices=tuple(range(k)), frames=frames, poses=poses, noisy=clean, clean=clean, rec709=rec709, gains=gains,
        view=rng.integers(0, k, pixels), v=rng.integers(0, h, pixels), u=rng.integers(0, w, pixels),
    )  # fmt: skip


def quality_run(dataset_dir: Path, s: Settings, pixels: int) -> dict[str, Any]:
    """Trains the preset for ``quality_steps`` steps, scoring the test views every tenth of the run (clock paused)."""
    dataset = load_dataset(dataset_dir)
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, dataset.indices("train"))
    held = test_view_set(dataset, pixels, s.seed)
    model = fit_to_images(preset(s.preset, s.quality_steps), space.intrinsics.width)[0]
    ref = dataset.manifest.exposure.reference_group
    init_key, step_key = jax.random.split(jax.random.PRNGKey(s.seed))
    state = init_state(init_key, model, len(dataset.manifest.exposure.groups), mean_radiance(data))
    step = make_train_step(model, space, ref)
    render = make_sample_renderer(lambda p, o, d: render_rays(p, model.field, space, model.render, o, d, None)["rgb"], held, space.intrinsics, 4096)

    def score() -> dict[str, float]:
        return sample_scores(exposed_sample(render(state.params["field"]), held, np.asarray(state.params["calibration"]), ref), held)

    curve = [{"step": 0, "train_s": 0.0, **score()}]
    every = max(1, s.quality_steps // 10)
    clock, first = 0.0, None
    for k in range(1, s.quality_steps + 1):
        t0 = time.perf_counter()
        state, m = step(state, data, step_key)
        jax.block_until_ready(m["loss"])
        dt = time.perf_counter() - t0
        first = dt if first is None else first
        clock += dt
        if k % every == 0 or k == s.quality_steps:
            # The clock without the first step's compilation (estimated from the typical step).
            typical = (clock - first) / max(k - 1, 1)
            curve.append({"step": k, "train_s": clock - first + typical, **score()})
    return {"views": len(data.images), "curve": curve, "best_raw_psnr": max(p["raw_psnr"] for p in curve)}


def quality_sweep(root: Path, s: Settings, pixels: int = 2048) -> dict[str, Any]:
    runs = {}
    for n in s.quality_views:
        log(f"scaling: time to a fixed quality, dark-room with {n} views")
        ds, _ = make_dataset(root / f"quality_{n}", n, s.quality_width, s.seed, "file", test_views=2, holdout_every=0)
        runs[n] = quality_run(ds, s, pixels)
    level = min(r["best_raw_psnr"] for r in runs.values()) - 0.5
    times = []
    for n in s.quality_views:
        curve = runs[n]["curve"]
        hit = next(k for k, p in enumerate(curve) if p["raw_psnr"] >= level)
        if hit == 0:
            times.append(curve[0]["train_s"])
            continue
        a, b = curve[hit - 1], curve[hit]
        f = (level - a["raw_psnr"]) / max(b["raw_psnr"] - a["raw_psnr"], 1e-12)
        times.append(a["train_s"] + f * (b["train_s"] - a["train_s"]))
    factor = "training images (time to a fixed quality)"
    if len(times) >= 2 and all(t > 0 for t in times):
        record = sweep_record(factor, "images", s.quality_views, times, "s to level")
    else:  # a run at the level from its first evaluation: no exponent to fit
        record = {"factor": factor, "unit": "images", "x": list(s.quality_views), "cost": times, "cost_name": "s to level",
                  "k": float("nan"), "growth": "n/a"}  # fmt: skip
    return {**record, "level_raw_psnr": level, "runs": {str(n): r for n, r in runs.items()},
            "note": f"dark-room, {s.quality_width // 2}x{s.quality_width * 3 // 8} binned, {s.quality_steps} steps, 2 test views"}  # fmt: skip


# --- ingest -------------------------------------------------------------------------------------


def ingest_sweep(root: Path, s: Settings) -> dict[str, Any]:
    seconds, raw_mib = [], []
    for n in s.ingest_views:
        log(f"scaling: ingest of {n} frames")
        capture = root / f"ingest_{n}" / "capture"
        p = dataclasses.replace(preset_by_name("dark-room"), views=n, test_views=0, width=s.ingest_width, height=s.ingest_width * 3 // 4, jpeg=False)
        make_capture(capture, p, seed=s.seed)
        write_true_poses(capture)
        raw_mib.append(sum(f.stat().st_size for f in capture_files(capture).raw_folder.iterdir()) / 2**20)
        t0 = time.perf_counter()
        ingest(capture, root / f"ingest_{n}" / "dataset", IngestConfig(workers=1, holdout_every=0, poses="file"))
        seconds.append(time.perf_counter() - t0)
    return sweep_record("capture size (frames)", "frames", s.ingest_views, seconds, "s", raw_mib=raw_mib,
                        note=f"{s.ingest_width}x{s.ingest_width * 3 // 4} mosaics, true poses imported, 1 process")  # fmt: skip


# --- all of it ----------------------------------------------------------------------------------


def measure(s: Settings, root: Path) -> dict[str, Any]:
    """Every sweep; ``root`` holds the captures."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"settings": dataclasses.asdict(s), "sweeps": step_sweeps(s)}
    out["sweeps"]["quality"] = quality_sweep(root, s)
    out["sweeps"]["ingest"] = ingest_sweep(root, s)
    out["seconds"] = time.perf_counter() - t0
    return out


def table_rows(result: dict[str, Any]) -> list[list[Any]]:
    rows = []
    for sw in result["sweeps"].values():
        rows.append([sw["factor"], " ".join(f"{v:g}" for v in sw["x"]), " ".join(f"{v:.3g}" for v in sw["cost"]), sw.get("cost_name", ""),
                     sw["k"], sw["growth"]])  # fmt: skip
        if "data_mib" in sw:
            rows.append(["  training data, MiB", "", " ".join(f"{v:.3g}" for v in sw["data_mib"]), "MiB", sw["memory_fit"]["k"],
                         growth(sw["memory_fit"]["k"])])  # fmt: skip
    return rows


HEADER = ["factor", "values", "cost", "unit", "k (cost ~ x^k)", "growth"]


def main(cfg: ScalingConfig) -> None:
    s = resolve(cfg)
    root = Path(cfg.workdir) if cfg.workdir else Path(tempfile.mkdtemp(prefix="bench-scaling-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        result = measure(s, root)
        print_table("Scaling (power-law fits)", HEADER, table_rows(result))
        write_json("scaling_quick" if cfg.quick else "scaling", result)
    finally:
        if cfg.workdir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main(tyro.cli(ScalingConfig))
