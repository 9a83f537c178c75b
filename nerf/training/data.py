"""A dataset's training frames as the train step reads them.

The scene space and intrinsics come from the dataset's manifest; the frames
become a :class:`rawnerf.nerf.model.loss.TrainData` on the device; the sensor
layout (:mod:`rawnerf.nerf.model.sites`) comes from the frames' CFA pattern; the
starting radiance from the mean pixel over its exposure.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ...dataset.format import Dataset, Manifest
from ...rawio import Metadata
from ..model.loss import TrainData
from ..model.render import CONTRACT_RADIUS, SceneSpace


def space_from_manifest(manifest: Manifest) -> SceneSpace:
    """The scene parameterisation and the intrinsics of the binned images."""
    intr = manifest.intrinsics
    scene = manifest.scene
    return SceneSpace(
        parameterisation=scene.parameterisation,
        near=scene.near,
        far=scene.far,
        intrinsics=intr,
        start=0.0 if scene.start is None else scene.start,
        # Datasets ingested before 360 scenes were sized by their content have no "inner".
        inner=CONTRACT_RADIUS if scene.inner is None else scene.inner,
    )


def train_data(dataset: Dataset, indices: list[int]) -> TrainData:
    """The training frames as device arrays (float16 pixels and masks, float32 poses)."""
    frames = dataset.frames
    masks = dataset.masks
    return TrainData(
        images=jnp.asarray(np.asarray(dataset.images[indices])),
        world_from_cam=jnp.asarray(dataset.world_from_cam()[indices]),
        relative_exposure=jnp.asarray([frames[i].relative_exposure for i in indices], jnp.float32),
        group=jnp.asarray([frames[i].exposure_group for i in indices], jnp.int32),
        masks=None if masks is None else jnp.asarray(np.asarray(masks[indices])),
        noise=noise_profiles([frames[i].camera_metadata for i in indices]),
    )


def noise_profiles(metadata: Sequence[Metadata | None]) -> jnp.ndarray | None:
    """(N, 3, 2) float32 each frame's DNG NoiseProfile (S, O) per R, G, B; None unless every frame has one.

    ``metadata``: each frame's (:attr:`rawnerf.dataset.format.Frame.camera_metadata`).
    A NoiseProfile holds one pair for all planes or one per CFA plane colour (R, G, B).
    """
    out = []
    for m in metadata:
        pairs = None if m is None else m.noise_profile
        if not pairs or len(pairs) not in (1, 3):
            return None
        out.append(np.broadcast_to(np.asarray(pairs, np.float32).reshape(-1, 2), (3, 2)))
    return jnp.asarray(np.stack(out)) if out else None


def cfa_patterns(dataset: Dataset, indices: list[int]) -> set[str]:
    """The distinct CFA patterns of the frames ``indices`` ("" for frames not binned from a mosaic),
    what :func:`rawnerf.nerf.model.sites.decide_sites` decides on."""
    return {dataset.frames[i].cfa_pattern for i in indices}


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
            bad[dataset.frames[i].name] = int((~ok).sum())
        sums += img[ok].mean(axis=0) / dataset.frames[i].relative_exposure if ok.any() else 0.0
    listed = ", ".join(f"{n} ({c} px)" for n, c in list(bad.items())[:5]) + (", ..." if len(bad) > 5 else "")
    on_warning(f"{dataset.root}: training frames with NaN/Inf pixels: {listed}; steps that sample them are skipped")
    return (sums / len(indices)).astype(np.float32)


def mean_radiance(data: TrainData) -> np.ndarray:
    """(3,) mean training pixel over its frame's relative exposure: the field's starting radiance."""
    per_frame = np.asarray(jnp.mean(data.images.astype(jnp.float32), axis=(1, 2)))
    return np.mean(per_frame / np.asarray(data.relative_exposure)[:, None], axis=0)
