"""How to train a run (:class:`RunConfig`), as the user gives it.

This module imports no JAX, so a command's ``--help`` stays instant; the model
itself comes from the preset (:mod:`.presets`).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from ..model.parts import Choice

Sampler = Literal["uniform", "proposal"]


PresetChoice = Literal["fast", "balanced", "quality", "auto"]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How long and how to train; the model itself comes from the preset.

    ``rawnerf-train`` hands this dataclass to tyro as it is: each field's docstring
    is its ``--help`` line.
    """

    preset: PresetChoice = "fast"
    """Model size and sampling: fast (minutes), balanced, quality (longest), or auto: the
    preset that the measurements of bench/tradeoff.py (shipped as
    nerf/training/preset_table.json) say reaches the best held-out PSNR within --minutes
    (needs --minutes; the choice and its reason are printed)."""
    steps: int | None = None
    """Training steps (default: the preset's, or what fits in --minutes)."""
    minutes: float | None = None
    """Bound the whole command to this many minutes (loading, probe, compilation, training
    and the final evaluation): the steps are what fits, and training stops early if the
    machine slows down. With --steps, only the early stop applies."""
    seed: int = 0
    """Seed of the initialisation and of the ray sampling."""
    log_every: int = 100
    """Print a progress line every N steps."""
    checkpoint_every: int = 500
    """Write a checkpoint every N steps."""
    keep_checkpoints: int = 3
    """Checkpoints kept (the newest ones)."""
    rays_per_step: int | None = None
    """Rays per training step (default: the preset's)."""
    sampler: Sampler | None = None
    """Where the samples go along each ray (default: the preset's; every preset uses
    proposal): uniform (stratified), or proposal: a small density grid learns where the
    surfaces are and the samples are drawn there (mip-NeRF 360's proposal sampling;
    fewer rays per second, more quality per minute: see the README's bench/field.py row)."""
    devices: int = 0
    """Devices to split each step's rays over, parameters replicated (0: all local
    devices; 1: no sharding). The rays per step must be a multiple of it."""
    max_consecutive_skips: int = 20
    """Non-finite steps in a row before the last good state is restored."""
    lr_cut: float = 0.5
    """Learning-rate multiplier applied at each restore."""
    max_restores: int = 3
    """Restores allowed before training gives up with an error."""
    transients: Choice = "auto"
    """NeRF-W transient head (objects in some images only): auto = on when the probe
    finds, in any frame, a region of outliers its neighbouring cameras do not share;
    renders then show the static scene, and
    rawnerf-develop --views train writes each image's transient mask."""
    appearance: Choice = "auto"
    """Per-image colour gains: auto = on when frame brightness varies beyond the exposure and
    the camera's pose by well over what noise and the probe's misfit make it vary."""
    pose_refinement: Choice = "auto"
    """Learned correction of each training camera (auto: off; it has not paid for its
    30 % cost on the captures measured). Held-out cameras with SfM poses are aligned
    to their frames before scoring either way."""
    lambda_u: float = 0.01
    """Transient density regulariser (NeRF-W's lambda_u), with the transient head on."""
    probe_steps: int = 200
    """Steps of the static probe behind the auto decisions (at most a fifth of the run;
    0: no probe, both off)."""
