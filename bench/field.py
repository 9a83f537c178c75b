"""Benchmark: does the field find the scene? Opacity, depth and PSNR per scene and model variant (issue 17).

Each scene is a synthetic capture ingested with its *true* poses (pose error does
not confound the field; ``--poses sfm`` solves them from the raws instead, as a
user's ingest does, and the held-out cameras are then aligned to their noisy
frames before scoring, :func:`rawnerf.nerf.outputs.views.view_poses`), trained by the ``fast`` preset's step with one model
change at a time, on the noisy frames and (``--clean``) on their clean, noise-free
truth. Every variant is scored on full images of the held-out views, at several
points of one run:

- ``raw`` / ``srgb``: PSNR against the clean truth (raw: linear, white = 1, after a
  per-channel affine fit; sRGB: the RawNeRF protocol); ``noisy`` is the noisy
  input's own raw PSNR, the number a RawNeRF that denoises must beat;
- ``acc``: mean opacity of the held-out renders (a closed scene should be ~1);
  ``scene_acc``: the same without the last interval, which an opaque far end
  (``RenderConfig.far``) makes opaque by construction: the light that surfaces in
  front of the far end hold;
- ``absrel`` / ``d125``: expected depth against the true z depth after one median
  scale (AbsRel, and the share of pixels within 1.25x); ``const`` is what a
  constant depth scores, the floor a field without geometry sits at;
- ``medrel``: the same AbsRel for the median depth (where the accumulated weight
  passes one half), which a little light left on the far end does not pull back;
- ``train_raw``: raw PSNR on (up to) three training views at the end: far above ``raw``,
  the field fits each view's noise instead of the scene. With ``--train-views 1
  --clean`` it is what the field can fit of one clean view on its own: the
  ceiling of its capacity, against which the many-view fit measures how well the
  views are made to agree.

The seed alone moves a 1200-step run's raw PSNR on ``dark-room`` by up to 1 dB
(the few lamp-edge pixels that dominate it), so ``--seeds`` averages several runs.

Run: ``.venv/bin/python -m bench.field [--steps N] [--scenes dark-room dark-room-quarter hdr-bracket orbit transients]
[--variants preset rawnerf-loss before open no-tv centre-rays two-levels free-far uniform refine-poses] [--seeds 0 1] [--clean]
[--train-views N] [--poses true sfm] [--quick]``
(writes bench/results/field.json).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from .common import machine, print_table, write_json
from .scoring import log, make_dataset

from rawnerf.dataset.format import Dataset, load_dataset
from rawnerf.nerf.outputs.evaluate import synthetic_clean_loader
from rawnerf.nerf.outputs.metrics import raw_psnr, srgb_protocol
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.sites import SiteLayout
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.model.images import make_image_renderer
from rawnerf.nerf.model.poserefine import PoseRefineConfig
from rawnerf.nerf.training.presets import fit_to_images, preset
from rawnerf.nerf.model.rawloss import LossWeighting
from rawnerf.nerf.outputs.report import exposed_render, rec709_from_raw
from rawnerf.nerf.model.sites import decide_sites
from rawnerf.nerf.training.data import cfa_patterns, space_from_manifest, starting_radiance, train_data
from rawnerf.nerf.outputs.views import view_poses
from rawnerf.rawio import read_exr
from rawnerf.dataset.manifest import Frame
from rawnerf.synth.files import capture_files

R = dataclasses.replace

#: One model change each, applied to the ``fast`` preset (as fitted to the images).
VARIANTS: dict[str, Callable[[ModelConfig], ModelConfig]] = {
    "preset": lambda m: m,
    # The field as shipped before issue 17: rays that may leave the scene, no grid TV, RawNeRF's loss, two grid levels,
    # stratified samples.
    "before": lambda m: R(m, render=R(m.render, far="open", proposal=None), tv_weight=0.0, loss=LossWeighting(), far_end_weight=0.0,
                          field=R(m.field, levels=2)),
    "rawnerf-loss": lambda m: R(m, loss=LossWeighting()),
    "open": lambda m: R(m, render=R(m.render, far="open"), far_end_weight=0.0),
    # The far end's light for free, as before the far-end price.
    "free-far": lambda m: R(m, far_end_weight=0.0),
    "no-tv": lambda m: R(m, tv_weight=0.0),
    "centre-rays": lambda m: R(m, sites=SiteLayout()),
    # A learned correction of every training camera (rawnerf-train --pose-refinement on).
    "refine-poses": lambda m: R(m, poses=PoseRefineConfig()),
    # The fast preset's grid before the coarse levels: 64 and 128 cells a side only.
    "two-levels": lambda m: R(m, field=R(m.field, levels=2)),
    # Stratified samples only, as every preset had before the proposal grid.
    "uniform": lambda m: R(m, render=R(m.render, proposal=None)),
}


#: The captures ``--scenes`` names: a synth preset and the fields changed from it.
CAPTURES: dict[str, tuple[str, dict[str, Any]]] = {
    "dark-room": ("dark-room", {}),
    # The quarter-light case: a quarter of the shutter made up by 4x the ISO, so the
    # frames are as bright and twice as noisy (a quarter of the shutter alone leaves them 4x
    # darker, which scores *higher* in raw PSNR against white: less shot noise, fewer clipped lamps).
    "dark-room-quarter": ("dark-room", {"shutter_s": 1 / 320, "iso": 51200.0}),
    "hdr-bracket": ("hdr-bracket", {}),
    "orbit": ("orbit", {}),
    "transients": ("transients", {}),
}


@dataclasses.dataclass(frozen=True)
class Args:
    steps: int = 1200
    scenes: tuple[str, ...] = ("dark-room", "hdr-bracket", "orbit")
    variants: tuple[str, ...] = ("preset", "rawnerf-loss", "before")
    clean: bool = False
    """Train on the clean truth instead of the noisy frames (is geometry found without noise?)."""
    views: int = 24
    width: int = 512
    seed: int = 0
    """Seed of the synthetic captures."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds per variant; the table gives their mean, the JSON every run."""
    train_views: int | None = None
    """Train on only the first N training views (``train raw`` is then scored on them)."""
    poses: Literal["true", "sfm"] = "true"
    """The capture's true poses, or SfM's from the raws (the held-out cameras then aligned before scoring)."""
    quick: bool = False
    """Tiny captures and few steps: checks the bench runs, not the numbers."""


