"""Whole images from a trained field: chunked, deterministic renderers, and aligning
held-out cameras to their own frames with the field fixed.

Renderers return numpy (H, W, ...) arrays: ``rgb`` (H, W, 3) linear camera RGB at
the reference exposure, ``acc``/``scene_acc`` (H, W) opacity, ``depth``,
``median_depth``, ``first_depth`` (H, W) camera z in normalised scene units.
Fixed-size chunks (the last padded) keep one compilation per image size.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .config import ModelConfig
from .lens import ThinLens, lens_offsets, thin_lens_rays
from .loss import TrainData, make_loss_fn, pixel_mask
from .poserefine import AlignConfig, PoseRefineConfig, align_poses, refine_poses
from .rays import pixel_rays
from .render import SceneSpace, render_rays
from .transient import (
    composite_transient,
    query_transient,
)


def align_frames(
    cfg: ModelConfig,
    space: SceneSpace,
    params: dict[str, Any],
    data: TrainData,
    reference_group: int,
    key: jax.Array,
    align: AlignConfig = AlignConfig(),
) -> np.ndarray:
    """(K, 4, 4) float32: the poses of ``data``'s K frames aligned to their images, the field fixed.

    For held-out views of a run that refined its cameras (:mod:`.poserefine`): the
    raw loss of the frames (noisy, as captured) at corrected poses is minimised over
    the 6 numbers of each frame's correction. The per-image parts (transients,
    appearance) belong to training frames and are left out.
    """
    plain = dataclasses.replace(cfg, transient=None, appearance=None, mask=None, poses=PoseRefineConfig(weight=0.0),
                                rays_per_step=align.rays, distortion_weight=0.0, far_end_weight=0.0, tv_weight=0.0)  # fmt: skip
    loss_fn = make_loss_fn(plain, space, reference_group)
    fixed = {"field": params["field"], "calibration": params["calibration"]}

    def loss_of_delta(delta: jnp.ndarray, fixed: dict[str, Any], key: jax.Array) -> jnp.ndarray:
        return loss_fn({**fixed, "pose": {"delta": delta}}, data, key)[0]

    delta = align_poses(loss_of_delta, fixed, data.num_frames, key, align)
    return np.asarray(refine_poses(data.world_from_cam, delta))


ChunkRenderer = Callable[[Any, jnp.ndarray, jnp.ndarray, jnp.ndarray], dict[str, jnp.ndarray]]


def render_in_chunks(
    render_chunk: ChunkRenderer, field_params: Any, world_from_cam: np.ndarray, intr: Any, chunk: int
) -> dict[str, np.ndarray]:
    """Every pixel of an ``intr``-sized image through a jitted ``render_chunk(params, pose, u, v)``.

    Fixed-size chunks (the last padded) keep one compilation; outputs are numpy
    (H, W, ...) arrays of each key ``render_chunk`` returns.
    """
    h, w = intr.height, intr.width
    vv, uu = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
    n = h * w
    pad = (-n) % chunk
    u = np.concatenate([uu.ravel(), np.zeros(pad, np.float32)])
    v = np.concatenate([vv.ravel(), np.zeros(pad, np.float32)])
    pose = jnp.asarray(world_from_cam, jnp.float32)
    parts: dict[str, list[np.ndarray]] = {}
    for s in range(0, u.size, chunk):
        out = render_chunk(field_params, pose, jnp.asarray(u[s : s + chunk]), jnp.asarray(v[s : s + chunk]))
        for k, val in out.items():
            parts.setdefault(k, []).append(np.asarray(val))
    return {k: np.concatenate(c)[:n].reshape(h, w, *c[0].shape[1:]) for k, c in parts.items()}


def make_image_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 8192, lens: ThinLens | None = None):
    """``render(field_params, world_from_cam (4, 4)) -> dict of (H, W, ...) numpy arrays``.

    Renders all pixels of the space's intrinsics in fixed-size chunks (one jit
    compilation, the last chunk padded), deterministically (no sample jitter).
    ``rgb`` (H, W, 3) is the binned radiance of ``cfg.sites``; with several sites
    ``site_rgb`` (H, W, K, 3) holds each site ray's radiance (for clipping each site
    at white, :func:`rawnerf.nerf.outputs.report.exposed_render`); with a mask head ``mask``
    (H, W) is the probability that each pixel sees the object.

    With a ``lens`` (:mod:`.lens`, in normalised scene units) every site ray is traced
    through the lens's S points (:func:`.lens.lens_offsets`) and ``rgb`` / ``site_rgb``
    are the means of their radiance in linear HDR (a highlight out of focus spreads into
    a bokeh disc). Depth, opacity and the mask come from the pinhole (lens centre) rays,
    one more per site: they describe the scene's geometry at the pixel, not a blur of it
    (a mean depth at an occluding edge is the depth of no surface), and the depth-aware
    preview (:mod:`rawnerf.nerf.outputs.defocus`) and auto-focus read them. A chunk then
    holds ``chunk // (S + 1)`` pixels, so the rays in flight stay at about ``chunk`` x K.
    The lens renderer takes an optional third argument, ``render(params, pose, other_lens)``:
    another focus and aperture with the same ``samples`` reuse the one compilation (the
    focus and radius are traced, the sample count shapes the arrays).
    """
    intr = space.intrinsics

    sites = cfg.sites

    def pinhole(field_params: dict[str, Any], pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray):
        n, k = u.shape[0], sites.count
        uu, vv = sites.site_coordinates(u, v)
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (n * k, 4, 4)), uu, vv)
        out = render_rays(field_params, cfg.field, space, cfg.render, o, d, None)
        site_rgb = out["rgb"].reshape(n, k, 3)
        # Depth and opacity are means over the site rays (a quarter pixel apart).
        result = {key: jnp.mean(out[key].reshape(n, k), axis=1) for key in ("acc", "scene_acc", "depth", "median_depth", "first_depth")}
        if cfg.mask is not None:
            result["mask"] = pixel_mask(field_params["mask"], out, k)
        return result, site_rgb, (o, d)

    def finish(result: dict[str, jnp.ndarray], site_rgb: jnp.ndarray) -> dict[str, jnp.ndarray]:
        result["rgb"] = sites.bin(site_rgb)
        if sites.count > 1:
            result["site_rgb"] = site_rgb
        return result

    if lens is None:

        @jax.jit
        def render_chunk(field_params: dict[str, Any], pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
            result, site_rgb, _ = pinhole(field_params, pose, u, v)
            return finish(result, site_rgb)

        def render(field_params: dict[str, Any], world_from_cam: np.ndarray) -> dict[str, np.ndarray]:
            return render_in_chunks(render_chunk, field_params, world_from_cam, intr, chunk)

        return render

    offsets = jnp.asarray(lens_offsets(lens.samples))  # (S, 2)
    s = lens.samples

    @jax.jit
    def render_lens_chunk(field_params: dict[str, Any], pose_lens: tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray],
                          u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:  # fmt: skip
        pose, focus, radius = pose_lens
        result, _, (o, d) = pinhole(field_params, pose, u, v)
        n, k = u.shape[0], sites.count
        # (n K, 1, 3) site rays x (1, S, 2) lens points -> (n K, S, 3), pixel-major then site then lens.
        o_l, d_l = thin_lens_rays(o[:, None, :], d[:, None, :], pose[None, None], offsets[None, :, :], focus, radius)
        o_l = jnp.broadcast_to(o_l, (n * k, s, 3)).reshape(-1, 3)
        out = render_rays(field_params, cfg.field, space, cfg.render, o_l, d_l.reshape(-1, 3), None)
        return finish(result, jnp.mean(out["rgb"].reshape(n, k, s, 3), axis=2))

    def render_lens(field_params: dict[str, Any], world_from_cam: np.ndarray, other: ThinLens | None = None) -> dict[str, np.ndarray]:
        used = lens if other is None else other
        if used.samples != s:
            raise ValueError(f"this renderer traces {s} lens samples, not {used.samples}")
        focus, radius = jnp.float32(used.focus_distance), jnp.float32(used.aperture_radius)

        def chunk_fn(p: Any, pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
            return render_lens_chunk(p, (pose, focus, radius), u, v)

        return render_in_chunks(chunk_fn, field_params, world_from_cam, intr, max(1, chunk // (s + 1)))

    return render_lens


def make_transient_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 8192):
    """``render(params, world_from_cam (4, 4), frame) -> dict of (H, W, ...) numpy arrays`` for a training image.

    With the transient head of training image ``frame`` (its index among the training
    frames): ``transient_opacity`` (H, W), the transient mask A_t in [0, 1], and
    ``rgb`` (H, W, 3), static and transient radiance composited (what the image
    showed). Rays through the pixel centres; needs ``cfg.transient``.
    """
    if cfg.transient is None:
        raise ValueError("the model has no transient head")
    tcfg = cfg.transient
    intr = space.intrinsics

    @jax.jit
    def render_chunk(params: dict[str, Any], pose_frame: tuple[jnp.ndarray, jnp.ndarray], u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        pose, frame = pose_frame
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (u.shape[0], 4, 4)), u, v)
        out = render_rays(params["field"], cfg.field, space, cfg.render, o, d, None)
        frames = jnp.broadcast_to(frame, (u.shape[0],))
        d_t, c_t, beta = query_transient(params["transient"], tcfg, out["points"], out["features"], frames)
        both = composite_transient(out["density"], out["radiance"], d_t, c_t, beta, out["edges"], tcfg, out["render_edges"])
        return {"rgb": both["rgb"], "transient_opacity": both["transient_opacity"]}

    def render(params: dict[str, Any], world_from_cam: np.ndarray, frame: int) -> dict[str, np.ndarray]:
        def chunk_fn(p: Any, pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
            return render_chunk(p, (pose, jnp.asarray(frame, jnp.int32)), u, v)

        return render_in_chunks(chunk_fn, params, world_from_cam, intr, chunk)

    return render
