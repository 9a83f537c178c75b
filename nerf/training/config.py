"""How to train a run (:class:`RunConfig`), as the user gives it.

This module imports no JAX, so a command's ``--help`` stays instant; the model
itself comes from the preset (:mod:`.presets`).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

Sampler = Literal["uniform", "proposal"]
#: How an optional model part is chosen: from the data, or forced on or off.
Choice = Literal["auto", "on", "off"]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How long and how to train (the model itself comes from the preset)."""

    preset: str = "fast"
    steps: int | None = None  # None: the preset's, or what fits in ``minutes``
    minutes: float | None = None
    seed: int = 0
    log_every: int = 50
    eval_every: int = 500  # 0: only at the end
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    eval_downscale: int = 2  # periodic evaluation renders at 1/N resolution
    rays_per_step: int | None = None  # None: the preset's
    sampler: Sampler | None = None  # where samples go along rays: uniform, proposal (a grid learns it); None: the preset's
    devices: int = 0  # devices each step's rays are split over (0: all local ones)
    max_consecutive_skips: int = 20  # non-finite steps in a row before the last good state is restored
    lr_cut: float = 0.5  # learning-rate multiplier applied at each restore
    max_restores: int = 3  # restores allowed before training gives up with an error
    transients: Choice = "auto"  # NeRF-W transient head: auto (from the probe), on, off
    appearance: Choice = "auto"  # per-image colour gains: auto (from the probe), on, off
    pose_refinement: Choice = "auto"  # learned camera corrections: on, off, auto (off: analysis.decide_pose_refinement)
    lambda_u: float = 0.01  # transient density regulariser, when the head is on
    probe_steps: int = 200  # steps of the static probe behind the "auto" decisions (0: no probe, both off)
