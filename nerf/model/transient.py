"""Transient objects, the NeRF-W way: a per-image transient field with per-ray uncertainty.

Things that are in some training images and not in others (a passer-by, a car, a
bar someone held up) cannot be explained by one static scene. NeRF-W (Martin-Brualla
et al. 2021) gives each training image ``i`` an embedding ``e_i`` and adds a second,
image-dependent field on top of the static one: at each sample a transient density
``sigma_t``, radiance ``c_t`` and uncertainty ``beta``, decoded by a small MLP from
``e_i``, the static field's features and the head's own coarse feature grid (the
static features are nearly constant in empty space, where transients stand, so they
alone cannot say where a transient is). Both fields are composited together
(densities add), so the transient one can occlude the static scene; the static
field alone is what novel views show.

Who learns from what. The head learns NeRF-W's loss below on the joint render with
the static field held fixed (its density and radiance read without gradient). The
static field learns the plain raw loss on its own render, with the pixels whose
transient opacity A_t passes ``mask_threshold`` left out (:func:`masked_raw_loss`).
So the head can only tell the static field where not to look; it never takes a
residual off it, nor down-weights it. (The exposure corrections, calibration and
appearance gains, are fixed in the head's render too: they learn with the static
field.) With NeRF-W's single joint loss the head did both: the uncertainty
down-weighted the static field's hardest pixels (the lamps, which carry most of the
linear error) and the head's colour explained what the static field had not fitted yet. Forced on the room without transients, that cost 0.33 dB raw PSNR
at 1000 steps whatever the regularisers (a head that never learned cost 0.0 dB,
another seed 0.02 dB); a static field weighted by (beta_0 / beta)^2 on its own render
still cost 0.36 dB; the hard mask costs 0.14 dB (measured with ``bench/transients.py``'s
captures). The threshold trades the two scenes: at 0.5 the ``transients`` room gains
0.29 dB sRGB PSNR over no head (raw: -0.20 dB) for the 0.14 dB; at 0.8 the head costs
nothing and changes nothing (it seldom passes 0.8 over the bars).

Names and shapes (R rays, S samples per ray, F feature width, E embedding width,
N training images):

- ``points``: (R, S, 3) float32 sample positions in the field's cube [-1, 1]^3;
- ``features``: (R, S, F) float32 per-sample features of the static field
  (:func:`rawnerf.nerf.model.field.query_field_features`), read without gradient: the
  transient head may use what the static field knows but must not change it;
- ``frame``: (R,) int32 the training image each ray comes from;
- ``density_t``: (R, S) float32 >= 0, ``radiance_t``: (R, S, 3) float32 >= 0 linear
  camera RGB, ``beta``: (R, S) float32 > 0 per-sample uncertainty;
- ``u``: (R, S + 1) float32 interval edges (as in :mod:`rawnerf.nerf.model.render`);
- ``noise``: (R, 3, 2) float32 the NoiseProfile (S, O) per channel of each ray's
  image: a site's noise variance is S x + O at raw value x (white = 1).

Compositing (NeRF-W eq. 9), with alpha = 1 - exp(-sigma delta) per field:

    T_i   = exp(-sum_{j<i} (sigma_s,j + sigma_t,j) delta_j)
    C     = sum_i T_i (alpha_s,i c_s,i + alpha_t,i c_t,i)
    A_t   = sum_i T_i alpha_t,i                         (the transient opacity: its mask)
    beta  = beta_0 + sum_i T_i alpha_t,i beta_i         (per-ray uncertainty)

The head's loss is NeRF-W's (eq. 10) on RawNeRF's relative residual r = (C_hat - y) / (sg(C_hat) + eps)
instead of the absolute one, so the uncertainty is relative too, times 2 beta_0^2 so
that a ray with no transient (beta = beta_0) costs exactly the plain raw loss: the
head's loss keeps the raw loss's scale, whatever the floor:

    L_t = mean(2 beta_0^2 [ r^2 / (2 beta^2) + log(beta / beta_0) ])
          + 2 beta_min^2 [ lambda_u mean(sigma_t) + binary_weight mean(A_t (1 - A_t)) ]

The floor ``beta_0`` is per ray: the larger of ``beta_min`` and the relative noise the
sensor's NoiseProfile predicts for that pixel (:func:`uncertainty_floor`). NeRF-W's
photos are clean, so any residual above its floor is content; a raw pixel's residual
is mostly noise (at ISO 800 a shadow's is 10-20 % of its value, above beta_min), and
with a fixed floor the head learned a faint haze of uncertainty over every noisy
shadow, which both down-weighted them and mixed its colour into the static scene.
With the noise floor, the uncertainty only pays where the residual is beyond noise.

Each sample's ``beta_i`` is bounded by ``beta_max`` (a sigmoid, not NeRF-W's softplus),
so a ray's uncertainty above the floor is at most ``beta_max A_t``: being unsure costs
transient opacity. With an unbounded ``beta_i`` a faint haze (A_t ~ 0.03) bought any
uncertainty it liked wherever the static field was not yet exact, and the head stayed
a haze: on ``transients`` its masks scored IoU 0.01 against the bars; bounded, 0.22
with the joint loss and 0.15 with the static field on its own render (1000 steps,
measured with ``bench/transients.py``'s captures).

The head learns only after a delay (:class:`rawnerf.nerf.model.config.OptimConfig`
``transient_delay``, half the run): while the static field is still blurry, its
residuals look transient everywhere, and what the head masks then the static field
no longer learns. Learning from 0.2 of the run instead of 0.5 cost the room without
transients 0.43 dB more, and the ``transients`` room 0.47 dB (1000 steps).

The last term is the mask refinement: it pushes each ray's transient opacity to 0
or 1, so the transient mask comes out binary and opaque without a segmentation
network (none can be downloaded here), instead of a faint haze the uncertainty
term alone leaves. ``lambda_u`` keeps the transient field from explaining the
static scene (NeRF-W uses 0.01).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .field import interpolate_level
from .parts import Choice, Decision, Part, forced
from .rawloss import RAW_LOSS_EPS, RAWNERF_WEIGHTING, LossWeighting, weighted_residual
from .render import transmittance

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class TransientConfig:
    """The transient head's size and its loss weights."""

    embedding: int = 16  # E, per training image
    hidden: int = 32
    lambda_u: float = 0.01  # transient density regulariser
    beta_min: float = 0.1  # uncertainty floor (relative, as the raw loss's residual is)
    binary_weight: float = 0.05  # mask refinement: A_t (1 - A_t)
    density_bias: float = -4.0  # a fresh head is transparent: exp(-4) ~ 0.02
    grid: int = 48  # cells a side of the head's own dense feature grid
    grid_features: int = 4
    beta_max: float = 1.0  # a sample's uncertainty beta_i is at most this (relative)
    mask_threshold: float = 0.5  # pixels with A_t above this are left out of the static field's loss


