"""The model's configuration: every setting that defines a run's model and its
optimisation, as frozen dataclasses, and their JSON form (``config.json``).

:class:`ModelConfig` nests the config of each stage (field, render, optimiser, loss
weighting) and of each optional part, ``None`` when the part is off. Configs are
hashable, so the jitted train step takes them as static arguments.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .appearance import AppearanceConfig
from .field import FieldConfig
from .maskhead import MaskConfig
from .poserefine import PoseRefineConfig
from .proposal import ProposalConfig
from .rawloss import LossWeighting
from .render import RenderConfig
from .sites import SiteLayout
from .transient import TransientConfig


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    lr_init: float = 2e-2
    lr_final: float = 2e-4
    warmup_steps: int = 100
    total_steps: int = 2000
    clip_value: float = 1.0  # per-element gradient clip, before the norm clip
    clip_norm: float = 1.0  # per-group global norm
    calibration_lr_scale: float = 0.1
    calibration_delay: float = 0.2  # fraction of the steps before calibration starts to learn
    transient_delay: float = 0.5  # fraction of the steps before the transient head starts to learn
    pose_lr_scale: float = 0.05  # camera corrections: lr_init 2e-2 x 0.05 = 1e-3 rad (0.06 degrees) a step at most
    pose_delay: float = 0.1  # fraction of the steps before the camera corrections start to learn
    adam_eps: float = 1e-8


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a training run's model and its optimisation."""

    field: FieldConfig = FieldConfig()
    render: RenderConfig = RenderConfig()
    optim: OptimConfig = OptimConfig()
    rays_per_step: int = 4096
    distortion_weight: float = 0.0  # mip-NeRF 360 distortion regulariser (0: off)
    far_end_weight: float = 0.0  # price of the light the opaque far end holds (render.far_end_share; 0: free)
    tv_weight: float = 0.0  # total variation of the dense grid levels (0: off)
    sites: SiteLayout = SiteLayout()  # how a pixel's channels were sampled (from the dataset's CFA)
    white: float | None = 1.0  # predictions clip here before the loss, as saturated sites did (None: no clip)
    loss: LossWeighting = LossWeighting()  # which pixels the raw loss weighs up (rawloss.py)
    transient: TransientConfig | None = None  # NeRF-W transient head (None: none)
    appearance: AppearanceConfig | None = None  # per-image colour gains (None: none)
    mask: MaskConfig | None = None  # object-mask head, when the dataset has masks (None: none)
    poses: PoseRefineConfig | None = None  # a learned correction of each training camera (None: poses as given)


def model_to_json(cfg: ModelConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def model_from_json(d: dict[str, Any]) -> ModelConfig:
    field = dict(d["field"])
    field["resolution"] = tuple(field["resolution"])
    # Every other (scalar) field the saved config has, so a resumed run keeps settings added later;
    # ones an older config lacks keep their defaults.
    nested = {"field", "render", "optim", "sites", "transient", "appearance", "mask", "loss", "poses"}
    scalars = {f.name: d[f.name] for f in dataclasses.fields(ModelConfig) if f.name not in nested and f.name in d}
    return ModelConfig(
        field=FieldConfig(**field),
        render=render_config_from_json(d["render"]),
        optim=OptimConfig(**d["optim"]),
        sites=site_layout_from_json(d.get("sites")),
        transient=None if d.get("transient") is None else TransientConfig(**d["transient"]),
        appearance=None if d.get("appearance") is None else AppearanceConfig(**d["appearance"]),
        mask=None if d.get("mask") is None else MaskConfig(**d["mask"]),
        poses=None if d.get("poses") is None else PoseRefineConfig(**d["poses"]),
        # Configs saved before the loss weighting was a setting trained with RawNeRF's.
        loss=LossWeighting(**d.get("loss", {})),
        **scalars,
    )


def render_config_from_json(d: dict[str, Any]) -> RenderConfig:
    """A saved :class:`RenderConfig`; configs saved before proposal sampling used uniform samples,
    and those saved before the opaque far interval let rays leave the scene."""
    proposal = d.get("proposal")
    return RenderConfig(**{"far": "open", **d, "proposal": None if proposal is None else ProposalConfig(**proposal)})


def site_layout_from_json(d: dict[str, Any] | None) -> SiteLayout:
    """A saved :class:`SiteLayout`; configs saved before layouts existed used the pixel centre."""
    if d is None:
        return SiteLayout()
    return SiteLayout(
        offsets=tuple(tuple(float(x) for x in o) for o in d["offsets"]),  # type: ignore[arg-type]
        weights=tuple(tuple(float(x) for x in w) for w in d["weights"]),  # type: ignore[arg-type]
        label=str(d.get("label", "")),
    )
