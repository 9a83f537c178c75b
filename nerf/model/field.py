"""Fast radiance fields for a CPU: a dense feature grid, or a multiresolution hash grid, plus a tiny MLP.

Shapes and names for the whole module:

- ``points``: (P, 3) float32 positions in the field's unit cube [-1, 1]^3 (see
  :mod:`rawnerf.nerf.model.rays` for how world points get there); points outside are
  clamped to the border cell.
- ``features``: (P, F) float32 interpolated grid features.
- ``density``: (P,) float32 volume density, >= 0, per unit of the ray parameter.
- ``radiance``: (P, 3) float32 *linear camera RGB*, >= 0 and unbounded (exp
  activation, as in RawNeRF: an HDR scene needs values far above 1).

Parameters are plain pytrees (dicts of arrays) created by ``init_*`` from an
explicit PRNG key; ``query_*`` functions are pure. The dense grid is the fastest
field on this CPU (gathers of 8 corners, measured ~4x faster than a hash grid with
the same number of samples); the hash grid reaches finer detail for the same memory.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Params = dict[str, Any]

#: Subtracted before exp() so a zero-initialised head emits a dim, not white, radiance.
RADIANCE_SHIFT = 5.0


@dataclasses.dataclass(frozen=True)
class FieldConfig:
    """The field's architecture.

    ``levels`` resolutions of a grid pyramid (1 level = a single dense grid); levels
    whose cell count exceeds ``hash_size`` are hashed into a table of that size.
    """

    resolution: tuple[int, int, int] = (128, 128, 128)  # finest level, (x, y, z)
    levels: int = 1
    level_scale: float = 2.0  # resolution ratio between successive levels
    features: int = 4  # per level
    hash_size: int = 2**19
    hidden: int = 32  # width of the tiny MLP; 0 = no MLP (features are the outputs)
    density_bias: float = -0.5  # exp(-0.5) = 0.6: a fresh field is a thin haze (opacity ~0.45 per ray)


def level_resolutions(cfg: FieldConfig) -> list[tuple[int, int, int]]:
    out = []
    for level in range(cfg.levels):
        s = cfg.level_scale ** (cfg.levels - 1 - level)
        out.append(tuple(max(2, int(round(r / s))) for r in cfg.resolution))
    return out  # type: ignore[return-value]


def _table_size(res: tuple[int, int, int], cfg: FieldConfig) -> int:
    return min(res[0] * res[1] * res[2], cfg.hash_size)


def init_field(key: jax.Array, cfg: FieldConfig, radiance: np.ndarray | None = None) -> Params:
    """Grid tables (small uniform noise), MLP weights (He init) and output biases, float32.

    Args:
        radiance: (3,) the scene's typical linear radiance (e.g. the mean training
            pixel over its relative exposure): the output bias starts there, so the
            field begins at the right brightness instead of spending its first
            steps (and the exposure calibration's) getting there.
    """
    keys = jax.random.split(key, cfg.levels + 2)
    tables = [
        jax.random.uniform(k, (_table_size(res, cfg), cfg.features), jnp.float32, -1e-4, 1e-4)
        for k, res in zip(keys[: cfg.levels], level_resolutions(cfg))
    ]
    width = cfg.levels * cfg.features
    params: Params = {"tables": tables}
    if cfg.hidden:
        k1, k2 = keys[-2], keys[-1]
        params["mlp"] = {
            "w1": jax.random.normal(k1, (width, cfg.hidden), jnp.float32) * np.float32(np.sqrt(2.0 / width)),
            "b1": jnp.zeros((cfg.hidden,), jnp.float32),
            "w2": jax.random.normal(k2, (cfg.hidden, 4), jnp.float32) * np.float32(np.sqrt(1.0 / cfg.hidden)),
        }
    start = np.full(3, np.exp(-RADIANCE_SHIFT)) if radiance is None else np.maximum(np.asarray(radiance, np.float64), 1e-6)
    params["bias"] = jnp.asarray(np.concatenate([[0.0], np.log(start) + RADIANCE_SHIFT]), jnp.float32)
    return params


_PRIMES = (1, 2654435761, 805459861)


def _corner_index(ix: jnp.ndarray, iy: jnp.ndarray, iz: jnp.ndarray, res: tuple[int, int, int], size: int) -> jnp.ndarray:
    if res[0] * res[1] * res[2] <= size:
        return (ix * res[1] + iy) * res[2] + iz
    # Spatial hash (Instant-NGP): xor of coordinates times large primes, mod table size.
    h = ix.astype(jnp.uint32) * jnp.uint32(_PRIMES[0])
    h = h ^ (iy.astype(jnp.uint32) * jnp.uint32(_PRIMES[1]))
    h = h ^ (iz.astype(jnp.uint32) * jnp.uint32(_PRIMES[2]))
    return (h % jnp.uint32(size)).astype(jnp.int32)


def interpolate_level(table: jnp.ndarray, points: jnp.ndarray, res: tuple[int, int, int], size: int) -> jnp.ndarray:
    """Trilinear interpolation of one grid level: (P, 3) points -> (P, F) features."""
    scale = jnp.asarray([[res[0] - 1, res[1] - 1, res[2] - 1]], jnp.float32)  # (1, 3)
    pos = jnp.clip((points + 1.0) * 0.5, 0.0, 1.0) * scale
    base = jnp.minimum(jnp.floor(pos), scale - 1.0)
    frac = pos - base
    b = base.astype(jnp.int32)
    out = None
    # Unrolled over the 8 corners: measured faster on XLA:CPU than stacking and summing.
    for dx in (0, 1):
        wx = frac[:, 0] if dx else 1.0 - frac[:, 0]
        for dy in (0, 1):
            wy = frac[:, 1] if dy else 1.0 - frac[:, 1]
            for dz in (0, 1):
                wz = frac[:, 2] if dz else 1.0 - frac[:, 2]
                idx = _corner_index(b[:, 0] + dx, b[:, 1] + dy, b[:, 2] + dz, res, size)
                term = jnp.take(table, idx, axis=0) * (wx * wy * wz)[:, None]
                out = term if out is None else out + term
    assert out is not None
    return out


def feature_width(cfg: FieldConfig) -> int:
    """F, the width of the per-point features :func:`query_field_features` returns."""
    return cfg.hidden or cfg.levels * cfg.features


def query_field(params: Params, cfg: FieldConfig, points: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Density (P,) and linear radiance (P, 3) at (P, 3) points in [-1, 1]^3."""
    density, radiance, _ = query_field_features(params, cfg, points)
    return density, radiance


def query_field_features(params: Params, cfg: FieldConfig, points: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """:func:`query_field` plus the (P, F) features extra heads read (transient, mask).

    The features are the MLP's hidden layer (or the grid features without an MLP):
    what the static density and radiance are decoded from.
    """
    feats = [
        interpolate_level(t, points, res, t.shape[0]) for t, res in zip(params["tables"], level_resolutions(cfg))
    ]
    f = feats[0] if len(feats) == 1 else jnp.concatenate(feats, axis=-1)
    if cfg.hidden:
        m = params["mlp"]
        f = jax.nn.relu(f @ m["w1"] + m["b1"][None, :])
        out = f @ m["w2"] + params["bias"][None, :]
    else:
        out = f[:, :4] + params["bias"][None, :]
    # exp, not softplus: surfaces need densities 100x the initial haze, which exp reaches
    # in a few multiplicative steps (Instant-NGP's choice); clipped against overflow.
    density = jnp.exp(jnp.minimum(out[:, 0] + cfg.density_bias, 15.0))
    radiance = jnp.exp(jnp.minimum(out[:, 1:4] - RADIANCE_SHIFT, 20.0))
    return density, radiance, f


def total_variation(params: Params, cfg: FieldConfig, key: jax.Array, samples: int = 4096) -> jnp.ndarray:
    """Mean squared difference of grid features with their +x, +y, +z neighbours, a scalar.

    Taken on ``samples`` random cells per dense level (hashed levels have no
    neighbourhood to smooth): a cheap stochastic version of Plenoxels' TV prior,
    which keeps the grid from fitting each training image's noise.
    """
    terms = []
    keys = jax.random.split(key, cfg.levels)
    for table, res, k in zip(params["tables"], level_resolutions(cfg), keys):
        if res[0] * res[1] * res[2] > table.shape[0]:
            continue
        cells = jax.random.randint(k, (samples, 3), 0, jnp.asarray([[res[0] - 1, res[1] - 1, res[2] - 1]], jnp.int32))
        here = (cells[:, 0] * res[1] + cells[:, 1]) * res[2] + cells[:, 2]
        f = jnp.take(table, here, axis=0)
        for step in (res[1] * res[2], res[2], 1):
            terms.append(jnp.mean(jnp.square(jnp.take(table, here + step, axis=0) - f)))
    return jnp.sum(jnp.stack(terms)) if terms else jnp.zeros((), jnp.float32)
