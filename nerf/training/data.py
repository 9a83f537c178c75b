"""A dataset's training frames as the train step reads them.

The scene space and intrinsics come from the dataset's manifest; the frames
become a :class:`rawnerf.nerf.model.loss.TrainData` on the device; the sensor
layout (:mod:`rawnerf.nerf.model.sites`) comes from the frames' CFA pattern; the
starting radiance from the mean pixel over its exposure.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from ...dataset.format import Dataset
from ..model.loss import TrainData
from ..model.rays import Intrinsics
from ..model.render import CONTRACT_RADIUS, SceneSpace


def space_from_manifest(manifest: dict[str, Any], downscale: int = 1) -> SceneSpace:
    """The scene parameterisation and intrinsics (binned resolution / ``downscale``)."""
    k = manifest["intrinsics"]
    intr = Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"], width=int(k["width"]), height=int(k["height"]))
    if downscale > 1:
        intr = intr.rescaled(intr.width // downscale, intr.height // downscale)
    scene = manifest["scene"]
    return SceneSpace(
        parameterisation=scene["parameterisation"],
        near=float(scene["near"]),
        far=float(scene["far"]),
        intrinsics=intr,
        start=float(scene.get("start", 0.0)),
        # Datasets ingested before 360 scenes were sized by their content have no "inner".
        inner=float(scene.get("inner", CONTRACT_RADIUS)),
    )


def train_data(dataset: Dataset, indices: list[int]) -> TrainData:
    """The training frames as device arrays (float16 pixels and masks, float32 poses)."""
    frames = dataset.frames
    masks = dataset.masks
    return TrainData(
        images=jnp.asarray(np.asarray(dataset.images[indices])),
        world_from_cam=jnp.asarray(dataset.world_from_cam()[indices]),
        relative_exposure=jnp.asarray([frames[i]["relative_exposure"] for i in indices], jnp.float32),
        group=jnp.asarray([frames[i]["exposure_group"] for i in indices], jnp.int32),
        masks=None if masks is None else jnp.asarray(np.asarray(masks[indices])),
        noise=noise_profiles([frames[i] for i in indices]),
    )


def noise_profiles(frames: list[dict[str, Any]]) -> jnp.ndarray | None:
    """(N, 3, 2) float32 each frame's DNG NoiseProfile (S, O) per R, G, B; None unless every frame has one.

    A NoiseProfile holds one pair for all planes or one per CFA plane colour (R, G, B).
    """
    out = []
    for f in frames:
        pairs = (f.get("metadata") or {}).get("noise_profile")
        if not pairs or len(pairs) not in (1, 3):
            return None
        out.append(np.broadcast_to(np.asarray(pairs, np.float32).reshape(-1, 2), (3, 2)))
    return jnp.asarray(np.stack(out)) if out else None


def cfa_patterns(dataset: Dataset, indices: list[int]) -> set[str]:
    """The distinct CFA patterns of the frames ``indices`` ("" for frames not binned from a mosaic),
    what :func:`rawnerf.nerf.model.sites.decide_sites` decides on."""
    return {str(dataset.frames[i].get("cfa_pattern") or "") for i in indices}


def starting_radiance(dataset: Dataset, indices: list[int], data: TrainData, on_warning: Callable[[str], None]) -> np.ndarray:
    """(3,) the field's starting radiance: :func:`mean_radiance`, over finite pixels only if some are not.

    Frames with NaN/Inf pixels are reported: every step that samples one is skipped.
    """
    radiance = mean_radiance(data)
    if np.all(np.isfinite(radiance)):
        return radiance
    bad = {}
    sums = np.zeros(3)
    for k, i in enumerate(indices):
        img = np.asarray(dataset.images[i], np.float32)
        ok = np.all(np.isfinite(img), axis=-1)
        if not ok.all():
            bad[dataset.frames[i]["name"]] = int((~ok).sum())
        sums += img[ok].mean(axis=0) / float(dataset.frames[i]["relative_exposure"]) if ok.any() else 0.0
    listed = ", ".join(f"{n} ({c} px)" for n, c in list(bad.items())[:5]) + (", ..." if len(bad) > 5 else "")
    on_warning(f"{dataset.root}: training frames with NaN/Inf pixels: {listed}; steps that sample them are skipped")
    return (sums / len(indices)).astype(np.float32)


def mean_radiance(data: TrainData) -> np.ndarray:
    """(3,) mean training pixel over its frame's relative exposure: the field's starting radiance."""
    per_frame = np.asarray(jnp.mean(data.images.astype(jnp.float32), axis=(1, 2)))
    return np.mean(per_frame / np.asarray(data.relative_exposure)[:, None], axis=0)
