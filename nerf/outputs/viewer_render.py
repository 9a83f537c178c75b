"""Renders for the viewer: any pinhole camera (a scaled or free one), chunk by chunk, cancellable.

:func:`rawnerf.nerf.model.images.make_image_renderer` renders the dataset's own
intrinsics, compiled for them. The viewer renders whatever camera the user flies,
at several resolutions (a coarse image at once, finer ones while the camera is
still), so here the intrinsics are an *input* of the compiled chunk (fx, fy, cx, cy
as numbers, not constants), and the chunk loop asks ``keep_going()`` between chunks
so a render whose camera has moved on stops within one chunk.

The scene space (``SceneSpace``, its NDC projection included) stays the dataset's:
NDC is a property of the scene, not of the camera looking at it. Per pixel the same
computation as ``make_image_renderer`` runs (site rays, means over them, the mask
head), so at the dataset's intrinsics and a training pose the two agree.

Outputs: numpy (H, W, ...) arrays keyed as ``make_image_renderer``'s: ``rgb``
(H, W, 3) float32 linear camera RGB, ``acc``, ``scene_acc``, ``depth``,
``median_depth``, ``first_depth`` (H, W) float32 (camera z, normalised scene units;
``first_depth`` NaN where no surface), ``mask`` (H, W) with a mask head.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...poses.cameras import Intrinsics
from ..model.config import ModelConfig
from ..model.lens import ThinLens, lens_offsets, thin_lens_rays
from ..model.loss import pixel_mask
from ..model.rays import pixel_rays
from ..model.render import SceneSpace, render_rays

def make_view_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 1024):
    """``render(field_params, world_from_cam (4, 4), intr, keep_going, lens=None) -> dict of (H, W, ...) | None``.

    Renders all pixels of ``intr`` (any :class:`Intrinsics`, pinhole part) at the
    OpenGL pose in ``chunk``-pixel pieces (one size for every camera and resolution:
    one compilation; the last piece padded), deterministically; returns None as soon
    as ``keep_going()`` is false between two pieces. A small chunk keeps the coarse
    image quick (its few hundred pixels pad to one chunk) and a cancel prompt.
    """
    sites = cfg.sites

    def pinhole(field_params: dict[str, Any], pose: jnp.ndarray, k: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray):
        n, count = u.shape[0], sites.count
        # Only the pinhole numbers enter pixel_rays; the size is the chunk's business.
        intr = Intrinsics(fx=k[0], fy=k[1], cx=k[2], cy=k[3], width=0, height=0)  # type: ignore[arg-type]
        uu, vv = sites.site_coordinates(u, v)
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (n * count, 4, 4)), uu, vv)
        out = render_rays(field_params, cfg.field, space, cfg.render, o, d, None)
        result = {key: jnp.mean(out[key].reshape(n, count), axis=1) for key in ("acc", "scene_acc", "depth", "median_depth", "first_depth")}
        if cfg.mask is not None:
            result["mask"] = pixel_mask(field_params["mask"], out, count)
        return result, out["rgb"].reshape(n, count, 3), (o, d)

    @jax.jit
    def pinhole_chunk(field_params: dict[str, Any], pose: jnp.ndarray, k: jnp.ndarray, lens: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray):
        result, site_rgb, _ = pinhole(field_params, pose, k, u, v)
        return {**result, "rgb": sites.bin(site_rgb)}

    def make_lens_chunk(samples: int):
        offsets = jnp.asarray(lens_offsets(samples))  # (S, 2)

        @jax.jit
        def lens_chunk(field_params: dict[str, Any], pose: jnp.ndarray, k: jnp.ndarray, lens: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray):
            result, _, (o, d) = pinhole(field_params, pose, k, u, v)
            n, count = u.shape[0], sites.count
            # (n K, 1, 3) site rays x (1, S, 2) lens points -> (n K, S, 3): pixel, then site, then lens point.
            o_l, d_l = thin_lens_rays(o[:, None, :], d[:, None, :], pose[None, None], offsets[None, :, :], lens[0], lens[1])
            o_l = jnp.broadcast_to(o_l, (n * count, samples, 3)).reshape(-1, 3)
            out = render_rays(field_params, cfg.field, space, cfg.render, o_l, d_l.reshape(-1, 3), None)
            return {**result, "rgb": sites.bin(jnp.mean(out["rgb"].reshape(n, count, samples, 3), axis=2))}

        return lens_chunk

    # One compiled lens chunk per sample count, made when first asked for.
    lens_chunks: dict[int, Any] = {}

    def render(
        field_params: dict[str, Any],
        world_from_cam: np.ndarray,
        intr: Intrinsics,
        keep_going: Callable[[], bool] = lambda: True,
        lens: ThinLens | None = None,
    ) -> dict[str, np.ndarray] | None:
        if lens is None:
            step, fn, lens_numbers = chunk, pinhole_chunk, jnp.zeros(2, jnp.float32)
        else:
            if lens.samples not in lens_chunks:
                lens_chunks[lens.samples] = make_lens_chunk(lens.samples)
            step, fn = max(1, chunk // (lens.samples + 1)), lens_chunks[lens.samples]
            lens_numbers = jnp.asarray([lens.focus_distance, lens.aperture_radius], jnp.float32)
        h, w = intr.height, intr.width
        n = h * w
        vv, uu = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
        pad = (-n) % step
        u = np.concatenate([uu.ravel(), np.zeros(pad, np.float32)])
        v = np.concatenate([vv.ravel(), np.zeros(pad, np.float32)])
        pose = jnp.asarray(world_from_cam, jnp.float32)
        k = jnp.asarray([intr.fx, intr.fy, intr.cx, intr.cy], jnp.float32)
        parts: dict[str, list[np.ndarray]] = {}
        for s in range(0, u.size, step):
            if not keep_going():
                return None
            out = fn(field_params, pose, k, lens_numbers, jnp.asarray(u[s : s + step]), jnp.asarray(v[s : s + step]))
            for key, val in out.items():
                parts.setdefault(key, []).append(np.asarray(val))
        return {key: np.concatenate(c)[:n].reshape(h, w, *c[0].shape[1:]) for key, c in parts.items()}

    return render
