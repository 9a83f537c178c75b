"""Benchmark: radiance-field depth against synthetic ground truth, next to classical stereo (issue 8).

For each preset (default ``dark-room`` and ``orbit``): a synthetic capture is made
and ingested with its true poses (every 8th frame held out), the ``fast`` preset
is trained for a fixed number of steps, and every held-out view is scored
against its true z depth (``ground_truth/train/NAME_depth_z.exr``, metres; the
held-out frames are train frames of the capture) by:

- **NeRF expected / median / first-surface**: the renderer's ``depth``,
  ``median_depth`` and ``first_depth`` (:mod:`bench.depth_maps`), turned from
  scene units into metres with the manifest's normalisation scale;
- **SGM**: OpenCV semi-global matching (:func:`bench.depth_maps.stereo_depth_sgm`)
  with the held-out frame as the left image and, as its partner, the nearest
  training camera at least ``baseline_ratio`` x the frame's near depth away.
  Both are the dataset's noisy binned camera RGB developed to 8-bit sRGB alike:
  the frame's colour matrix, one gain (the held-out frame's 97th percentile at
  white, per unit of exposure), the sRGB OETF;
- **SGM, noise-free frames**: the same on the capture's clean camera RGB, to show
  how much of the gap is the sensor noise rather than the method.

Columns: MAE and RMSE (m), SSIM (skimage, 7 x 7 window, data range of the
truth) and coverage (fraction of pixels with an estimate); then MAE, RMSE and
SSIM of each method restricted to the pixels where SGM has an estimate (the
fair comparison: SGM leaves out exactly the hard pixels). Each is the mean over
the held-out views. First-surface depth of a ray where no sample passes the
density threshold is NaN, as the renderer returns it: no estimate (it lowers the
coverage instead of adding the far end of the samples to the errors).

The printed notes give each preset's mean NeRF opacity over the held-out
pixels: a field that is still a translucent haze (opacity well below 1) has no
surface for its depths to find.

Run: ``.venv/bin/python -m bench.depth`` (both presets at their own size and
view count, 800 steps: about 9 minutes on 2 cores); ``--quick`` for a tiny run
(about a minute and a half); ``--sampler uniform`` trains with stratified samples
instead of the preset's proposal grid.
Writes ``bench/results/depth.json`` (``depth_quick.json`` with ``--quick``; the
sampler's name appended with ``--sampler``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .common import print_table, write_json
from .scoring import make_dataset
from rawnerf.dataset.format import Dataset, load_dataset
from .depth_maps import (
    NERF_DEPTHS,
    SgmConfig,
    depth_errors,
    developed_8bit,
    exposure_for,
    scene_scale,
    stereo_depth_sgm,
    stereo_partner,
)
from rawnerf.nerf.outputs.report import rec709_from_raw
from rawnerf.nerf.training.config import RunConfig, Sampler
from rawnerf.nerf.outputs.views import renderer_for
from rawnerf.nerf.training.data import space_from_manifest
from rawnerf.nerf.training.loop import train
from rawnerf.rawio import read_exr
from rawnerf.synth.presets import preset_by_name
from rawnerf.dataset.manifest import Frame
from rawnerf.synth.files import capture_files

METHODS = {"depth": "NeRF expected", "median_depth": "NeRF median", "first_depth": "NeRF first surface"}
SGM, SGM_CLEAN = "SGM", "SGM, noise-free frames"
METRICS = ("mae", "rmse", "ssim", "coverage")


@dataclasses.dataclass(frozen=True)
class Settings:
    presets: tuple[str, ...] = ("dark-room", "orbit")
    views: int | None = None  # training-capture frames (None: the preset's)
    width: int | None = None  # mosaic size (None: the preset's)
    height: int | None = None
    steps: int = 800
    seed: int = 0
    block_size: int = SgmConfig().block_size
    # Stereo partner at least this x the frame's near depth away: 0.2 gave the noisy dark-room
    # frames a lower MAE and more coverage than 0.1 or 0.05 (orbit neighbours are farther anyway).
    baseline_ratio: float = 0.2
    quick: bool = False
    sampler: Sampler | None = None  # None: the fast preset's (proposal); "uniform": rawnerf-train --sampler uniform


def prepare(root: Path, name: str, s: Settings) -> tuple[Path, Path]:
    """The capture and its ingested dataset (true poses, every 8th frame held out)."""
    p = preset_by_name(name)
    dataset, _ = make_dataset(root, s.views or p.views, s.width or p.width, s.seed, "file", scene=name,
                              height=s.height or p.height)  # fmt: skip
    return root / "capture", dataset


def _clean_camera_rgb(capture: Path, frame: Frame) -> np.ndarray:
    """The frame's noise-free binned camera RGB, clipped at white like the sensor."""
    rgb, _ = read_exr(capture_files(capture).view(frame.name).camera_rgb)
    return np.minimum(rgb, np.float32(1.0))


