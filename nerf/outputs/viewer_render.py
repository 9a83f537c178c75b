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
from ..model.loss import pixel_mask
from ..model.rays import pixel_rays
from ..model.render import SceneSpace, render_rays

def make_view_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 1024):
    """``render(field_params, world_from_cam (4, 4), intr, keep_going) -> dict of (H, W, ...) | None``.

    Renders all pixels of ``intr`` (any :class:`Intrinsics`, pinhole part) at the
    OpenGL pose in ``chunk``-pixel pieces (one size for every camera and resolution:
    one compilation; the last piece padded), deterministically; returns None as soon
    as ``keep_going()`` is false between two pieces. A small chunk keeps the coarse
    image quick (its few hundred pixels pad to one chunk) and a cancel prompt.
    """
    sites = cfg.sites

    @jax.jit
    def render_chunk(field_params: dict[str, Any], pose: jnp.ndarray, k: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        n, count = u.shape[0], sites.count
        # Only the pinhole numbers enter pixel_rays; the size is the chunk's business.
        intr = Intrinsics(fx=k[0], fy=k[1], cx=k[2], cy=k[3], width=0, height=0)  # type: ignore[arg-type]
        uu, vv = sites.site_coordinates(u, v)
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (n * count, 4, 4)), uu, vv)
        out = render_rays(field_params, cfg.field, space, cfg.render, o, d, None)
        result = {key: jnp.mean(out[key].reshape(n, count), axis=1) for key in ("acc", "scene_acc", "depth", "median_depth", "first_depth")}
        result["rgb"] = sites.bin(out["rgb"].reshape(n, count, 3))
        if cfg.mask is not None:
            result["mask"] = pixel_mask(field_params["mask"], out, count)
        return result

    def render(
        field_params: dict[str, Any], world_from_cam: np.ndarray, intr: Intrinsics, keep_going: Callable[[], bool] = lambda: True
    ) -> dict[str, np.ndarray] | None:
        h, w = intr.height, intr.width
        n = h * w
        vv, uu = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
        pad = (-n) % chunk
        u = np.concatenate([uu.ravel(), np.zeros(pad, np.float32)])
        v = np.concatenate([vv.ravel(), np.zeros(pad, np.float32)])
        pose = jnp.asarray(world_from_cam, jnp.float32)
        k = jnp.asarray([intr.fx, intr.fy, intr.cx, intr.cy], jnp.float32)
        parts: dict[str, list[np.ndarray]] = {}
        for s in range(0, u.size, chunk):
            if not keep_going():
                return None
            out = render_chunk(field_params, pose, k, jnp.asarray(u[s : s + chunk]), jnp.asarray(v[s : s + chunk]))
            for key, val in out.items():
                parts.setdefault(key, []).append(np.asarray(val))
        return {key: np.concatenate(c)[:n].reshape(h, w, *c[0].shape[1:]) for key, c in parts.items()}

    return render
