"""The thin lens of synthetic defocus, for the model's renderers (:func:`.images.make_image_renderer`).

The lens is a camera model and lives with the others, in :mod:`rawnerf.poses.lens`
(the synthetic truth samples it too, and :mod:`rawnerf.synth` sits below
:mod:`rawnerf.nerf`); it is named here for the renderers and their callers.
"""

from __future__ import annotations

from ...poses.lens import GOLDEN_ANGLE, ThinLens, lens_offsets, thin_lens_rays

__all__ = ["GOLDEN_ANGLE", "ThinLens", "lens_offsets", "thin_lens_rays"]