def _developed_pair(dataset: Dataset, left: int, right: int, images: Any) -> tuple[np.ndarray, np.ndarray]:
    """Both frames as 8-bit sRGB, developed alike (the left frame's exposure per unit exposure)."""
    fl, fr = dataset.frames[left], dataset.frames[right]
    a, b = np.asarray(images(left), np.float32), np.asarray(images(right), np.float32)
    gain = exposure_for(a, rec709_from_raw(fl), fl.relative_exposure)
    return (
        developed_8bit(a, rec709_from_raw(fl), gain, fl.relative_exposure),
        developed_8bit(b, rec709_from_raw(fr), gain, fr.relative_exposure),
    )


def run_preset(root: Path, name: str, s: Settings) -> dict[str, Any]:
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    capture, dataset_dir = prepare(root, name, s)
    times["capture_and_ingest_s"] = time.perf_counter() - t0
    dataset = load_dataset(dataset_dir)
    t0 = time.perf_counter()
    result = train(dataset_dir, root / "run", RunConfig(preset="fast", steps=s.steps, checkpoint_every=s.steps,
                                                           sampler=s.sampler))  # fmt: skip
    times["train_s"] = time.perf_counter() - t0
    scale = scene_scale(dataset.manifest)
    intr = space_from_manifest(dataset.manifest).intrinsics
    poses = dataset.world_from_cam()
    train_idx, test_idx = dataset.indices("train"), dataset.indices("test")
    render = renderer_for(result)
    field = result.state.params["field"]
    sgm_config = SgmConfig(block_size=s.block_size)
    noisy = lambda i: dataset.images[i]  # noqa: E731
    clean = lambda i: _clean_camera_rgb(capture, dataset.frames[i])  # noqa: E731
    per_view = []
    times["render_s"] = times["sgm_s"] = 0.0
    for i in test_idx:
        frame = dataset.frames[i]
        truth = read_exr(capture_files(capture).view(frame.name).depth_z)[0][..., 0]
        t0 = time.perf_counter()
        out = render(field, poses[i])
        times["render_s"] += time.perf_counter() - t0
        estimates = {METHODS[k]: np.asarray(out[k], np.float32) / np.float32(scale) for k in NERF_DEPTHS}
        near = frame.near_far[0]  # type: ignore[index]  # posed with true bounds
        partner = stereo_partner(poses, i, train_idx, min_baseline=s.baseline_ratio * near)
        t0 = time.perf_counter()
        for label, images in ((SGM, noisy), (SGM_CLEAN, clean)):
            left, right = _developed_pair(dataset, i, partner, images)
            z = stereo_depth_sgm(left, right, intr, poses[i], poses[partner], near=near, config=sgm_config)
            estimates[label] = z / np.float32(scale)
        times["sgm_s"] += time.perf_counter() - t0
        on_sgm = np.isfinite(estimates[SGM])
        scores = {}
        for label, est in estimates.items():
            e = depth_errors(est, truth)
            fair = depth_errors(est, truth, on_sgm) if on_sgm.any() else {}
            scores[label] = {**{k: e[k] for k in METRICS}, **{f"{k}_on_sgm": fair.get(k, float("nan")) for k in METRICS[:3]}}
        baseline = float(np.linalg.norm(poses[i, :3, 3] - poses[partner, :3, 3])) / scale
        per_view.append({"name": frame.name, "partner": dataset.frames[partner].name, "baseline_m": baseline,
                         "near_m": near / scale, "nerf_mean_opacity": float(np.mean(out["acc"])), "scores": scores})  # fmt: skip
    labels = list(per_view[0]["scores"])
    keys = list(per_view[0]["scores"][labels[0]])
    summary = {lab: {k: float(np.nanmean([v["scores"][lab][k] for v in per_view])) for k in keys} for lab in labels}
    return {
        "preset": name,
        "train_views": len(train_idx),
        "held_out_views": len(test_idx),
        "image_size": [intr.width, intr.height],
        "parameterisation": dataset.manifest.scene.parameterisation,
        "scene_scale": scale,
        "steps": result.step,
        "rays_per_s": result.rays_per_s,
        "summary": summary,
        "per_view": per_view,
        "times": times,
    }