def init_transient(key: jax.Array, cfg: TransientConfig, feature_width: int, num_frames: int) -> Params:
    """Embeddings (small normal), MLP weights (He init) and output biases, float32.

    The head starts transparent (``density_bias``) and dark, so it explains nothing
    until the static field leaves something unexplained.
    """
    k_embed, k1, k2, k_grid = jax.random.split(key, 4)
    width = feature_width + cfg.embedding + cfg.grid_features
    return {
        "grid": jax.random.uniform(k_grid, (cfg.grid**3, cfg.grid_features), jnp.float32, -1e-4, 1e-4),
        "embedding": jax.random.normal(k_embed, (num_frames, cfg.embedding), jnp.float32) * np.float32(0.1),
        "w1": jax.random.normal(k1, (width, cfg.hidden), jnp.float32) * np.float32(np.sqrt(2.0 / width)),
        "b1": jnp.zeros((cfg.hidden,), jnp.float32),
        "w2": jax.random.normal(k2, (cfg.hidden, 5), jnp.float32) * np.float32(0.1 * np.sqrt(1.0 / cfg.hidden)),
        "b2": jnp.asarray([cfg.density_bias, -5.0, -5.0, -5.0, 0.0], jnp.float32),
    }


def query_transient(
    params: Params, cfg: TransientConfig, points: jnp.ndarray, features: jnp.ndarray, frame: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Transient density (R, S), radiance (R, S, 3) and uncertainty (R, S) of each sample."""
    r, s, _ = features.shape
    embed = jnp.take(params["embedding"], frame, axis=0)  # (R, E)
    res = (cfg.grid, cfg.grid, cfg.grid)
    local = interpolate_level(params["grid"], points.reshape(r * s, 3), res, cfg.grid**3).reshape(r, s, -1)
    x = jnp.concatenate(
        [jax.lax.stop_gradient(features), local, jnp.broadcast_to(embed[:, None, :], (r, s, embed.shape[-1]))], axis=-1
    )
    h = jax.nn.relu(x @ params["w1"] + params["b1"][None, None, :])
    out = h @ params["w2"] + params["b2"][None, None, :]
    density = jnp.exp(jnp.minimum(out[..., 0], 15.0))
    radiance = jnp.exp(jnp.minimum(out[..., 1:4], 20.0))
    beta = cfg.beta_max * jax.nn.sigmoid(out[..., 4])
    return density, radiance, beta


def composite_transient(
    density_s: jnp.ndarray,
    radiance_s: jnp.ndarray,
    density_t: jnp.ndarray,
    radiance_t: jnp.ndarray,
    beta: jnp.ndarray,
    u: jnp.ndarray,
    cfg: TransientConfig,
    u_static: jnp.ndarray | None = None,
) -> dict[str, jnp.ndarray]:
    """Static and transient fields composited together (see the module docstring).

    ``u`` (R, S + 1): the sample edges; ``u_static``: the static field's, where they
    differ (its far end made opaque by :func:`rawnerf.nerf.model.render.terminated`): the
    background is static, so the transient field takes no light in that last interval.

    Returns ``rgb`` (R, 3) the combined radiance, ``transient_opacity`` (R,) A_t and
    ``uncertainty`` (R,) sum_i T_i alpha_t,i beta_i, the uncertainty above the floor.
    """
    delta = u[:, 1:] - u[:, :-1]
    delta_s = delta if u_static is None else u_static[:, 1:] - u_static[:, :-1]
    tau_s = density_s * delta_s
    # Where the static interval reaches beyond the sample's (its opaque far end), the
    # background is static: it takes all the light left there, the transient none.
    tau_t = jnp.where(delta_s > delta, 0.0, density_t * delta)
    trans = transmittance(tau_s + tau_t)
    w_s = trans * (1.0 - jnp.exp(-tau_s))
    w_t = trans * (1.0 - jnp.exp(-tau_t))
    rgb = jnp.einsum("rs,rsc->rc", w_s, radiance_s) + jnp.einsum("rs,rsc->rc", w_t, radiance_t)
    return {
        "rgb": rgb,
        "transient_opacity": jnp.sum(w_t, axis=-1),
        "uncertainty": jnp.sum(w_t * beta, axis=-1),
    }


def uncertainty_floor(
    prediction: jnp.ndarray, noise: jnp.ndarray | None, variance_weights: jnp.ndarray, cfg: TransientConfig
) -> jnp.ndarray:
    """(R,) per-pixel floor beta_0 of the relative uncertainty (see the module docstring).

    ``prediction``: (R, 3) predicted raw values (read without gradient); ``noise``:
    (R, 3, 2) NoiseProfile of each pixel's image, or None where the raws carry none
    (the floor is then ``beta_min``); ``variance_weights``: (3,) how much of a site's
    variance a binned channel keeps (1/2 for the mean of two green sites).
    """
    r = prediction.shape[0]
    if noise is None:
        return jnp.full((r,), cfg.beta_min, jnp.float32)
    x = jnp.maximum(jax.lax.stop_gradient(prediction), 0.0)
    variance = (noise[..., 0] * x + noise[..., 1]) * variance_weights[None, :]
    relative = variance / jnp.square(x + RAW_LOSS_EPS)
    return jnp.sqrt(jnp.maximum(jnp.mean(relative, axis=-1), cfg.beta_min**2))


def transient_loss(
    residual: jnp.ndarray,
    floor: jnp.ndarray,
    uncertainty: jnp.ndarray,
    density_t: jnp.ndarray,
    opacity_t: jnp.ndarray,
    cfg: TransientConfig,
) -> jnp.ndarray:
    """NeRF-W's loss on (R, 3) relative residuals, (R,) floors and uncertainties above them, plus the regularisers."""
    beta = floor + uncertainty
    per_ray = jnp.mean(jnp.square(residual), axis=-1) / (2.0 * jnp.square(beta)) + jnp.log(beta / floor)
    data = jnp.mean(2.0 * jnp.square(floor) * per_ray)
    binary = jnp.mean(opacity_t * (1.0 - opacity_t))
    return data + 2.0 * cfg.beta_min**2 * (cfg.lambda_u * jnp.mean(density_t) + cfg.binary_weight * binary)


def masked_raw_loss(
    prediction: jnp.ndarray,
    target: jnp.ndarray,
    opacity_t: jnp.ndarray,
    cfg: TransientConfig,
    weighting: LossWeighting = RAWNERF_WEIGHTING,
) -> jnp.ndarray:
    """The static field's raw loss on its own (R, 3) render, without the pixels the head masks.

    ``opacity_t``: (R,) each pixel's transient opacity A_t (read without gradient: the
    mask tells the static field where not to look, it is not learnt from this loss).
    A pixel counts fully while A_t <= ``mask_threshold`` and not at all above it; the
    mean is over all R pixels, so with no transient this is exactly the plain raw loss.
    """
    keep = (jax.lax.stop_gradient(opacity_t) <= cfg.mask_threshold).astype(jnp.float32)
    return jnp.mean(keep[:, None] * jnp.square(weighted_residual(prediction, target, weighting)))


#: A region of outliers is a transient when it spans at least this many probe pixels: twice the
#: 3 x 3 footprint one outlier pixel smears to, so noise (which makes isolated outliers) does not
#: reach it ...
MIN_REGION_PX = 18
#: ... and this share of the frame: the probe's misfit (soft edges, highlights) grows with the
#: resolution in pixels, not as a share. On the captures without transients of
#: ``bench/decisions.py`` regions no neighbour shares reach at most 11 of 3072 px (ISO 100 to
#: 102400, room and orbit, two seeds; 0 on the demo's dark room at ISO 12800, true and SfM
#: poses); a square of 1 % of the frame leaves 21-70 on the room and the orbit (BENCHMARKS.md).
MIN_REGION_SHARE = 0.005


def min_region_px(frame_px: int) -> int:
    """The area (probe pixels) a region of outliers needs to count as a transient in a frame of ``frame_px``."""
    return max(MIN_REGION_PX, math.ceil(MIN_REGION_SHARE * frame_px))


def decide_transients(
    region_px: np.ndarray | None, frame_px: int, names: Sequence[str], choice: Choice, probe_steps: int,
    lambda_u: float = TransientConfig.lambda_u,
) -> Decision:
    """The transient head on or off: ``choice`` forces; "auto" turns it on when a frame has a
    region of outliers its pose neighbours do not share, of :func:`min_region_px` or more,
    after a ``probe_steps``-step probe.

    ``region_px``: (N,) int per training frame, the area of that region in probe pixels
    (:class:`rawnerf.nerf.training.analysis.TransientEvidence`), None when no probe ran;
    ``frame_px``: a probe frame's pixels; ``names``: the N frames' names, for the reason;
    ``lambda_u``: the head's density regulariser.
    """
    config = TransientConfig(lambda_u=lambda_u)
    if (d := forced(Part.TRANSIENTS, choice, "--transients", config)) is not None:
        return d
    if region_px is None:
        return Decision(Part.TRANSIENTS, False, "no probe (the run is too short for one)")
    region_px = np.asarray(region_px)
    least = min_region_px(frame_px)
    flagged = np.flatnonzero(region_px >= least)
    if flagged.size == 0:
        worst = int(np.argmax(region_px))
        return Decision(Part.TRANSIENTS, False, f"no frame has a region of outliers its neighbouring cameras do not share "
                        f"after a {probe_steps}-step probe (largest: {names[worst]}, {region_px[worst]} of {frame_px} px; "
                        f"a transient spans {least})")  # fmt: skip
    order = flagged[np.argsort(region_px[flagged])[::-1]]
    listed = ", ".join(f"{names[i]} {100 * region_px[i] / max(frame_px, 1):.2g} %" for i in order[:4])
    more = ", ..." if flagged.size > 4 else ""
    return Decision(Part.TRANSIENTS, True, f"{flagged.size} of {len(names)} training frames show a region the static "
                    f"scene cannot explain and no neighbouring camera shares, after a {probe_steps}-step probe "
                    f"({listed}{more} of the frame)", config)  # fmt: skip
