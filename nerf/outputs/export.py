"""Writing renders of a trained run: linear EXR, developed sRGB, depth, exposure sweeps.

For each view ``NAME`` (a source image's name, or ``path_0007``) in the output folder:

- ``NAME.exr``: linear Rec.709 (half float), developed by :mod:`rawnerf.isp` with the
  reference frame's colour transform and the set's single exposure;
- ``NAME.png`` (or the ``display_format``): the same, tone-mapped and sRGB-encoded;
  with several EVs, ``NAME_ev+2.png`` ... instead;
- ``NAME_depth.exr`` (1 channel, scene units of the normalised dataset: expected
  depth along the camera's -z axis) and ``NAME_depth.png`` (inverse depth, turbo);
  ``NAME_depth_median.exr`` (where the accumulated weight passes one half) and
  ``NAME_depth_first.exr`` (the first sample dense enough to be a surface, 0 where
  none is), the same units (``bench/depth_maps.py`` scores all three).
- With a mask head (a dataset ingested with ``--masks``): ``NAME_mask.exr`` (the
  object probability, 1 channel) and ``NAME_mask.png`` (255 where it is >= 0.5).
- With a transient head (:mod:`rawnerf.nerf.model.transient`), the renders are of the
  static scene alone; for training views also ``NAME_transient_mask.png`` (8-bit,
  255 where the image's transient opacity passes 0.5) and
  ``NAME_transient_opacity.exr`` (the opacity itself, 1 channel).

The exposure is measured once, by auto-exposure on the first view, and reused for
all views (no flicker along a path).

With ``defocus`` (:mod:`.defocus`) every render is of a thin lens instead of a
pinhole: traced through the lens (``rays``) or blurred from the pinhole render's
depth (``preview``); NAME.exr and NAME.png are the defocused image, the depth files
stay the pinhole's (the scene's geometry). Without a focus distance the lens focuses
on the first view's centre (:func:`.defocus.autofocus_depth`) and keeps that focus
for every view, as the exposure is kept (no focus breathing along a path).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...dataset.format import Frame
from ...isp.colour_dng import ColourTransform
from ...isp.develop import DevelopParams, DevelopPlan, plan_develop
from ...isp.output import OutputOptions, write_developed, write_display_image
from ...rawio import RawnerfError, write_exr
from ..model.images import make_image_renderer, make_transient_renderer
from ..model.lens import ThinLens
from ..training.rundir import TrainedRun
from .defocus import DefocusOptions, autofocus_depth, defocus_preview, depth_span, largest_coc
from .report import depth_to_colour, inverse_depth_range
from .views import ViewSet, renderer_for, view_list


@dataclasses.dataclass(frozen=True)
class ExportOptions:
    views: ViewSet = "test"
    evs: tuple[float, ...] = (0.0,)
    params: DevelopParams = DevelopParams()
    display_format: str = "png"
    path_frames: int = 60
    depth: bool = True
    defocus: DefocusOptions | None = None  # a thin lens instead of the pinhole (see the module docstring)
    path_file: Path | None = None  # with views "path": a camera path file (views.read_camera_path)


def colour_of(frame: Frame) -> ColourTransform:
    """The frame's as-shot colour transform from the manifest (identity when unknown)."""
    d = frame.develop
    if d is None:
        return ColourTransform.identity()
    return ColourTransform(
        wb_gains=np.asarray(d.wb_gains, np.float32),
        rec709_from_camera=np.asarray(d.rec709_from_camera, np.float32),
        method=d.method,
        white_balance=d.white_balance,
    )


