"""Scoring a trained run on its held-out views and writing metrics.json, plots and a contact sheet."""

from __future__ import annotations

import dataclasses
import resource
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from ...dataset.format import Dataset, Frame
from ...rawio import RawnerfError, read_exr
from ...synth.files import ViewTruth, capture_files
from ..model.maskhead import mask_iou
from ..training.rundir import TrainedRun
from .report import (
    depth_to_colour,
    exposed_render,
    held_out,
    rec709_from_raw,
    summarise,
    view_metrics,
    write_contact_sheet,
    write_metrics,
    write_plots,
)
from .views import renderer_for, view_poses


def read_clean_truth(view: ViewTruth) -> np.ndarray | None:
    """A synthetic view's clean binned raw as the sensor reads it, (H, W, 3) float32; None if absent.

    ``camera_rgb_clipped`` (each site clipped at white before binning) where the
    capture has it; older captures only have the unclipped ``camera_rgb``, clipped
    here after binning (which differs at tiles where only some sites saturate).
    """
    for path, clip in ((view.camera_rgb_clipped, False), (view.camera_rgb, True)):
        if not path.is_file():
            continue
        try:
            rgb, _ = read_exr(path)
        except RawnerfError:
            return None
        return np.minimum(rgb, np.float32(1.0)) if clip else rgb
    return None


def synthetic_clean_loader(dataset: Dataset):
    """Clean ground truth of a ``rawnerf-synth`` capture's frame (:func:`read_clean_truth`); else None."""
    files = capture_files(dataset.manifest.capture)

    def load(frame: Frame) -> np.ndarray | None:
        return read_clean_truth(files.view(frame.name))

    return load


def _display(raw_rgb: np.ndarray, frame: Frame, gain: float) -> np.ndarray:
    """Quick sRGB preview for the contact sheet: matrix, fixed gain, clip, OETF, 8-bit."""
    from ...isp.stages import linear_to_srgb

    lin = np.clip(raw_rgb @ rec709_from_raw(frame).T * np.float32(gain), 0.0, 1.0)
    return (np.asarray(linear_to_srgb(lin)) * 255.0 + 0.5).astype(np.uint8)


def transient_mask_scores(result: TrainedRun, dataset: Dataset) -> list[dict[str, Any]]:
    """Per training frame with a synthetic transient (its ``transient_mask`` truth): IoU of the
    rendered transient mask (opacity > 0.5) with it, and how binary the opacity is."""
    from PIL import Image

    from ..model.images import make_transient_renderer

    files = capture_files(dataset.manifest.capture)
    render = make_transient_renderer(result.model, result.space)
    train_idx = dataset.indices("train")
    poses, _ = view_poses(result.model, result.space, result.state.params, dataset, train_idx)
    scores = []
    for k, i in enumerate(train_idx):
        name = dataset.frames[i].name
        path = files.view(name).transient_mask
        if not path.is_file():
            continue
        truth = np.asarray(Image.open(path)) > 127
        opacity = render(result.state.params, poses[k], k)["transient_opacity"]
        if opacity.shape != truth.shape:
            continue
        binary = float(np.mean((opacity < 0.1) | (opacity > 0.9)))
        scores.append({"name": name, "iou": float(mask_iou(opacity, truth)), "binary_share": binary})
    return scores


def evaluate_run(
    result: TrainedRun, *, max_sheet_rows: int = 4, time_record: Callable[[float], dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Renders every held-out view, scores it, writes metrics.json, plots and the contact sheet.

    ``time_record``: called with the seconds this evaluation took, just before
    metrics.json is written; what it returns is stored as its ``time`` object
    (:func:`rawnerf.nerf.training.budget.time_record`).
    """
    t_start = time.perf_counter()
    dataset = result.dataset
    ref_group = dataset.manifest.exposure.reference_group
    calibration = np.asarray(jax.device_get(result.state.params["calibration"]))
    render = renderer_for(result)
    held = held_out(dataset, synthetic_clean_loader(dataset))
    poses, pose_note = view_poses(result.model, result.space, result.state.params, dataset, list(held.indices))
    per_view = []
    sheet = []
    t0 = time.perf_counter()
    for k, i in enumerate(held.indices):
        frame = dataset.frames[i]
        out = render(result.state.params["field"], poses[k])
        est = exposed_render(out["rgb"], frame, calibration, ref_group, site_rgb=out.get("site_rgb"),
                             site_weights=result.model.sites.weights, white=result.model.white)  # fmt: skip
        m = view_metrics(est, held.noisy[k], held.clean[k], frame)
        # A field that stays a translucent haze fits each ray without the scene's geometry:
        # the opacity of its surfaces (in front of the far end) is the first thing to check.
        m["opacity"] = float(np.mean(out["acc"]))
        m["scene_opacity"] = float(np.mean(out["scene_acc"]))
        if "mask" in out and dataset.masks is not None:
            # The held-out frame's own ingested mask (for a synthetic capture, the truth).
            m["mask_iou"] = float(mask_iou(out["mask"], np.asarray(dataset.masks[i], np.float32) >= 0.5))
        m["name"] = frame.name
        per_view.append(m)
        if len(sheet) < max_sheet_rows:
            ref = held.clean[k] if held.clean[k] is not None else held.noisy[k]
            white = float(np.percentile(ref @ rec709_from_raw(frame).T, 97))
            gain = 1.0 / white if white > 0 else 1.0
            row = [_display(held.noisy[k], frame, gain), _display(est, frame, gain), depth_to_colour(out["depth"])]
            if held.clean[k] is not None:
                row.insert(0, _display(held.clean[k], frame, gain))
            sheet.append(row)
    render_s = time.perf_counter() - t0
    numbers = [{k: v for k, v in m.items() if k != "name"} for m in per_view]
    summary = summarise(numbers) if numbers else {}
    labels = (["clean truth"] if held.clean and held.clean[0] is not None else []) + ["noisy input", "render", "depth"]
    if sheet:
        write_contact_sheet(result.files.plots / "contact_sheet.png", sheet, labels)
    write_plots(result.files.plots, result.history)
    groups = dataset.manifest.exposure.groups
    payload = {
        "held_out": summary,
        "per_view": per_view,
        "steps": result.step,
        "train_seconds": result.train_seconds,
        "rays_per_s": result.rays_per_s,
        "render_seconds_per_view": render_s / max(len(held.indices), 1),
        "peak_memory_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "calibration": [
            {"group": g, "settings": dataclasses.asdict(groups[g]), "reference": g == ref_group,
             "scale": [1.0, 1.0, 1.0] if g == ref_group else (1.0 + calibration[g]).tolist()}
            for g in range(len(groups))
        ],  # fmt: skip
        "devices": [str(d) for d in jax.devices()],
        "analysis": [d.to_json() for d in result.saved.analysis],
    }
    if pose_note is not None:
        # rawnerf-develop renders the held-out views at these poses too, without aligning again.
        names = [dataset.frames[i].name for i in held.indices]
        payload["held_out_poses"] = {"note": pose_note, "world_from_cam": {n: poses[k].tolist() for k, n in enumerate(names)}}
    if result.model.transient is not None:
        payload["transient_masks"] = transient_mask_scores(result, dataset)
    if time_record is not None:
        payload["time"] = time_record(time.perf_counter() - t_start)
    write_metrics(result.files.metrics, payload)
    return payload