def parse_args(argv: list[str] | None = None) -> Settings:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=list(Settings.presets), help="synthetic capture presets")
    ap.add_argument("--views", type=int, default=None, help="frames per capture (default: the preset's)")
    ap.add_argument("--width", type=int, default=None, help="mosaic width (default: the preset's)")
    ap.add_argument("--height", type=int, default=None, help="mosaic height (default: the preset's)")
    ap.add_argument("--steps", type=int, default=Settings.steps, help="training steps of the fast preset")
    ap.add_argument("--seed", type=int, default=Settings.seed)
    ap.add_argument("--block-size", type=int, default=Settings.block_size, help="SGM matching window (odd, px)")
    ap.add_argument("--baseline-ratio", type=float, default=Settings.baseline_ratio,
                    help="smallest stereo baseline, as a fraction of the held-out frame's near depth")  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="tiny captures (16 views of 256x192) and 150 steps")
    ap.add_argument("--sampler", choices=("uniform", "proposal"), default=None,
                    help="samples along rays (default: the fast preset's, uniform)")  # fmt: skip
    a = ap.parse_args(argv)
    s = Settings(
        presets=tuple(a.presets), views=a.views, width=a.width, height=a.height, steps=a.steps, seed=a.seed,
        block_size=a.block_size, baseline_ratio=a.baseline_ratio, quick=a.quick, sampler=a.sampler,
    )  # fmt: skip
    if a.quick:
        s = dataclasses.replace(s, views=a.views or 16, width=a.width or 256, height=a.height or 192, steps=min(a.steps, 150))
    return s


def main(argv: list[str] | None = None) -> None:
    s = parse_args(argv)
    t_start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-depth-") as tmp:
        for name in s.presets:
            results.append(run_preset(Path(tmp) / name, name, s))
    rows = []
    for r in results:
        for label, m in r["summary"].items():
            rows.append([f"{r['preset']}: {label}", m["mae"], m["rmse"], m["ssim"], m["coverage"], m["mae_on_sgm"],
                         m["rmse_on_sgm"], m["ssim_on_sgm"]])  # fmt: skip
    print_table(
        "held-out z depth against the synthetic truth (mean over views; 'on SGM px': where SGM has an estimate)",
        ["method", "MAE m", "RMSE m", "SSIM", "coverage", "MAE m on SGM px", "RMSE m on SGM px", "SSIM on SGM px"],
        rows,
    )
    for r in results:
        baselines = [v["baseline_m"] for v in r["per_view"]]
        print(
            f"{r['preset']}: {r['train_views']} train / {r['held_out_views']} held-out views of {r['image_size'][0]}x"
            f"{r['image_size'][1]} binned px, {r['parameterisation']}; fast preset, {s.sampler or 'its own (proposal)'} sampler, "
            f"{r['steps']} steps "
            f"({r['times']['train_s']:.0f} s, {r['rays_per_s']:.0f} rays/s); stereo baselines "
            f"{min(baselines):.3f}-{max(baselines):.3f} m; SGM {r['times']['sgm_s'] / max(len(baselines), 1) / 2:.2f} s a pair; "
            f"NeRF mean opacity {np.mean([v['nerf_mean_opacity'] for v in r['per_view']]):.2f}"
        )
    total = time.perf_counter() - t_start
    print(f"total {total:.0f} s")
    write_json(
        ("depth_quick" if s.quick else "depth") + (f"_{s.sampler}" if s.sampler else ""),
        {"settings": dataclasses.asdict(s), "sgm": dataclasses.asdict(SgmConfig(block_size=s.block_size)),
         "devices": [str(d) for d in jax.devices()], "results": results, "total_s": total},
    )  # fmt: skip


if __name__ == "__main__":
    main()