def export_views(
    run: TrainedRun, out_dir: Path, options: ExportOptions = ExportOptions(), progress: Callable[[int, int], None] = lambda d, t: None
) -> list[dict[str, Any]]:
    """Renders and writes every view of ``options.views``; returns one record per view (name, files, seconds)."""
    views = view_list(run, options.views, options.path_frames, options.path_file)
    render = renderer_for(run)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan: DevelopPlan | None = None
    records = []
    depth_range: tuple[float, float] | None = None
    train_names = [run.dataset.frames[i].name for i in run.dataset.indices("train")]
    masks = make_transient_renderer(run.model, run.space) if run.model.transient is not None else None
    defocus = options.defocus
    lens, first, lens_seconds = None, None, 0.0
    if defocus is not None:
        t0 = time.perf_counter()
        lens, first = choose_lens(run, defocus, views[0][1], render)
        lens_seconds = time.perf_counter() - t0
        if defocus.method == "rays":
            render = make_image_renderer(run.model, run.space, lens=lens)
            first = None  # the lens render replaces the pinhole one
    for k, (name, pose, frame) in enumerate(views):
        t0 = time.perf_counter()
        out = first if k == 0 and first is not None else render(run.field_params, pose)
        if lens is not None and defocus is not None and defocus.method == "preview":
            out = {**out, "rgb": defocus_preview(out["rgb"], out["depth"], lens, run.space.intrinsics)}
        rgb = np.ascontiguousarray(out["rgb"], dtype=np.float32)
        meta = frame.camera_metadata
        if plan is None:
            plan = plan_develop(rgb, meta, options.params, colour=colour_of(frame), source=str(run.run_dir))
        files = []
        exr = out_dir / f"{name}.exr"
        write_developed(exr, rgb, plan, metadata=meta, source=str(run.run_dir))
        files.append(exr.name)
        for ev in options.evs:
            p = dataclasses.replace(plan, exposure_gain=plan.exposure_gain * 2.0**ev)
            suffix = "" if len(options.evs) == 1 and ev == 0 else f"_ev{ev:+g}"
            path = out_dir / f"{name}{suffix}.{options.display_format}"
            write_developed(path, rgb, p, options=OutputOptions())
            files.append(path.name)
        if options.depth:
            depth = np.asarray(out["depth"], np.float32)
            write_exr(out_dir / f"{name}_depth.exr", depth[..., None], pixel_type="float", attributes={"rawnerf:depth": "expected camera z, normalised scene units"})
            if depth_range is None:
                depth_range = inverse_depth_range(depth)
            write_display_image(out_dir / f"{name}_depth.png", depth_to_colour(depth, *depth_range))
            files += [f"{name}_depth.exr", f"{name}_depth.png"]
            for key, suffix, what in (("median_depth", "median", "median"), ("first_depth", "first", "first-surface")):
                # 0 where no surface was found (NaN in the render), as the synthetic ground truth marks it.
                values = np.nan_to_num(np.asarray(out[key], np.float32), nan=0.0)
                write_exr(out_dir / f"{name}_depth_{suffix}.exr", values[..., None], pixel_type="float",
                          attributes={"rawnerf:depth": f"{what} camera z, normalised scene units; 0: no surface"})  # fmt: skip
                files.append(f"{name}_depth_{suffix}.exr")
        if "mask" in out:
            prob = np.asarray(out["mask"], np.float32)
            write_exr(out_dir / f"{name}_mask.exr", prob[..., None], pixel_type="float",
                      attributes={"rawnerf:quantity": "probability that the pixel sees the masked object"})  # fmt: skip
            codes = np.where(prob >= 0.5, 255, 0).astype(np.uint8)
            write_display_image(out_dir / f"{name}_mask.png", np.repeat(codes[..., None], 3, axis=-1))
            files += [f"{name}_mask.exr", f"{name}_mask.png"]
        if masks is not None and options.views == "train" and name in train_names:
            opacity = np.asarray(masks(run.params, pose, train_names.index(name))["transient_opacity"], np.float32)
            write_exr(out_dir / f"{name}_transient_opacity.exr", opacity[..., None], pixel_type="float",
                      attributes={"rawnerf:quantity": "transient opacity A_t of the training image"})  # fmt: skip
            mask = np.where(opacity > 0.5, 255, 0).astype(np.uint8)
            write_display_image(out_dir / f"{name}_transient_mask.png", np.repeat(mask[..., None], 3, axis=-1))
            files += [f"{name}_transient_opacity.exr", f"{name}_transient_mask.png"]
        record: dict[str, Any] = {"name": name, "files": files, "seconds": time.perf_counter() - t0}
        if lens is not None and defocus is not None:
            record["seconds"] += lens_seconds if k == 0 else 0.0  # the auto-focus render
            near, far = depth_span(np.asarray(out["depth"]))
            record["lens"] = {"focus_distance": lens.focus_distance, "aperture_radius": lens.aperture_radius,
                              "samples": lens.samples, "method": defocus.method, "autofocus": defocus.focus_distance is None,
                              "largest_coc_px": largest_coc(lens, run.space.intrinsics, near, far)}  # fmt: skip
        records.append(record)
        progress(k + 1, len(views))
    return records


def choose_lens(
    run: TrainedRun, defocus: DefocusOptions, first_pose: np.ndarray, render: Callable[..., dict[str, np.ndarray]]
) -> tuple[ThinLens, dict[str, np.ndarray] | None]:
    """The thin lens of ``defocus`` and, when it had to auto-focus, the pinhole render of the first
    view it focused on (``render(field_params, first_pose)``), so the preview need not render it twice."""
    if defocus.focus_distance is not None:
        return defocus.lens(defocus.focus_distance), None
    out = render(run.field_params, first_pose)
    try:
        focus = autofocus_depth(np.asarray(out["depth"], np.float32))
    except ValueError as exc:
        raise RawnerfError(run.run_dir, f"cannot auto-focus: {exc}; give --focus-distance") from None
    return defocus.lens(focus), out


def export_summary(records: Sequence[dict[str, Any]]) -> str:
    secs = [r["seconds"] for r in records]
    return f"{len(records)} views, {np.median(secs):.2f} s per view (median)" if secs else "no views"
