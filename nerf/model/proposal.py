"""Proposal sampling: a tiny density-only grid says where along each ray the scene is.

Uniform samples spend most of a ray's budget on empty space and can miss a small,
thin thing altogether: a lamp 8 cm across, 4 m away, is a few hundredths of the ray's
span, so 32 stratified samples put at most one sample in it, at a random place. The
field then cannot give it a sharp edge, and being 100-1000x brighter than the room,
the lamps carry most of a render's linear error. mip-NeRF 360 (Barron et al. 2022)
places samples with a proposal network instead; here the proposal is one dense grid
of log-densities (no MLP, no features): one trilinear lookup per proposal sample.
With the ``fast`` preset (64 proposal samples for its 32 field samples) a training
step makes about a third fewer rays per second (34.7k -> 23.0k, measured on
``dark-room``), and every preset uses it: once the field has surfaces (an opaque,
priced far end and grid TV) it gains more per minute than the rays it costs
(:mod:`rawnerf.nerf.training.presets` has the numbers).

Per ray (R rays, P proposal samples, S field samples, all edges in the space's ray
parameter, :mod:`rawnerf.nerf.model.render`):

1. ``edges_p`` (R, P + 1): P stratified intervals over the ray's span, and their
   proposal densities sigma_p = exp(grid(x)) (R, P) at the midpoints;
2. ``weights_p`` (R, P): their volume-rendering weights, as the field's are made;
3. ``edges`` (R, S + 1): S intervals drawn by inverse-CDF resampling of
   ``weights_p`` (with mip-NeRF's 2-tap max blur and a padding, so every interval
   keeps some chance: :func:`resample_edges`), without gradient;
4. the field renders on ``edges`` as it would on uniform ones.

The proposal learns from mip-NeRF 360's interlevel loss alone (eq. 13): the
proposal weight over the span of each field interval must bound the field's weight
there (read without gradient), so the proposal learns an envelope of the field's
surfaces and never pulls on the field:

    bound_i = sum of weights_p over the proposal intervals that overlap field interval i
    L_prop  = mean_rays sum_i max(0, w_i - bound_i)^2 / (w_i + 1e-7)

The proposal follows the static field only: with a transient head (:mod:`.transient`)
on, a transient object standing in free space gets only the padding's share of the
samples (``padding`` per proposal interval: 64 x 0.01 = 0.64 of the blurred weight mass,
so about a quarter of the samples stay spread over the whole ray).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from .field import interpolate_level
from .parts import Decision, Part

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class ProposalConfig:
    """The proposal grid's size, its sample count and its loss weight."""

    samples: int = 64  # P, stratified samples per ray of the proposal grid
    resolution: int = 64  # cells a side of the dense log-density grid
    padding: float = 0.01  # added to every blurred proposal weight before resampling
    loss_weight: float = 1.0


def init_proposal(cfg: ProposalConfig) -> Params:
    """A flat start: density 1 per unit ray parameter everywhere.

    Over a span of about 1 the first samples are then only mildly front-heavy
    (transmittance falls to about 1/e at the far end).
    """
    return {"log_density": jnp.zeros((cfg.resolution**3, 1), jnp.float32)}


def query_proposal_density(params: Params, cfg: ProposalConfig, points: jnp.ndarray) -> jnp.ndarray:
    """(R, P, 3) field-cube points -> (R, P) float32 proposal densities >= 0."""
    r, p, _ = points.shape
    res = (cfg.resolution,) * 3
    log_d = interpolate_level(params["log_density"], points.reshape(r * p, 3), res, cfg.resolution**3)
    return jnp.exp(jnp.minimum(log_d[:, 0], 15.0)).reshape(r, p)


def stratified_edges(num_rays: int, samples: int, key: jax.Array | None) -> jnp.ndarray:
    """(R, S + 1) float32 edges in [0, 1]: uniform, interior edges jittered within their bin if ``key``."""
    u = jnp.broadcast_to(jnp.linspace(0.0, 1.0, samples + 1, dtype=jnp.float32)[None, :], (num_rays, samples + 1))
    if key is None:
        return u
    jitter = jax.random.uniform(key, (num_rays, samples + 1), jnp.float32, -0.5, 0.5) / samples
    return jnp.clip(u + jitter.at[:, 0].set(0.0).at[:, -1].set(0.0), 0.0, 1.0)


