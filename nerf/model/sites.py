"""Sensor sampling: where a binned pixel's R, G and B were measured (a part of the model).

A binned pixel's three channels come from different sites of its 2x2 CFA tile, a
quarter pixel from its centre. With a Bayer layout (:meth:`SiteLayout.from_cfa`)
each pixel is rendered as K = 4 rays, one through each site; site k contributes
its own channel (``weights`` (K, 3)), each clipped at white on its own as the
sensor clipped it, so ``rays_per_step`` rays are rays_per_step / K pixels. The
default layout is one ray through the pixel centre for all three channels.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from .parts import Decision, Part


@dataclasses.dataclass(frozen=True)
class SiteLayout:
    """Where a binned pixel's channels were measured, relative to its centre.

    ``offsets``: (K, 2) (du, dv) in binned pixels from the pixel centre, one per site
    ray; ``weights``: (K, 3), binned channel c = sum_k weights[k, c] * site value k
    (each row selects the site's own channel; the two green sites get 1/2 each).
    The default is one ray through the centre for all three channels (images that
    were not binned from a mosaic).
    """

    offsets: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    weights: tuple[tuple[float, float, float], ...] = ((1.0, 1.0, 1.0),)
    label: str = "pixel centre"

    @staticmethod
    def from_cfa(pattern: str) -> SiteLayout:
        """The four sites of a binned 2x2 tile, ``pattern`` row-major ("RGGB", "GBRG", ...)."""
        if sorted(pattern) != sorted("RGGB"):
            raise ValueError(f"not a Bayer pattern: {pattern!r}")
        offsets, weights = [], []
        for k, letter in enumerate(pattern):
            dy, dx = divmod(k, 2)
            # Site (dy, dx) of the tile is centred a quarter binned pixel off the tile centre.
            offsets.append(((dx - 0.5) * 0.5, (dy - 0.5) * 0.5))
            channel = "RGB".index(letter)
            weights.append(tuple(float(c == channel) * (0.5 if letter == "G" else 1.0) for c in range(3)))
        return SiteLayout(tuple(offsets), tuple(weights), f"CFA sites ({pattern})")  # type: ignore[arg-type]

    @property
    def count(self) -> int:
        return len(self.offsets)

    def offsets_array(self) -> jnp.ndarray:
        return jnp.asarray(self.offsets, jnp.float32)  # (K, 2)

    def weights_array(self) -> jnp.ndarray:
        return jnp.asarray(self.weights, jnp.float32)  # (K, 3)

    def site_coordinates(self, u: jnp.ndarray, v: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """(n,) pixel columns and rows -> (n * K,) coordinates of their site rays, pixel-major."""
        offsets = self.offsets_array()
        return (u[:, None] + offsets[None, :, 0]).reshape(-1), (v[:, None] + offsets[None, :, 1]).reshape(-1)

    def variance_weights(self) -> jnp.ndarray:
        """(3,) the share of one site's noise variance a binned channel keeps: sum_k weights[k, c]^2."""
        return jnp.sum(jnp.square(self.weights_array()), axis=0)

    def bin(self, site_values: jnp.ndarray) -> jnp.ndarray:
        """(..., K, 3) per-site values -> (..., 3) binned values."""
        return jnp.einsum("...kc,kc->...c", site_values, self.weights_array())


def decide_sites(patterns: set[str]) -> Decision:
    """One ray per CFA site when the training frames share a Bayer pattern (``patterns``:
    their distinct CFA patterns, "" for frames not binned from a mosaic)."""
    if len(patterns) > 1:
        return Decision(Part.SENSOR_SITES, False, "one ray per pixel centre (frames have different CFA patterns)", SiteLayout())
    (pattern,) = patterns
    try:
        sites = SiteLayout.from_cfa(pattern)
    except ValueError:
        return Decision(Part.SENSOR_SITES, False, "one ray per pixel centre (the frames were not binned from a Bayer mosaic)",
                        SiteLayout())  # fmt: skip
    return Decision(Part.SENSOR_SITES, True, f"one ray per CFA site ({pattern}): a binned pixel's R, G and B were measured "
                    "a quarter pixel apart, each clipped at white on its own", sites)  # fmt: skip
