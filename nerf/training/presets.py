"""Named model presets: the speed/accuracy trade a user picks with ``--preset``.

Throughputs are for this project's reference machine (2 CPU cores) and are
measured by ``bench/train.py``; the numbers below only describe the intent.

- ``fast``: three dense grid levels (32, 64 and 128 cells a side), 4 features each,
  a 32-wide MLP, 32 samples per ray placed by a proposal grid: ~20k rays/s on 2
  cores, for a first look in a few minutes.
- ``balanced``: three levels up to 192 cells, 48 samples per ray.
- ``quality``: six hashed levels up to 512 cells, 64 samples per ray, longer.

Every preset ends each ray in an opaque far interval (``RenderConfig.far``), so a
translucent haze no longer fits each ray on its own; the dense-grid presets add
total variation on their grids (weight 4), which carries depth from textured
surfaces into the dark, flat ones. Measured on ``dark-room`` (noisy frames, true
poses, fast, 1200 steps; ``bench/field.py``): opacity 0.24 -> 1.0 (0.80 of it in
front of the far end), depth AbsRel 0.48 -> 0.23 (a constant scores 0.51), sRGB
+1.2 dB, raw +0.35 dB, for 18 % fewer rays per second.

The far end is not free (``PRESET_FAR_END_WEIGHT``, :func:`rawnerf.nerf.model.render.far_end_share`): each
unit of light a ray leaves on it costs 0.1 in the loss. Free, it held ~15 % of
``dark-room``'s light: the dark walls, explained by a dark background at no depth,
which pulled their expected depth back to the far bound. Priced, the surfaces in
front of it hold 99.9 %. Fast, 1200 steps, mean of two seeds (``bench/field.py
--scenes dark-room hdr-bracket --variants preset free-far --seeds 0 1``): ``dark-room``
scene opacity 0.85 -> 1.00, expected-depth AbsRel 0.27 -> 0.10, share within 1.25x
0.55 -> 0.92, raw 40.43 -> 40.60 dB, sRGB 28.36 -> 28.63; ``hdr-bracket`` 0.82 -> 1.00,
AbsRel 0.23 -> 0.15, raw 35.89 -> 36.58, sRGB 25.63 -> 25.83; no cost in speed.

``fast`` has a third, coarse level (32 cells a side) under its 64 and 128: each of its
cells sums the rays of many pixels and views, so it settles the geometry early, which
the finer levels then refine (a single 128-cell level alone loses 4 dB). Fast, 1200
steps, noisy frames, true poses, mean of two seeds (``bench/field.py --scenes dark-room
hdr-bracket --variants preset two-levels --seeds 0 1``): ``dark-room`` median-depth
AbsRel 0.21 -> 0.12, expected-depth AbsRel 0.31 -> 0.27, raw 39.89 -> 40.43 dB, sRGB
27.81 -> 28.36; ``hdr-bracket`` AbsRel 0.26 -> 0.23, raw 35.70 -> 35.89, sRGB 24.87 ->
25.63; 17 % fewer rays per second (41k -> 35k). A fourth level (16 cells) gave the same
PSNR on ``dark-room`` (one seed) for another 15 % of the time.

Every preset places its field samples with a proposal grid (``PRESET_PROPOSAL``: a
64^3 log-density grid read at 64 points a ray, :mod:`rawnerf.nerf.model.proposal`). Once the opaque,
priced far end and the grid TV make surfaces exist early, the proposal puts the 32
field samples on them instead of spreading them over the whole ray. Fast, 1200 steps,
noisy frames, true poses, mean of two seeds (``bench/field.py --scenes dark-room
hdr-bracket orbit --variants preset --seeds 0 1``, against the same preset with
stratified samples): ``dark-room`` raw 40.60 -> 42.70 dB (now above the noisy input's
41.46), sRGB 28.63 -> 29.45, expected-depth AbsRel 0.101 -> 0.084; ``hdr-bracket`` raw
36.58 -> 37.80, sRGB 25.83 -> 28.25, AbsRel 0.147 -> 0.154; ``orbit`` (one seed, with its scene sized by
its content as well) raw 22.0 -> 29.8, sRGB 18.6 -> 25.5, AbsRel 0.46 -> 0.18. It costs rays
per second (fast on ``dark-room``: 34.7k -> 23.0k in quiet lab runs) and still wins at
equal time: stratified for 1700 steps (201 s) scores 40.85 / 29.09 dB against the
proposal's 42.76 / 29.42 after 1200 (214 s, seed 0). Before the far end and the TV it
gained 0.3 dB at equal steps and nothing at equal time: a proposal has nothing to
place samples on while the field is a haze.

Every preset weighs pixels by (y + eps)^-1.5 in the raw loss (``PRESET_WEIGHTING``),
not RawNeRF's ^-2, which leaves the lamps, windows and lit walls that carry most of
the linear error almost unfitted (see :mod:`rawnerf.nerf.model.rawloss`). Fast, 1200 steps, noisy
frames, true poses, mean of two seeds on ``dark-room`` (the seed alone moves raw PSNR
by up to 1 dB there): power 2 (RawNeRF) 38.42 dB raw / 26.84 dB sRGB, power 1.5
39.89 / 27.81, power 1 39.91 / 27.22, power 0.5 40.01 / 26.21 (one seed).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from ..model.config import ModelConfig, OptimConfig
from ..model.field import FieldConfig
from ..model.proposal import ProposalConfig
from ..model.rawloss import LossWeighting
from ..model.render import RenderConfig

PresetName = Literal["fast", "balanced", "quality"]

#: The raw loss of every preset: pixels weigh (y + eps)^-1.5, between RawNeRF's log-like
#: ^-2 and the sRGB curve's ~^-1 (see model/rawloss.py and the module docstring).
PRESET_WEIGHTING = LossWeighting(power=1.5)

#: What every preset charges per unit of light left on the opaque far end (render.far_end_share).
PRESET_FAR_END_WEIGHT = 0.1

#: Where every preset puts its field samples: where a 64^3 proposal grid, read at 64 points a
#: ray, says the surfaces are (see the module docstring for what it buys).
PRESET_PROPOSAL = ProposalConfig()

PRESETS: dict[str, ModelConfig] = {
    "fast": ModelConfig(
        field=FieldConfig(resolution=(128, 128, 128), levels=3, features=4, hidden=32),
        render=RenderConfig(samples=32, proposal=PRESET_PROPOSAL),
        optim=OptimConfig(lr_init=2e-2, lr_final=1e-3, warmup_steps=50, total_steps=1500),
        rays_per_step=4096,
        tv_weight=4.0,
        loss=PRESET_WEIGHTING,
        far_end_weight=PRESET_FAR_END_WEIGHT,
    ),
    "balanced": ModelConfig(
        field=FieldConfig(resolution=(192, 192, 192), levels=3, features=4, hidden=32),
        render=RenderConfig(samples=48, proposal=PRESET_PROPOSAL),
        optim=OptimConfig(lr_init=2e-2, lr_final=5e-4, warmup_steps=100, total_steps=4000),
        rays_per_step=4096,
        tv_weight=4.0,
        loss=PRESET_WEIGHTING,
        far_end_weight=PRESET_FAR_END_WEIGHT,
    ),
    "quality": ModelConfig(
        field=FieldConfig(resolution=(512, 512, 512), levels=6, level_scale=1.6, features=2, hidden=64, hash_size=2**18),
        render=RenderConfig(samples=64, proposal=PRESET_PROPOSAL),
        optim=OptimConfig(lr_init=1e-2, lr_final=3e-4, warmup_steps=200, total_steps=10000),
        rays_per_step=4096,
        loss=PRESET_WEIGHTING,
        far_end_weight=PRESET_FAR_END_WEIGHT,
    ),
}


def fit_to_images(cfg: ModelConfig, width: int) -> tuple[ModelConfig, str]:
    """Caps the grid at half a cell per pixel of ``width``-pixel images; returns the reason.

    A grid finer than the images lets each cell see only a few noisy rays, so the
    field learns the noise (measured: on 96-pixel-wide dark frames a 128-cell grid
    rendered held-out views as noisy as the inputs, a 48-cell one denoised them).
    """
    finest = max(cfg.field.resolution)
    cap = max(16, width // 2)
    if finest <= cap:
        return cfg, f"grid {cfg.field.resolution} as the preset has it (images are {width} px wide)"
    scale = cap / finest
    res = tuple(max(4, int(round(r * scale))) for r in cfg.field.resolution)
    field = dataclasses.replace(cfg.field, resolution=res)
    return dataclasses.replace(cfg, field=field), f"grid {res} instead of {cfg.field.resolution}: images are only {width} px wide"


def preset(name: str, total_steps: int | None = None) -> ModelConfig:
    """The named preset, with its schedule stretched to ``total_steps`` if given."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    cfg = PRESETS[name]
    if total_steps is not None:
        warm = min(cfg.optim.warmup_steps, max(1, total_steps // 10))
        cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, total_steps=total_steps, warmup_steps=warm))
    return cfg
