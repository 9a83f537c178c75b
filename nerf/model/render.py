"""Sampling rays and compositing them by volume rendering.

Shapes for the whole module: R rays, S samples per ray.

- ``t``: (R, S + 1) float32 interval edges along each ray, in the ray parameter of
  the parameterisation's space (NDC depth, disparity-warped distance, or distance).
- ``points``: (R, S, 3) float32 sample midpoints in the field's cube [-1, 1]^3.
- ``weights``: (R, S) float32, w_i = T_i (1 - exp(-sigma_i delta_i)), T_i the
  transmittance before sample i; they sum to the opacity ``acc`` (R,) <= 1.
- ``scene_acc``: (R,) float32 the opacity of all but the last interval: with an
  opaque far interval (``RenderConfig.far``) ``acc`` is 1 and this is the share of
  each ray's light that surfaces in front of the far end hold.
- ``rgb``: (R, 3) float32 linear camera RGB (unbounded: exposure and clipping are
  the loss's business, not the renderer's).
- ``depth``: (R,) float32 expected camera-space depth (world units) of the
  surface, ``median_depth`` the depth where the accumulated weight passes 0.5, and
  ``first_depth`` the first sample whose density passes a threshold (Dex-NeRF's
  first surface), NaN where no sample does (no surface found along the ray).

The compositing is a cumulative sum over a dense (R, S) array: on a CPU it costs
almost nothing next to the field queries.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp

from .field import FieldConfig, Params, query_field_features
from .proposal import (
    ProposalConfig,
    interlevel_loss,
    query_proposal_density,
    resample_edges,
    stratified_edges,
)
from .rays import Intrinsics, Parameterisation, contract, rays_to_ndc

#: Camera depth (world units) where 360 sampling turns from linear to disparity when the
#: dataset does not say (``SceneSpace.inner``): through the unit sphere from a camera on it.
CONTRACT_RADIUS = 2.0


@dataclasses.dataclass(frozen=True)
class SceneSpace:
    """Where the field lives for one dataset: the parameterisation and its bounds (world units).

    ``near``: for "ndc" the NDC near plane (camera depth), else where sampling starts;
    ``far``: where sampling ends (camera depth). ``start``: for "ndc", the depth where
    sampling starts (the scene's nearest content, from its bounds), at or beyond the
    near plane: NDC spreads its samples uniformly in disparity from there, so a tight
    start puts them on the scene instead of in the empty space before it. ``inner``:
    for "contract", the depth where the linear half of the samples ends and the
    disparity half begins (the far side of the unit sphere seen from the farthest
    camera: the content of a 360 scene fills the sphere, its cameras may sit outside).
    """

    parameterisation: Parameterisation
    near: float
    far: float
    intrinsics: Intrinsics
    start: float = 0.0
    inner: float = CONTRACT_RADIUS


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    samples: int = 48
    first_surface_density: float = 10.0  # density threshold for ``first_depth``
    proposal: ProposalConfig | None = None  # where the samples go: a proposal grid, or uniform (None)
    # "opaque": the last interval reaches to infinity, so every ray ends on something and
    # light the field does not place must be paid for by a background it can see from
    # every view (without it a translucent haze of brighter radiance fits each ray alone);
    # "open": rays may leave the scene (opacity < 1, as before).
    far: Literal["opaque", "open"] = "opaque"


def sample_edges(space: SceneSpace, num_rays: int, samples: int, key: jax.Array | None) -> jnp.ndarray:
    """(R, S + 1) float32 stratified edges (jittered if ``key``) stretched over :func:`parameter_range`."""
    lo, hi = parameter_range(space)
    return lo + stratified_edges(num_rays, samples, key) * (hi - lo)


def sample_along_rays(
    space: SceneSpace, origins: jnp.ndarray, directions: jnp.ndarray, s: int, key: jax.Array | None
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Interval edges u (R, S+1) over :func:`parameter_range`, field points (R, S, 3) and camera depth (R, S)."""
    u = sample_edges(space, origins.shape[0], s, key)
    mid = 0.5 * (u[:, 1:] + u[:, :-1])
    pts, depth = ray_points(space, origins, directions, mid)
    return u, pts, depth


def parameter_range(space: SceneSpace) -> tuple[float, float]:
    """The span of the ray parameter that samples cover.

    For "ndc" from the scene's ``start`` depth (at least the near plane) to ``far``
    (the NDC parameter of camera depth z is 1 - near / z); else all of [0, 1].
    """
    if space.parameterisation == "ndc":
        return 1.0 - space.near / max(space.start, space.near), 1.0 - space.near / space.far
    return 0.0, 1.0


def ray_points(space: SceneSpace, origins: jnp.ndarray, directions: jnp.ndarray, mid: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Field-cube points (R, S, 3) and camera depths (R, S) at ray parameters ``mid`` (R, S)."""
    if space.parameterisation == "ndc":
        o, d = rays_to_ndc(origins, directions, space.intrinsics, space.near)
        pts = o[:, None, :] + mid[..., None] * d[:, None, :]
        # NDC z back to camera depth: z_ndc = 1 + 2 near / z  =>  depth = -z = 2 near / (1 - z_ndc).
        return pts, 2.0 * space.near / jnp.maximum(1.0 - pts[..., 2], 1e-6)
    if space.parameterisation == "contract":
        # Half the samples linear in depth out to ``inner`` (through the unit sphere, where a
        # 360 capture's content is), half uniform in disparity beyond, out to far.
        inner = jnp.minimum(mid * 2.0, 1.0)
        outer = jnp.maximum(mid * 2.0 - 1.0, 0.0)
        t_inner = space.near + inner * (space.inner - space.near)
        t_outer = 1.0 / (1.0 / space.inner + outer * (1.0 / space.far - 1.0 / space.inner))
        t = jnp.where(mid < 0.5, t_inner, t_outer)
        return contract(origins[:, None, :] + t[..., None] * directions[:, None, :]), t
    t = space.near + mid * (space.far - space.near)
    return origins[:, None, :] + t[..., None] * directions[:, None, :], t


def transmittance(tau: jnp.ndarray) -> jnp.ndarray:
    """(R, S) optical depths sigma_i delta_i -> (R, S) T_i = exp(-sum_{j<i} tau_j), the light left before sample i."""
    return jnp.exp(-jnp.concatenate([jnp.zeros_like(tau[:, :1]), jnp.cumsum(tau[:, :-1], axis=-1)], axis=-1))


def composite_weights(density: jnp.ndarray, u: jnp.ndarray) -> jnp.ndarray:
    """(R, S) densities on edges u (R, S+1) -> (R, S) weights w_i = T_i (1 - exp(-sigma_i delta_i))."""
    tau = density * (u[:, 1:] - u[:, :-1])
    return (1.0 - jnp.exp(-tau)) * transmittance(tau)


#: Where an "opaque" far interval ends, in the ray parameter: any exp density times its width saturates.
FAR_END = 1e10


def terminated(u: jnp.ndarray) -> jnp.ndarray:
    """(R, S+1) edges whose last interval reaches (numerically) infinity: every ray is opaque at its end."""
    return u.at[:, -1].set(FAR_END)


def composite(density: jnp.ndarray, radiance: jnp.ndarray, u: jnp.ndarray, depth: jnp.ndarray) -> dict[str, jnp.ndarray]:
    """Volume rendering of (R, S) densities and (R, S, 3) radiance on edges u (R, S+1)."""
    weights = composite_weights(density, u)
    acc = jnp.sum(weights, axis=-1)
    rgb = jnp.einsum("rs,rsc->rc", weights, radiance)
    exp_depth = jnp.sum(weights * depth, axis=-1) / jnp.maximum(acc, 1e-6)
    cdf = jnp.cumsum(weights, axis=-1)
    median_idx = jnp.argmax(cdf >= 0.5 * acc[:, None], axis=-1)
    median_depth = jnp.take_along_axis(depth, median_idx[:, None], axis=-1)[:, 0]
    return {"rgb": rgb, "acc": acc, "depth": exp_depth, "median_depth": median_depth, "weights": weights}


def distortion_loss(weights: jnp.ndarray, edges: jnp.ndarray) -> jnp.ndarray:
    """mip-NeRF 360's distortion regulariser, mean over rays: (R, S) weights, (R, S+1) edges.

    sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 (t_{i+1} - t_i), computed in O(S)
    with prefix sums; it pulls each ray's weight into one compact interval, which
    removes the floating haze that noisy training images otherwise leave.
    """
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    width = edges[:, 1:] - edges[:, :-1]
    w_before = jnp.cumsum(weights, axis=-1) - weights
    wm_before = jnp.cumsum(weights * mid, axis=-1) - weights * mid
    cross = 2.0 * jnp.sum(weights * (mid * w_before - wm_before), axis=-1)
    own = jnp.sum(jnp.square(weights) * width, axis=-1) / 3.0
    return jnp.mean(cross + own)


def far_end_share(weights: jnp.ndarray) -> jnp.ndarray:
    """The mean over rays of the weight on the last interval, a scalar: (R, S) weights.

    With an opaque far end (``RenderConfig.far``) this is the share of the light the
    background holds (1 - ``scene_acc``). As a loss term it makes the background cost
    something: a dark wall is otherwise explained for free by a dark far end, at no
    depth at all, and its expected depth is pulled back to the far bound.
    """
    return jnp.mean(weights[:, -1])


def proposal_penalty(cfg: RenderConfig, out: dict[str, jnp.ndarray]) -> jnp.ndarray | float:
    """The weighted proposal loss of a :func:`render_rays` output, 0 when samples are uniform."""
    if cfg.proposal is None:
        return 0.0
    return cfg.proposal.loss_weight * out["proposal_loss"]


def render_rays(
    params: Params,
    field: FieldConfig,
    space: SceneSpace,
    cfg: RenderConfig,
    origins: jnp.ndarray,
    directions: jnp.ndarray,
    key: jax.Array | None = None,
) -> dict[str, jnp.ndarray]:
    """Renders (R, 3) rays; ``key`` jitters the samples (training), None is deterministic.

    Besides the composited outputs, returns the per-sample ``density`` (R, S),
    ``radiance`` (R, S, 3), ``features`` (R, S, F) and field-cube ``points``
    (R, S, 3) that extra heads (transient, mask) build on, the interval ``edges`` (R, S + 1)
    the samples were drawn on, and ``render_edges`` (R, S + 1), the same with the far end
    :func:`terminated` when ``cfg.far`` is "opaque" (what any other composite of these
    samples, such as the transient one, must use); what a caller does not
    use is compiled away under jit. With ``cfg.proposal`` the samples are placed by the
    proposal grid ``params["proposal"]`` (:mod:`.proposal`), and ``proposal_loss`` ()
    is the loss that teaches it.
    """
    if cfg.proposal is None:
        u, pts, depth = sample_along_rays(space, origins, directions, cfg.samples, key)
    else:
        k_proposal, k_resample = (None, None) if key is None else jax.random.split(key)
        u_p, pts_p, _ = sample_along_rays(space, origins, directions, cfg.proposal.samples, k_proposal)
        density_p = query_proposal_density(params["proposal"], cfg.proposal, pts_p)
        weights_p = composite_weights(density_p, u_p)
        u = resample_edges(k_resample, u_p, weights_p, cfg.samples + 1, cfg.proposal.padding)
        pts, depth = ray_points(space, origins, directions, 0.5 * (u[:, 1:] + u[:, :-1]))
    r, s, _ = pts.shape
    density, radiance, features = query_field_features(params, field, pts.reshape(r * s, 3))
    density, radiance = density.reshape(r, s), radiance.reshape(r, s, 3)
    render_edges = terminated(u) if cfg.far == "opaque" else u
    out = composite(density, radiance, render_edges, depth)
    # The opacity of the scene in front of the last interval: with an opaque far interval
    # ``acc`` is 1 by construction, and this says whether the field found surfaces.
    out["scene_acc"] = jnp.sum(out["weights"][:, :-1], axis=-1)
    out.update(edges=u, render_edges=render_edges, density=density, radiance=radiance, features=features.reshape(r, s, -1), points=pts)
    if cfg.proposal is not None:
        out["proposal_loss"] = interlevel_loss(u, out["weights"], u_p, weights_p)
    dense = density > cfg.first_surface_density
    first = jnp.argmax(dense, axis=-1)
    out["first_depth"] = jnp.where(jnp.any(dense, axis=-1), jnp.take_along_axis(depth, first[:, None], axis=-1)[:, 0], jnp.nan)
    return out
