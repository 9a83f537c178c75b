"""Training at the numerical extremes of a raw capture: noise, dynamic range, darkness, saturation.

The cases (synthetic captures, so the clean truth of every frame is known):

- ``iso-100`` / ``iso-102400``: the dark room with the same scene signal (shutter
  times ISO held at dark-room's 1/80 s x 12800) at ISO 100 (1.6 s: a few hundred
  electrons a site in the shadows, nearly clean) and at ISO 102400 (1/640 s: about
  one electron a site in the median pixel, the read noise as large as the signal).
- ``bracket-12-stops``: the room by day with the shutter bracketed over 12 stops
  (1/64 s to 64 s, four groups of 4 EV): an exposure ratio of 2^12 within one
  capture, the longest frames saturated nearly everywhere, the shortest nearly black.
- ``near-black``: the dark room at ISO 12800 and 1/640 s: the mean signal is well
  under 1 % of white (``mean_signal`` reports the measured value).
- ``saturated``: the room by day at 16 s, ISO 100, f/4: about a third of the
  pixels (``saturated_fraction``) are clipped at white.

Each is trained with a preset's model and the library's guarded train step (which
skips a step whose loss or gradients are not finite) for a fixed number of steps,
and scored on every frame against its clean truth (clipped at white, like the
sensor): raw PSNR (linear, white = 1, after the per-channel affine fit) of the
exposed render at the initial state and at the end, and of the noisy input itself.
``tests/test_extremes.py`` runs these with tiny captures; ``bench/tradeoff.py``
with larger ones, and reports the table.

Steps are jit-compiled once per distinct (model, scene space, exposure groups,
data shape): the dark-room-scene cases share one compilation. ``compiled`` is the
caller's dict that holds them (no module state).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from rawnerf.dataset.format import Dataset, load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.outputs.evaluate import synthetic_clean_loader
from rawnerf.nerf.outputs.metrics import raw_psnr, srgb_protocol
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.model.images import make_image_renderer
from rawnerf.nerf.training.data import mean_radiance
from rawnerf.nerf.training.presets import fit_to_images, preset
from rawnerf.nerf.outputs.report import exposed_render, rec709_from_raw
from rawnerf.nerf.training.data import space_from_manifest, train_data
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import Preset, preset_by_name

#: dark-room's exposure (1/80 s at ISO 12800): the ISO cases keep shutter x ISO at this.
_DARK_SHUTTER_ISO = 12800.0 / 80.0


@dataclasses.dataclass(frozen=True)
class Extreme:
    """One extreme capture: a capture preset and the fields replaced in it."""

    name: str
    description: str
    scene: str  # a rawnerf.synth capture preset
    changes: tuple[tuple[str, Any], ...]


EXTREMES: tuple[Extreme, ...] = (
    Extreme("iso-100", "dark room, ISO 100, 1.6 s (dark-room's signal, little noise)", "dark-room",
            (("iso", 100.0), ("shutter_s", _DARK_SHUTTER_ISO / 100.0))),
    Extreme("iso-102400", "dark room, ISO 102400, 1/640 s (dark-room's signal, ~1 e- a site)", "dark-room",
            (("iso", 102400.0), ("shutter_s", _DARK_SHUTTER_ISO / 102400.0))),
    Extreme("bracket-12-stops", "room by day, shutter 1/64 s to 64 s in one capture (2^12)", "hdr-bracket",
            (("bracket_stops", (0.0, 4.0, 8.0, 12.0)),)),
    Extreme("near-black", "dark room, ISO 12800, 1/640 s (mean signal < 1 % of white)", "dark-room",
            (("shutter_s", 1.0 / 640.0),)),
    Extreme("saturated", "room by day, 16 s at ISO 100, f/4 (about a third of the pixels at white)", "hdr-bracket",
            (("bracket_stops", (0.0,)), ("shutter_s", 16.0), ("miscalibration", 0.0))),
)  # fmt: skip


def extreme_by_name(name: str) -> Extreme:
    for e in EXTREMES:
        if e.name == name:
            return e
    raise ValueError(f"unknown extreme {name!r}; choose one of {', '.join(e.name for e in EXTREMES)}")


def extreme_preset(case: Extreme, views: int, width: int) -> Preset:
    """The capture preset of ``case`` with ``views`` frames of a ``width`` x 3/4 mosaic, no previews."""
    base = preset_by_name(case.scene)
    return dataclasses.replace(base, views=views, test_views=0, width=width, height=width * 3 // 4, jpeg=False, **dict(case.changes))


def make_extreme_dataset(root: Path, case: Extreme, views: int, width: int, seed: int, holdout_every: int = 0) -> Path:
    """Simulates ``case`` under ``root/<name>/capture`` with true poses and ingests it; returns the dataset."""
    capture = root / case.name / "capture"
    make_capture(capture, extreme_preset(case, views, width), seed=seed)
    write_true_poses(capture)
    out = root / case.name / "dataset"
    ingest(capture, out, IngestConfig(workers=1, holdout_every=holdout_every, poses="file"))
    return out


def capture_stats(dataset: Dataset) -> dict[str, float]:
    """What makes the capture extreme, measured: mean signal, saturated fraction, stops, ISO and shutters."""
    frames = dataset.frames
    exposure = dataset.manifest.exposure
    return {
        "mean_signal": float(np.mean([np.mean(np.asarray(dataset.images[i], np.float32)) for i in range(len(frames))])),
        "saturated_fraction": float(np.mean(np.asarray(dataset.saturated))),
        "stops_spanned": exposure.stops_spanned,
        "exposure_ratio": float(2.0**exposure.stops_spanned),
        "groups": len(exposure.groups),
        "iso": float(frames[0].iso),  # type: ignore[arg-type]
        "shutter_min_s": float(min(f.exposure_time_s for f in frames)),  # type: ignore[type-var]
        "shutter_max_s": float(max(f.exposure_time_s for f in frames)),  # type: ignore[type-var]
    }


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """How long and with what model each extreme is trained."""

    preset: str = "fast"
    steps: int = 80
    rays_per_step: int = 256
    seed: int = 0


def _model(cfg: FitConfig, width: int) -> ModelConfig:
    model, _ = fit_to_images(preset(cfg.preset, cfg.steps), width)
    return dataclasses.replace(model, rays_per_step=cfg.rays_per_step)


def _scores(render, params: dict[str, Any], dataset: Dataset, frames: list[int], clean: list[np.ndarray], ref_group: int) -> dict[str, float]:  # noqa: ANN001
    calibration = np.asarray(params["calibration"])
    raw, srgb = [], []
    poses = dataset.world_from_cam()
    for i, truth in zip(frames, clean):
        est = exposed_render(render(params["field"], poses[i])["rgb"], dataset.frames[i], calibration, ref_group)
        raw.append(raw_psnr(est, truth))
        srgb.append(srgb_protocol(est, truth, rec709_from_raw(dataset.frames[i]))["psnr"])
    return {"raw_psnr": float(np.mean(raw)), "srgb_psnr": float(np.mean(srgb))}


def fit_extreme(dataset_dir: Path, cfg: FitConfig, compiled: dict[Any, Any]) -> dict[str, Any]:
    """Trains one extreme dataset; returns its stats, finiteness, skipped steps and PSNR before/after.

    Scored on every posed frame (training and held-out: a tiny capture has few),
    and separately on the held-out ones when there are any.
    """
    dataset = load_dataset(dataset_dir)
    space = space_from_manifest(dataset.manifest)
    train_idx = dataset.indices("train")
    data = train_data(dataset, train_idx)
    ref_group = dataset.manifest.exposure.reference_group
    groups = len(dataset.manifest.exposure.groups)
    model = _model(cfg, space.intrinsics.width)
    key = (model, space, ref_group, groups, data.images.shape)
    if key not in compiled:
        n = space.intrinsics.width * space.intrinsics.height
        compiled[key] = (make_train_step(model, space, ref_group), make_image_renderer(model, space, chunk=min(n, 8192)))
    step, render = compiled[key]
    init_key, step_key = jax.random.split(jax.random.PRNGKey(cfg.seed))
    state = init_state(init_key, model, groups, mean_radiance(data))
    loader = synthetic_clean_loader(dataset)
    frames = sorted(train_idx + dataset.indices("test"))
    clean = [loader(dataset.frames[i]) for i in frames]
    if any(c is None for c in clean):
        raise SystemExit(f"{dataset_dir}: frames without synthetic ground truth")
    test_idx = dataset.indices("test")
    noisy = [raw_psnr(np.asarray(dataset.images[i], np.float32), c) for i, c in zip(frames, clean)]
    before = _scores(render, state.params, dataset, frames, clean, ref_group)  # type: ignore[arg-type]
    losses, skipped = [], []
    t0 = time.perf_counter()
    for _ in range(cfg.steps):
        state, m = step(state, data, step_key)
        losses.append(m["loss"])
        skipped.append(m["skipped"])
    losses_np = np.asarray(jax.device_get(losses), np.float64)
    seconds = time.perf_counter() - t0
    params_ok = all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(state.params))
    after = _scores(render, state.params, dataset, frames, clean, ref_group)  # type: ignore[arg-type]
    out: dict[str, Any] = {
        **capture_stats(dataset),
        "frames": len(frames),
        "steps": cfg.steps,
        "rays_per_step": model.rays_per_step,
        "seconds": seconds,
        "params_finite": params_ok,
        "losses_finite": bool(np.all(np.isfinite(losses_np))),
        "loss_first": float(losses_np[0]),
        "loss_last": float(losses_np[-1]),
        "skipped_steps": int(np.sum(np.asarray(jax.device_get(skipped)))),
        "noisy_raw_psnr": float(np.mean(noisy)),
        "initial": before,
        "final": after,
        "calibration": np.asarray(state.params["calibration"]).tolist(),
    }
    if test_idx:
        pick = [k for k, i in enumerate(frames) if i in test_idx]
        out["held_out"] = {
            "noisy_raw_psnr": float(np.mean([noisy[k] for k in pick])),
            "final": _scores(render, state.params, dataset, [frames[k] for k in pick], [clean[k] for k in pick], ref_group),  # type: ignore[arg-type, misc]
        }
    return out
