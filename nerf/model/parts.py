"""The model's optional parts and the decisions that switch them on or off.

"Model only what a scene requires": each optional part of
:class:`rawnerf.nerf.model.config.ModelConfig` lives in one module that exports
its config, its parameters, its loss terms and its decision from the data
(a function ``decide_*`` returning a :class:`Decision` with the reason and the
config to use):

=====================  ==========================  ==================================
part                   module                      :class:`.config.ModelConfig` field
=====================  ==========================  ==================================
exposure calibration   :mod:`.camera`              (always learned; reported)
saturation             :mod:`.camera`              ``white``
sensor sampling        :mod:`.sites`               ``sites``
transients             :mod:`.transient`           ``transient``
appearance             :mod:`.appearance`          ``appearance``
masks                  :mod:`.maskhead`            ``mask``
pose refinement        :mod:`.poserefine`          ``poses``
proposal sampling      :mod:`.proposal`            (the preset's ``render.proposal``)
=====================  ==========================  ==================================

The run also reports settings that are not parts (model size, loss weighting,
background, parameterisation) as decisions, so everything it chose is printed and
saved in one list. This module imports no JAX.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Sequence
from typing import Any, Literal

#: How an optional part is chosen: from the data, or forced on or off.
Choice = Literal["auto", "on", "off"]


class Part(str, enum.Enum):
    """What a :class:`Decision` is about; the value is the name people read (and ``config.json`` holds)."""

    CALIBRATION = "exposure calibration"
    SATURATION = "saturation"
    SENSOR_SITES = "sensor sampling"
    TRANSIENTS = "transients"
    APPEARANCE = "appearance"
    MASKS = "masks"
    POSE_REFINEMENT = "pose refinement"
    PROPOSAL = "proposal sampling"
    MODEL_SIZE = "model size"
    LOSS_WEIGHTING = "loss weighting"
    BACKGROUND = "background"
    PARAMETERISATION = "parameterisation"

    @property
    def model_field(self) -> str | None:
        """The :class:`.config.ModelConfig` field the decision sets (None: the decision only reports)."""
        return _MODEL_FIELDS.get(self)


_MODEL_FIELDS = {
    Part.SATURATION: "white",
    Part.SENSOR_SITES: "sites",
    Part.TRANSIENTS: "transient",
    Part.APPEARANCE: "appearance",
    Part.MASKS: "mask",
    Part.POSE_REFINEMENT: "poses",
}


@dataclasses.dataclass(frozen=True)
class Decision:
    """One part (or setting): on or off, what in the data decided it, and the value its
    :class:`.config.ModelConfig` field takes (``config``; only for parts with a field)."""

    part: Part
    on: bool
    reason: str
    config: Any = None

    def line(self) -> str:
        return f"{self.part.value}: {'on' if self.on else 'off'} ({self.reason})"

    def to_json(self) -> dict[str, Any]:
        return {"part": self.part.value, "on": self.on, "reason": self.reason}

    @staticmethod
    def from_json(record: dict[str, Any]) -> Decision:
        """A saved decision (its config is not saved: ``config.json`` holds the model itself)."""
        return Decision(Part(record["part"]), bool(record["on"]), str(record["reason"]))


def with_parts(model: Any, decisions: Sequence[Decision]) -> Any:
    """``model`` with every field a decision sets (the parts it switched on, and off)."""
    changes = {d.part.model_field: d.config for d in decisions if d.part.model_field is not None}
    return dataclasses.replace(model, **changes)


def forced(part: Part, choice: Choice, flag: str, config: Any) -> Decision | None:
    """The decision a user forced with ``flag`` (``choice`` "on"/"off"), or None for "auto".

    ``config``: the part's config when on (off: None).
    """
    if choice == "auto":
        return None
    on = choice == "on"
    return Decision(part, on, f"{flag} {choice}", config if on else None)
