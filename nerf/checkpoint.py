"""Checkpoints: a train state's leaves in an ``.npz``, with a checksum, written atomically.

A checkpoint ``ckpt_00001234.npz`` holds the flattened pytree leaves as
``leaf_00000``, ``leaf_00001``, ... (in ``jax.tree_util`` order) plus ``base_key``;
the tree structure comes from a freshly initialised state of the same config,
which the run directory's ``config.json`` pins. Beside it ``ckpt_00001234.json``
records the step, the leaf count and the sha256 of the ``.npz``; loading verifies
it, and a corrupt or unreadable latest checkpoint falls back to the one before
(with a warning). No pickles: arrays are loaded with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..rawio import sha256_of

_NAME = re.compile(r"^ckpt_(\d{8})\.npz$")


def save_checkpoint(directory: Path, state: Any, base_key: jax.Array, step: int, keep: int = 3) -> Path:
    """Writes the state at ``step``; keeps the newest ``keep`` checkpoints."""
    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(state)
    arrays = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["base_key"] = np.asarray(jax.random.key_data(base_key)) if _is_typed_key(base_key) else np.asarray(base_key)
    path = directory / f"ckpt_{step:08d}.npz"
    tmp = directory / f".ckpt_{step:08d}.tmp.npz"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    meta = {"step": step, "leaves": len(leaves), "sha256": sha256_of(tmp)}
    meta_tmp = directory / f".ckpt_{step:08d}.tmp.json"
    meta_tmp.write_text(json.dumps(meta) + "\n")
    os.replace(tmp, path)
    os.replace(meta_tmp, path.with_suffix(".json"))
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
        old.with_suffix(".json").unlink(missing_ok=True)
    return path


def _is_typed_key(key: Any) -> bool:
    return hasattr(key, "dtype") and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)


def list_checkpoints(directory: Path) -> list[Path]:
    """Checkpoint files, oldest first."""
    if not directory.is_dir():
        return []
    return sorted((p for p in directory.iterdir() if _NAME.match(p.name)), key=lambda p: p.name)


def _load_one(path: Path, template: Any) -> tuple[Any, np.ndarray, int]:
    meta = json.loads(path.with_suffix(".json").read_text())
    if sha256_of(path) != meta["sha256"]:
        raise ValueError("checksum mismatch")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    with np.load(path, allow_pickle=False) as data:
        if meta["leaves"] != len(leaves):
            raise ValueError(f"{meta['leaves']} leaves, the config expects {len(leaves)}")
        loaded = []
        for i, ref in enumerate(leaves):
            arr = data[f"leaf_{i:05d}"]
            if arr.shape != np.shape(ref) or arr.dtype != np.asarray(ref).dtype:
                raise ValueError(f"leaf {i} is {arr.shape} {arr.dtype}, expected {np.shape(ref)}")
            loaded.append(jax.numpy.asarray(arr))
        key = np.array(data["base_key"])
    return jax.tree_util.tree_unflatten(treedef, loaded), key, int(meta["step"])


def load_latest_checkpoint(directory: Path, template: Any) -> tuple[Any, np.ndarray, int] | None:
    """(state, base key data, step) of the newest valid checkpoint, or None if there is none.

    A checkpoint that fails its checksum or does not fit ``template`` is skipped
    with a warning, falling back to the previous one.
    """
    for path in reversed(list_checkpoints(directory)):
        try:
            return _load_one(path, template)
        except (OSError, ValueError, KeyError) as exc:
            warnings.warn(f"{path}: unusable checkpoint ({exc}); falling back to the previous one", stacklevel=2)
    return None
