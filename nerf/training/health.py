"""The loop's numerical health: finite checks, runs of skipped steps, and restoring
at a lower learning rate (see :mod:`.loop`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..model.config import ModelConfig


@dataclasses.dataclass(frozen=True)
class Health:
    """The loop's numerical-health state at a step (saved in each checkpoint's sidecar).

    ``lr_scale`` multiplies both learning rates of the model's schedule (1 until a
    restore); ``consecutive`` counts the steps skipped in a row up to this one.
    """

    lr_scale: float = 1.0
    restores: int = 0
    skipped: int = 0
    consecutive: int = 0

    @staticmethod
    def from_json(record: dict[str, Any]) -> Health:
        return Health(**{f.name: record[f.name] for f in dataclasses.fields(Health) if f.name in record})


def with_lr_scale(model: ModelConfig, scale: float) -> ModelConfig:
    """``model`` with both ends of its learning-rate schedule multiplied by ``scale``.

    The optimiser's state has the same structure at any scale, so a state trained
    at one scale goes on at another (a restore rebuilds the step this way).
    """
    if scale == 1.0:
        return model
    optim = dataclasses.replace(model.optim, lr_init=model.optim.lr_init * scale, lr_final=model.optim.lr_final * scale)
    return dataclasses.replace(model, optim=optim)


def all_finite(tree: Any) -> jnp.ndarray:
    """() bool: every floating-point leaf of ``tree`` is finite, no NaN or Inf (traceable:
    the train step checks its gradients with it; integer leaves such as counters are skipped)."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


_all_finite = jax.jit(all_finite)


def params_finite(params: Any) -> bool:
    """True when every floating-point leaf (every parameter) is finite, checked on the device."""
    return bool(_all_finite(params))


def skip_runs(flags: np.ndarray, consecutive: int) -> tuple[int, int]:
    """(skipped steps ending the sequence, longest run of skipped steps) after ``flags``.

    ``flags`` (n,) bool, one per step in order; ``consecutive``: the run already
    going on before the first of them.
    """
    longest = run = consecutive
    for skipped in flags:
        run = run + 1 if skipped else 0
        longest = max(longest, run)
    return run, longest