def resample_edges(key: jax.Array | None, edges: jnp.ndarray, weights: jnp.ndarray, count: int, padding: float = 0.01) -> jnp.ndarray:
    """Inverse-CDF importance sampling of ``count`` sorted edges per ray.

    Args:
        key: jitters the CDF positions within their strata (training); None takes
            them evenly spaced (rendering).
        edges: (R, S + 1) float32 sorted interval edges.
        weights: (R, S) float32 non-negative interval weights (gradients are stopped).
        count: edges to draw (``count - 1`` new intervals); the first and last equal
            ``edges``'s, so the new intervals cover the same span.
        padding: added to every (max-blurred) weight, so no interval is left without
            samples.

    Returns:
        (R, count) float32 sorted edges within ``[edges[:, 0], edges[:, -1]]``.
    """
    w = jax.lax.stop_gradient(weights)
    # mip-NeRF's 2-tap max blur: a thin surface also draws samples in its neighbours.
    w_pad = jnp.concatenate([w[:, :1], w, w[:, -1:]], axis=-1)
    w_max = jnp.maximum(w_pad[:, :-1], w_pad[:, 1:])
    w = 0.5 * (w_max[:, :-1] + w_max[:, 1:]) + padding
    pdf = w / jnp.maximum(jnp.sum(w, axis=-1, keepdims=True), 1e-12)
    cdf = jnp.concatenate([jnp.zeros_like(pdf[:, :1]), jnp.minimum(jnp.cumsum(pdf, axis=-1), 1.0)], axis=-1)
    cdf = cdf.at[:, -1].set(1.0)
    r = edges.shape[0]
    s = stratified_edges(r, count - 1, key)  # (R, count), 0 and 1 at the ends
    # Bin of each position: the number of interior CDF knots at or below it.
    idx = jnp.sum(s[:, :, None] >= cdf[:, None, 1:-1], axis=-1)
    lo_c = jnp.take_along_axis(cdf, idx, axis=-1)
    hi_c = jnp.take_along_axis(cdf, idx + 1, axis=-1)
    lo_e = jnp.take_along_axis(edges, idx, axis=-1)
    hi_e = jnp.take_along_axis(edges, idx + 1, axis=-1)
    frac = jnp.clip((s - lo_c) / jnp.maximum(hi_c - lo_c, 1e-12), 0.0, 1.0)
    # The ends are the span's own (exactly so even where trailing weights are 0 and padding is 0).
    out = (lo_e + frac * (hi_e - lo_e)).at[:, 0].set(edges[:, 0]).at[:, -1].set(edges[:, -1])
    return jax.lax.stop_gradient(out)


def interlevel_loss(edges: jnp.ndarray, weights: jnp.ndarray, edges_p: jnp.ndarray, weights_p: jnp.ndarray) -> jnp.ndarray:
    """mip-NeRF 360's proposal loss (see the module docstring), mean over rays.

    ``edges`` (R, S + 1) and ``weights`` (R, S) of the field (read without gradient);
    ``edges_p`` (R, P + 1) and ``weights_p`` (R, P) of the proposal; both sets of edges
    sorted and spanning the same interval.
    """
    w = jax.lax.stop_gradient(weights)
    e = jax.lax.stop_gradient(edges)
    cum_p = jnp.concatenate([jnp.zeros_like(weights_p[:, :1]), jnp.cumsum(weights_p, axis=-1)], axis=-1)  # (R, P + 1)
    # Proposal intervals overlapping [e_i, e_i+1]: from the one holding e_i to the one holding e_i+1.
    lo = jnp.sum(e[:, :-1, None] >= edges_p[:, None, 1:-1], axis=-1)  # (R, S) index of the first overlapping interval
    hi = jnp.sum(e[:, 1:, None] > edges_p[:, None, 1:-1], axis=-1) + 1  # (R, S) one past the last
    bound = jnp.take_along_axis(cum_p, hi, axis=-1) - jnp.take_along_axis(cum_p, lo, axis=-1)
    excess = jnp.maximum(w - bound, 0.0)
    return jnp.mean(jnp.sum(jnp.square(excess) / (w + 1e-7), axis=-1))


def describe_proposal(render: Any, sampler: str | None) -> Decision:
    """Where the samples go along each ray, and who chose it (``render``: the model's
    :class:`rawnerf.nerf.model.render.RenderConfig`; ``sampler``: ``--sampler``, None: the preset's)."""
    proposal = render.proposal
    if proposal is not None:
        asked = "--sampler proposal" if sampler == "proposal" else "the preset's"
        why = (f"{asked}: a {proposal.resolution}^3 density grid, read at {proposal.samples} points "
               f"per ray, places the field's {render.samples} samples on the surfaces")  # fmt: skip
    else:
        asked = "--sampler uniform" if sampler == "uniform" else "the preset's"
        why = f"{asked}: {render.samples} stratified samples per ray (--sampler proposal draws them where surfaces are)"
    return Decision(Part.PROPOSAL, proposal is not None, why)