def depth_absrel(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """AbsRel and the share within 1.25x of an (H, W) depth after one median scale to the (H, W) truth."""
    ok = np.isfinite(estimate) & (estimate > 0) & np.isfinite(truth) & (truth > 0)
    e, t = estimate[ok], truth[ok]
    e = e * np.median(t / e)
    return float(np.mean(np.abs(e - t) / t)), float(np.mean(np.maximum(e / t, t / e) < 1.25))


def _truth_depth(dataset: Dataset, frame: Frame) -> np.ndarray:
    return read_exr(capture_files(dataset.manifest.capture).view(frame.name).depth_z)[0][..., 0]


def score_views(dataset: Dataset, indices: list[int], model: ModelConfig, render: Any, params: Any) -> dict[str, float]:
    """Means over the views ``indices`` of the scores the module docstring lists."""
    loader = synthetic_clean_loader(dataset)
    ref = dataset.manifest.exposure.reference_group
    normalisation = dataset.manifest.scene.normalisation
    if normalisation is None:
        raise SystemExit(f"{dataset.root}: the manifest records no scene normalisation (re-run the ingest)")
    metres = 1.0 / normalisation.scale
    space = space_from_manifest(dataset.manifest)
    poses, _ = view_poses(model, space, params, dataset, list(indices))
    rows = []
    for k, i in enumerate(indices):
        frame = dataset.frames[i]
        out = render(params["field"], poses[k])
        est = exposed_render(out["rgb"], frame, np.asarray(params["calibration"]), ref,
                             site_rgb=out.get("site_rgb"), site_weights=model.sites.weights)  # fmt: skip
        clean, noisy = loader(frame), np.asarray(dataset.images[i], np.float32)
        truth = _truth_depth(dataset, frame)
        absrel, d125 = depth_absrel(out["depth"] * metres, truth)
        medrel, _ = depth_absrel(out["median_depth"] * metres, truth)
        m = rec709_from_raw(frame)
        rows.append({
            "raw": raw_psnr(est, clean), "srgb": srgb_protocol(est, clean, m)["psnr"],
            "noisy": raw_psnr(noisy, clean), "noisy_srgb": srgb_protocol(noisy, clean, m)["psnr"],
            "acc": float(np.mean(out["acc"])), "scene_acc": float(np.mean(out["scene_acc"])), "absrel": absrel, "d125": d125,
            "medrel": medrel,
            "const": depth_absrel(np.ones_like(truth), truth)[0],
        })  # fmt: skip
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def run_variant(
    dataset: Dataset, name: str, steps: int, clean: bool, seed: int, train_views: int | None = None
) -> list[dict[str, float]]:
    """Trains one variant for ``steps``; scores at a quarter, half and the end of the run."""
    train_idx, test_idx = dataset.indices("train")[:train_views], dataset.indices("test")
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, train_idx)
    if clean:
        loader = synthetic_clean_loader(dataset)
        data = data._replace(images=jnp.asarray(np.stack([loader(dataset.frames[i]) for i in train_idx]).astype(np.float16)))
    base, _ = fit_to_images(preset("fast", steps), space.intrinsics.width)
    model = VARIANTS[name](R(base, sites=decide_sites(cfa_patterns(dataset, train_idx)).config))
    groups = len(dataset.manifest.exposure.groups)
    ref = dataset.manifest.exposure.reference_group
    init_key, step_key = jax.random.split(jax.random.PRNGKey(seed))
    state = init_state(init_key, model, groups, starting_radiance(dataset, train_idx, data, log), len(train_idx))
    step = make_train_step(model, space, ref)
    render = make_image_renderer(model, space)
    marks = sorted({max(1, steps // 4), max(1, steps // 2), steps})
    curve, train_s = [], 0.0
    for k in range(1, steps + 1):
        t0 = time.perf_counter()
        state, metrics = step(state, data, step_key)
        if k in marks:
            jax.block_until_ready(metrics["loss"])
        train_s += time.perf_counter() - t0
        if k in marks:
            point = {"step": k, "train_s": train_s, **score_views(dataset, test_idx, model, render, state.params)}
            if k == steps:
                point["train_raw"] = score_views(dataset, train_idx[:3], model, render, state.params)["raw"]
                point["rays_per_s"] = model.rays_per_step * steps / train_s
            log(f"{name} step {k}: " + ", ".join(f"{a} {b:.3g}" for a, b in point.items() if a != "step"))
            curve.append(point)
    return curve


def main(args: Args) -> None:
    t_all = time.perf_counter()
    unknown = [s for s in args.scenes if s not in CAPTURES] + [v for v in args.variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown scene or variant {', '.join(unknown)}; scenes: {', '.join(CAPTURES)}; "
                         f"variants: {', '.join(VARIANTS)}")  # fmt: skip
    if args.train_views is not None and args.train_views < 1:
        raise SystemExit(f"--train-views must be at least 1, not {args.train_views}")
    # SfM needs more than the quick captures' 96 binned pixels across to find features in.
    quick_width = 192 if args.poses == "true" else 512
    steps, views, width = (60, 10, quick_width) if args.quick else (args.steps, args.views, args.width)
    records, rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench-field-") as tmp:
        for scene in args.scenes:
            preset_name, changes = CAPTURES[scene]
            ds_dir, _ = make_dataset(Path(tmp) / scene, views, width, args.seed, "file" if args.poses == "true" else "sfm",
                                     scene=preset_name, jpeg=False, **changes)  # fmt: skip
            dataset = load_dataset(ds_dir)
            for name in args.variants:
                ends = []
                for seed in args.seeds:
                    curve = run_variant(dataset, name, steps, args.clean, seed, args.train_views)
                    ends.append(curve[-1])
                    records.append({"scene": scene, "variant": name, "seed": seed, "clean_inputs": args.clean, "steps": steps,
                                    "curve": curve})  # fmt: skip
                end = {k: float(np.mean([e[k] for e in ends])) for k in ends[0]}
                rows.append([scene, name, len(ends), steps, round(end["train_s"]), end["rays_per_s"], end["raw"], end["noisy"],
                             end["train_raw"], end["srgb"], end["noisy_srgb"], end["acc"], end["scene_acc"], end["absrel"],
                             end["medrel"], end["d125"], end["const"]])  # fmt: skip
    inputs = "clean truth" if args.clean else "noisy frames"
    poses = "true poses" if args.poses == "true" else "SfM poses, held-out cameras aligned"
    print_table(f"Field on held-out views, trained on the {inputs} ({poses})",
                ["scene", "variant", "seeds", "steps", "train s", "rays/s", "raw", "noisy raw", "train raw", "sRGB", "noisy sRGB",
                 "opacity", "scene opacity", "AbsRel", "median AbsRel", "d<1.25", "const AbsRel"], rows)  # fmt: skip
    stem = ("field_clean" if args.clean else "field") + ("" if args.train_views is None else f"_{args.train_views}views")
    stem += "" if args.poses == "true" else "_sfm"
    write_json(stem, {"args": dataclasses.asdict(args), "runs": records,
                      "seconds": time.perf_counter() - t_all, "machine_at_end": machine()})  # fmt: skip


if __name__ == "__main__":
    main(tyro.cli(Args))
